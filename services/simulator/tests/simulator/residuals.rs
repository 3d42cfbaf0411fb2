//! The residuals the factory calibration does not know: one board per seed in `refine` and
//! `refine-eye`, no change at zero σ, and readings that are exactly R·B_true(true position) + o_res
//! as the truth file says (offline, and live after the factory calibration).

use magtrack_physics::{Config, Vec3};
use magtrack_simulator::truth::{TruthSensor, from_rows};
use magtrack_simulator::{Sampler, Scenario, read_truth, truth_frames, write_samples_csv};

/// `preset` with the noise off and, if given, position errors of this σ.
fn noiseless(preset: &str, position_sd_mm: Option<f64>) -> Scenario {
    let mut s = Scenario::preset(preset).unwrap();
    s.sensors.noise_ut = Some(0.0);
    if let Some(sd) = position_sd_mm {
        s.sensors.position_sd_mm = sd;
    }
    s.validate().unwrap();
    s
}

/// The residual response the truth file gives for sensor `s` and true field `b`.
fn truth_response_ut(s: &TruthSensor, b: &Vec3) -> Vec3 {
    from_rows(&s.residual_matrix) * b + Vec3::from(s.residual_offset_ut)
}

#[test]
fn refine_and_refine_eye_are_one_board() {
    let physics = Config::defaults();
    let board = |preset: &str, seed: u64, calibrated: bool| {
        Sampler::new(&Scenario::preset(preset).unwrap(), &physics, seed, calibrated).unwrap().truth_header().sensors
    };
    for calibrated in [false, true] {
        let helical = board("refine", 7, calibrated);
        assert_eq!(helical, board("refine-eye", 7, calibrated), "calibrated {calibrated}");
        assert_ne!(helical, board("refine", 8, calibrated));
        // The residuals are those of the configured σ, and there are no position errors.
        for s in &helical {
            let r = s.residual();
            assert!(r.offset_ut.iter().all(|o| o.abs() < 0.05 * 6.0) && r.offset_ut.norm() > 0.0);
            assert!((0..3).all(|i| (r.matrix[(i, i)] - 1.0).abs() < 0.002 * 6.0));
            assert_eq!(s.position_error_mm, [0.0; 3]);
        }
    }
    // The live board and the offline one carry the same residuals.
    let live: Vec<_> = board("refine", 7, false).iter().map(TruthSensor::residual).collect();
    let offline: Vec<_> = board("refine", 7, true).iter().map(TruthSensor::residual).collect();
    assert_eq!(live, offline);
}

#[test]
fn zero_residuals_leave_the_readings_as_before() {
    let physics = Config::defaults();
    for preset in ["static", "helical", "eye", "calibration"] {
        let scenario = noiseless(preset, None);
        for calibrated in [false, true] {
            let mut sampler = Sampler::new(&scenario, &physics, 3, calibrated).unwrap();
            assert_eq!(sampler.true_sensors_mm(), sampler.geometry().sensors_mm(), "{preset}");
            let header = sampler.truth_header();
            for s in &header.sensors {
                assert_eq!(s.residual(), magtrack_simulator::ResidualError::NONE, "{preset}");
            }
            for seq in 0..50u64 {
                let m = sampler.measure(seq, seq * 5000, 5000.0, 1);
                for (k, (reading, b)) in m.reading_ut.iter().zip(&m.true_field_ut).enumerate() {
                    // The old model exactly: raw = A·B + o (calibrated: A = I, o = 0).
                    assert_eq!(*reading, sampler.model.errors[k].raw_ut(b), "{preset} sample {seq} sensor {k}");
                }
            }
        }
    }
}

#[test]
fn offline_reading_is_the_residual_response_at_the_true_position() {
    let dir = tempfile::tempdir().unwrap();
    let physics = Config::defaults();
    let scenario = noiseless("refine", Some(0.5));
    let mut sampler = Sampler::new(&scenario, &physics, 5, true).unwrap();
    let (csv, truth) = (dir.path().join("r.csv"), dir.path().join("r.jsonl"));
    let mut writer = magtrack_simulator::TruthWriter::create(&truth).unwrap();
    write_samples_csv(&mut sampler, 100, 200, &csv, Some(&mut writer)).unwrap();
    drop(writer);
    let (header, lines) = read_truth(&truth).unwrap();
    assert!(header.calibrated);
    assert!(header.model.contains("residual_matrix"), "{}", header.model);
    assert_eq!(header.sensors[0].position_mm, <[f64; 3]>::from(physics.geometry().unwrap().sensors_mm()[0]));
    let frames = truth_frames(&lines);
    assert_eq!(frames.len(), 200);
    let position_errors: Vec<Vec3> = header.sensors.iter().map(|s| Vec3::from(s.position_error_mm)).collect();
    assert!(position_errors.iter().all(|e| e.norm() > 0.0 && e.amax() < 0.5 * 6.0));
    // The fit model's finite field equals the exact disks' to well under 1 nT (see offline.rs), so
    // it tells the true position's field from the configured one's (µT per 0.5 mm here).
    let configured = physics.geometry().unwrap();
    let moved = configured.with_sensors_moved(&position_errors).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    let (mut worst_at_true, mut worst_at_configured, mut worst_residual) = (0.0f64, 0.0f64, 0.0f64);
    for (row, frame) in text.lines().skip(1).zip(&frames) {
        let v: Vec<f64> = row.split(',').map(|x| x.parse().unwrap()).collect();
        let dual = magtrack_physics::DualDipole {
            r_mm: frame.pose.r_mm.into(),
            b_geo_ut: frame.pose.b_geo_ut.into(),
            m1_mam2: frame.pose.m1_mam2.into(),
            d_mm: frame.pose.d_mm.into(),
            m2_mam2: frame.pose.m2_mam2.into(),
        };
        let (at_true, at_configured) = (moved.predict(&dual), configured.predict(&dual));
        for (k, s) in header.sensors.iter().enumerate() {
            let reading = Vec3::new(v[2 + 3 * k], v[3 + 3 * k], v[4 + 3 * k]);
            let b = Vec3::from(frame.field_ut[k]);
            let want = truth_response_ut(s, &b);
            assert!((reading - want).norm() < 1e-9, "sample {} sensor {k}: {reading:?} vs {want:?}", frame.seq);
            worst_residual = worst_residual.max((reading - b).norm());
            worst_at_true = worst_at_true.max((b - at_true[k]).norm());
            worst_at_configured = worst_at_configured.max((b - at_configured[k]).norm());
        }
    }
    eprintln!(
        "truth field vs model: {worst_at_true:.2e} µT at the true positions, {worst_at_configured:.3} µT at the \
         configured ones; reading − field up to {worst_residual:.3} µT"
    );
    assert!(worst_at_true < 1e-3, "the truth field is not the true position's: {worst_at_true} µT");
    assert!(worst_at_configured > 0.05, "the position errors changed nothing: {worst_at_configured} µT");
    assert!(worst_residual > 0.05, "the residuals changed nothing: {worst_residual} µT");
}

#[test]
fn the_factory_calibration_leaves_exactly_the_residual() {
    let physics = Config::defaults();
    let scenario = noiseless("refine", Some(0.5));
    let mut sampler = Sampler::new(&scenario, &physics, 5, false).unwrap();
    let header = sampler.truth_header();
    assert!(!header.calibrated);
    // The factory document inverts A, o only: what the acquisition would apply.
    let doc = magtrack_simulator::truth::factory_calibration(&header).unwrap();
    let inverse: Vec<[[f64; 3]; 3]> = doc["sensors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| serde_json::from_value(s["matrix"].clone()).unwrap())
        .collect();
    for seq in 0..100u64 {
        let m = sampler.measure(seq, seq * 10_000, 10_000.0, 1);
        for (k, s) in header.sensors.iter().enumerate() {
            let calibrated = from_rows(&inverse[k]) * (m.reading_ut[k] - Vec3::from(s.offset_ut));
            let want = truth_response_ut(s, &m.true_field_ut[k]);
            assert!((calibrated - want).norm() < 1e-9, "sample {seq} sensor {k}: {calibrated:?} vs {want:?}");
        }
    }
    // The same seed's offline session sees the same true positions.
    let offline = Sampler::new(&scenario, &physics, 5, true).unwrap();
    assert_eq!(offline.true_sensors_mm(), sampler.true_sensors_mm());
    assert_ne!(sampler.true_sensors_mm(), sampler.geometry().sensors_mm());
}

#[test]
fn a_board_seed_gives_another_session_of_the_same_board() {
    let physics = Config::defaults();
    let sampler = |seed: u64, board_seed: Option<u64>| {
        let mut s = Scenario::preset("refine").unwrap();
        s.sensors.board_seed = board_seed;
        Sampler::new(&s, &physics, seed, true).unwrap()
    };
    let (mut a, mut b) = (sampler(1, Some(42)), sampler(2, Some(42)));
    assert_eq!(a.truth_header().sensors, b.truth_header().sensors, "one board");
    assert_ne!(a.truth_header().sensors, sampler(1, None).truth_header().sensors, "the board seed is used");
    let (ma, mb) = (a.measure(5, 25_000, 5000.0, 1), b.measure(5, 25_000, 5000.0, 1));
    // The motion is the same but for the seeded ambient drift (nT here), the noise differs.
    for (k, (fa, fb)) in ma.true_field_ut.iter().zip(&mb.true_field_ut).enumerate() {
        assert!((fa - fb).norm() < 1e-3, "sensor {k}: {fa} vs {fb}");
    }
    assert_ne!(ma.reading_ut, mb.reading_ut, "the noise differs");
}
