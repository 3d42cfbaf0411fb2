//! The simulator's pty disappears for a second (disconnect fault) and comes back on a new pty
//! behind the same link: acquisition survives, its status says so, and samples resume.

use crate::common;

use std::time::{Duration, Instant};

use common::*;
use magtrack_simulator::{SimEvent, Window};

#[test]
fn survives_a_disconnect_and_resumes() {
    let ns = namespace("disconnect");
    let dir = tempdir();
    let link = dir.path().join("board");
    let ipc = Ipc::new(&ns);
    // Acquisition first: the simulator's pty fds are not close-on-exec, so a child spawned
    // after it would hold the pty master open and the disconnect would never show. This also
    // shows acquisition waiting (with backoff) for a device that appears later.
    let mut acq = Acquisition::spawn(&ns, &["--device", &path_str(&link), "--recordings", &path_str(dir.path())]);
    std::thread::sleep(Duration::from_millis(300));
    let mut sim = simulator("static", 1.0, 5, None, Some(&link), |s| {
        s.faults.disconnects.push(Window { at_s: 2.0, duration_s: 1.0 });
    });
    ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    // The disconnect.
    let mut gone_at = None;
    let mut back_at = None;
    let deadline = Instant::now() + Duration::from_secs(10);
    while back_at.is_none() && Instant::now() < deadline {
        match sim.next_event(Duration::from_millis(100)) {
            Some(SimEvent::Disconnected) => gone_at = Some(Instant::now()),
            Some(SimEvent::Device(_)) if gone_at.is_some() => back_at = Some(Instant::now()),
            _ => {}
        }
    }
    let back_at = back_at.expect("the simulator came back");
    let down = ipc.wait_status(Duration::from_secs(1), |s| !s.connected);
    let _ = down; // may already be back up by now; the reconnect count below is the proof
    let mut samples = Vec::new();
    ipc.drain(&mut samples);
    samples.clear();
    let mut first_after = None;
    while first_after.is_none() && back_at.elapsed() < Duration::from_secs(5) {
        ipc.drain(&mut samples);
        if !samples.is_empty() {
            first_after = Some(back_at.elapsed());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let first_after = first_after.expect("samples resumed");
    let status = ipc
        .wait_status(Duration::from_secs(3), |s| s.connected && s.counters.reconnects == 1)
        .expect("reconnected status");
    eprintln!(
        "disconnect: pty gone {:.2} s; first sample {:.0} ms after the new pty; status: reconnects {}, lost {} in {} gaps",
        (back_at - gone_at.unwrap()).as_secs_f64(),
        first_after.as_secs_f64() * 1e3,
        status.counters.reconnects,
        status.counters.lost_samples,
        status.counters.sequence_gaps
    );
    assert!(first_after < Duration::from_secs(2), "back after {first_after:?}");
    assert!(status.counters.lost_samples > 100, "the disconnect shows as lost samples");
    std::thread::sleep(Duration::from_millis(500));
    let later = ipc
        .wait_status(Duration::from_secs(2), |s| s.counters.frames > status.counters.frames)
        .expect("frames keep coming");
    assert!(later.connected);
    assert!(acq.child.try_wait().unwrap().is_none(), "acquisition still running");
    let code = acq.terminate();
    assert!(code.success(), "clean exit on SIGTERM: {code:?}");
}
