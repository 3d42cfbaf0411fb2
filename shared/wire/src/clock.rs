//! Timestamps every process takes the same way: CLOCK_MONOTONIC (comparable across processes
//! on one machine, for latencies) and UTC (for humans and recordings), both in ns.

use rustix::time::{ClockId, clock_gettime};

/// CLOCK_MONOTONIC, ns.
pub fn monotonic_ns() -> u64 {
    let t = clock_gettime(ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// UTC (CLOCK_REALTIME), ns since the Unix epoch.
pub fn utc_ns() -> u64 {
    let t = clock_gettime(ClockId::Realtime);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}
