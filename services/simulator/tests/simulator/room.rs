//! The simulator's room (`eye-room`) as the tracker sees it: the chair rolled near raises the
//! residual and the disturbance flag, which clears once it has gone; the room's gradient is in
//! the data (the uniform model fits it worse than the same motion without it).

use magtrack_physics::rotation::log_so3;
use magtrack_physics::structure::qr;
use magtrack_physics::track::SampleTime;
use magtrack_physics::{AmbientModel, Config, FitMode, Status, Structure, Tracker, TrackerOptions};
use magtrack_simulator::{Sampler, Scenario};

const RATE_HZ: f64 = 200.0;

/// Per pose: (t_s, ρ, disturbed), tracked in 9-parameter mode with the true structure on a
/// perfect board, with the uniform model (what the data hold beyond it).
fn track(scenario: &Scenario, from_s: f64, to_s: f64) -> Vec<(f64, f64, bool)> {
    let physics = Config::defaults();
    let geometry = physics.geometry().unwrap();
    let mut sampler = Sampler::new(scenario, &physics, 3, true).unwrap();
    let structure = Structure::new(physics.assembly.structure().unwrap());
    let options = TrackerOptions { ambient: AmbientModel::Uniform, ..TrackerOptions::for_noise(geometry.noise_ut()) };
    let mut tracker = Tracker::new(&geometry, FitMode::Rigid9(structure), options);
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

/// Medians over the poses from 1 s after `from_s` (the gradient's estimate has settled) to
/// `to_s`, tracked with `ambient`: (orientation error °, position error mm, mean ρ², flagged).
fn accuracy(scenario: &Scenario, from_s: f64, to_s: f64, ambient: AmbientModel) -> (f64, f64, f64, usize) {
    let physics = Config::defaults();
    let geometry = physics.geometry().unwrap();
    let mut sampler = Sampler::new(scenario, &physics, 3, true).unwrap();
    let structure = Structure::new(physics.assembly.structure().unwrap());
    let options = TrackerOptions { ambient, ..TrackerOptions::for_noise(geometry.noise_ut()) };
    let mut tracker = Tracker::new(&geometry, FitMode::Rigid9(structure), options);
    let (first, last) = ((from_s * RATE_HZ) as u64, (to_s * RATE_HZ) as u64);
    let (mut orientation, mut position, mut rho_sq, mut flagged) = (Vec::new(), Vec::new(), 0.0, 0);
    for seq in first..last {
        let time_us = seq * 5000;
        let m = sampler.measure(seq, time_us, 5000.0, 1);
        let e = tracker.update_at(&m.reading_ut, SampleTime { seq, device_time_us: time_us });
        if seq < first + RATE_HZ as u64 || e.status != Status::Locked {
            continue;
        }
        let truth = qr(&m.dual.moment_matrix()).unwrap().q;
        orientation.push(log_so3(&(e.rotation * truth.inverse())).norm().to_degrees());
        position.push((e.pose.r_mm - m.dual.r_mm).norm());
        rho_sq += e.residual_sigma * e.residual_sigma;
        flagged += usize::from(e.disturbed);
    }
    let n = orientation.len();
    assert!(n as f64 > 0.95 * (last - first - RATE_HZ as u64) as f64, "{n} locked poses");
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    (median(orientation), median(position), rho_sq / n as f64, flagged)
}

/// The gradient model (`auto`, the default) against the uniform one on the same data: the room's
/// gradient (2 µT/m, and five times it), the chair at 0.35 m (its field's curvature across the
/// array is left: second order), and an ideal room (where it must cost nothing).
#[test]
fn the_gradient_model_takes_the_rooms_gradient_and_the_chair_out() {
    let room = Scenario::preset("eye-room").unwrap();
    let mut no_chair = room.clone();
    no_chair.room.as_mut().unwrap().objects.clear();
    let mut strong = no_chair.clone();
    for row in &mut strong.room.as_mut().unwrap().gradient_ut_per_m {
        row.iter_mut().for_each(|g| *g *= 5.0);
    }
    let mut ideal = no_chair.clone();
    ideal.room.as_mut().unwrap().gradient_ut_per_m = [[0.0; 3]; 3];
    let mut chair = room.clone();
    chair.room.as_mut().unwrap().gradient_ut_per_m = [[0.0; 3]; 3];
    let cases = [
        ("the room's 2 µT/m gradient", &no_chair, 0.0, 20.0),
        ("10 µT/m", &strong, 0.0, 20.0),
        ("the chair at 0.35 m", &chair, 24.0, 40.0),
        ("an ideal room", &ideal, 0.0, 20.0),
    ];
    println!("case | uniform: orientation °, position mm, mean ρ², flagged | gradient: the same | auto: the same");
    let mut rows = Vec::new();
    for (name, scenario, from, to) in cases {
        let u = accuracy(scenario, from, to, AmbientModel::Uniform);
        let g = accuracy(scenario, from, to, AmbientModel::Gradient);
        let a = accuracy(scenario, from, to, AmbientModel::Auto);
        println!(
            "{name} | {:.4} {:.4} {:.2} {} | {:.4} {:.4} {:.2} {} | auto {:.4} {:.4} {:.2} {}",
            u.0, u.1, u.2, u.3, g.0, g.1, g.2, g.3, a.0, a.1, a.2, a.3
        );
        rows.push((name, u, a));
    }
    for (name, u, g) in &rows[..3] {
        assert!(u.2 > g.2 + 0.2, "{name}: the uniform model is not clearly worse ({} against {})", u.2, g.2);
        assert!(g.0 < 0.7 * u.0 && g.1 < 0.7 * u.1, "{name}: {g:?} with the gradient model against {u:?}");
    }
    // A room's gradient is first order: taken out to the noise.
    for (name, _, g) in &rows[..2] {
        assert!(g.2 < 1.2 && g.3 == 0, "{name}: {g:?} with the gradient model");
    }
    // An ideal room: auto costs nothing.
    let (_, u, g) = &rows[3];
    assert!(g.0 <= 1.1 * u.0 && g.1 <= 1.1 * u.1 && g.3 == 0, "an ideal room: {g:?} against {u:?}");
}
