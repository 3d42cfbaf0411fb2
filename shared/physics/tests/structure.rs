//! Structure (QR conventions, α β γ, ⟨R⟩), precision (e, f), twins and the tracking state machine.

mod common;

use common::*;
use magtrack_physics::structure::{Precision, StructureEstimator, qr, triplet_angles};
use magtrack_physics::{DualDipole, FitMode, Mat3, Status, Structure, Tracker, TrackerOptions, Vec3};

fn check_qr(m: &Mat3) {
    let d = qr(m).unwrap();
    let r = d.r;
    assert!((d.q.matrix() * r - m).norm() < 1e-12 * m.norm(), "QR = M");
    assert!((d.q.matrix().determinant() - 1.0).abs() < 1e-12, "det Q = +1");
    assert!(r[(1, 0)] == 0.0 && r[(2, 0)] == 0.0 && r[(2, 1)] == 0.0, "upper triangular");
    assert!(r[(0, 0)] > 0.0 && r[(1, 1)] > 0.0, "R11, R22 > 0");
    assert_eq!(r[(2, 2)] > 0.0, m.determinant() > 0.0, "R33 carries the handedness");
}

#[test]
fn qr_conventions_on_right_and_left_handed_triplets() {
    let (config, _) = defaults();
    let mut rng = rng(3);
    let mut seen = [false, false];
    for _ in 0..200 {
        let m = random_dual(&mut rng, &config).moment_matrix();
        check_qr(&m);
        // The mirror image has the other handedness.
        let mirrored = Mat3::from_diagonal(&Vec3::new(1.0, 1.0, -1.0)) * m;
        check_qr(&mirrored);
        seen[(m.determinant() > 0.0) as usize] = true;
        seen[(mirrored.determinant() > 0.0) as usize] = true;
    }
    assert_eq!(seen, [true, true]);
    // The left-handed case of the Appendix: Q C and C R with C = diag(1, 1, −1).
    let left = Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0);
    let d = qr(&left).unwrap();
    assert_eq!(d.r, left);
    assert!((d.q.matrix() - Mat3::identity()).norm() < 1e-15);
    assert!(qr(&Mat3::from_columns(&[Vec3::x(), Vec3::y(), Vec3::x() + Vec3::y()])).is_none(), "coplanar");
}

#[test]
fn structure_of_a_rotated_assembly_is_its_own_and_angles_match_the_configuration() {
    let (config, _) = defaults();
    let r = config.assembly.structure().unwrap();
    let mut rng = rng(4);
    for _ in 0..50 {
        let rigid = random_rigid_pose(&mut rng, &config);
        let d = qr(&rigid.to_dual(&r).moment_matrix()).unwrap();
        assert!((d.r - r).norm() < 1e-12 * r.norm());
        assert!((d.q.matrix() - rigid.rotation.matrix()).norm() < 1e-12);
    }
    let a = triplet_angles(&r);
    assert!((a.alpha_rad.to_degrees() - config.assembly.alpha_deg).abs() < 1e-12);
    assert!((a.beta_rad.to_degrees() - config.assembly.beta_deg).abs() < 1e-12);
    assert!((a.gamma_rad.to_degrees() - config.assembly.gamma_deg).abs() < 1e-12);
}

#[test]
fn e_and_f_vanish_for_exact_rotations_and_measure_distortion() {
    let (config, _) = defaults();
    let structure = Structure { r: config.assembly.structure().unwrap() };
    let mut rng = rng(5);
    for _ in 0..100 {
        let rigid = random_rigid_pose(&mut rng, &config);
        let p = structure.precision(&rigid.to_dual(&structure.r).moment_matrix()).unwrap();
        assert!(p.e.abs() < 1e-12 && p.f.abs() < 1e-12, "{p:?}");
    }
    // A uniform 2 % scale: e = 0, f = 0.02. A 1 % stretch of one axis: e = 0.01.
    let p = Precision::of(&(Mat3::identity() * 1.02)).unwrap();
    assert!(p.e.abs() < 1e-12 && (p.f - 0.02).abs() < 1e-12);
    let p = Precision::of(&Mat3::from_diagonal(&Vec3::new(1.01, 1.0, 1.0))).unwrap();
    assert!((p.e - 0.01).abs() < 1e-12);
}

#[test]
fn mean_and_median_structure() {
    let a = Mat3::new(2.0, 1.0, 0.5, 0.0, 18.0, 0.2, 0.0, 0.0, 1.0);
    let rs = [a, a * 1.1, a * 0.9, a * 5.0];
    assert!((Structure::mean(&rs).unwrap().r - a * 2.0).norm() < 1e-12);
    assert!((Structure::median(&rs).unwrap().r - a * 1.05).norm() < 1e-12);
    let mut est = StructureEstimator::new(10, 1e-3);
    for _ in 0..19 {
        est.push(a);
    }
    assert!(est.stable().is_none(), "needs two full windows");
    est.push(a);
    assert_eq!(est.stable().unwrap().r, a);
}

#[test]
fn twins_give_the_same_field_and_are_relabelled() {
    let config = dipole_config();
    let geometry = config.geometry().unwrap();
    let pose = config.reference_dual().unwrap();
    let twin = pose.twin();
    let (a, b) = (geometry.predict(&pose), geometry.predict(&twin));
    assert!(a.iter().zip(&b).all(|(x, y)| (x - y).norm() < 1e-12));
    // Finite magnets of different shapes tell the twins apart (the lock refits a swapped twin).
    let finite = defaults().1;
    assert!(finite.field_model().labels_matter());
    let (a, b) = (finite.predict(&pose), finite.predict(&twin));
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!(worst > 0.01, "finite twins differ by {worst} µT at most");
    let same = |(p, swapped): (DualDipole, bool), want: bool| max_relative_error(&p, &pose) < 1e-14 && swapped == want;
    assert!(same(twin.labelled_by_strength(), true));
    assert!(same(pose.labelled_by_strength(), false));
    assert!(same(twin.labelled_by_continuity(&pose.d_mm), true));
    assert!(same(pose.labelled_by_continuity(&pose.d_mm), false));
}

/// A slow rotation (≈1° and ≈0.1 mm a sample) with noise and a fixed calibration error that
/// lifts the residual floor to several times the noise.
fn trajectory(n: usize, floor_ut: f64) -> (Vec<DualDipole>, Vec<Vec<Vec3>>) {
    let (config, geometry) = defaults();
    let r = config.assembly.structure().unwrap();
    let reference = config.reference_rigid_pose();
    let mut rng = rng(6);
    let bias: Vec<Vec3> = (0..geometry.len()).map(|_| gaussian_vec(&mut rng) * floor_ut).collect();
    let mut truths = Vec::new();
    let mut samples = Vec::new();
    for i in 0..n {
        let t = i as f64;
        let mut pose = reference;
        pose.rotation =
            magtrack_physics::rotation::exp_so3(&(Vec3::new(0.1, 0.2, 1.0).normalize() * (t * 1f64.to_radians())))
                * reference.rotation;
        pose.r_mm += Vec3::new(0.0, 0.0, 0.01 * t);
        let truth = pose.to_dual(&r);
        let sample: Vec<Vec3> = noisy(&geometry, &truth, geometry.noise_ut(), &mut rng)
            .into_iter()
            .zip(&bias)
            .map(|(b, e)| b + e)
            .collect();
        truths.push(truth);
        samples.push(sample);
    }
    (truths, samples)
}

#[test]
fn tracking_keeps_lock_and_labels_over_a_full_turn_above_a_residual_floor() {
    let (_, geometry) = defaults();
    // A floor of 0.2 µT, eight times the sensor noise.
    let (truths, samples) = trajectory(720, 0.2);
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(geometry.noise_ut()));
    for (n, (truth, sample)) in truths.iter().zip(&samples).enumerate() {
        let est = tracker.update(sample);
        assert_eq!(est.status, Status::Locked, "sample {n}");
        assert_eq!(est.acquired, n == 0, "sample {n}: no relock expected");
        assert!((est.pose.r_mm - truth.r_mm).norm() < 1.0, "sample {n}");
        assert!(est.pose.d_mm.dot(&truth.d_mm) > 0.0, "sample {n}: labels");
    }
    assert_eq!(tracker.lock_losses(), 0);
}

#[test]
fn a_wrong_minimum_is_caught_at_once_and_relocked() {
    let (config, geometry) = defaults();
    let (truths, samples) = trajectory(40, 0.0);
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(geometry.noise_ut()));
    for sample in &samples[..20] {
        assert_eq!(tracker.update(sample).status, Status::Locked);
    }
    // The assembly jumps far (a blink moves the lens): the warm fit lands in a wrong minimum.
    let mut rng = rng(7);
    let far = loop {
        let candidate = random_dual(&mut rng, &config);
        if (candidate.r_mm - truths[19].r_mm).norm() > 4.0 {
            break candidate;
        }
    };
    let est = tracker.update(&noisy(&geometry, &far, geometry.noise_ut(), &mut rng));
    assert_eq!(est.status, Status::Locked);
    assert!(est.acquired, "relocked at the very sample");
    assert!((est.pose.r_mm - far.r_mm).norm() < 0.05, "{:?} vs {:?}", est.pose.r_mm, far.r_mm);
    assert_eq!(tracker.lock_losses(), 1);
}

#[test]
fn invalid_samples_are_flagged_and_not_fitted() {
    let (config, geometry) = defaults();
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(geometry.noise_ut()));
    let mut sample = geometry.predict(&config.reference_dual().unwrap());
    sample[3].y = f64::NAN;
    assert_eq!(tracker.update(&sample).status, Status::InvalidSample);
    assert_eq!(tracker.update(&sample[..7]).status, Status::InvalidSample);
    assert!(!tracker.is_locked());
}
