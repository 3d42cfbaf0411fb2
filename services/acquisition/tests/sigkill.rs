//! SIGKILL of acquisition while it records, 20 times: every file reads back, its DATA
//! records are in order without duplicates, and it lacks at most the last 100 ms of what the
//! subscriber saw.

mod common;

use std::time::{Duration, Instant};

use common::*;
use magtrack_acquisition::recording::{Reader, Record};
use magtrack_wire::control::AcquisitionRequest;

#[test]
fn recordings_survive_sigkill() {
    let ns = namespace("sigkill");
    let dir = tempdir();
    let sim = simulator("static", 1.0, 3, None, None, |_| {});
    let device = path_str(sim.device());
    let ipc = Ipc::new(&ns);
    let mut worst_loss_ms: f64 = 0.0;
    let mut total_ignored = 0;
    for i in 0..20 {
        let mut acq =
            Acquisition::spawn(&ns, &["--device", &device, "--rate", "200", "--recordings", &path_str(dir.path())]);
        let pid = acq.child.id();
        ipc.wait_status(Duration::from_secs(10), |s| s.connected && s.pid == pid).expect("connected");
        let name = format!("kill-{i:02}.mtrec");
        done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some(name.clone()) }));
        let mut seen = Vec::new();
        let until = Instant::now() + Duration::from_millis(300 + 37 * i as u64);
        while Instant::now() < until {
            ipc.drain(&mut seen);
            std::thread::sleep(Duration::from_millis(1));
        }
        acq.kill(); // SIGKILL
        std::thread::sleep(Duration::from_millis(20));
        ipc.drain(&mut seen);
        let mut reader = Reader::open(&dir.path().join(&name)).unwrap();
        let seqs: Vec<u32> = reader
            .by_ref()
            .filter_map(|r| match r {
                Record::Data { frame, .. } => Some(frame.sequence),
                _ => None,
            })
            .collect();
        total_ignored += reader.ignored_bytes();
        assert!(!seqs.is_empty(), "run {i}: no frame recorded");
        for w in seqs.windows(2) {
            assert_eq!(w[1], w[0].wrapping_add(1), "run {i}: duplicate, reordered or missing record");
        }
        let last_recorded = u64::from(*seqs.last().unwrap());
        let last_seen = seen.iter().map(|s| s.seq).max().unwrap();
        // Every frame the subscriber saw from the first recorded one on is in the file, but
        // for the tail.
        let lost = last_seen.saturating_sub(last_recorded);
        let loss_ms = lost as f64 * 5.0;
        worst_loss_ms = worst_loss_ms.max(loss_ms);
        assert!(loss_ms <= 100.0, "run {i}: the file lacks the last {lost} samples ({loss_ms} ms)");
    }
    eprintln!("sigkill: 20 runs, worst loss {worst_loss_ms} ms, torn-tail bytes ignored in total {total_ignored}");
    drop(sim);
}
