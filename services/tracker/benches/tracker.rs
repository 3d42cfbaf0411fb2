//! Benchmark of the running tracker process: samples published at 200 Sa/s over iceoryx2 for
//! 20 s; reports the CPU the tracker used (% of one core, from /proc) and the latency from a
//! sample's publication to its pose's publication (median, p99, max).
//! Run: `cargo bench -p magtrack-tracker --bench tracker`.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use magtrack_physics::Config;
use magtrack_simulator::Scenario;
use magtrack_simulator::motion::Motion;
use magtrack_wire::payload::POSE_LOCKED;
use magtrack_wire::{Names, Sample, ipc};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// utime + stime of `pid`, s.
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after = &stat[stat.rfind(')').unwrap() + 2..];
    let fields: Vec<&str> = after.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    ticks / 100.0
}

fn main() {
    let rate_hz = 200.0;
    let seconds = 20.0;
    let namespace = format!("bench-tracker-{}", std::process::id());
    let names = Names::new(&namespace);
    let node = ipc::node("tracker-bench").unwrap();
    let publisher = ipc::StreamPublisher::new(
        &ipc::samples(&node, &names.samples()).unwrap(),
        &ipc::wake(&node, &names.samples_wake()).unwrap(),
    )
    .unwrap();
    let poses = ipc::poses(&node, &names.poses()).unwrap().subscriber_builder().create().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_magtrack-tracker"))
        .env("MAGTRACK_NAMESPACE", &namespace)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));

    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let mut motion =
        Motion::new(&Scenario::preset("helical").unwrap().motion, &config.reference_rigid_pose(), &structure, 0.0, 1);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let start = Instant::now();
    let warmup = 2.0;
    let mut cpu_start = None;
    let mut latencies_us = Vec::new();
    let mut mode9 = 0usize;
    let n = (seconds * rate_hz) as u64;
    for seq in 0..n {
        let t = seq as f64 / rate_hz;
        if let Some(wait) = (start + Duration::from_secs_f64(t)).checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        if t >= warmup && cpu_start.is_none() {
            cpu_start = Some((cpu_seconds(child.id()), Instant::now()));
        }
        let truth = motion.state(t).dual(&structure);
        let mut field = [[0.0; 3]; 8];
        for (k, b) in geometry.predict(&truth).iter().enumerate() {
            for a in 0..3 {
                let noise: f64 = StandardNormal.sample(&mut rng);
                field[k][a] = b[a] + 0.025 * noise;
            }
        }
        let now = magtrack_wire::clock::monotonic_ns();
        publisher
            .send(Sample {
                seq,
                device_time_us: (t * 1e6) as u64,
                host_monotonic_ns: now,
                host_utc_ns: 0,
                published_monotonic_ns: magtrack_wire::clock::monotonic_ns(),
                stream_index: seq,
                field_ut: field,
                raw_counts: [[0; 3]; 8],
                sensor_status: [0; 8],
                config_epoch: 1,
                flags: 1,
                rate_hz: rate_hz as u16,
                range_ut: 200,
                averaging: 1,
                sensor_count: 8,
            })
            .unwrap();
        while let Some(p) = poses.receive().unwrap() {
            let p = p.payload();
            if p.status == POSE_LOCKED && p.device_time_us as f64 * 1e-6 >= warmup {
                latencies_us.push((p.fit_done_monotonic_ns - p.sample_published_monotonic_ns) as f64 / 1e3);
                mode9 += (p.mode == 9) as usize;
            }
        }
    }
    let (cpu0, t0) = cpu_start.unwrap();
    let cpu = (cpu_seconds(child.id()) - cpu0) / t0.elapsed().as_secs_f64() * 100.0;
    child.kill().unwrap();
    child.wait().unwrap();
    latencies_us.sort_by(f64::total_cmp);
    let q = |f: f64| latencies_us[((latencies_us.len() - 1) as f64 * f) as usize];
    println!(
        "tracker at {rate_hz} Sa/s for {seconds} s ({} poses after {warmup} s warm-up, {mode9} of them 9-parameter):",
        latencies_us.len()
    );
    println!("  CPU: {cpu:.2} % of one core");
    println!(
        "  sample publication → pose publication: median {:.0} µs, p99 {:.0} µs, max {:.0} µs",
        q(0.5),
        q(0.99),
        q(1.0)
    );
}
