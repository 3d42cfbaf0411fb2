//! Twin labels and the warm start across jumps: unrelated poses in one stream, dropouts (a gap in
//! seq or time with the assembly elsewhere), and fast eye-like motion that must stay warm.

use crate::common;

use common::*;
use magtrack_physics::rotation::{exp_so3, log_so3};
use magtrack_physics::track::SampleTime;
use magtrack_physics::{
    Config, DualDipole, Estimate, FitMode, RigidPose, Status, Structure, Tracker, TrackerOptions, Vec3,
};
use rand::Rng;

/// Sample period at 200 Sa/s, µs.
const PERIOD_US: u64 = 5_000;
/// A right fit is this close to the truth (the noise gives up to ≈0.13 mm, 0.4° at the far
/// poses in 15 parameters); a twin or another minimum is off by millimetres.
const TOLERANCE_MM: f64 = 0.3;
const TOLERANCE_DEG: f64 = 1.5;

fn feed(tracker: &mut Tracker, sample: &[Vec3], seq: u64, time_us: u64) -> Estimate {
    tracker.update_at(sample, SampleTime { seq, device_time_us: time_us })
}

/// m1 of the estimate is nearer the true m2 than the true m1.
fn labels_wrong(est: &Estimate, truth: &DualDipole) -> bool {
    (est.pose.r_mm - truth.r_mm).norm() > (est.pose.r_mm - truth.r2_mm()).norm()
}

fn turn_error_deg(est: &Estimate, truth: &RigidPose) -> f64 {
    log_so3(&(est.rotation * truth.rotation.inverse())).norm().to_degrees()
}

fn tracker(config: &Config, mode: FitMode) -> Tracker {
    let geometry = config.geometry().unwrap();
    Tracker::new(&geometry, mode, TrackerOptions::for_noise(geometry.noise_ut()))
}

#[test]
fn unrelated_poses_in_one_stream_are_all_locked_with_the_right_labels() {
    let (config, geometry) = defaults();
    let structure = config.assembly.structure().unwrap();
    let mut rng = rng(1601);
    let mut tracker = tracker(&config, FitMode::Full15);
    let (mut wrong, mut unlocked, mut fresh, mut worst_mm, mut worst_deg) = (Vec::new(), 0, 0, 0.0f64, 0.0f64);
    for n in 0..300u64 {
        let rigid = random_rigid_pose(&mut rng, &config);
        let truth = rigid.to_dual(&structure);
        let sample = noisy(&geometry, &truth, geometry.noise_ut(), &mut rng);
        // Consecutive seq and time: only the jump in the pose can tell the tracker.
        let est = feed(&mut tracker, &sample, n, n * PERIOD_US);
        if est.status != Status::Locked {
            unlocked += 1;
            continue;
        }
        fresh += est.acquired as usize;
        if labels_wrong(&est, &truth) {
            wrong.push(n);
            continue;
        }
        worst_mm = worst_mm.max((est.pose.r_mm - truth.r_mm).norm());
        worst_deg = worst_deg.max(turn_error_deg(&est, &rigid));
    }
    eprintln!(
        "15 parameters, 300 unrelated poses: {} wrong labels {:?}, {unlocked} not locked, {fresh} fresh locks, worst \
         right-labelled error {worst_mm:.4} mm, {worst_deg:.3}°",
        wrong.len(),
        &wrong[..wrong.len().min(10)]
    );
    assert!(wrong.is_empty() && unlocked == 0, "{} wrong labels, {unlocked} not locked", wrong.len());
    assert!(worst_mm < TOLERANCE_MM && worst_deg < TOLERANCE_DEG, "worst error {worst_mm} mm, {worst_deg}°");
}

#[test]
fn unrelated_poses_in_one_stream_in_9_parameter_mode_are_all_locked() {
    let (config, geometry) = defaults();
    let structure = config.assembly.structure().unwrap();
    let mut rng = rng(1602);
    let mut tracker = tracker(&config, FitMode::Rigid9(Structure::new(structure)));
    let (mut off, mut unlocked, mut fresh, mut worst_mm, mut worst_deg) = (Vec::new(), 0, 0, 0.0f64, 0.0f64);
    for n in 0..300u64 {
        let rigid = random_rigid_pose(&mut rng, &config);
        let sample = noisy_rigid(&geometry, &structure, &rigid, geometry.noise_ut(), &mut rng);
        let est = feed(&mut tracker, &sample, n, n * PERIOD_US);
        if est.status != Status::Locked {
            unlocked += 1;
            continue;
        }
        fresh += est.acquired as usize;
        let (mm, deg) = ((est.pose.r_mm - rigid.r_mm).norm(), turn_error_deg(&est, &rigid));
        if mm > TOLERANCE_MM || deg > TOLERANCE_DEG {
            off.push((n, mm, deg));
        }
        worst_mm = worst_mm.max(mm);
        worst_deg = worst_deg.max(deg);
    }
    eprintln!(
        "9 parameters, 300 unrelated poses: {} off the truth {:?}, {unlocked} not locked, {fresh} fresh locks, worst \
         {worst_mm:.4} mm, {worst_deg:.3}°",
        off.len(),
        &off[..off.len().min(5)]
    );
    assert!(off.is_empty() && unlocked == 0, "{} off the truth, {unlocked} not locked", off.len());
}

/// A smooth 40-sample piece of motion from `start`: a turn of 60 °/s and a drift of 10 mm/s.
fn piece(start: &RigidPose, axis: &Vec3, n: usize) -> Vec<RigidPose> {
    (0..n)
        .map(|i| {
            let t_s = i as f64 * PERIOD_US as f64 * 1e-6;
            RigidPose {
                r_mm: start.r_mm + axis.cross(&Vec3::z()) * (10.0 * t_s),
                b_geo_ut: start.b_geo_ut,
                rotation: exp_so3(&(axis * 60f64.to_radians() * t_s)) * start.rotation,
            }
        })
        .collect()
}

#[test]
fn after_a_dropout_the_first_sample_is_locked_afresh_with_the_right_labels() {
    let (config, geometry) = defaults();
    let structure = config.assembly.structure().unwrap();
    for (name, mode) in [("15", FitMode::Full15), ("9", FitMode::Rigid9(Structure::new(structure)))] {
        let mut rng = rng(1603);
        let mut tracker = tracker(&config, mode);
        let (mut seq, mut time_us) = (0u64, 0u64);
        let mut missed = Vec::new();
        let mut last: Option<RigidPose> = None;
        for segment in 0..40 {
            // The gap: a loss of 60 samples, or the board's clock jumping 300 ms with seq
            // continuous, or seq jumping 30 with the clock continuous (each rule on its own).
            match segment % 3 {
                0 => (seq, time_us) = (seq + 60, time_us + 60 * PERIOD_US),
                1 => time_us += 300_000,
                _ => seq += 30,
            }
            // Every other time the assembly comes back only a little turned (the jump rule
            // would let that pass; the gap alone must make the lock fresh).
            let start = match last {
                Some(last) if segment % 2 == 1 => RigidPose {
                    r_mm: last.r_mm + gaussian_vec(&mut rng).normalize() * 2.0,
                    b_geo_ut: last.b_geo_ut,
                    rotation: exp_so3(&(gaussian_vec(&mut rng).normalize() * 20f64.to_radians())) * last.rotation,
                },
                _ => random_rigid_pose(&mut rng, &config),
            };
            let axis = gaussian_vec(&mut rng).normalize();
            let poses = piece(&start, &axis, 40);
            last = poses.last().copied();
            for (i, rigid) in poses.iter().enumerate() {
                let truth = rigid.to_dual(&structure);
                let sample = noisy(&geometry, &truth, geometry.noise_ut(), &mut rng);
                let est = feed(&mut tracker, &sample, seq, time_us);
                (seq, time_us) = (seq + 1, time_us + PERIOD_US);
                let right = est.status == Status::Locked
                    && !labels_wrong(&est, &truth)
                    && (est.pose.r_mm - rigid.r_mm).norm() < TOLERANCE_MM
                    && turn_error_deg(&est, rigid) < TOLERANCE_DEG;
                let fresh_expected = i == 0;
                if !right || est.acquired != fresh_expected {
                    missed.push((
                        segment,
                        i,
                        est.status,
                        est.acquired,
                        labels_wrong(&est, &truth),
                        (est.pose.r_mm - rigid.r_mm).norm(),
                        turn_error_deg(&est, rigid),
                    ));
                }
            }
        }
        eprintln!(
            "{name} parameters, 40 dropouts: {} samples wrong (segment, sample, status, acquired, wrong labels): {:?}",
            missed.len(),
            &missed[..missed.len().min(8)]
        );
        assert!(missed.is_empty(), "{name} parameters: {} wrong: {:?}", missed.len(), &missed[..missed.len().min(8)]);
    }
}

/// Fast eye-like motion at `rate_hz`: fixations of 0.15–0.4 s and saccades of 2–30° at the main
/// sequence's speed (peak 900 °/s for large ones, faster than the simulator's 600), the lens
/// 12 mm in front of the eyeball's centre, 2° of torsion at 0.5 Hz.
fn saccades(config: &Config, seconds: f64, rate_hz: f64, rng: &mut rand_chacha::ChaCha8Rng) -> Vec<RigidPose> {
    let reference = config.reference_rigid_pose();
    let centre = reference.r_mm + Vec3::new(0.0, 0.0, 12.0);
    // (start, end, from, to) of every saccade, gaze as a rotation vector in the x–y plane.
    let mut schedule = Vec::new();
    let (mut t_s, mut gaze) = (0.0, Vec3::zeros());
    while t_s < seconds {
        let amplitude_deg: f64 = rng.random_range(2.0..30.0);
        let direction = rng.random_range(0.0..std::f64::consts::TAU);
        let mut to = gaze + Vec3::new(direction.cos(), direction.sin(), 0.0) * amplitude_deg.to_radians();
        if to.norm() > 25f64.to_radians() {
            to = -to.normalize() * amplitude_deg.min(25.0).to_radians() / 2.0;
        }
        let a_deg = (to - gaze).norm().to_degrees();
        let peak_deg_s = 900.0 * (1.0 - (-a_deg / 12.0).exp());
        let start = t_s + rng.random_range(0.15..0.4);
        schedule.push((start, start + 2.0 * a_deg / peak_deg_s, gaze, to));
        (t_s, gaze) = (start + 2.0 * a_deg / peak_deg_s, to);
    }
    (0..(seconds * rate_hz) as usize)
        .map(|i| {
            let t = i as f64 / rate_hz;
            let (mut g, mut k) = (Vec3::zeros(), 0);
            while k < schedule.len() && schedule[k].0 <= t {
                let (start, end, from, to) = schedule[k];
                let tau = ((t - start) / (end - start)).clamp(0.0, 1.0);
                g = from + (to - from) * (tau - (std::f64::consts::TAU * tau).sin() / std::f64::consts::TAU);
                k += 1;
            }
            let torsion = 2f64.to_radians() * (std::f64::consts::PI * t).sin();
            let turn = exp_so3(&(g + Vec3::z() * torsion));
            RigidPose {
                r_mm: centre + turn * (reference.r_mm - centre),
                b_geo_ut: reference.b_geo_ut,
                rotation: turn * reference.rotation,
            }
        })
        .collect()
}

#[test]
fn fast_saccades_keep_the_warm_track() {
    let (config, geometry) = defaults();
    let structure = config.assembly.structure().unwrap();
    for rate_hz in [200.0, 50.0] {
        let mut rng = rng(1604);
        let poses = saccades(&config, 20.0, rate_hz, &mut rng);
        let period_us = (1e6 / rate_hz) as u64;
        for (name, mode) in [("15", FitMode::Full15), ("9", FitMode::Rigid9(Structure::new(structure)))] {
            let mut tracker = tracker(&config, mode);
            let mut bad = Vec::new();
            let mut largest_deg = 0.0f64;
            for (n, rigid) in poses.iter().enumerate() {
                let truth = rigid.to_dual(&structure);
                let sample = noisy(&geometry, &truth, geometry.noise_ut(), &mut rng);
                let est = feed(&mut tracker, &sample, n as u64, n as u64 * period_us);
                if n > 0 {
                    largest_deg = largest_deg
                        .max(log_so3(&(rigid.rotation * poses[n - 1].rotation.inverse())).norm().to_degrees());
                }
                if est.status != Status::Locked
                    || est.acquired != (n == 0)
                    || est.twin_swapped
                    || labels_wrong(&est, &truth)
                {
                    bad.push((n, est.status, est.acquired, est.twin_swapped));
                }
            }
            eprintln!(
                "{name} parameters, saccades at {rate_hz} Sa/s: {} samples, largest turn between two {largest_deg:.1}°, {} not warm and right",
                poses.len(),
                bad.len()
            );
            assert!(bad.is_empty(), "{name} parameters at {rate_hz} Sa/s: {:?}", &bad[..bad.len().min(10)]);
        }
    }
}

#[test]
fn a_wrong_label_that_looks_continuous_is_caught_by_strength() {
    // Point dipoles, so the twin fits exactly. The assembly turns so that its twin has the
    // previous pose's frame with m1 where m1 was: the warm fit lands on the twin, which D·D
    // and the jump test both take for a continuation; only the strengths (2:1) tell.
    let config = dipole_config();
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let reference = config.reference_rigid_pose();
    let lens = reference.r_mm + reference.rotation * structure.column(1) / 2.0;
    let twin_frame = magtrack_physics::structure::qr(&nalgebra::Matrix3::from_columns(&[
        structure.column(2).into(),
        -Vec3::from(structure.column(1)),
        structure.column(0).into(),
    ]))
    .unwrap()
    .q;
    let rotation = reference.rotation * twin_frame.inverse();
    let d_mm: Vec3 = rotation * Vec3::from(structure.column(1));
    let before = RigidPose { r_mm: lens + d_mm / 2.0, ..reference }.to_dual(&structure);
    let after = RigidPose { r_mm: lens - d_mm / 2.0, b_geo_ut: reference.b_geo_ut, rotation }.to_dual(&structure);
    assert!((after.twin().r_mm - before.r_mm).norm() < 1e-9 && after.twin().d_mm.dot(&before.d_mm) > 0.0);
    let mut rng = rng(1605);
    let mut tracker = tracker(&config, FitMode::Full15);
    let first = feed(&mut tracker, &noisy(&geometry, &before, geometry.noise_ut(), &mut rng), 0, 0);
    assert!(first.status == Status::Locked && !labels_wrong(&first, &before));
    let est = feed(&mut tracker, &noisy(&geometry, &after, geometry.noise_ut(), &mut rng), 1, PERIOD_US);
    assert_eq!(est.status, Status::Locked);
    assert!(!labels_wrong(&est, &after), "labels: {est:?}, truth {after:?}, before {before:?}");
    assert!(est.twin_swapped && !est.acquired, "relabelled by strength, not relocked: {est:?}");
}

/// No magnet in range (the calibration scenario: the array turned in the ambient field alone):
/// every sample is NoLock in both modes, where the 15-parameter fit used to "lock" on vanishing
/// moments at the noise level; with the assembly back, the first sample locks again.
#[test]
fn a_uniform_field_without_magnets_never_locks() {
    let (config, geometry) = defaults();
    let structure = config.assembly.structure().unwrap();
    let mut rng = rng(77);
    for mode in [FitMode::Full15, FitMode::Rigid9(Structure::new(structure))] {
        let mut tracker = tracker(&config, mode);
        for n in 0..200u64 {
            let rigid = random_rigid_pose(&mut rng, &config);
            let mut none = rigid.to_dual(&structure);
            none.m1_mam2 = Vec3::zeros();
            none.m2_mam2 = Vec3::zeros();
            // Any direction of a 20–60 µT ambient field.
            none.b_geo_ut = gaussian_vec(&mut rng).normalize() * rng.random_range(20.0..60.0);
            let sample = noisy(&geometry, &none, geometry.noise_ut(), &mut rng);
            let est = feed(&mut tracker, &sample, n, n * PERIOD_US);
            assert_eq!(est.status, Status::NoLock, "{mode:?}, sample {n}: no magnet, no pose ({:?})", est.pose);
        }
        let truth = config.reference_rigid_pose().to_dual(&structure);
        let est = feed(&mut tracker, &noisy(&geometry, &truth, geometry.noise_ut(), &mut rng), 200, 200 * PERIOD_US);
        assert_eq!(est.status, Status::Locked, "{mode:?}: the assembly back in range");
    }
}
