//! `magtrack up`'s pre-flight and its supervisor's limits, as a new operator meets them: a
//! second `up` (same namespace, or same address) exits at once naming what is taken and leaves
//! the first system's rates alone; a missing scenario, an address that is not one and a child
//! failing on its configuration end `up` with the error; a missing device is said, not silent.

use std::io::Read;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use magtrack_system_tests::{binary, namespace, signal, wait_for};
use magtrack_wire::control::AcquisitionStatus;
use magtrack_wire::{Names, ipc};
use rustix::process::Signal;

/// `magtrack up ARGS` in `ns`, working in `dir`, stderr captured (stdout dropped).
fn up(args: &[&str], ns: &str, dir: &std::path::Path) -> Child {
    Command::new(binary("magtrack"))
        .arg("up")
        .args(args)
        .current_dir(dir)
        .env("RUST_LOG", "warn")
        .env("NO_COLOR", "1")
        .env("MAGTRACK_NAMESPACE", ns)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("magtrack up starts")
}

/// Waits up to `timeout` for `child` to exit: (exit code, stderr, time taken); kills it if not.
fn exit_within(mut child: Child, timeout: Duration) -> (Option<i32>, String, Duration) {
    let start = Instant::now();
    let status = wait_for(timeout, || child.try_wait().unwrap());
    if status.is_none() {
        signal(child.id(), Signal::KILL);
        let _ = child.wait();
    }
    let mut err = String::new();
    let _ = child.stderr.take().unwrap().read_to_string(&mut err);
    (status.and_then(|s| s.code()), err, start.elapsed())
}

/// A loopback port nothing listens on now.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Samples per second on `ns`'s sample stream over `seconds`.
fn sample_rate(names: &Names, seconds: f64) -> f64 {
    let node = ipc::node("preflight-rate").unwrap();
    let samples = ipc::samples(&node, &names.samples()).unwrap().subscriber_builder().create().unwrap();
    let start = Instant::now();
    let mut n = 0u64;
    while start.elapsed().as_secs_f64() < seconds {
        while samples.receive().unwrap().is_some() {
            n += 1;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    n as f64 / start.elapsed().as_secs_f64()
}

#[test]
fn a_second_up_exits_at_once_naming_the_namespace_or_the_address_and_the_first_runs_on() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("preflight");
    let names = Names::new(&ns);
    let port = free_port();
    let listen = format!("127.0.0.1:{port}");
    let first = up(&["--namespace", &ns, "--listen", &listen], &ns, dir.path());
    let streaming = wait_for(Duration::from_secs(30), || (sample_rate(&names, 0.5) > 100.0).then_some(()));
    assert!(streaming.is_some(), "the first system streams");
    let before = sample_rate(&names, 2.0);

    // Same namespace (another address): refused, naming the namespace and the first's pid.
    let second = up(&["--namespace", &ns, "--listen", "127.0.0.1:0"], &ns, dir.path());
    let (code, err, took) = exit_within(second, Duration::from_secs(5));
    eprintln!("second up, same namespace: exit {code:?} after {took:?}: {err}");
    assert!(code.is_some_and(|c| c != 0), "exits non-zero within 5 s: {code:?}");
    assert!(err.contains(&ns) && err.contains(&format!("pid {}", first.id())), "{err}");
    assert!(err.contains("--namespace"), "says how to choose another: {err}");

    // Another namespace, the same address: refused, naming the address.
    let other = namespace("preflight-other");
    let third = up(&["--namespace", &other, "--listen", &listen], &other, dir.path());
    let (code, err, took) = exit_within(third, Duration::from_secs(5));
    eprintln!("second up, same address: exit {code:?} after {took:?}: {err}");
    assert!(code.is_some_and(|c| c != 0), "exits non-zero within 5 s: {code:?}");
    assert!(err.contains(&listen), "names the address: {err}");

    let after = sample_rate(&names, 2.0);
    eprintln!("first system: {before:.1} Sa/s before, {after:.1} Sa/s after");
    assert!((after - before).abs() <= 0.1 * before, "the first system's rate: {before:.1} → {after:.1} Sa/s");
    signal(first.id(), Signal::INT);
    let (code, err, took) = exit_within(first, Duration::from_secs(15));
    eprintln!("first up stopped: exit {code:?} after {took:?}: {err}");
    assert_eq!(code, Some(0), "the first stops cleanly: {err}");
    // The board stops last: the acquisition never sees it vanish.
    assert!(!err.contains("WARN") && !err.contains("Broken pipe"), "a clean stop says nothing alarming: {err}");
}

#[test]
fn a_missing_scenario_or_an_address_that_is_not_one_ends_up_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("preflight-args");
    for (args, wanted) in [
        (vec!["--scenario", "foo", "--listen", "127.0.0.1:0"], vec!["\"foo\"", "helical"]),
        (vec!["--listen", "8751"], vec!["\"8751\"", "IP:PORT"]),
    ] {
        let mut all = vec!["--namespace", &ns];
        all.extend(&args);
        let (code, err, took) = exit_within(up(&all, &ns, dir.path()), Duration::from_secs(5));
        eprintln!("up {args:?}: exit {code:?} after {took:?}: {err}");
        assert!(code.is_some_and(|c| c != 0), "up {args:?} exits non-zero within 5 s: {code:?}");
        for w in wanted {
            assert!(err.contains(w), "up {args:?}: the error names {w}: {err}");
        }
    }
}

#[test]
fn a_child_failing_on_its_configuration_stops_the_system_with_its_error() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("preflight-config");
    let config = dir.path().join("magtrack.toml");
    std::fs::write(&config, "geometry = \"no-such-array.toml\"\n").unwrap();
    let args = ["--config", config.to_str().unwrap(), "--namespace", &ns, "--listen", "127.0.0.1:0"];
    let (code, err, took) = exit_within(up(&args, &ns, dir.path()), Duration::from_secs(10));
    eprintln!("up with a missing geometry: exit {code:?} after {took:?}: {err}");
    assert!(code.is_some_and(|c| c != 0), "exits non-zero: {code:?}");
    assert!(err.contains("no-such-array.toml"), "names the file: {err}");
    assert!(!err.contains("restarting in"), "a configuration error is not restarted: {err}");
}

#[test]
fn a_missing_device_is_a_warning_and_the_link_down_reason() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("preflight-device");
    let names = Names::new(&ns);
    let device = "/dev/does-not-exist";
    let child = up(&["--namespace", &ns, "--listen", "127.0.0.1:0", "--device", device], &ns, dir.path());
    let node = ipc::node("preflight-status").unwrap();
    let status = ipc::status(&node, &names.acquisition_status()).unwrap().subscriber_builder().create().unwrap();
    let reason = wait_for(Duration::from_secs(20), || {
        let mut reason = None;
        while let Some(m) = status.receive().unwrap() {
            if let Ok(s) = m.payload().decode::<AcquisitionStatus>() {
                reason = Some(s.link.reason);
            }
        }
        reason.filter(|r| r.contains(device))
    });
    signal(child.id(), Signal::INT);
    let (code, err, _) = exit_within(child, Duration::from_secs(15));
    eprintln!("up --device {device}: link reason {reason:?}; exit {code:?}: {err}");
    assert!(reason.as_deref().is_some_and(|r| r.starts_with("not connected: cannot open")), "{reason:?}");
    assert!(err.contains(&format!("warning: device {device} does not exist")), "{err}");
    assert_eq!(code, Some(0), "stops cleanly: {err}");
    assert_eq!(err.matches("cannot open").count(), 1, "the open error is said once, not at every retry: {err}");
}
