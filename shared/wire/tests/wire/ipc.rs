//! The contract over real iceoryx2 shared memory: samples flow with the agreed settings, and a
//! control request gets its reply from a server on another thread.

use std::time::Duration;

use magtrack_wire::control::{AcquisitionRequest, ControlError, Reply};
use magtrack_wire::{JsonMessage, Names, Sample, ipc};

fn sample(seq: u64) -> Sample {
    Sample {
        seq,
        device_time_us: seq * 5000,
        host_monotonic_ns: magtrack_wire::clock::monotonic_ns(),
        host_utc_ns: magtrack_wire::clock::utc_ns(),
        published_monotonic_ns: 0,
        stream_index: seq,
        field_ut: [[seq as f64, 1.0, 2.0]; 8],
        raw_counts: [[1, 2, 3]; 8],
        sensor_status: [0; 8],
        config_epoch: 1,
        flags: 0,
        rate_hz: 200,
        range_ut: 200,
        averaging: 1,
        sensor_count: 8,
    }
}

#[test]
fn samples_flow_and_a_slow_subscriber_loses_the_oldest() {
    let names = Names::new(&format!("wire-test-{}", std::process::id()));
    let node = ipc::node("wire-test").unwrap();
    let service = ipc::samples(&node, &names.samples()).unwrap();
    let publisher = service.publisher_builder().create().unwrap();
    let subscriber = service.subscriber_builder().create().unwrap();
    // More than the buffer: safe overflow drops the oldest, the publisher never blocks.
    let n = ipc::STREAM_BUFFER as u64 + 44;
    for seq in 0..n {
        publisher.send_copy(sample(seq)).unwrap();
    }
    let mut got = Vec::new();
    while let Some(s) = subscriber.receive().unwrap() {
        got.push(s.payload().seq);
    }
    assert_eq!(got.len(), ipc::STREAM_BUFFER);
    assert_eq!(*got.first().unwrap(), n - ipc::STREAM_BUFFER as u64, "oldest dropped");
    assert_eq!(*got.last().unwrap(), n - 1);
}

#[test]
fn a_control_request_is_answered_by_a_server_thread() {
    let names = Names::new(&format!("wire-test-rr-{}", std::process::id()));
    let name = names.acquisition_control();
    let server_name = name.clone();
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let server = std::thread::spawn(move || {
        let node = ipc::node("wire-server").unwrap();
        let service = ipc::control(&node, &server_name).unwrap();
        let server = service.server_builder().create().unwrap();
        ready_tx.send(()).unwrap();
        for _ in 0..2000 {
            if let Some(request) = server.receive().unwrap() {
                let req: AcquisitionRequest = request.payload().decode().unwrap();
                let reply = match req {
                    AcquisitionRequest::SetConfig { rate_hz: Some(500), .. } => {
                        Reply::Error(ControlError::invalid("rate_hz", "500 given; allowed 1–200"))
                    }
                    _ => Reply::done("ok"),
                };
                request.send_copy(JsonMessage::encode(&reply).unwrap()).unwrap();
                return;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        panic!("no request arrived");
    });
    ready_rx.recv().unwrap();
    let node = ipc::node("wire-client").unwrap();
    let client = ipc::control(&node, &name).unwrap().client_builder().create().unwrap();
    let request = AcquisitionRequest::SetConfig { rate_hz: Some(500), range_ut: None, filter: None };
    let reply = ipc::call(&node, &client, &request, Duration::from_secs(2)).unwrap();
    assert_eq!(reply, Reply::Error(ControlError::invalid("rate_hz", "500 given; allowed 1–200")));
    server.join().unwrap();
}
