//! Reproducibility (same seed ⇒ same CSV, truth and DATA payloads) and the offline story: a
//! helical samples CSV tracked by magtrack-physics' tracker stays locked on the truth.

use std::process::Command;

use magtrack_board::{Packet, Range, encode};
use magtrack_physics::{Config, FitMode, Status, Tracker, TrackerOptions, Vec3};
use magtrack_simulator::sensor::data_frame;
use magtrack_simulator::{Sampler, Scenario, read_truth, truth_frames};

fn run_csv(dir: &std::path::Path, tag: &str, scenario: &str, seed: &str, samples: &str) -> (String, String) {
    let csv = dir.join(format!("{tag}.csv"));
    let truth = dir.join(format!("{tag}.jsonl"));
    let status = Command::new(env!("CARGO_BIN_EXE_magtrack-simulator"))
        .args(["--scenario", scenario, "--seed", seed, "--samples", samples])
        .arg("--csv")
        .arg(&csv)
        .arg("--truth")
        .arg(&truth)
        .env("RUST_LOG", "warn")
        .status()
        .unwrap();
    assert!(status.success());
    (std::fs::read_to_string(csv).unwrap(), std::fs::read_to_string(truth).unwrap())
}

#[test]
fn same_seed_same_csv_and_truth() {
    let dir = tempfile::tempdir().unwrap();
    let a = run_csv(dir.path(), "a", "eye", "5", "500");
    let b = run_csv(dir.path(), "b", "eye", "5", "500");
    let c = run_csv(dir.path(), "c", "eye", "6", "500");
    assert_eq!(a, b);
    assert_ne!(a.0, c.0);
    assert_eq!(a.0.lines().count(), 501);
    assert_eq!(a.1.lines().count(), 501);
    assert!(a.0.starts_with("seq,t_s,s0_x_uT,s0_y_uT,s0_z_uT,s1_x_uT"));
    assert!(a.0.lines().next().unwrap().ends_with("s7_z_uT"));
}

#[test]
fn same_seed_same_data_payloads() {
    let physics = Config::defaults();
    for name in magtrack_simulator::scenario::PRESETS {
        let scenario = Scenario::preset(name).unwrap();
        let frames = |seed: u64| {
            let mut sampler = Sampler::new(&scenario, &physics, seed, false).unwrap();
            (0..300u32)
                .map(|seq| {
                    let t = 1_000_000 + u64::from(seq) * 5000;
                    let m = sampler.measure(u64::from(seq), t, 5000.0, 4);
                    encode(&Packet::Data(data_frame(seq, t, &m.reading_ut, Range::Ut500)))
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(frames(3), frames(3), "{name}");
        assert_ne!(frames(3), frames(4), "{name}");
    }
}

#[test]
fn averaging_divides_the_noise_by_sqrt_n() {
    let physics = Config::defaults();
    let scenario = Scenario::preset("static").unwrap();
    let mut sampler = Sampler::new(&scenario, &physics, 2, true).unwrap();
    for (n, want) in [(1u8, 0.025), (16, 0.025 / 4.0)] {
        let mut ss = 0.0;
        let mut count = 0;
        for seq in 0..400u64 {
            let m = sampler.measure(seq, seq * 10_000, 10_000.0, n);
            for (r, t) in m.reading_ut.iter().zip(&m.true_field_ut) {
                ss += (r - t).norm_squared();
                count += 3;
            }
        }
        let rms = (ss / f64::from(count)).sqrt();
        assert!((rms / want - 1.0).abs() < 0.1, "averaging {n}: rms {rms}, want {want}");
    }
}

#[test]
fn helical_csv_tracks_locked_on_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (csv, _) = run_csv(dir.path(), "h", "helical", "1", "2000");
    let (header, lines) = read_truth(&dir.path().join("h.jsonl")).unwrap();
    assert!(header.calibrated);
    let truth = truth_frames(&lines);
    let geometry = Config::defaults().geometry().unwrap();
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(header.noise_ut));
    let mut worst_mm: f64 = 0.0;
    let mut locked = 0;
    for (row, t) in csv.lines().skip(1).zip(&truth) {
        let v: Vec<f64> = row.split(',').map(|x| x.parse().unwrap()).collect();
        let sample: Vec<Vec3> = (0..8).map(|k| Vec3::new(v[2 + 3 * k], v[3 + 3 * k], v[4 + 3 * k])).collect();
        let est = tracker.update(&sample);
        if est.status == Status::Locked {
            locked += 1;
            worst_mm = worst_mm.max((est.pose.r_mm - Vec3::from(t.pose.r_mm)).norm());
        }
    }
    eprintln!("helical: {locked}/2000 locked, worst |r − r_true| = {worst_mm:.4} mm");
    assert_eq!(locked, 2000);
    assert!(worst_mm < 0.5, "{worst_mm} mm");
    assert_eq!(tracker.lock_losses(), 0);
}

#[test]
fn the_true_field_is_the_exact_disks_unless_the_scenario_asks_for_dipoles() {
    let physics = Config::defaults();
    let exact = Scenario::preset("static").unwrap();
    let mut dipoles = exact.clone();
    dipoles.magnets.field = magtrack_simulator::TrueField::Dipole;
    let text = "[motion]\nkind = \"static\"\n[magnets]\nfield = \"dipole\"\n";
    assert_eq!(Scenario::from_toml(text).unwrap().magnets, dipoles.magnets, "the TOML spelling");
    let mut a = Sampler::new(&exact, &physics, 2, true).unwrap();
    let mut b = Sampler::new(&dipoles, &physics, 2, true).unwrap();
    assert_eq!((a.magnet_field(), b.magnet_field()), ("exact", "dipole"));
    assert_eq!(a.truth_header().magnet_field, "exact");
    let (ma, mb) = (a.measure(0, 0, 5000.0, 1), b.measure(0, 0, 5000.0, 1));
    // The same world; the disks' field departs from the dipoles' by the finite-size terms
    // (≈30 mm away: nT to tens of nT), and equals the finite fit model's to well under 1 nT.
    let worst = ma.true_field_ut.iter().zip(&mb.true_field_ut).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!((0.001..1.0).contains(&worst), "exact vs dipole: {worst} µT");
    let model = physics.geometry().unwrap().predict(&ma.dual);
    let worst = ma.true_field_ut.iter().zip(&model).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!(worst < 1e-3, "exact vs the finite model: {worst} µT");
}
