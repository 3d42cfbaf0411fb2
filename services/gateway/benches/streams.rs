//! The streaming latency target: 50 WebSocket clients at 200 poses/s, p99 delivery latency
//! ≤ 5 ms on loopback, and a stalled client changes the others' p99 by at most 2× (or 5 ms).
//! Run: `cargo bench -p magtrack-gateway --bench streams` (exits non-zero if a target is missed).

#[path = "../tests/gateway/common/mod.rs"]
mod common;

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let r = runtime.block_on(common::streams::scenario());
    println!(
        "50 clients at 200 Hz: {} messages, latency p50 {:.3} ms, p99 {:.3} ms; with a stalled client p50 {:.3} ms, p99 {:.3} ms; \
         RSS {} → {} KiB max; stalled client closed after {:?}; {} faults",
        r.messages,
        r.p50_ms,
        r.p99_ms,
        r.stalled_p50_ms,
        r.stalled_p99_ms,
        r.rss_start_kib,
        r.rss_max_kib,
        r.closed_after,
        r.faults.len()
    );
    let ok = r.p99_ms <= 5.0 && r.stalled_p99_ms <= 5.0_f64.max(2.0 * r.p99_ms) && r.faults.is_empty();
    if !ok {
        eprintln!("a streaming target was missed");
        std::process::exit(1);
    }
}
