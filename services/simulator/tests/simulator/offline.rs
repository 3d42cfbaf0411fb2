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

#[test]
fn real_magnets_are_magnetised_off_their_axes_and_the_truth_says_so() {
    use magtrack_physics::cylinder::cylinder_field_t;
    let physics = Config::defaults();
    let nominal = physics.assembly.structure().unwrap();
    let ideal = Sampler::new(&Scenario::preset("eye").unwrap(), &physics, 2, true).unwrap().truth_header();
    let real_scenario = Scenario::preset("eye-real-magnets").unwrap();
    let mut real = Sampler::new(&real_scenario, &physics, 2, true).unwrap();
    let header = real.truth_header();
    // Ideal magnets: the configured structure exactly, the axes along the moments.
    assert_eq!(ideal.structure, magtrack_simulator::truth::rows(&nominal));
    assert_eq!(
        ideal.magnet_axes_xi.map(|a| a.map(Vec3::from)),
        Some([Vec3::x(), Vec3::from(nominal.column(2)).normalize()])
    );
    let r = magtrack_physics::Mat3::from_fn(|i, j| header.structure[i][j]);
    let axes = header.magnet_axes_xi.expect("the exact field records the axes").map(Vec3::from);
    for (i, (tilt, strength, nominal_mam2)) in [(2.5, 1.035, 2.666), (3.0, 0.965, 1.332)].into_iter().enumerate() {
        let m: Vec3 = r.column(2 * i).into();
        let angle = m.angle(&axes[i]).to_degrees();
        assert!((angle - tilt).abs() < 1e-9, "m{}: {angle}° from its axis", i + 1);
        assert!((m.norm() - strength * nominal_mam2).abs() < 1e-9, "m{}: |m| = {}", i + 1, m.norm());
    }
    assert!(r[(1, 0)] == 0.0 && r[(2, 0)] == 0.0 && r[(2, 1)] == 0.0, "R upper triangular");
    // The true field: each disk polarised along its tilted moment, its axis where the truth says,
    // in the frame of the truth's quaternion.
    let m = real.measure(0, 0, 5000.0, 1);
    let q = m.truth(100, 0, 1, false).pose.quaternion_wxyz;
    let u = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
    let moments = [m.dual.m1_mam2, m.dual.m2_mam2];
    assert!((u * Vec3::from(r.column(0)) - moments[0]).norm() < 1e-9, "the quaternion is the real triplet's frame");
    let specs = physics.assembly.magnet_specs().unwrap().unwrap();
    let centres = [m.dual.r_mm, m.dual.r2_mm()];
    for (k, s) in physics.geometry().unwrap().sensors_mm().iter().enumerate() {
        let mut b = m.dual.b_geo_ut;
        for i in 0..2 {
            let polarisation_t = moments[i] * (4e-1 * std::f64::consts::PI / specs[i].volume_mm3());
            b += cylinder_field_t(
                &polarisation_t,
                &(u * axes[i]),
                specs[i].diameter_mm,
                specs[i].length_mm,
                &(s - centres[i]),
            ) * 1e6;
        }
        assert!((b - m.true_field_ut[k]).norm() < 1e-9, "sensor {k}: {b} vs {}", m.true_field_ut[k]);
    }
}
