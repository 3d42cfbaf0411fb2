//! The board's faults seen in the acquisition's status: a corrupting link is `degraded`, a
//! stall and an unplugged board are `down` (each with its reason), a board that drops half its
//! samples is `degraded` by its rate, and a link that recovers is no longer `down`.

use std::time::{Duration, Instant};

use magtrack_system_tests::{namespace, spawn, stop, wait_for};
use magtrack_wire::control::{AcquisitionStatus, LinkState};
use magtrack_wire::{Names, ipc};

/// The simulator with `faults`, and acquisition on it; the (state, reason) of every status over
/// `seconds`, with the time since the start.
fn watch(test: &str, faults: &[&str], seconds: f64) -> Vec<(f64, LinkState, String)> {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ns = namespace(test);
    let names = Names::new(&ns);
    let link = d.join("board");
    let s = link.display().to_string();
    let mut args = vec!["--scenario", "static", "--link", &s];
    args.extend_from_slice(faults);
    let mut simulator = spawn("magtrack-simulator", &args, &ns, d);
    assert!(wait_for(Duration::from_secs(10), || link.exists().then_some(())).is_some(), "the pty link appears");
    let start = Instant::now();
    let mut acquisition = spawn("magtrack-acquisition", &["--device", &s, "--recordings", "rec"], &ns, d);
    let node = ipc::node("e2e-link").unwrap();
    let status = ipc::status(&node, &names.acquisition_status()).unwrap().subscriber_builder().create().unwrap();
    let mut seen = Vec::new();
    while start.elapsed().as_secs_f64() < seconds {
        while let Some(m) = status.receive().unwrap() {
            if let Ok(doc) = m.payload().decode::<AcquisitionStatus>() {
                seen.push((start.elapsed().as_secs_f64(), doc.link.state, doc.link.reason));
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    for child in [&mut acquisition, &mut simulator] {
        stop(child);
    }
    seen
}

fn first(seen: &[(f64, LinkState, String)], state: LinkState, words: &str) -> Option<f64> {
    seen.iter().find(|(_, s, r)| *s == state && r.contains(words)).map(|(t, _, _)| *t)
}

#[test]
fn board_faults_show_in_the_link_state() {
    // 0.05 % of the bytes corrupted (≈ 4 % of the frames), a 2.5 s stall at 6 s of device
    // time, the board unplugged for 2 s at 11 s.
    let seen = watch("link", &["--corrupt-rate", "0.0005", "--stall", "6:2.5", "--disconnect", "11:2"], 17.0);
    let corrupt = first(&seen, LinkState::Degraded, "corrupt");
    let stalled = first(&seen, LinkState::Down, "no frame");
    let unplugged = first(&seen, LinkState::Down, "not connected");
    let last = seen.last().cloned().expect("status documents");
    let dropping = watch("link-drops", &["--drop-rate", "0.5"], 5.0);
    let slow = first(&dropping, LinkState::Degraded, "below 90 %");
    let reason = |t: Option<f64>, s: &[(f64, LinkState, String)]| {
        t.and_then(|t| s.iter().find(|e| e.0 == t)).map_or("never".to_owned(), |e| format!("{:.1} s: {}", e.0, e.2))
    };
    eprintln!(
        "link: corrupting board degraded at {}; stall down at {}; unplugged down at {}; at the end {:?} {:?}; \
         board dropping half its samples degraded at {}",
        reason(corrupt, &seen),
        reason(stalled, &seen),
        reason(unplugged, &seen),
        last.1,
        last.2,
        reason(slow, &dropping)
    );
    assert!(corrupt.is_some(), "a corrupting link is degraded: {seen:?}");
    assert!(stalled.is_some(), "a stalled link is down: {seen:?}");
    assert!(unplugged.is_some(), "an unplugged board is down: {seen:?}");
    assert_ne!(last.1, LinkState::Down, "the link recovered: {seen:?}");
    assert!(slow.is_some(), "a link at half the rate is degraded: {dropping:?}");
}
