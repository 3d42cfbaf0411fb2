//! Latency of the whole path at 200 Sa/s: a sample's publication on `magtrack/samples` → its
//! pose at an iceoryx2 subscriber, and → WebSocket clients of the real gateway (1, then 50),
//! through the real tracker. Reports p50 / p99 / p99.9 per phase.
//! Run: `cargo build --release --bins && cargo bench -p magtrack-system-tests --bench latency`.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use magtrack_physics::Config;
use magtrack_simulator::Scenario;
use magtrack_simulator::sampler::Sampler;
use magtrack_system_tests::{namespace, spawn, spawn_reading, stop};
use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::payload::SAMPLE_CALIBRATED;
use magtrack_wire::{Names, Sample, ipc};

const RATE_HZ: f64 = 200.0;
/// Seconds measured per phase (after the tracker's lock and a warm-up).
const PHASE_S: f64 = 15.0;

/// Latencies (µs) of each phase: 0 warm-up, 1 one client, 2 fifty clients.
type Phases = Arc<Mutex<[Vec<f64>; 3]>>;

fn quantiles(v: &mut [f64]) -> String {
    if v.is_empty() {
        return "no data".into();
    }
    v.sort_by(f64::total_cmp);
    let q = |f: f64| v[((v.len() - 1) as f64 * f).round() as usize];
    format!(
        "n {}, p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs",
        v.len(),
        q(0.5),
        q(0.99),
        q(0.999),
        q(1.0)
    )
}

/// A WebSocket client on its own thread: records receipt − publication for every pose while
/// `phase` ≥ `from`.
fn ws_client(url: String, from: usize, phase: Arc<AtomicUsize>, done: Arc<AtomicBool>, out: Phases) {
    std::thread::spawn(move || {
        use futures_util::StreamExt;
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        runtime.block_on(async {
            let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.expect("WebSocket connects");
            let mut local: [Vec<f64>; 3] = Default::default();
            while !done.load(Ordering::Relaxed) {
                let Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(text)))) =
                    tokio::time::timeout(Duration::from_millis(200), ws.next()).await
                else {
                    continue;
                };
                let now = monotonic_ns();
                let p = phase.load(Ordering::Relaxed);
                if p < from {
                    continue;
                }
                let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                if v["status"] == 0 {
                    let published = v["sample_published_monotonic_ns"].as_u64().unwrap();
                    local[p].push(now.saturating_sub(published) as f64 / 1e3);
                }
            }
            let mut all = out.lock().unwrap();
            for (a, l) in all.iter_mut().zip(local) {
                a.extend(l);
            }
        });
    });
}

fn main() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ns = namespace("latency");
    let names = Names::new(&ns);
    let node = ipc::node("latency-bench").unwrap();
    let publisher = ipc::StreamPublisher::new(
        &ipc::samples(&node, &names.samples()).unwrap(),
        &ipc::wake(&node, &names.samples_wake()).unwrap(),
    )
    .unwrap();
    let mut tracker = spawn("magtrack-tracker", &[], &ns, d);
    let (mut gateway, url) =
        spawn_reading("magtrack-gateway", &["--listen", "127.0.0.1:0", "--token", "bench"], &ns, d, "listening ");
    let ws_url = format!("{}/api/v1/stream/poses?token=bench", url.replacen("http://", "ws://", 1));

    // The iceoryx2 consumer: a pose subscriber woken by the poses' wake event, on its thread.
    let phase = Arc::new(AtomicUsize::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let iox: Phases = Arc::default();
    // Of the same poses: publication → the fit done (the tracker's share).
    let fitted: Phases = Arc::default();
    let consumer = {
        let (names, phase, done, iox, fitted) =
            (names.clone(), phase.clone(), done.clone(), iox.clone(), fitted.clone());
        std::thread::spawn(move || {
            let node = ipc::node("latency-consumer").unwrap();
            let poses = ipc::poses(&node, &names.poses()).unwrap().subscriber_builder().create().unwrap();
            let wake = ipc::wake(&node, &names.poses_wake()).unwrap().listener_builder().create().unwrap();
            while !done.load(Ordering::Relaxed) {
                let _ = ipc::wait_for_wake(&wake, Duration::from_millis(50));
                while let Some(p) = poses.receive().unwrap() {
                    let now = monotonic_ns();
                    let p = p.payload();
                    if p.status == magtrack_wire::payload::POSE_LOCKED {
                        let i = phase.load(Ordering::Relaxed);
                        iox.lock().unwrap()[i].push(now.saturating_sub(p.sample_published_monotonic_ns) as f64 / 1e3);
                        fitted.lock().unwrap()[i]
                            .push(p.fit_done_monotonic_ns.saturating_sub(p.sample_published_monotonic_ns) as f64 / 1e3);
                    }
                }
            }
        })
    };
    let ws: Phases = Arc::default();
    ws_client(ws_url.clone(), 1, phase.clone(), done.clone(), ws.clone());

    let config = Config::defaults();
    let mut sampler = Sampler::new(&Scenario::preset("helical").unwrap(), &config, 3, true).unwrap();
    let period_us = 1e6 / RATE_HZ;
    let warmup_s = 5.0;
    let total_s = warmup_s + 2.0 * PHASE_S;
    let start = Instant::now();
    let mut index = 0u64;
    loop {
        let t = index as f64 / RATE_HZ;
        if t >= total_s {
            break;
        }
        let p = if t < warmup_s {
            0
        } else if t < warmup_s + PHASE_S {
            1
        } else {
            2
        };
        if p == 2 && phase.load(Ordering::Relaxed) == 1 {
            // 49 more clients join for the second phase.
            for _ in 0..49 {
                ws_client(ws_url.clone(), 2, phase.clone(), done.clone(), ws.clone());
            }
        }
        phase.store(p, Ordering::Relaxed);
        if let Some(wait) = (start + Duration::from_secs_f64(t)).checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        let m = sampler.measure(index, (t * 1e6) as u64, period_us, 1);
        let mut field_ut = [[0.0; 3]; 8];
        for (f, b) in field_ut.iter_mut().zip(&m.reading_ut) {
            *f = [b.x, b.y, b.z];
        }
        let now = monotonic_ns();
        let sample = Sample {
            seq: index,
            device_time_us: m.time_us,
            host_monotonic_ns: now,
            host_utc_ns: 0,
            published_monotonic_ns: monotonic_ns(),
            stream_index: index,
            field_ut,
            raw_counts: [[0; 3]; 8],
            sensor_status: [0; 8],
            config_epoch: 1,
            flags: SAMPLE_CALIBRATED,
            rate_hz: RATE_HZ as u16,
            range_ut: 500,
            averaging: 1,
            sensor_count: 8,
        };
        publisher.send(sample).unwrap();
        index += 1;
    }
    std::thread::sleep(Duration::from_millis(300));
    done.store(true, Ordering::Relaxed);
    consumer.join().unwrap();
    std::thread::sleep(Duration::from_millis(500));
    for child in [&mut gateway, &mut tracker] {
        stop(child);
    }
    let (mut iox, mut ws, mut fitted) = (iox.lock().unwrap(), ws.lock().unwrap(), fitted.lock().unwrap());
    println!("latency at {RATE_HZ} Sa/s, sample publication → pose receipt ({PHASE_S} s a phase, locked poses):");
    println!("  (publication → the tracker's fit done, 1 client:  {})", quantiles(&mut fitted[1]));
    println!("  iceoryx2 subscriber, 1 WebSocket client beside: {}", quantiles(&mut iox[1]));
    println!("  1 WebSocket client:                             {}", quantiles(&mut ws[1]));
    println!("  iceoryx2 subscriber, 50 WebSocket clients beside: {}", quantiles(&mut iox[2]));
    println!("  50 WebSocket clients (all messages):              {}", quantiles(&mut ws[2]));
}
