//! The gateway binary on an ephemeral port, a fake pose publisher at 200 Hz, 50 WebSocket
//! clients: no gap and nothing missed for clients that keep up; then a stalled client
//! (connects, never reads, default socket buffers): it is closed within 5 s ± 1 s and the gateway's memory stays bounded. The latency
//! target (p99 ≤ 5 ms) is the streams benchmark's: `cargo bench -p magtrack-gateway --bench streams`.

use crate::common;

use common::streams::{CLIENTS, scenario};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fifty_clients_keep_up_and_a_stalled_one_is_closed() {
    let r = scenario().await;
    assert!(r.faults.is_empty(), "{} faults, first: {:?}", r.faults.len(), &r.faults[..r.faults.len().min(5)]);
    assert!(r.messages as f64 > 0.9 * 5.0 * 200.0 * CLIENTS as f64, "{} messages", r.messages);
    let closed = r.closed_after.expect("the stalled client was not closed");
    // The documented 5 s stall limit, ± 1 s, whatever the kernel buffers.
    assert!((4.0..=6.0).contains(&closed.as_secs_f64()), "the stalled client was closed after {closed:?}");
    assert!(r.rss_max_kib < r.rss_start_kib + 32 * 1024, "RSS grew from {} to {} KiB", r.rss_start_kib, r.rss_max_kib);
}
