//! The gateway binary under a crowd: 200 WebSocket clients at 200 poses/s, each one's messages +
//! `missed` equal to the poses published over its span; then 1,000 connect/disconnects, after
//! which no client is left counted, memory is back, and a new client is served.

use crate::common;

use std::time::{Duration, Instant};

use common::fakes;
use common::streams::{http_get, rss_kib, start_gateway};
use futures_util::{SinkExt, StreamExt};
use tokio_tungstenite::tungstenite::Message;

const CLIENTS: usize = 200;
const CYCLES: usize = 1000;
/// Concurrent connect/disconnect loops.
const CYCLERS: usize = 10;

#[derive(serde::Deserialize)]
struct Head {
    missed: u64,
    sample_stream_index: u64,
}

/// Reads poses for `seconds`: (messages, samples spanned, missed after the first).
async fn client(url: String, seconds: f64) -> (u64, u64, u64) {
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.expect("connects");
    let end = Instant::now() + Duration::from_secs_f64(seconds);
    let (mut n, mut missed, mut first, mut last) = (0u64, 0u64, None, 0u64);
    while Instant::now() < end {
        let Ok(Some(Ok(Message::Text(text)))) = tokio::time::timeout(Duration::from_millis(200), ws.next()).await
        else {
            continue;
        };
        let head: Head = serde_json::from_str(&text).unwrap();
        if first.is_none() {
            first = Some(head.sample_stream_index);
        } else {
            missed += head.missed;
        }
        last = head.sample_stream_index;
        n += 1;
    }
    let _ = ws.close(None).await;
    (n, first.map_or(0, |f| last - f + 1), missed)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_hundred_clients_then_a_thousand_connects() {
    let ns = format!("gw-crowd-{}", std::process::id());
    let _fakes = fakes::start(&ns, fakes::Options { pose_hz: 200.0, ..Default::default() });
    let (mut child, addr) = start_gateway(&ns);
    let pid = child.0.id();
    let url = format!("ws://{addr}/api/v1/stream/poses");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let rss_start = rss_kib(pid);

    let started = Instant::now();
    let tasks: Vec<_> = (0..CLIENTS).map(|_| tokio::spawn(client(url.clone(), 5.0))).collect();
    let mut results = Vec::new();
    for t in tasks {
        results.push(t.await.unwrap());
    }
    let crowd_s = started.elapsed().as_secs_f64();
    let rss_crowd = rss_kib(pid);
    let least = results.iter().map(|r| r.0).min().unwrap();
    let delivered: u64 = results.iter().map(|r| r.0).sum();
    let spanned: u64 = results.iter().map(|r| r.1).sum();
    for (i, (n, span, missed)) in results.iter().enumerate() {
        assert_eq!(n + missed, *span, "client {i}: {n} messages + {missed} missed over {span} poses");
    }

    let started = Instant::now();
    let cyclers: Vec<_> = (0..CYCLERS)
        .map(|_| {
            let url = url.clone();
            tokio::spawn(async move {
                let mut failures = 0;
                for _ in 0..CYCLES / CYCLERS {
                    match tokio_tungstenite::connect_async(&url).await {
                        Ok((mut ws, _)) => {
                            // Half leave at once, half after their first message.
                            if rand_half() {
                                let _ = tokio::time::timeout(Duration::from_secs(2), ws.next()).await;
                            }
                            let _ = ws.send(Message::Close(None)).await;
                        }
                        Err(_) => failures += 1,
                    }
                }
                failures
            })
        })
        .collect();
    let mut failures = 0;
    for c in cyclers {
        failures += c.await.unwrap();
    }
    let cycles_s = started.elapsed().as_secs_f64();
    let settled = {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            let clients = http_get(&addr, "/api/v1/status").await["gateway"]["ws_clients"].as_u64().unwrap();
            if clients == 0 || Instant::now() > deadline {
                break clients;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    };
    let rss_end = rss_kib(pid);
    let (n, span, missed) = client(url.clone(), 1.0).await;
    let _ = child.0.kill();
    let _ = child.0.wait();
    eprintln!(
        "crowd: {CLIENTS} clients for 5 s ({crowd_s:.1} s): {delivered} messages of {spanned} poses spanned \
         ({:.3} %), the least served got {least}; messages + missed = spanned for every client; \
         {CYCLES} connect/disconnects in {cycles_s:.1} s, {failures} failed, clients left {settled}; \
         RSS {rss_start} → {rss_crowd} (crowd) → {rss_end} KiB; a new client then: {n} messages, {missed} missed of {span}",
        100.0 * delivered as f64 / spanned as f64
    );
    assert!(least > 500, "a client got only {least} poses in 5 s at 200/s");
    assert_eq!(failures, 0, "connects failed");
    assert_eq!(settled, 0, "clients still counted after they left");
    assert!(rss_end < rss_start + 32 * 1024, "RSS grew from {rss_start} to {rss_end} KiB");
    assert!(n > 100 && n + missed == span, "a new client is served: {n} + {missed} of {span}");
}

/// A cheap coin from the clock (no rand dependency in this test).
fn rand_half() -> bool {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos()) & 1 == 1
}
