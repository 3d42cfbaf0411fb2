//! Self-calibration: the joint problem's Jacobian against central differences, the corrections
//! recovered from a moving assembly within their standard deviations (after the gauge), a second
//! session tracked with them, and a static session refused.

use crate::common;

use common::refine_data::{Board, motion, session};

use common::{model_configs, rng};
use magtrack_physics::structure::Structure;
use magtrack_physics::{
    Config, Error, FitMode, Geometry, Mat3, RefineOptions, RigidPose, Status, Tracker, TrackerOptions, Vec3, refine,
};
use nalgebra::{Rotation3, SVector};

#[test]
fn the_jacobian_matches_central_differences() {
    for (name, config) in model_configs() {
        let geometry = config.geometry().unwrap();
        let structure = config.assembly.structure().unwrap();
        let mut rng = rng(7);
        let board = Board::draw(&geometry, 0.05, &mut rng);
        let pose = motion(&config, 400, 0.3)[123];
        let reading = board.reading(&geometry, &structure, &pose, 0.0, &mut rng);
        let globals = (&board.offsets_ut[..], &board.responses[..], &board.shifts_mm[..], &structure);
        let (_, jp, jg) = magtrack_physics::refine::testing::linearise(&geometry, globals, &pose, &reading);
        let at = |delta: &[f64], step: &SVector<f64, 9>| {
            magtrack_physics::refine::testing::residual_at(&geometry, globals, &pose, &reading, delta, step)
        };
        let zero = vec![0.0; jg.ncols()];
        for c in 0..9 {
            let h = if c < 6 { 1e-5 } else { 1e-7 };
            let mut e = SVector::<f64, 9>::zeros();
            e[c] = h;
            let numeric = (at(&zero, &e) - at(&zero, &-e)) / (2.0 * h);
            let err = (numeric - jp.column(c)).norm() / jp.column(c).norm().max(1e-9);
            assert!(err < 1e-5, "{name}: pose column {c}: relative error {err:e}");
        }
        for c in 0..jg.ncols() {
            let h = 1e-6 * if c >= 120 { structure.norm() } else { 1.0 };
            let mut plus = zero.clone();
            plus[c] = h;
            let mut minus = zero.clone();
            minus[c] = -h;
            let numeric = (at(&plus, &SVector::zeros()) - at(&minus, &SVector::zeros())) / (2.0 * h);
            let scale = jg.column(c).norm().max(1e-6);
            let err = (numeric - jg.column(c)).norm() / scale;
            assert!(err < 1e-4, "{name}: global column {c}: relative error {err:e}");
        }
    }
}

/// The angle between two rotations, degrees.
fn angle_deg(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    (a * b.inverse()).angle().to_degrees()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Tracks a session with 9 parameters and returns (median orientation error °, RMS residual / σ).
fn track_errors(geometry: &Geometry, structure: &Mat3, samples: &[Vec<Vec3>], truth: &[RigidPose]) -> (f64, f64) {
    let mut tracker = Tracker::new(
        geometry,
        FitMode::Rigid9(Structure::new(*structure)),
        TrackerOptions::for_noise(geometry.noise_ut()),
    );
    let mut angles = Vec::new();
    let mut squares = 0.0;
    for (sample, pose) in samples.iter().zip(truth) {
        let e = tracker.update(sample);
        assert_eq!(e.status, Status::Locked);
        angles.push(angle_deg(&e.rotation, &pose.rotation));
        squares += e.report.rms_ut.powi(2);
    }
    (median(angles), (squares / samples.len() as f64).sqrt() / geometry.noise_ut())
}

#[test]
fn corrections_are_recovered_and_fix_a_second_session() {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let mut draw = rng(11);
    let board = Board::draw(&geometry, 0.03, &mut draw);
    let first = motion(&config, 8000, 0.0);
    let samples = session(&config, &board, &first, 1);
    let result = refine(&geometry, &[&samples], None, &RefineOptions::default(), &mut |_| true).unwrap();
    eprintln!(
        "refine: {} samples, {} iterations, rms {:.4} → {:.4} µT (σ {}), unexcited {}",
        result.quality.samples,
        result.quality.iterations,
        result.quality.rms_before_ut,
        result.quality.rms_after_ut,
        result.quality.noise_ut,
        result.quality.unexcited.len()
    );
    assert!(result.quality.unexcited.len() <= result.quality.free_directions / 8, "{:?}", result.quality.unexcited);
    assert!(result.quality.rms_before_ut > 3.0 * geometry.noise_ut(), "{}", result.quality.rms_before_ut);
    assert!(result.quality.rms_after_ut < 1.05 * geometry.noise_ut(), "{}", result.quality.rms_after_ut);

    // A second session with the same board, tracked with and without the correction.
    let second = motion(&config, 2000, 37.0);
    let samples2 = session(&config, &board, &second, 2);
    let corrected_geometry = geometry.with_sensors_moved(&result.position_corrections_mm()).unwrap();
    let corrections = result.corrections();
    let corrected: Vec<Vec<Vec3>> =
        samples2.iter().map(|s| s.iter().zip(&corrections).map(|(b, c)| c.apply(b)).collect()).collect();
    let (before_deg, before_rms) = track_errors(&geometry, &structure, &samples2, &second);
    let (after_deg, after_rms) = track_errors(&corrected_geometry, &result.structure.r, &corrected, &second);
    eprintln!("second session: orientation {before_deg:.4}° → {after_deg:.4}°, rms {before_rms:.2} → {after_rms:.2} σ");
    assert!(before_rms > 3.0, "{before_rms}");
    assert!(after_rms < 1.2, "{after_rms}");
    assert!(after_deg < 0.05, "{after_deg}");
    assert!(after_deg < 0.5 * before_deg, "{before_deg} → {after_deg}");

    // The truth after the gauge: the common offset goes to the ambient field, the common gain to
    // the moments (the positions were drawn without a common translation, rotation or scale).
    let gain = board.responses.iter().map(|a| a.trace()).sum::<f64>() / (3 * geometry.len()) as f64;
    let responses: Vec<Mat3> = board.responses.iter().map(|a| a / gain).collect();
    let sum_a: Mat3 = responses.iter().sum();
    let common = sum_a.try_inverse().unwrap() * board.offsets_ut.iter().sum::<Vec3>();
    let mut worst: f64 = 0.0;
    for (k, s) in result.sensors.iter().enumerate() {
        let offset = board.offsets_ut[k] - responses[k] * common;
        for a in 0..3 {
            worst = worst.max((s.correction.offset_ut[a] - offset[a]).abs() / s.offset_sd_ut[a]);
            worst = worst.max((s.position_mm[a] - board.shifts_mm[k][a]).abs() / s.position_sd_mm[a]);
            for b in 0..3 {
                worst = worst.max((s.response[(a, b)] - responses[k][(a, b)]).abs() / s.response_sd[(a, b)]);
            }
        }
    }
    eprintln!("refine: worst |estimate − truth| = {worst:.2} sd");
    assert!(worst < 4.5, "a correction is {worst:.2} standard deviations from the truth");
}

#[test]
fn a_static_session_is_refused() {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let mut draw = rng(3);
    let board = Board::draw(&geometry, 0.0, &mut draw);
    let still = vec![config.reference_rigid_pose(); 2000];
    let samples = session(&config, &board, &still, 5);
    match refine(&geometry, &[&samples], None, &RefineOptions::default(), &mut |_| true) {
        Err(Error::NotExcited { unexcited, free, examples }) => {
            eprintln!("static: {unexcited} of {free} not excited, e.g. {examples}");
            assert!(unexcited > free / 2);
        }
        other => panic!("a static session was not refused: {other:?}"),
    }
}

#[test]
fn bad_input_is_named_and_cancellation_stops() {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let mut samples = vec![vec![Vec3::new(1.0, 2.0, 3.0); 8]; 1500];
    samples[7][3].y = f64::NAN;
    let err = refine(&geometry, &[&samples], None, &RefineOptions::default(), &mut |_| true).unwrap_err();
    assert!(err.to_string().contains("sample 7") && err.to_string().contains("sensor 3"), "{err}");
    let short = vec![vec![Vec3::new(1.0, 2.0, 3.0); 7]; 10];
    assert!(matches!(
        refine(&geometry, &[&short], None, &RefineOptions::default(), &mut |_| true),
        Err(Error::Invalid { .. })
    ));
    let mut draw = rng(4);
    let board = Board::draw(&geometry, 0.0, &mut draw);
    let samples = session(&config, &board, &motion(&config, 1200, 0.0), 9);
    let mut calls = 0;
    let cancelled = refine(&geometry, &[&samples], None, &RefineOptions::default(), &mut |_| {
        calls += 1;
        calls < 2
    });
    assert!(matches!(cancelled, Err(Error::Cancelled)), "{cancelled:?}");
}

#[test]
fn the_axes_are_refined_with_the_sensors() {
    // The array at half size, where a 3° tilt is well above the noise; the fits' own model.
    let config = common::scaled_array(0.5);
    let geometry = config.geometry().unwrap();
    let r = config.assembly.structure().unwrap();
    let axes = geometry.field_model().axes_in_frame(&r).map(|a| {
        let across = a.cross(&Vec3::new(0.0, 0.6, 0.8)).normalize();
        a * 3f64.to_radians().cos() + across * 3f64.to_radians().sin()
    });
    let truth = Structure::with_axes(r, axes);
    let mut draw = rng(21);
    let board = Board::draw(&geometry, 0.03, &mut draw);
    let mut noise = rng(22);
    let samples: Vec<Vec<Vec3>> = motion(&config, 6000, 0.0)
        .iter()
        .map(|p| board.reading_of(&geometry, &truth, p, geometry.noise_ut(), &mut noise))
        .collect();
    let options = RefineOptions { axes: true, ..RefineOptions::default() };
    let result = refine(&geometry, &[&samples], Some(&r), &options, &mut |_| true).unwrap();
    let tilts = result.structure.axis_tilts_deg();
    let errors = [0, 1].map(|i| result.structure.axes_xi.unwrap()[i].angle(&axes[i]).to_degrees());
    eprintln!(
        "refine with axes: tilts {tilts:?} (truth 3°), axis errors {errors:?}°, rms {:.4} → {:.4} µT, unexcited {}",
        result.quality.rms_before_ut,
        result.quality.rms_after_ut,
        result.quality.unexcited.len()
    );
    assert!(errors.iter().all(|e| *e < 0.3), "{errors:?}");
    assert!(result.quality.rms_after_ut < 1.05 * geometry.noise_ut(), "{}", result.quality.rms_after_ut);
    let reports = result.axes.expect("the axes refined");
    assert!(reports.iter().all(|a| a.determined && a.significant), "{reports:?}");
    // Without the option the structure keeps the field model's rule.
    let fixed = RefineOptions { axes: false, ..RefineOptions::default() };
    let result = refine(&geometry, &[&samples], Some(&r), &fixed, &mut |_| true).unwrap();
    assert!(result.structure.axes_xi.is_none() && result.axes.is_none());
}

/// The live meter (fed as the tracker feeds it: poses and readings, one by one) says what the
/// refinement says at the end: a static session far from enough, a moving one enough, with the
/// count of excited directions the refinement reports; and it fills as the motion goes on.
#[test]
fn the_excitation_meter_agrees_with_the_refinement() {
    use magtrack_physics::{CorrectionKind, ExcitationMeter};
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let structure = Structure::new(config.assembly.structure().unwrap());
    let mut draw = rng(13);
    let board = Board::draw(&geometry, 0.0, &mut draw);
    // As the tracker's meter: without the axes' unknowns, which the refinement drops when no axis
    // is off its moment (ideal disks here).
    let options = RefineOptions { axes: false, ..RefineOptions::default() };

    let still = vec![config.reference_rigid_pose(); 1500];
    let still_samples = session(&config, &board, &still, 6);
    let mut meter = ExcitationMeter::new(&geometry, &structure, &options);
    for (pose, reading) in still.iter().zip(&still_samples) {
        meter.add(pose, reading, 1.0);
    }
    let static_report = meter.report();
    eprintln!(
        "meter, static: {} of {} excited ({} needed)",
        static_report.excited, static_report.free, static_report.needed
    );
    assert!(!static_report.enough());
    assert!(static_report.excited < static_report.free / 2, "{static_report:?}");

    let poses = motion(&config, 3000, 0.0);
    let samples = session(&config, &board, &poses, 7);
    let mut meter = ExcitationMeter::new(&geometry, &structure, &options);
    let mut early = None;
    for (n, (pose, reading)) in poses.iter().zip(&samples).enumerate() {
        meter.add(pose, reading, 1.0);
        if n == 150 {
            early = Some(meter.report());
        }
    }
    let (early, full) = (early.unwrap(), meter.report());
    // Every other sample at weight 2: the decimating tracker's estimate of the same sum.
    let mut decimated = ExcitationMeter::new(&geometry, &structure, &options);
    for (pose, reading) in poses.iter().zip(&samples).step_by(2) {
        decimated.add(pose, reading, 2.0);
    }
    let decimated = decimated.report();
    let refined = refine(&geometry, &[&samples], Some(&structure.r), &RefineOptions::default(), &mut |_| true).unwrap();
    assert!(refined.axes.is_some_and(|a| !a.iter().any(|a| a.significant)), "{:?}", refined.axes);
    let refined_excited = refined.quality.free_directions - refined.quality.unexcited.len();
    eprintln!(
        "meter, moving: after 151 samples {} of {}, after 3000 {} ({:?}), decimated {}; the refinement {} of {}",
        early.excited,
        early.free,
        full.excited,
        full.kinds.iter().map(|k| format!("{} {}/{}", k.kind.name(), k.excited, k.free)).collect::<Vec<_>>(),
        decimated.excited,
        refined_excited,
        refined.quality.free_directions
    );
    assert_eq!(full.free, refined.quality.free_directions);
    assert!(full.enough(), "{full:?}");
    assert!(full.excited.abs_diff(refined_excited) <= 2, "meter {} vs refinement {refined_excited}", full.excited);
    assert!(decimated.excited.abs_diff(full.excited) <= 2, "decimated {} vs {}", decimated.excited, full.excited);
    assert!(early.excited < full.excited, "{} → {}", early.excited, full.excited);
    assert_eq!(full.kinds.iter().map(|k| k.free).sum::<usize>(), full.free);
    assert_eq!(full.kinds.iter().map(|k| k.excited).sum::<usize>(), full.excited);
    let offsets = full.kinds.iter().find(|k| k.kind == CorrectionKind::Offsets).unwrap();
    assert!(offsets.free > 0 && offsets.excited > 0, "{offsets:?}");
}
