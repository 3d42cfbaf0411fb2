//! `magtrack analyze` on one hour at 200 Sa/s (720,000 samples): the helical motion of the
//! paper (60°/s about an axis near z, 1 mm per turn, reversing every 6 turns so that the
//! assembly stays over the array), the exact field of the paper's disks, σ = 25 nT, written to a
//! temporary samples CSV once and analysed end to end by the real binary. Prints the wall time (target ≤ 60 s on 2 cores).
//!
//! `cargo bench -p magtrack --bench analyze`; MAGTRACK_BENCH_SAMPLES=N for another length,
//! MAGTRACK_BENCH_KEEP=DIR to keep the output directory, MAGTRACK_BENCH_INPUT=FILE to keep the
//! samples CSV, MAGTRACK_BENCH_ARGS="…" for more flags.

use std::io::Write;
use std::process::Command;
use std::time::Instant;

use magtrack_physics::{Config, RigidPose, Vec3};
use nalgebra::{Rotation3, Unit};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const RATE_HZ: f64 = 200.0;
const NOISE_UT: f64 = 0.025;

fn write_samples(path: &std::path::Path, n: usize) -> std::io::Result<()> {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let reference = config.reference_rigid_pose();
    let magnets = config.assembly.real_magnets().unwrap().expect("the defaults describe the magnets");
    let axis = Unit::new_normalize(Vec3::new(0.05, 0.03, 1.0));
    let centre = reference.r_mm + reference.rotation * (structure.column(1) * 0.5);
    let mut rng = ChaCha8Rng::seed_from_u64(3600);
    let mut out = std::io::BufWriter::with_capacity(1 << 20, std::fs::File::create(path)?);
    writeln!(out, "{}", magtrack_wire::csv::samples_header(geometry.len()).join(","))?;
    for i in 0..n {
        let t = i as f64 / RATE_HZ;
        let angle = 60f64.to_radians() * t;
        let turns = angle / std::f64::consts::TAU;
        // Up 6 turns, down 6 turns: a triangle wave of 6 mm along the axis.
        let advance_mm = 6.0 - (turns % 12.0 - 6.0).abs();
        let turn = Rotation3::from_axis_angle(&axis, angle);
        let pose = RigidPose {
            r_mm: centre + turn * (reference.r_mm - centre) + axis.into_inner() * advance_mm,
            b_geo_ut: reference.b_geo_ut,
            rotation: turn * reference.rotation,
        };
        write!(out, "{i},{t:.4}")?;
        let dual = pose.to_dual(&structure);
        for b in geometry.sensors_mm().iter().map(|s| magnets.field_ut(&dual, &pose.rotation, s)) {
            for v in b.iter() {
                let noise: f64 = StandardNormal.sample(&mut rng);
                write!(out, ",{:.5}", v + noise * NOISE_UT)?;
            }
        }
        writeln!(out)?;
    }
    out.flush()
}

fn main() {
    let n: usize = std::env::var("MAGTRACK_BENCH_SAMPLES").ok().and_then(|v| v.parse().ok()).unwrap_or(720_000);
    let dir = tempfile::tempdir().unwrap();
    let input =
        std::env::var("MAGTRACK_BENCH_INPUT").map_or_else(|_| dir.path().join("samples.csv"), std::path::PathBuf::from);
    let t = Instant::now();
    write_samples(&input, n).unwrap();
    let size_mb = std::fs::metadata(&input).unwrap().len() as f64 / 1e6;
    println!(
        "analyze bench: {n} samples ({:.1} s at {RATE_HZ} Sa/s, {size_mb:.0} MB CSV) generated in {:.1} s",
        n as f64 / RATE_HZ,
        t.elapsed().as_secs_f64()
    );
    let out = match std::env::var("MAGTRACK_BENCH_KEEP") {
        Ok(keep) => std::path::PathBuf::from(keep),
        Err(_) => dir.path().join("out"),
    };
    let extra = std::env::var("MAGTRACK_BENCH_ARGS").unwrap_or_default();
    let t = Instant::now();
    let status = Command::new(env!("CARGO_BIN_EXE_magtrack"))
        .arg("analyze")
        .arg(&input)
        .arg("--out")
        .arg(&out)
        .arg("--force")
        .args(extra.split_whitespace())
        .status()
        .unwrap();
    let wall = t.elapsed().as_secs_f64();
    assert!(status.success(), "magtrack analyze failed");
    println!(
        "analyze bench: `magtrack analyze` of {n} samples took {wall:.1} s wall ({:.1} µs per sample)",
        wall * 1e6 / n as f64
    );
}
