//! `magtrack up` as a user runs it: the whole system comes up, kill -9 of any child is
//! repaired within 2 s with the stream resuming, and SIGINT stops every child and leaves no
//! iceoryx2 resources behind.

use std::time::{Duration, Instant};

use magtrack_system_tests::{alive, child_pid, namespace, signal, spawn, wait_for};
use magtrack_wire::payload::POSE_LOCKED;
use magtrack_wire::{Names, ipc};
use rustix::process::Signal;

/// The iceoryx2 services of namespace `ns` that exist now.
fn services_of(ns: &str) -> Vec<String> {
    ipc::service_names().unwrap().into_iter().filter(|n| n.starts_with(&format!("{ns}/"))).collect()
}

/// The processes `up` supervises, by their `__service` name.
const CHILDREN: [&str; 4] = ["simulator", "acquisition", "tracker", "gateway"];

/// `magtrack up` in namespace `ns`, working in `dir`, the gateway on an ephemeral port.
fn start_up(ns: &str, dir: &std::path::Path) -> std::process::Child {
    spawn("magtrack", &["up", "--namespace", ns, "--listen", "127.0.0.1:0"], ns, dir)
}

#[test]
fn up_repairs_killed_children_and_stops_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("up");
    let names = Names::new(&ns);
    let mut up = start_up(&ns, dir.path());
    let pid = up.id();

    let node = ipc::node("e2e-up").unwrap();
    let poses = ipc::poses(&node, &names.poses()).unwrap().subscriber_builder().create().unwrap();
    let locked_within = |timeout: Duration| {
        wait_for(timeout, || {
            let mut locked = None;
            while let Some(p) = poses.receive().unwrap() {
                if p.payload().status == POSE_LOCKED {
                    locked = Some(());
                }
            }
            locked
        })
        .is_some()
    };
    assert!(locked_within(Duration::from_secs(20)), "locked poses from the whole system");
    assert!(services_of(&ns).len() >= 8, "the system's services exist: {:?}", services_of(&ns));
    let mut pids = Vec::new();
    for name in CHILDREN {
        let old = wait_for(Duration::from_secs(5), || child_pid(pid, &["__service", name]))
            .unwrap_or_else(|| panic!("{name} runs"));
        signal(old, Signal::KILL);
        let killed = Instant::now();
        let new = wait_for(Duration::from_secs(5), || child_pid(pid, &["__service", name]).filter(|p| *p != old))
            .unwrap_or_else(|| panic!("{name} restarted"));
        let back = killed.elapsed();
        eprintln!("up: {name} back {:.0} ms after kill -9", back.as_secs_f64() * 1e3);
        assert!(back <= Duration::from_secs(2), "{name} back after {back:?}");
        while poses.receive().unwrap().is_some() {}
        assert!(locked_within(Duration::from_secs(10)), "the stream resumes after {name}'s restart");
        pids.push(new);
    }

    signal(pid, Signal::INT);
    let stopped = wait_for(Duration::from_secs(8), || up.try_wait().unwrap()).expect("up stops on SIGINT");
    assert!(stopped.success(), "up exits 0: {stopped}");
    for p in pids {
        assert!(!alive(p), "child {p} is gone");
    }
    drop(poses);
    drop(node);
    // What magtrack created in shared memory is gone with it (our own node is dropped too).
    let gone = wait_for(Duration::from_secs(3), || services_of(&ns).is_empty().then_some(())).is_some();
    assert!(gone, "iceoryx2 services left behind: {:?}", services_of(&ns));
}

#[test]
fn children_stop_when_up_itself_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("up-kill");
    let mut up = start_up(&ns, dir.path());
    let pid = up.id();
    let children: Vec<u32> = CHILDREN
        .iter()
        .map(|name| {
            wait_for(Duration::from_secs(20), || child_pid(pid, &["__service", name]))
                .unwrap_or_else(|| panic!("{name} runs"))
        })
        .collect();
    signal(pid, Signal::KILL);
    up.wait().unwrap();
    let gone = wait_for(Duration::from_secs(6), || children.iter().all(|p| !alive(*p)).then_some(()));
    assert!(
        gone.is_some(),
        "children still alive after up was killed: {:?}",
        children.iter().filter(|p| alive(**p)).collect::<Vec<_>>()
    );
}
