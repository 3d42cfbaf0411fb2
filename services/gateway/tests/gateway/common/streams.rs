//! The streaming scenario shared by the streams test (its functional checks) and the streams
//! benchmark (its latency target): the gateway binary on an ephemeral port, a fake pose
//! publisher at 200 Hz, 50 WebSocket clients, then a stalled client.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::fakes;
use futures_util::StreamExt;
use magtrack_wire::clock::monotonic_ns;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;

pub const CLIENTS: usize = 50;

pub fn rss_kib(pid: u32) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    text.lines().find(|l| l.starts_with("VmRSS:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok()).unwrap_or(0)
}

pub fn percentile(v: &mut [u64], p: f64) -> f64 {
    v.sort_unstable();
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e6
}

/// The gateway binary, killed when dropped.
pub struct Child(pub std::process::Child);
impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts the gateway binary in namespace `ns` on an ephemeral port (token "tok"): the child and
/// its address.
pub fn start_gateway(ns: &str) -> (Child, String) {
    start_gateway_with(ns, &[])
}

/// `start_gateway` with more arguments.
pub fn start_gateway_with(ns: &str, args: &[&str]) -> (Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_magtrack-gateway"))
        .args(["--listen", "127.0.0.1:0", "--namespace", ns, "--token", "tok"])
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let line = lines.next().expect("gateway exited").unwrap();
        if let Some(a) = line.strip_prefix("listening http://") {
            break a.to_owned();
        }
    };
    // The rest of stdout is drained, so the gateway never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(drop));
    (Child(child), addr)
}

pub async fn http_get(addr: &str, path: &str) -> serde_json::Value {
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    s.write_all(format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").as_bytes()).await.unwrap();
    let mut text = String::new();
    s.read_to_string(&mut text).await.unwrap();
    serde_json::from_str(text.split("\r\n\r\n").nth(1).unwrap_or("null")).unwrap()
}

/// What the scenario measured.
#[derive(Debug)]
pub struct Report {
    /// Gaps, wrong `missed` counts and other faults seen by the clients that keep up.
    pub faults: Vec<String>,
    /// Messages received by the 50 clients in phase 1.
    pub messages: usize,
    /// Latency (fit done → client receive) p50 and p99 in phase 1, ms.
    pub p50_ms: f64,
    pub p99_ms: f64,
    /// The same with a stalled client present, ms.
    pub stalled_p50_ms: f64,
    pub stalled_p99_ms: f64,
    /// When the stalled client was closed.
    pub closed_after: Option<Duration>,
    /// The gateway's RSS at start and at most, KiB.
    pub rss_start_kib: u64,
    pub rss_max_kib: u64,
}

/// Runs the scenario (about 30 s) and reports.
pub async fn scenario() -> Report {
    let ns = format!("gw-streams-{}", std::process::id());
    let _fakes = fakes::start(&ns, fakes::Options { pose_hz: 200.0, ..Default::default() });
    let (child, addr) = start_gateway(&ns);
    let pid = child.0.id();

    // phase 0: warm-up (not measured), 1: 50 clients, 2: plus a stalled client.
    let phase = Arc::new(AtomicU8::new(0));
    let done = Arc::new(AtomicBool::new(false));
    let latencies: Arc<Mutex<[Vec<u64>; 3]>> = Arc::new(Mutex::new([Vec::new(), Vec::new(), Vec::new()]));
    let faults = Arc::new(Mutex::new(Vec::<String>::new()));
    let mut tasks = Vec::new();
    for i in 0..CLIENTS {
        let url = format!("ws://{addr}/api/v1/stream/poses");
        let (phase, done, latencies, faults) = (phase.clone(), done.clone(), latencies.clone(), faults.clone());
        tasks.push(tokio::spawn(async move {
            let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
            let mut last_seq: Option<u64> = None;
            let mut local: [Vec<u64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
            while !done.load(Ordering::Relaxed) {
                let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_millis(200), ws.next()).await else {
                    continue;
                };
                let now = monotonic_ns();
                let Message::Text(text) = m else { continue };
                let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                let seq = v["seq"].as_u64().unwrap();
                let p = phase.load(Ordering::Relaxed) as usize;
                if p > 0 {
                    if v["missed"] != 0 {
                        faults.lock().unwrap().push(format!("client {i}: missed {} at {seq}", v["missed"]));
                    }
                    if let Some(l) = last_seq.filter(|l| seq != l + 1) {
                        faults.lock().unwrap().push(format!("client {i}: seq {l} → {seq}"));
                    }
                }
                last_seq = Some(seq);
                local[p].push(now.saturating_sub(v["fit_done_monotonic_ns"].as_u64().unwrap()));
            }
            let mut all = latencies.lock().unwrap();
            for p in 0..3 {
                all[p].extend_from_slice(&local[p]);
            }
        }));
    }
    tokio::time::sleep(Duration::from_secs(2)).await;
    let rss_start = rss_kib(pid);
    phase.store(1, Ordering::Relaxed);
    tokio::time::sleep(Duration::from_secs(5)).await;

    // The stalled client: default (kernel-tuned, megabytes) buffers, the handshake, then never
    // a read.
    phase.store(2, Ordering::Relaxed);
    let stream = tokio::net::TcpStream::connect(&addr).await.unwrap();
    let (stalled, _) =
        tokio_tungstenite::client_async(format!("ws://{addr}/api/v1/stream/poses"), stream).await.unwrap();
    let stall_start = Instant::now();
    let mut rss_max = rss_start;
    let mut closed_after = None;
    while stall_start.elapsed() < Duration::from_secs(30) {
        tokio::time::sleep(Duration::from_millis(100)).await;
        rss_max = rss_max.max(rss_kib(pid));
        let status = http_get(&addr, "/api/v1/status").await;
        if status["gateway"]["ws_closed_stuck"].as_u64().unwrap_or(0) >= 1 {
            closed_after = Some(stall_start.elapsed());
            break;
        }
    }
    // Keep measuring the others a little after the close.
    tokio::time::sleep(Duration::from_secs(1)).await;
    done.store(true, Ordering::Relaxed);
    for t in tasks {
        t.await.unwrap();
    }
    // The stalled client, read at last: buffered messages, then the close frame (1008) or EOF.
    let mut stalled = stalled;
    let mut close_code = None;
    let drained = tokio::time::timeout(Duration::from_secs(10), async {
        while let Some(m) = stalled.next().await {
            match m {
                Ok(Message::Close(Some(f))) => {
                    close_code = Some(u16::from(f.code));
                    break;
                }
                Ok(_) => {}
                Err(_) => break,
            }
        }
    })
    .await;
    let status = http_get(&addr, "/api/v1/status").await;

    let mut all = latencies.lock().unwrap();
    let n1 = all[1].len();
    let n2 = all[2].len();
    let (p50_1, p99_1) = (percentile(&mut all[1], 0.5), percentile(&mut all[1], 0.99));
    let (p50_2, p99_2) = (percentile(&mut all[2], 0.5), percentile(&mut all[2], 0.99));
    let max_1 = all[1].last().copied().unwrap_or(0) as f64 / 1e6;
    let rss_end = rss_kib(pid);
    eprintln!(
        "50 clients: {n1} messages, latency p50 {p50_1:.3} ms, p99 {p99_1:.3} ms, max {max_1:.3} ms; \
         with a stalled client: {n2} messages, p50 {p50_2:.3} ms, p99 {p99_2:.3} ms; \
         stalled client closed after {closed_after:?} (close code {close_code:?}, drained {}); \
         RSS start {rss_start} KiB, max {rss_max} KiB, end {rss_end} KiB; gateway {}",
        drained.is_ok(),
        status["gateway"]
    );
    let faults = faults.lock().unwrap().clone();
    Report {
        faults,
        messages: n1,
        p50_ms: p50_1,
        p99_ms: p99_1,
        stalled_p50_ms: p50_2,
        stalled_p99_ms: p99_2,
        closed_after,
        rss_start_kib: rss_start,
        rss_max_kib: rss_max,
    }
}
