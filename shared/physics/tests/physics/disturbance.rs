//! The field-disturbance flag on a tracked stream: an ideal room raises none, a magnetised
//! object brought near the array is flagged within 0.1 s of the residual rising, and the flag
//! clears when it leaves.

use magtrack_physics::model::dipole_field;
use magtrack_physics::track::SampleTime;
use magtrack_physics::{Config, FitMode, RigidPose, Structure, Tracker, TrackerOptions, Vec3};
use nalgebra::Rotation3;

use crate::common::{noisy_rigid, rng};

const RATE_HZ: f64 = 200.0;

/// Eye-like motion about the reference pose: gaze sweeps of ±15° at two incommensurate rates.
fn eye_pose(config: &Config, t_s: f64) -> RigidPose {
    let reference = config.reference_rigid_pose();
    let a = 15f64.to_radians();
    let turn = Rotation3::from_euler_angles(a * (0.7 * t_s).sin(), a * (0.43 * t_s).sin(), 0.0);
    RigidPose { rotation: turn * reference.rotation, ..reference }
}

/// A stream of `seconds` at 200 Sa/s with an object of moment `object_mam2` at the array-frame
/// position `object_at(t)` (None: no object); per sample, the tracker's (ρ, flag).
fn track(
    mode: impl Fn(&Structure) -> FitMode,
    seconds: f64,
    object_mam2: Vec3,
    object_at: impl Fn(f64) -> Option<Vec3>,
) -> Vec<(f64, bool)> {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let structure = Structure::new(config.assembly.structure().unwrap());
    let mut tracker = Tracker::new(&geometry, mode(&structure), TrackerOptions::for_noise(geometry.noise_ut()));
    let mut rng = rng(7);
    let n = (seconds * RATE_HZ) as u64;
    (0..n)
        .map(|i| {
            let t = i as f64 / RATE_HZ;
            let mut sample = noisy_rigid(&geometry, &structure.r, &eye_pose(&config, t), geometry.noise_ut(), &mut rng);
            if let Some(p) = object_at(t) {
                for (b, s) in sample.iter_mut().zip(geometry.sensors_mm()) {
                    *b += dipole_field(&object_mam2, &(s - p));
                }
            }
            let e = tracker.update_at(&sample, SampleTime { seq: i, device_time_us: (t * 1e6) as u64 });
            (e.residual_sigma, e.disturbed)
        })
        .collect()
}

fn rigid(s: &Structure) -> FitMode {
    FitMode::Rigid9(*s)
}

fn free(_: &Structure) -> FitMode {
    FitMode::Full15
}

/// The array's centre, mm.
fn centre() -> Vec3 {
    let geometry = Config::defaults().geometry().unwrap();
    geometry.sensors_mm().iter().sum::<Vec3>() / geometry.len() as f64
}

fn false_flags(stream: &[(f64, bool)]) -> usize {
    stream.iter().filter(|(_, d)| *d).count()
}

/// The acceptance: ten minutes of an ideal room (120,000 fits a mode, ≈ 7 s), no flag.
#[test]
fn an_ideal_room_raises_no_flag_in_ten_minutes() {
    for (name, mode) in [("9", rigid as fn(&Structure) -> FitMode), ("15", free)] {
        let stream = track(mode, 600.0, Vec3::zeros(), |_| None);
        let mean_sq = stream.iter().map(|(r, _)| r * r).filter(|v| v.is_finite()).sum::<f64>() / stream.len() as f64;
        println!("ideal room, 10 min, {name} parameters: mean ρ² {mean_sq:.3}, {} flags", false_flags(&stream));
        // ρ² averages 1 where the model and σ are right.
        assert!((0.95..1.05).contains(&mean_sq), "{name}: mean ρ² {mean_sq}");
        assert_eq!(false_flags(&stream), 0, "{name}: flags in an ideal room");
    }
}

#[test]
fn an_object_brought_near_is_flagged_within_a_tenth_of_a_second_and_cleared_when_it_leaves() {
    // An induced dipole of 0.2 A·m² (a steel chair's) rolled in from 1.5 m to 0.2 m from the
    // array's centre over 2 s, held for 2 s, rolled away over 2 s.
    let moment = Vec3::new(0.0, 0.0, 200.0);
    let direction = Vec3::new(1.0, 1.0, 0.0).normalize();
    let distance_mm = |t: f64| match t {
        t if t < 2.0 => None,
        t if t < 4.0 => Some(1500.0 - (t - 2.0) / 2.0 * 1300.0),
        t if t < 6.0 => Some(200.0),
        t if t < 8.0 => Some(200.0 + (t - 6.0) / 2.0 * 1300.0),
        _ => None,
    };
    let c = centre();
    let stream = track(rigid, 10.0, moment, |t| distance_mm(t).map(|d| c + direction * d));
    let threshold = magtrack_physics::DisturbanceOptions::default().threshold_for(24 - 9);
    // The residual rises: the first fit above the threshold after the object starts to move in,
    // from which on it stays above.
    let arrival = 400;
    let risen = (arrival..1200).find(|&i| stream[i..1200].iter().all(|(r, _)| *r > threshold)).unwrap();
    let flagged = (arrival..1200).find(|&i| stream[i].1).unwrap();
    println!(
        "ρ rose above {threshold:.2} σ at {:.3} s, flagged at {:.3} s; at 0.2 m ρ = {:.1} σ",
        risen as f64 / RATE_HZ,
        flagged as f64 / RATE_HZ,
        stream[1000].0
    );
    assert_eq!(false_flags(&stream[..arrival]), 0, "flags before the object came");
    assert!(flagged as f64 <= risen as f64 + 0.1 * RATE_HZ, "flagged {flagged}, risen {risen}");
    assert!(stream[800..1200].iter().all(|(_, d)| *d), "the flag held while the object was near");
    // It clears as the object leaves, and stays clear once it has gone.
    let cleared = (1200..2000).find(|&i| !stream[i].1).expect("the flag never cleared");
    println!("cleared at {:.3} s", cleared as f64 / RATE_HZ);
    // One window after it has gone.
    assert_eq!(false_flags(&stream[1610..]), 0, "flags after the object left");
}
