//! The analytic Jacobians of both fits against central finite differences at 100 random poses,
//! for every field model (point dipoles, finite axial magnets, a finite diametral magnet).

use crate::common;

use common::*;
use magtrack_physics::fit::testing::{jacobian9_at, residuals_and_jacobian15, residuals9, residuals15};
use magtrack_physics::{DualDipole, Vec3};
use nalgebra::SVector;

/// Per column: |analytic − numeric| ≤ 1e-6 · |numeric|.
fn assert_columns_close(analytic: &[Vec<f64>], numeric: &[Vec<f64>], what: &str) {
    for (c, (a, n)) in analytic.iter().zip(numeric).enumerate() {
        let diff: f64 = a.iter().zip(n).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
        let norm: f64 = n.iter().map(|y| y * y).sum::<f64>().sqrt();
        assert!(diff <= 1e-6 * norm, "{what}: column {c} differs by {diff:e} (relative {:e})", diff / norm);
    }
}

#[test]
fn jacobian15_matches_central_differences_at_100_random_poses() {
    for (name, config) in model_configs() {
        jacobian15_check(name, &config);
    }
}

fn jacobian15_check(name: &str, config: &magtrack_physics::Config) {
    let geometry = config.geometry().unwrap();
    let mut rng = rng(15);
    for _ in 0..100 {
        let pose = random_dual(&mut rng, config);
        let sample = noisy(&geometry, &pose, 0.5, &mut rng);
        let (_, analytic) = residuals_and_jacobian15(&geometry, &sample, &pose);
        let x = pose.to_vector();
        let mut numeric = Vec::new();
        for j in 0..15 {
            let h = 1e-6 * x[j].abs().max(1.0);
            let (mut plus, mut minus) = (x, x);
            plus[j] += h;
            minus[j] -= h;
            let fp = residuals15(&geometry, &sample, &DualDipole::from_vector(&plus));
            let fm = residuals15(&geometry, &sample, &DualDipole::from_vector(&minus));
            numeric.push(((fp - fm) / (2.0 * h)).iter().copied().collect::<Vec<_>>());
        }
        let analytic: Vec<Vec<f64>> = (0..15).map(|j| analytic.column(j).iter().copied().collect()).collect();
        assert_columns_close(&analytic, &numeric, &format!("15-parameter, {name}"));
    }
}

#[test]
fn jacobian9_matches_central_differences_at_100_random_poses() {
    for (name, config) in model_configs() {
        let r = config.assembly.structure().unwrap();
        jacobian9_check(name, &config, &magtrack_physics::Structure::new(r));
        // Identified axes off the moments (real magnets): the rotation block moves them too.
        let geometry = config.geometry().unwrap();
        let axes = geometry.field_model().axes_in_frame(&r);
        let tilted = [axes[0] + Vec3::new(0.0, 0.05, 0.02), axes[1] + Vec3::new(-0.04, 0.03, 0.0)];
        jacobian9_check(&format!("{name}, tilted axes"), &config, &magtrack_physics::Structure::with_axes(r, tilted));
    }
}

fn jacobian9_check(name: &str, config: &magtrack_physics::Config, structure: &magtrack_physics::Structure) {
    let geometry = config.geometry().unwrap();
    let mut rng = rng(9);
    for _ in 0..100 {
        let rigid = random_rigid_pose(&mut rng, config);
        let sample: Vec<Vec3> =
            geometry.predict_rigid(structure, &rigid).into_iter().map(|b| b + gaussian_vec(&mut rng) * 0.5).collect();
        // Evaluate away from φ = 0 too, where the left Jacobian of SO(3) matters.
        let phi = gaussian_vec(&mut rng) * 0.5;
        let mut x = SVector::<f64, 9>::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&rigid.r_mm);
        x.fixed_rows_mut::<3>(3).copy_from(&rigid.b_geo_ut);
        x.fixed_rows_mut::<3>(6).copy_from(&phi);
        let analytic = jacobian9_at(&geometry, &sample, structure, &rigid.rotation, &x);
        let mut numeric = Vec::new();
        for j in 0..9 {
            let h = if j < 6 { 1e-6 * x[j].abs().max(1.0) } else { 1e-6 };
            let (mut plus, mut minus) = (x, x);
            plus[j] += h;
            minus[j] -= h;
            let fp = residuals9(&geometry, &sample, structure, &rigid.rotation, &plus);
            let fm = residuals9(&geometry, &sample, structure, &rigid.rotation, &minus);
            numeric.push(((fp - fm) / (2.0 * h)).iter().copied().collect::<Vec<_>>());
        }
        let analytic: Vec<Vec<f64>> = (0..9).map(|j| analytic.column(j).iter().copied().collect()).collect();
        assert_columns_close(&analytic, &numeric, &format!("9-parameter, {name}"));
    }
}

#[test]
fn dipole_field_has_the_documented_units() {
    // 1 mA·m² along z, 10 mm away on its axis: B = 1e5 · 2 / 1000 = 200 µT along z.
    let pose = DualDipole {
        r_mm: Vec3::zeros(),
        b_geo_ut: Vec3::zeros(),
        m1_mam2: Vec3::z(),
        d_mm: Vec3::new(1e6, 0.0, 0.0),
        m2_mam2: Vec3::zeros(),
    };
    let b = pose.field_at(&Vec3::new(0.0, 0.0, 10.0));
    assert!((b - Vec3::new(0.0, 0.0, 200.0)).norm() < 1e-9, "{b}");
}
