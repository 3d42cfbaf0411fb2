//! Statistical efficiency: 2000 noisy static samples at the reference pose, tracked as a stream;
//! the spread of every output against its Cramér–Rao bound, for every field model.

use crate::common;

use common::*;
use magtrack_physics::uncertainty::{cramer_rao9, cramer_rao15};
use magtrack_physics::{FitMode, Status, Structure, Tracker, TrackerOptions};

fn std_dev(values: &[f64]) -> f64 {
    let mean = values.iter().sum::<f64>() / values.len() as f64;
    (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (values.len() - 1) as f64).sqrt()
}

#[test]
fn nine_parameter_outputs_reach_the_cramer_rao_bound() {
    for (name, config) in model_configs() {
        nine_parameter_efficiency(name, &config);
    }
}

fn nine_parameter_efficiency(model: &str, config: &magtrack_physics::Config) {
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let truth = config.reference_rigid_pose();
    let sigma = geometry.noise_ut();
    let bound = cramer_rao9(&geometry, &Structure::new(structure), &truth, sigma).unwrap();
    let mut tracker =
        Tracker::new(&geometry, FitMode::Rigid9(Structure::new(structure)), TrackerOptions::for_noise(sigma));
    let mut rng = rng(2000);
    let mut columns = vec![Vec::new(); 9];
    for _ in 0..2000 {
        let sample = noisy_rigid(&geometry, &structure, &truth, sigma, &mut rng);
        let est = tracker.update(&sample);
        assert_eq!(est.status, Status::Locked);
        // Rotation error as a left perturbation exp([φ]×)·U_true, the bound's parameterisation.
        let phi = magtrack_physics::rotation::log_so3(&(est.rotation * truth.rotation.inverse()));
        let values = [est.pose.r_mm, est.pose.b_geo_ut, phi];
        for (i, v) in values.iter().flat_map(|v| v.iter()).enumerate() {
            columns[i].push(*v);
        }
    }
    let names = ["rx", "ry", "rz", "bx", "by", "bz", "φx", "φy", "φz"];
    for (i, column) in columns.iter().enumerate() {
        let ratio = std_dev(column) / bound[i];
        eprintln!("{model}: {}: std {:.3e}, bound {:.3e}, ratio {ratio:.3}", names[i], std_dev(column), bound[i]);
        assert!((0.8..=1.2).contains(&ratio), "{model}: {}: std/bound = {ratio:.3}", names[i]);
    }
    assert_eq!(tracker.lock_losses(), 0);
}

#[test]
fn fifteen_parameter_outputs_reach_the_cramer_rao_bound() {
    let (config, geometry) = defaults();
    let truth = config.reference_dual().unwrap();
    let sigma = geometry.noise_ut();
    let bound = cramer_rao15(&geometry, &truth, sigma).unwrap();
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(sigma));
    let mut rng = rng(2001);
    let mut columns = vec![Vec::new(); 15];
    for _ in 0..2000 {
        let est = tracker.update(&noisy(&geometry, &truth, sigma, &mut rng));
        assert_eq!(est.status, Status::Locked);
        assert!(!est.twin_swapped);
        for (i, v) in est.pose.to_vector().iter().enumerate() {
            columns[i].push(*v);
        }
        // The per-sample uncertainty the tracker reports is the bound at its own solution.
        let reported = est.std15.unwrap();
        assert!((reported[0] / bound[0] - 1.0).abs() < 0.05);
    }
    for (i, column) in columns.iter().enumerate() {
        let ratio = std_dev(column) / bound[i];
        assert!((0.8..=1.2).contains(&ratio), "parameter {i}: std/bound = {ratio:.3}");
    }
}
