//! Reliability under `magtrack up`: with a recording active, kill -9 of the tracker, the gateway
//! and the acquisition, `KILLS` times each; every time the stream comes back (time measured),
//! and at the end the recording is one recording whose segments read in order without a
//! duplicate or a reordered sample.

use std::time::{Duration, Instant};

use magtrack_system_tests::{child_pid, free_port, http, namespace, signal, spawn_reading, wait_for};
use magtrack_wire::payload::POSE_LOCKED;
use magtrack_wire::{Names, ipc};
use rustix::process::Signal;

const KILLS: usize = 10;

fn summary(ms: &mut [f64]) -> String {
    ms.sort_by(f64::total_cmp);
    format!("median {:.0} ms, max {:.0} ms", ms[ms.len() / 2], ms[ms.len() - 1])
}

#[test]
fn every_child_killed_ten_times_with_a_recording_active() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("kills");
    let names = Names::new(&ns);
    let addr = format!("127.0.0.1:{}", free_port());
    let (mut up, page) =
        spawn_reading("magtrack", &["up", "--namespace", &ns, "--listen", &addr], &ns, dir.path(), "magtrack: page ");
    let token = page.split("#token=").nth(1).expect("the page URL has the token").to_owned();
    let pid = up.id();

    let node = ipc::node("e2e-kills").unwrap();
    let poses = ipc::poses(&node, &names.poses()).unwrap().subscriber_builder().create().unwrap();
    // Waits for a locked pose that `fresh` accepts; returns the last `sample_stream_index` seen.
    let mut last_index = 0u64;
    let mut locked_within = |timeout: Duration, fresh: &dyn Fn(u64, u64) -> bool| {
        // What the subscriber holds now was published before this call: its newest index is
        // what a restarted acquisition's new run (which counts from 0 again) is told apart by.
        // (Taking the index of the last call instead made the test fail whenever the previous
        // restart's wait had ended within its first few samples.)
        while let Some(p) = poses.receive().unwrap() {
            last_index = p.payload().sample_stream_index;
        }
        let before = last_index;
        wait_for(timeout, || {
            let mut locked = None;
            while let Some(p) = poses.receive().unwrap() {
                let p = p.payload();
                last_index = p.sample_stream_index;
                if p.status == POSE_LOCKED && fresh(before, p.sample_stream_index) {
                    locked = Some(());
                }
            }
            locked
        })
        .is_some()
    };
    assert!(locked_within(Duration::from_secs(30), &|_, _| true), "locked poses from the whole system");
    let (code, body) = http(&addr, "POST", "/api/v1/recordings/start", &token, r#"{"name":"kills.mtrec"}"#).unwrap();
    assert_eq!(code, 200, "recording start: {body}");

    let mut report = Vec::new();
    for name in ["tracker", "gateway", "acquisition"] {
        let mut back_ms = Vec::new();
        for _ in 0..KILLS {
            let old = wait_for(Duration::from_secs(5), || child_pid(pid, &["__service", name]))
                .unwrap_or_else(|| panic!("{name} runs"));
            signal(old, Signal::KILL);
            let killed = Instant::now();
            let back = match name {
                // The gateway is back when it answers on its port again.
                "gateway" => wait_for(Duration::from_secs(10), || {
                    http(&addr, "GET", "/api/v1/status", &token, "").filter(|(c, _)| *c == 200).map(|_| ())
                })
                .is_some(),
                // A new acquisition run starts its `stream_index` again at 0: poses of samples
                // still queued from the killed one do not count.
                "acquisition" => locked_within(Duration::from_secs(10), &|before, index| index < before),
                _ => {
                    while poses.receive().unwrap().is_some() {}
                    locked_within(Duration::from_secs(10), &|_, _| true)
                }
            };
            assert!(back, "the stream comes back after kill -9 of {name}");
            back_ms.push(killed.elapsed().as_secs_f64() * 1e3);
            // Let the restarted child settle before the next kill.
            std::thread::sleep(Duration::from_millis(300));
        }
        report.push(format!("{name} ×{KILLS}: back {}", summary(&mut back_ms)));
    }
    let (code, body) = http(&addr, "POST", "/api/v1/recordings/stop", &token, "").unwrap();
    assert_eq!(code, 200, "recording stop: {body}");
    signal(pid, Signal::INT);
    assert!(wait_for(Duration::from_secs(10), || up.try_wait().unwrap()).is_some(), "up stops on SIGINT");

    let recorded =
        magtrack_acquisition::offline::recorded_samples(&dir.path().join("recordings").join("kills.mtrec")).unwrap();
    let seqs: Vec<u64> = recorded.samples.iter().map(|s| s.seq).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "the recording has no duplicate and no reordered sample");
    let gaps = seqs.windows(2).filter(|w| w[1] > w[0] + 1).count();
    eprintln!(
        "kills: {}; recording: {} segments, {} samples, {gaps} gaps (the acquisition's downtimes), {} torn bytes",
        report.join("; "),
        recorded.segments.len(),
        seqs.len(),
        recorded.ignored_bytes
    );
    assert_eq!(recorded.segments.len(), KILLS + 1, "one segment per acquisition run");
    assert!(gaps <= KILLS, "{gaps} gaps for {KILLS} acquisition kills");
}
