//! The first-point lock finds the true solution with no guess; fits recover noise-free truth.

use crate::common;

use std::time::Instant;

use common::*;
use magtrack_physics::{FitOptions, LockOptions, Locker, RigidPose, Vec3, fit9, fit15};

#[test]
fn both_fits_recover_noise_free_truth_from_a_warm_guess() {
    let (config, geometry) = defaults();
    let structure = config.assembly.structure().unwrap();
    let mut rng = rng(2);
    for _ in 0..200 {
        let truth_rigid = random_rigid_pose(&mut rng, &config);
        let truth = truth_rigid.to_dual(&structure);
        let sample = geometry.predict(&truth);
        // Warm guess: the truth disturbed as between consecutive samples (≈1°, ≈0.5 mm).
        let mut guess = truth;
        guess.r_mm += gaussian_vec(&mut rng) * 0.3;
        guess.b_geo_ut += gaussian_vec(&mut rng) * 0.5;
        guess.m1_mam2 += gaussian_vec(&mut rng) * 0.03;
        guess.d_mm += gaussian_vec(&mut rng) * 0.3;
        guess.m2_mam2 += gaussian_vec(&mut rng) * 0.03;
        let fit = fit15(&geometry, &sample, &guess, &FitOptions::default());
        let err = max_relative_error(&fit.pose, &truth);
        assert!(err < 1e-9, "15-parameter fit: relative error {err:e}, {:?}", fit.report);

        let guess9 = RigidPose {
            r_mm: truth_rigid.r_mm + gaussian_vec(&mut rng) * 0.3,
            b_geo_ut: truth_rigid.b_geo_ut + gaussian_vec(&mut rng) * 0.5,
            rotation: magtrack_physics::rotation::exp_so3(&(gaussian_vec(&mut rng) * 0.02)) * truth_rigid.rotation,
        };
        let fit =
            fit9(&geometry, &sample, &magtrack_physics::Structure::new(structure), &guess9, &FitOptions::default());
        let err = max_relative_error(&fit.pose.to_dual(&structure), &truth);
        let angle = magtrack_physics::rotation::log_so3(&(fit.pose.rotation * truth_rigid.rotation.inverse())).norm();
        assert!(err < 1e-9 && angle < 1e-9, "9-parameter fit: relative error {err:e}, angle {angle:e}");
    }
}

#[test]
fn the_lock_finds_the_true_solution_at_1000_random_poses() {
    let (config, geometry) = defaults();
    let locker = Locker::new(&geometry, LockOptions::for_noise(geometry.noise_ut()));
    let mut rng = rng(1000);
    let mut failures = Vec::new();
    let mut times = Vec::new();
    let mut attempts = 0;
    for n in 0..1000 {
        let truth = random_dual(&mut rng, &config);
        let sample = geometry.predict(&truth);
        let start = Instant::now();
        let lock = locker.lock(&sample);
        times.push(start.elapsed().as_secs_f64());
        attempts += lock.attempts;
        let err = max_relative_error(&lock.fit.pose, &truth);
        if err > 1e-6 {
            failures.push((n, err, lock.fit.report.rms_ut));
        }
    }
    times.sort_by(f64::total_cmp);
    eprintln!(
        "lock: median {:.2} ms, max {:.2} ms (test profile), {:.2} polishing fits per lock",
        times[500] * 1e3,
        times[999] * 1e3,
        attempts as f64 / 1000.0
    );
    assert!(
        failures.is_empty(),
        "{} of 1000 locks missed the truth: {:?}",
        failures.len(),
        &failures[..failures.len().min(10)]
    );
}

#[test]
fn the_lock_is_deterministic_and_the_multistart_reproducible() {
    let (config, geometry) = defaults();
    let locker = Locker::new(&geometry, LockOptions::for_noise(geometry.noise_ut()));
    let truth = config.reference_dual().unwrap();
    let sample = geometry.predict(&truth);
    assert_eq!(locker.lock(&sample), locker.lock(&sample));
    let a = locker.multistart(&sample, 30, 7);
    assert_eq!(a, locker.multistart(&sample, 30, 7));
    // The paper's procedure finds the minimum too, given enough attempts.
    assert!(max_relative_error(&a.fit.pose, &truth) < 1e-6, "multistart: {:?}", a.fit.report);
    let _ = Vec3::zeros();
}

#[test]
fn any_sensor_count_from_five_works() {
    let (config, full) = defaults();
    let mut rng = rng(11);
    for k in [5, 6, 7] {
        let geometry = magtrack_physics::Geometry::new(full.sensors_mm()[..k].to_vec(), full.noise_ut()).unwrap();
        let locker = Locker::new(&geometry, LockOptions::for_noise(geometry.noise_ut()));
        let truth = config.reference_dual().unwrap();
        let sample = geometry.predict(&truth);
        let mut guess = truth;
        guess.r_mm += gaussian_vec(&mut rng) * 0.2;
        let fit = fit15(&geometry, &sample, &guess, &FitOptions::default());
        assert!(max_relative_error(&fit.pose, &truth) < 1e-9, "K = {k}: warm fit");
        if k > 5 {
            // With K = 5 the problem is exactly determined and has several exact solutions.
            assert!(max_relative_error(&locker.lock(&sample).fit.pose, &truth) < 1e-6, "K = {k}: lock");
        }
    }
    assert!(magtrack_physics::Geometry::new(full.sensors_mm()[..4].to_vec(), 0.025).is_err());
}
