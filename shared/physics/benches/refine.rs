//! Self-calibration cost: `refine` on 3,000, 6,000 and 12,000 samples (60 s at 200 Sa/s) of
//! helical and eye-like motion on one core, with the process's peak memory after each size.
//! Run: `cargo bench -p magtrack-physics --bench refine`. Target: 12,000 samples ≤ 30 s.

#[path = "../tests/physics/common/mod.rs"]
mod common;

use std::time::Instant;

use common::refine_data::{Board, motion, session};
use magtrack_physics::{Config, RefineOptions, refine};

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    // `cargo bench` passes --bench; `cargo test --benches` passes nothing and wants a quick run.
    let full = std::env::args().any(|a| a == "--bench");
    let sizes: &[usize] = if full { &[3000, 6000, 12000] } else { &[1500] };
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let board = Board::draw(&geometry, 0.03, &mut common::rng(11));
    println!("refine (finite model, positions refined), one core:");
    for &n in sizes {
        let samples = session(&config, &board, &motion(&config, n, 0.0), 1);
        let before = peak_rss_mb();
        let t = Instant::now();
        let result = refine(&geometry, &[&samples], None, &RefineOptions::default(), &mut |_| true).unwrap();
        let seconds = t.elapsed().as_secs_f64();
        println!(
            "  {n:>6} samples: {seconds:6.2} s ({:.0} µs/sample/iteration, {} iterations), rms {:.1} → {:.1} nT, \
             peak RSS {:.0} MB (was {before:.0} MB before the call; the samples themselves {:.1} MB)",
            seconds * 1e6 / (n as f64 * result.quality.iterations as f64),
            result.quality.iterations,
            result.quality.rms_before_ut * 1e3,
            result.quality.rms_after_ut * 1e3,
            peak_rss_mb(),
            (n * 8 * 24) as f64 / 1e6
        );
    }
}
