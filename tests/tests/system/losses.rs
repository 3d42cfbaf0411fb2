//! Nothing lost, nothing hidden, under load: the real binaries at 200 Sa/s with four busy loops
//! on the machine's cores; every published sample reaches a WebSocket client as a pose or is
//! counted in the `missed` figures, and ≥ 99.9 % get a pose.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use magtrack_system_tests::{namespace, spawn, spawn_reading, stop, wait_for};
use magtrack_wire::payload::stream_gap;
use magtrack_wire::{Names, ipc};

/// Busy loops beside the pipeline (the issue measured 95–96 % delivery with four).
const BUSY_LOOPS: usize = 4;
/// How long the client counts under load.
const MEASURE: Duration = Duration::from_secs(12);

/// What a WebSocket client received: (sample_stream_index, missed) per message.
fn ws_read(url: &str, path: &str, ready: Arc<AtomicBool>) -> std::thread::JoinHandle<Vec<(u64, u64)>> {
    let url = format!("{}{path}?token=loss-token", url.replacen("http://", "ws://", 1));
    std::thread::spawn(move || {
        use futures_util::StreamExt;
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        runtime.block_on(async {
            let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.expect("WebSocket connects");
            let mut out = Vec::new();
            let mut end = None;
            loop {
                if end.is_none() && ready.load(Ordering::Relaxed) {
                    end = Some(Instant::now() + MEASURE);
                }
                if end.is_some_and(|e| Instant::now() >= e) {
                    return out;
                }
                match tokio::time::timeout(Duration::from_secs(10), ws.next()).await {
                    Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(text)))) => {
                        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
                        let index = v.get("sample_stream_index").or(v.get("stream_index")).and_then(|i| i.as_u64());
                        if end.is_some() {
                            out.push((index.expect("the message has its stream index"), v["missed"].as_u64().unwrap()));
                        }
                    }
                    Ok(Some(Ok(_))) => {}
                    other => panic!("WebSocket ended early: {other:?}"),
                }
            }
        })
    })
}

/// GET `path` of the gateway at `url` as JSON (a plain HTTP/1.1 request).
fn http_get(url: &str, path: &str) -> serde_json::Value {
    use std::io::{Read, Write};
    let address = url.trim_start_matches("http://").trim_end_matches('/');
    let mut stream = std::net::TcpStream::connect(address).unwrap();
    write!(stream, "GET {path} HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n\r\n").unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    let body = response.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{path}: {e}: {response}"))
}

/// (messages, published samples they span, samples the `missed` figures account for).
fn account(messages: &[(u64, u64)]) -> (u64, u64, u64) {
    let (first, last) = (messages[0].0, messages[messages.len() - 1].0);
    let missed: u64 = messages[1..].iter().map(|m| m.1).sum();
    (messages.len() as u64, last - first + 1, missed)
}

#[test]
fn under_load_every_published_sample_gets_a_pose_or_is_counted() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ns = namespace("losses");
    let names = Names::new(&ns);
    let (link, calibration) = (d.join("board"), d.join("factory.json"));
    let s = |p: &std::path::Path| p.display().to_string();
    let mut simulator = spawn(
        "magtrack-simulator",
        &["--scenario", "helical", "--seed", "5", "--link", &s(&link), "--factory-calibration", &s(&calibration)],
        &ns,
        d,
    );
    assert!(wait_for(Duration::from_secs(10), || link.exists().then_some(())).is_some(), "the pty link appears");
    let mut acquisition = spawn(
        "magtrack-acquisition",
        &["--device", &s(&link), "--calibration", &s(&calibration), "--recordings", &s(&d.join("rec"))],
        &ns,
        d,
    );
    let mut tracker = spawn("magtrack-tracker", &[], &ns, d);
    let (mut gateway, url) = spawn_reading(
        "magtrack-gateway",
        &["--listen", "127.0.0.1:0", "--recordings", &s(&d.join("rec")), "--token", "loss-token"],
        &ns,
        d,
        "listening ",
    );

    // A direct iceoryx2 consumer of the poses, counting with the poses' own `skipped`.
    let node = ipc::node("e2e-losses").unwrap();
    let poses = ipc::poses(&node, &names.poses())
        .unwrap()
        .subscriber_builder()
        .buffer_size(ipc::STREAM_BUFFER)
        .create()
        .unwrap();
    assert!(
        wait_for(Duration::from_secs(20), || poses.receive().unwrap().map(|_| ())).is_some(),
        "poses flow before the load starts"
    );

    let measuring = Arc::new(AtomicBool::new(false));
    let ws_poses = ws_read(&url, "/api/v1/stream/poses", measuring.clone());
    let ws_samples = ws_read(&url, "/api/v1/stream/samples", measuring.clone());
    std::thread::sleep(Duration::from_millis(500));

    let busy = Arc::new(AtomicBool::new(true));
    let loops: Vec<_> = (0..BUSY_LOOPS)
        .map(|_| {
            let busy = busy.clone();
            std::thread::spawn(move || {
                // Bounded: the measurement plus a margin, whatever happens to the test.
                let end = Instant::now() + MEASURE + Duration::from_secs(10);
                let mut x = 0u64;
                while busy.load(Ordering::Relaxed) && Instant::now() < end {
                    for _ in 0..10_000 {
                        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                    }
                }
                x
            })
        })
        .collect();
    while poses.receive().unwrap().is_some() {}
    measuring.store(true, Ordering::Relaxed);
    let (mut iox, mut iox_skipped, mut iox_first, mut iox_last) = (0u64, 0u64, None, 0u64);
    let end = Instant::now() + MEASURE;
    while Instant::now() < end {
        while let Some(p) = poses.receive().unwrap() {
            let p = *p.payload();
            if iox_first.is_none() {
                iox_first = Some(p.sample_stream_index);
            } else {
                iox_skipped += p.skipped;
                assert_eq!(stream_gap(iox_last, p.sample_stream_index), p.skipped, "a pose's skipped is its index gap");
            }
            iox_last = p.sample_stream_index;
            iox += 1;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let ws_poses = ws_poses.join().unwrap();
    let ws_samples = ws_samples.join().unwrap();
    busy.store(false, Ordering::Relaxed);
    loops.into_iter().for_each(|l| drop(l.join()));
    let status = http_get(&url, "/api/v1/status");
    eprintln!("losses: gateway counters {}", status["gateway"]);
    for child in [&mut gateway, &mut tracker, &mut acquisition, &mut simulator] {
        assert!(stop(child), "a service did not stop on SIGTERM");
    }

    let iox_span = iox_last - iox_first.unwrap() + 1;
    let (wp, wp_span, wp_missed) = account(&ws_poses);
    let (ws, ws_span, ws_missed) = account(&ws_samples);
    let pct = |n: u64, of: u64| 100.0 * n as f64 / of as f64;
    eprintln!(
        "losses ({BUSY_LOOPS} busy loops, {} s): iceoryx2 poses {iox}/{iox_span} ({:.3} %), skipped {iox_skipped}; \
         WebSocket poses {wp}/{wp_span} ({:.3} %), missed {wp_missed}; WebSocket samples {ws}/{ws_span} ({:.3} %), missed {ws_missed}",
        MEASURE.as_secs(),
        pct(iox, iox_span),
        pct(wp, wp_span),
        pct(ws, ws_span),
    );
    assert!(wp_span > 1500, "{wp_span} samples over {} s at 200 Sa/s", MEASURE.as_secs());
    // Every loss is counted where the client sees it: received + counted = published.
    assert_eq!(iox + iox_skipped, iox_span, "iceoryx2: poses + skipped = published samples");
    assert_eq!(wp + wp_missed, wp_span, "WebSocket poses: messages + missed = published samples");
    assert_eq!(ws + ws_missed, ws_span, "WebSocket samples: messages + missed = published samples");
    assert!(pct(iox, iox_span) >= 99.9, "{iox} of {iox_span} samples got a pose");
    assert!(pct(wp, wp_span) >= 99.9, "{wp} of {wp_span} poses reached the WebSocket client");
}
