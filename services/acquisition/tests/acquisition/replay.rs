//! A recording made from the simulator is replayed (as fast as possible) by a second
//! acquisition: every recorded frame is re-published in order, flagged as a replay.

use crate::common;

use std::time::{Duration, Instant};

use common::*;
use magtrack_acquisition::recording::{Reader, Record};
use magtrack_wire::control::AcquisitionRequest;
use magtrack_wire::payload::SAMPLE_REPLAY;

#[test]
fn a_recording_replays_frame_for_frame() {
    let ns = namespace("replay-rec");
    let dir = tempdir();
    let sim = simulator("static", 1.0, 4, None, None, |_| {});
    let ipc = Ipc::new(&ns);
    let mut acq =
        Acquisition::spawn(&ns, &["--device", &path_str(sim.device()), "--recordings", &path_str(dir.path())]);
    ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("r.mtrec".into()) }));
    std::thread::sleep(Duration::from_millis(800));
    let summary = done(ipc.call(&AcquisitionRequest::RecordingStop));
    let list = done(ipc.call(&AcquisitionRequest::RecordingList));
    assert_eq!(list["recordings"][0]["name"], "r.mtrec");
    assert!(acq.terminate().success());
    drop(sim);
    let file = dir.path().join("r.mtrec");
    let mut reader = Reader::open(&file).unwrap();
    let recorded: Vec<u32> = reader
        .by_ref()
        .filter_map(|r| match r {
            Record::Data { frame, .. } => Some(frame.sequence),
            _ => None,
        })
        .collect();
    assert_eq!(reader.ignored_bytes(), 0);
    assert_eq!(recorded.len() as u64, summary["frames"].as_u64().unwrap());
    let ns2 = namespace("replay-play");
    let ipc2 = Ipc::new(&ns2);
    let _replay = Acquisition::spawn(
        &ns2,
        &["--replay", &path_str(&file), "--as-fast-as-possible", "--recordings", &path_str(dir.path())],
    );
    let mut got = Vec::new();
    let start = Instant::now();
    while got.len() < recorded.len() && start.elapsed() < Duration::from_secs(10) {
        ipc2.drain(&mut got);
        std::thread::sleep(Duration::from_millis(1));
    }
    let seqs: Vec<u32> = got.iter().map(|s| s.seq as u32).collect();
    assert_eq!(seqs, recorded);
    assert!(got.iter().all(|s| s.flags & SAMPLE_REPLAY != 0));
    eprintln!("replay: {} frames recorded and replayed", recorded.len());
}
