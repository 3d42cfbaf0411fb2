//! The outlets process with every outlet on (OpenTrack, OSC, a poses file; LSL too when
//! $MAGTRACK_LIBLSL names a liblsl) at 200 poses/s for 15 s: its CPU (% of one core, from
//! /proc) and the latency from a pose's publication to its OpenTrack datagram's arrival
//! (loopback; median, p99, max). `cargo bench -p magtrack-outlets --bench outlets`.

use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::payload::{POSE_GAZE, POSE_LOCKED};
use magtrack_wire::{Names, Pose, ipc};

const RATE_HZ: f64 = 200.0;
const SECONDS: f64 = 15.0;

/// utime + stime of `pid`, s.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    // Fields after the command's closing parenthesis: state is the 3rd field, utime the 14th.
    let rest = &stat[stat.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap();
    ticks / 100.0
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let namespace = format!("outlets-bench-{}", std::process::id());
    let names = Names::new(&namespace);
    let dir = tempfile::tempdir().unwrap();
    let (opentrack, osc) = (UdpSocket::bind("127.0.0.1:0").unwrap(), UdpSocket::bind("127.0.0.1:0").unwrap());
    opentrack.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    osc.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
    let lsl = std::env::var("MAGTRACK_LIBLSL").is_ok_and(|p| !p.is_empty());
    let config = dir.path().join("outlets.toml");
    std::fs::write(
        &config,
        format!(
            "[outlets.lsl]\nenabled = {lsl}\n[outlets.opentrack]\nenabled = true\naddress = \"{}\"\n\
             [outlets.osc]\nenabled = true\naddress = \"{}\"\n[outlets.file]\nfolder = \"{}\"\n",
            opentrack.local_addr().unwrap(),
            osc.local_addr().unwrap(),
            dir.path().join("poses").display()
        ),
    )
    .unwrap();
    let node = ipc::node("outlets-bench").unwrap();
    let publisher = ipc::StreamPublisher::new(
        &ipc::poses(&node, &names.poses()).unwrap(),
        &ipc::wake(&node, &names.poses_wake()).unwrap(),
    )
    .unwrap();
    let client: ipc::ControlClient =
        ipc::control(&node, &names.outlets_control()).unwrap().client_builder().create().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_magtrack-outlets"))
        .args(["--config", config.to_str().unwrap()])
        .env("MAGTRACK_NAMESPACE", &namespace)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(20);
    let get = magtrack_wire::outlets::OutletsRequest::Get;
    while ipc::call(&node, &client, &get, Duration::from_millis(200)).is_err() {
        assert!(Instant::now() < deadline, "the outlets service did not answer");
    }
    let start_file = magtrack_wire::outlets::OutletsRequest::FileStart { name: Some("bench.csv".into()) };
    ipc::call(&node, &client, &start_file, Duration::from_secs(2)).unwrap();
    if lsl {
        // The LSL streams open once the rate is known: the acquisition's status says it.
        let status = ipc::status(&node, &names.acquisition_status()).unwrap().publisher_builder().create().unwrap();
        let doc = serde_json::json!({"time_monotonic_ns": monotonic_ns(), "config": {"rate_hz": RATE_HZ as u32}});
        let _ = status.send_copy(magtrack_wire::JsonMessage::encode(&doc).unwrap());
        std::mem::forget(status);
    }

    // Arrival times of the OpenTrack datagrams, in order; the OSC socket is drained.
    let arrivals = Arc::new(Mutex::new(Vec::new()));
    let sink = arrivals.clone();
    let total = (RATE_HZ * SECONDS) as usize;
    std::thread::spawn(move || {
        let mut buf = [0u8; 64];
        let until = Instant::now() + Duration::from_secs_f64(SECONDS + 10.0);
        while Instant::now() < until {
            if opentrack.recv(&mut buf).is_ok() {
                sink.lock().unwrap().push(monotonic_ns());
            }
        }
    });
    std::thread::spawn(move || {
        let mut buf = [0u8; 256];
        let until = Instant::now() + Duration::from_secs_f64(SECONDS + 10.0);
        while Instant::now() < until {
            let _ = osc.recv(&mut buf);
        }
    });
    let cpu0 = cpu_s(child.id());
    let t0 = Instant::now();
    let mut published = Vec::with_capacity(total);
    for i in 0..total {
        let due = t0 + Duration::from_secs_f64(i as f64 / RATE_HZ);
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let t = i as f64 / RATE_HZ;
        let gaze = [(t * 2.0).sin() * 0.2, (t * 3.0).cos() * 0.2, -0.95];
        let now = monotonic_ns();
        let pose = Pose {
            seq: i as u64,
            device_time_us: (t * 1e6) as u64,
            sample_host_monotonic_ns: now,
            sample_host_utc_ns: magtrack_wire::clock::utc_ns(),
            sample_published_monotonic_ns: now,
            sample_stream_index: i as u64,
            r_mm: [1.0, 2.0, -25.0],
            quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
            gaze,
            torsion_deg: t.sin(),
            rms_nt: 30.0,
            status: POSE_LOCKED,
            flags: POSE_GAZE,
            ..Pose::unfitted(9)
        };
        published.push(monotonic_ns());
        publisher.send(pose).unwrap();
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let cpu = cpu_s(child.id()) - cpu0;
    std::thread::sleep(Duration::from_millis(500));
    let arrivals = arrivals.lock().unwrap().clone();
    let _ = child.kill();
    let _ = child.wait();
    let mut latency_ms: Vec<f64> =
        published.iter().zip(&arrivals).map(|(p, a)| a.saturating_sub(*p) as f64 / 1e6).collect();
    latency_ms.sort_by(f64::total_cmp);
    println!(
        "outlets bench ({} outlets on: opentrack, osc, file{}): {total} poses in {elapsed:.1} s; CPU {:.2} % of one core; \
         {} datagrams; publication → datagram arrival median {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        if lsl { 4 } else { 3 },
        if lsl { ", lsl" } else { "" },
        100.0 * cpu / elapsed,
        arrivals.len(),
        percentile(&latency_ms, 0.5),
        percentile(&latency_ms, 0.99),
        latency_ms.last().copied().unwrap_or(f64::NAN),
    );
}
