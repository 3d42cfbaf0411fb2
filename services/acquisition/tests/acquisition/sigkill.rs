//! SIGKILL of acquisition 10 times during one recording: each new process continues it in its
//! next segment; the segments read back as one recording, in order, without a duplicate, and
//! lacking at most each kill's last 100 ms of what the subscriber saw.

use crate::common;

use std::time::{Duration, Instant};

use common::*;
use magtrack_acquisition::recorded_samples;
use magtrack_wire::control::AcquisitionRequest;

#[test]
fn a_recording_survives_sigkills_in_segments() {
    const KILLS: u32 = 10;
    let ns = namespace("sigkill");
    let dir = tempdir();
    let sim = simulator("static", 1.0, 3, None, None, |_| {});
    let device = path_str(sim.device());
    let ipc = Ipc::new(&ns);
    let args = ["--device", &device, "--rate", "200", "--recordings", &path_str(dir.path())];
    let mut acq = Acquisition::spawn(&ns, &args);
    let pid = acq.child.id();
    ipc.wait_status(Duration::from_secs(10), |s| s.connected && s.pid == pid).expect("connected");
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("kills.mtrec".into()) }));
    let mut seen = Vec::new();
    // The last sample seen before each kill.
    let mut last_seen_before_kill = Vec::new();
    let mut worst_restart_ms: f64 = 0.0;
    for i in 0..=KILLS {
        let until = Instant::now() + Duration::from_millis(300 + 37 * u64::from(i));
        while Instant::now() < until {
            ipc.drain(&mut seen);
            std::thread::sleep(Duration::from_millis(1));
        }
        if i == KILLS {
            break;
        }
        acq.kill(); // SIGKILL
        let killed = Instant::now();
        std::thread::sleep(Duration::from_millis(20));
        ipc.drain(&mut seen);
        last_seen_before_kill.push(seen.iter().map(|s| s.seq).max().unwrap());
        acq = Acquisition::spawn(&ns, &args);
        let pid = acq.child.id();
        let status = ipc
            .wait_status(Duration::from_secs(10), |s| s.connected && s.pid == pid && s.recording.active)
            .expect("the restarted acquisition records");
        assert_eq!(status.recording.segments, i + 2, "kill {i}: {:?}", status.recording);
        assert_eq!(status.recording.name.as_deref(), Some("kills.mtrec"));
        worst_restart_ms = worst_restart_ms.max(killed.elapsed().as_secs_f64() * 1e3);
    }
    let summary = done(ipc.call(&AcquisitionRequest::RecordingStop));
    assert_eq!(summary["segments"], KILLS + 1, "{summary}");
    ipc.drain(&mut seen);

    let recorded = recorded_samples(&dir.path().join("kills.mtrec")).unwrap();
    assert_eq!(recorded.segments.len(), KILLS as usize + 1, "{:?}", recorded.segments);
    let seqs: Vec<u64> = recorded.samples.iter().map(|s| s.seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "no duplicate or reordered sample");
    // What the subscriber saw and the recording lacks, from its first sample to its last:
    // only each kill's tail (what was not yet flushed), never more than 100 ms of it.
    let recorded_set: std::collections::HashSet<u64> = seqs.iter().copied().collect();
    let (first, last) = (seqs[0], *seqs.last().unwrap());
    let mut missing: Vec<u64> =
        seen.iter().map(|s| s.seq).filter(|q| (first..=last).contains(q) && !recorded_set.contains(q)).collect();
    missing.sort_unstable();
    missing.dedup();
    let mut worst_loss_ms: f64 = 0.0;
    for &q in &missing {
        let kill = last_seen_before_kill.iter().copied().filter(|k| *k >= q).min();
        let kill = kill.unwrap_or_else(|| panic!("sample {q} is missing and no kill explains it"));
        let loss_ms = (kill - q + 1) as f64 * 5.0;
        assert!(loss_ms <= 100.0, "sample {q}, {loss_ms} ms before a kill, is missing");
        worst_loss_ms = worst_loss_ms.max(loss_ms);
    }
    let worst_gap_ms = seqs.windows(2).map(|w| (w[1] - w[0] - 1) as f64 * 5.0).fold(0.0, f64::max);
    eprintln!(
        "reliability: {KILLS} kills, {} segments, {} samples, {} seen but not recorded (worst {worst_loss_ms} ms \
         before a kill), worst gap {worst_gap_ms} ms, back recording within {worst_restart_ms:.0} ms, torn-tail \
         bytes {}",
        recorded.segments.len(),
        seqs.len(),
        missing.len(),
        recorded.ignored_bytes
    );
    drop(sim);
}
