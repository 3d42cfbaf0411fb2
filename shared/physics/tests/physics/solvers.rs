//! The direct solver and the MINPACK port find the same minima, noisy or noise-free.

use crate::common;

use common::*;
use magtrack_physics::rotation::{exp_so3, log_so3};
use magtrack_physics::{FitOptions, RigidPose, Solver, fit9, fit15};

#[test]
fn both_solvers_agree_on_noisy_and_noise_free_samples() {
    let (config, geometry) = defaults();
    let structure = config.assembly.structure().unwrap();
    // Converged tightly, both must land on the same minimum; the defaults stop earlier, within
    // a small fraction of the noise.
    let minpack = FitOptions { solver: Solver::Minpack, ftol: 1e-15, xtol: 1e-13, gtol: 0.0, patience: 100 };
    let direct = FitOptions { solver: Solver::Direct, ..minpack };
    let mut rng = rng(21);
    for n in 0..300 {
        let truth_rigid = random_rigid_pose(&mut rng, &config);
        let truth = truth_rigid.to_dual(&structure);
        let sigma = if n % 2 == 0 { 0.0 } else { geometry.noise_ut() };
        let sample = noisy(&geometry, &truth, sigma, &mut rng);
        let guess9 = RigidPose {
            r_mm: truth_rigid.r_mm + gaussian_vec(&mut rng) * 0.3,
            b_geo_ut: truth_rigid.b_geo_ut + gaussian_vec(&mut rng) * 0.5,
            rotation: exp_so3(&(gaussian_vec(&mut rng) * 0.02)) * truth_rigid.rotation,
        };
        let guess15 = guess9.to_dual(&structure);

        let (a, b) = (fit15(&geometry, &sample, &guess15, &minpack), fit15(&geometry, &sample, &guess15, &direct));
        assert!(a.report.converged && b.report.converged, "sample {n}: {:?} {:?}", a.report, b.report);
        let diff = max_relative_error(&b.pose, &a.pose);
        assert!(diff < 1e-8, "sample {n}, 15 parameters: the solvers differ by {diff:e}");
        if sigma == 0.0 {
            assert!(max_relative_error(&b.pose, &truth) < 1e-9, "sample {n}: direct 15 recovers the truth");
        }

        let (a, b) = (
            fit9(&geometry, &sample, &magtrack_physics::Structure::new(structure), &guess9, &minpack),
            fit9(&geometry, &sample, &magtrack_physics::Structure::new(structure), &guess9, &direct),
        );
        let diff = max_relative_error(&b.pose.to_dual(&structure), &a.pose.to_dual(&structure));
        let angle = log_so3(&(b.pose.rotation * a.pose.rotation.inverse())).norm();
        assert!(diff < 1e-8 && angle < 1e-9, "sample {n}, 9 parameters: the solvers differ by {diff:e}, {angle:e} rad");
        if sigma == 0.0 {
            assert!(
                max_relative_error(&b.pose.to_dual(&structure), &truth) < 1e-9,
                "sample {n}: direct 9 recovers the truth"
            );
        }
    }
}
