//! The simulator's room (`eye-room`) as the tracker sees it: the chair rolled near raises the
//! residual and the disturbance flag, which clears once it has gone; the room's gradient is in
//! the data (the uniform model fits it worse than the same motion without it).

use magtrack_physics::track::SampleTime;
use magtrack_physics::{Config, FitMode, Status, Structure, Tracker, TrackerOptions};
use magtrack_simulator::{Sampler, Scenario};

const RATE_HZ: f64 = 200.0;

/// Per pose: (t_s, ρ, disturbed), tracked in 9-parameter mode with the true structure on a
/// perfect board.
fn track(scenario: &Scenario, from_s: f64, to_s: f64) -> Vec<(f64, f64, bool)> {
    let physics = Config::defaults();
    let geometry = physics.geometry().unwrap();
    let mut sampler = Sampler::new(scenario, &physics, 3, true).unwrap();
    let structure = Structure::new(physics.assembly.structure().unwrap());
    let mut tracker =
        Tracker::new(&geometry, FitMode::Rigid9(structure), TrackerOptions::for_noise(geometry.noise_ut()));
    let (first, last) = ((from_s * RATE_HZ) as u64, (to_s * RATE_HZ) as u64);
    (first..last)
        .map(|seq| {
            let time_us = seq * 5000;
            let m = sampler.measure(seq, time_us, 5000.0, 1);
            let e = tracker.update_at(&m.reading_ut, SampleTime { seq, device_time_us: time_us });
            assert!(e.status == Status::Locked || e.disturbed, "seq {seq}: lost without a disturbance");
            (time_us as f64 * 1e-6, e.residual_sigma, e.disturbed)
        })
        .collect()
}

fn mean_sq(poses: &[(f64, f64, bool)]) -> f64 {
    let finite: Vec<f64> = poses.iter().map(|p| p.1).filter(|r| r.is_finite()).collect();
    finite.iter().map(|r| r * r).sum::<f64>() / finite.len() as f64
}

#[test]
fn the_chair_rolled_near_is_flagged_and_the_flag_clears_when_it_has_gone() {
    // The room without its gradient: what is left to flag is the chair.
    let mut scenario = Scenario::preset("eye-room").unwrap();
    scenario.room.as_mut().unwrap().gradient_ut_per_m = [[0.0; 3]; 3];
    let before = track(&scenario, 0.0, 10.0);
    let near = track(&scenario, 24.0, 36.0);
    let after = track(&scenario, 62.0, 70.0);
    let flags = |p: &[(f64, f64, bool)]| p.iter().filter(|p| p.2).count();
    println!(
        "eye-room without gradient: mean ρ² {:.2} before the chair, {:.2} with it at 0.35 m, {:.2} after; \
         flagged {} / {} / {}",
        mean_sq(&before),
        mean_sq(&near),
        mean_sq(&after),
        flags(&before),
        flags(&near),
        flags(&after)
    );
    assert_eq!(flags(&before), 0, "flags with the head turning and swaying but no chair");
    assert!(mean_sq(&near) > 4.0, "the chair at 0.35 m raised ρ² only to {}", mean_sq(&near));
    assert!(
        flags(&near) as f64 > 0.95 * near.len() as f64,
        "the chair near: {} flagged of {}",
        flags(&near),
        near.len()
    );
    assert_eq!(flags(&after), 0, "flags after the chair has gone");
}

#[test]
fn the_rooms_gradient_is_in_the_data() {
    let scenario = Scenario::preset("eye-room").unwrap();
    let mut uniform = scenario.clone();
    uniform.room.as_mut().unwrap().gradient_ut_per_m = [[0.0; 3]; 3];
    // Before the chair comes: the head turning and swaying in the gradient, or without it.
    let (graded, flat) = (mean_sq(&track(&scenario, 0.0, 8.0)), mean_sq(&track(&uniform, 0.0, 8.0)));
    println!("mean ρ² before the chair: {graded:.3} with the room's gradient, {flat:.3} without");
    assert!((0.85..1.15).contains(&flat), "no gradient: {flat}");
    assert!(graded > flat + 0.1, "the gradient did not show: {graded} against {flat}");
}
