//! The tracking engine on the simulator's motions (helical motor, eye-like), sample by sample
//! faster than real time: lock latency, continuity of labels and lock, accuracy against the
//! ground truth, torsion, and the control requests.

use magtrack_physics::rotation::log_so3;
use magtrack_physics::{Config, GazeReference, Geometry, Mat3, Structure, Vec3};
use magtrack_simulator::motion::Motion;
use magtrack_simulator::{MotionSpec, Scenario};
use magtrack_tracker::engine::{Engine, Outcome};
use magtrack_wire::control::{Reply, TrackMode, TrackerRequest};
use magtrack_wire::payload::{POSE_ACQUIRED, POSE_LOCKED, POSE_TWIN_SWAPPED};
use magtrack_wire::{Pose, Sample};
use nalgebra::{Rotation3, UnitQuaternion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

struct Run {
    geometry: Geometry,
    structure: Mat3,
    motion: Motion,
    rng: ChaCha8Rng,
    rate_hz: f64,
    seq: u64,
}

impl Run {
    fn new(scenario: &str, rate_hz: f64) -> Self {
        let config = Config::defaults();
        let structure = config.assembly.structure().unwrap();
        let spec: MotionSpec = Scenario::preset(scenario).unwrap().motion;
        let motion = Motion::new(&spec, &config.reference_rigid_pose(), &structure, 0.0, 5);
        Self {
            geometry: config.geometry().unwrap(),
            structure,
            motion,
            rng: ChaCha8Rng::seed_from_u64(9),
            rate_hz,
            seq: 0,
        }
    }

    /// The next sample (true field + 25 nT noise, ideal calibration) and the true rotation.
    fn next(&mut self) -> (Sample, Rotation3<f64>, Mat3) {
        let t = self.seq as f64 / self.rate_hz;
        let state = self.motion.state(t);
        let truth = state.dual(&self.structure);
        let mut field = [[0.0; 3]; 8];
        for (k, b) in self.geometry.predict(&truth).iter().enumerate() {
            for a in 0..3 {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                field[k][a] = b[a] + n * 0.025;
            }
        }
        let sample = Sample {
            seq: self.seq,
            device_time_us: (t * 1e6) as u64,
            host_monotonic_ns: 0,
            host_utc_ns: 0,
            published_monotonic_ns: 0,
            field_ut: field,
            raw_counts: [[0; 3]; 8],
            sensor_status: [0; 8],
            config_epoch: 1,
            flags: 1,
            rate_hz: self.rate_hz as u16,
            range_ut: 200,
            averaging: 1,
            sensor_count: 8,
        };
        self.seq += 1;
        (sample, state.rotation, truth.moment_matrix())
    }
}

fn rotation_of(pose: &Pose) -> Rotation3<f64> {
    let [w, x, y, z] = pose.quaternion_wxyz;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
}

fn helical(rate_hz: f64) {
    let mut run = Run::new("helical", rate_hz);
    let configured = Structure { r: run.structure };
    let mut engine = Engine::new(&run.geometry, configured, TrackMode::Auto);
    let n = (600.0 * rate_hz) as usize; // ten minutes of motion
    let mut errors_deg = Vec::new();
    let mut first_locked = None;
    for i in 0..n {
        let (sample, rotation, _) = run.next();
        let (pose, _) = engine.process(&sample, 0, || 0);
        if pose.status == POSE_LOCKED && first_locked.is_none() {
            first_locked = Some(i);
        }
        assert_eq!(pose.status, POSE_LOCKED, "{rate_hz} Sa/s, sample {i}: in lock");
        assert_eq!(pose.flags & POSE_TWIN_SWAPPED, 0, "sample {i}: no twin swap");
        assert_eq!(pose.flags & POSE_ACQUIRED != 0, i == 0, "sample {i}: no relock");
        if pose.mode == 9 {
            errors_deg.push(log_so3(&(rotation_of(&pose) * rotation.inverse())).norm().to_degrees());
        }
    }
    let lock_ms = first_locked.unwrap() as f64 / rate_hz * 1e3;
    assert!(lock_ms <= 50.0, "locked {lock_ms} ms after the first sample");
    assert_eq!(engine.lock_losses(), 0);
    assert!(errors_deg.len() > n / 2, "auto switched to 9 parameters early: {} of {n}", errors_deg.len());
    errors_deg.sort_by(f64::total_cmp);
    let median = errors_deg[errors_deg.len() / 2];
    eprintln!("helical at {rate_hz} Sa/s: {} samples, 9-parameter median orientation error {median:.4}°", n);
    assert!(median <= 0.2, "median orientation error {median}°");
}

#[test]
fn helical_motion_at_100_sa_s_for_ten_minutes() {
    helical(100.0);
}

#[test]
fn helical_motion_at_200_sa_s_for_ten_minutes() {
    helical(200.0);
}

#[test]
fn eye_like_motion_torsion_against_the_truth() {
    let rate_hz = 200.0;
    let mut run = Run::new("eye", rate_hz);
    let mut engine = Engine::new(&run.geometry, Structure { r: run.structure }, TrackMode::Rigid);
    let u0 = Vec3::new(0.0, 0.0, -1.0);
    let fixation = 20;
    assert!(matches!(
        engine.request(TrackerRequest::SetGazeReference { samples: fixation, direction: [u0.x, u0.y, u0.z] }),
        Outcome::Deferred(_)
    ));
    let mut true_ms = Vec::new();
    let mut truth_reference = None;
    let mut sq = 0.0;
    let mut count = 0;
    for i in 0..(60.0 * rate_hz) as usize {
        let (sample, _, m) = run.next();
        let (pose, completions) = engine.process(&sample, 0, || 0);
        assert_eq!(pose.status, POSE_LOCKED, "sample {i}");
        if i < fixation as usize {
            true_ms.push(m);
        }
        if !completions.is_empty() {
            assert!(matches!(completions[0].reply, Reply::Done { .. }));
            truth_reference = GazeReference::from_fixation(&true_ms, u0);
        }
        if let Some(reference) = &truth_reference
            && i >= fixation as usize
        {
            let truth = reference.evaluate(&m).unwrap();
            sq += (pose.torsion_deg - truth.torsion_deg).powi(2);
            count += 1;
        }
    }
    let rms = (sq / count as f64).sqrt();
    eprintln!("eye-like motion: torsion error {rms:.4}° rms over {count} samples");
    assert!(rms <= 0.05, "torsion error {rms}° rms");
}

#[test]
fn structure_identification_and_bad_requests() {
    let mut run = Run::new("helical", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure { r: Mat3::identity() }, TrackMode::Rigid);
    let id = match engine.request(TrackerRequest::IdentifyStructure { samples: 400 }) {
        Outcome::Deferred(id) => id,
        other => panic!("{other:?}"),
    };
    assert_eq!(engine.fitting(), 15, "identification fits the free triplet");
    let mut reply = None;
    for _ in 0..400 {
        let (sample, _, _) = run.next();
        let (_, done) = engine.process(&sample, 0, || 0);
        if let Some(c) = done.into_iter().next() {
            assert_eq!(c.id, id);
            reply = Some(c.reply);
        }
    }
    let Some(Reply::Done { value }) = reply else { panic!("no identification reply") };
    let r11 = value["structure"]["r11_mam2"].as_f64().unwrap();
    assert!((r11 - run.structure[(0, 0)]).abs() < 0.01 * run.structure[(0, 0)], "⟨R⟩11 = {r11}");
    assert!(value["table"]["m2_mam2"]["rsd"].as_f64().unwrap() < 0.05);
    assert_eq!(engine.fitting(), 9, "back to 9 parameters with the identified ⟨R⟩");
    let bad = [
        TrackerRequest::IdentifyStructure { samples: 2 },
        TrackerRequest::SetGazeReference { samples: 0, direction: [0.0, 0.0, 1.0] },
        TrackerRequest::SetGazeReference { samples: 10, direction: [0.0, 0.0, 0.0] },
        TrackerRequest::PutStructure { structure: serde_json::json!({"format": "nope"}) },
    ];
    for request in bad {
        match engine.request(request.clone()) {
            Outcome::Now(Reply::Error(e)) => assert!(e.field.is_some() && !e.detail.is_empty(), "{request:?}: {e:?}"),
            other => panic!("{request:?}: {other:?}"),
        }
    }
}

#[test]
fn saturated_samples_are_flagged_not_fitted() {
    let mut run = Run::new("static", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure { r: run.structure }, TrackMode::Full);
    let (mut sample, _, _) = run.next();
    sample.flags |= magtrack_wire::payload::SAMPLE_SATURATED;
    let (pose, _) = engine.process(&sample, 0, || 0);
    assert_eq!(pose.status, magtrack_wire::payload::POSE_INVALID_SAMPLE);
    let (mut sample, _, _) = run.next();
    sample.field_ut[2][1] = f64::NAN;
    assert_eq!(engine.process(&sample, 0, || 0).0.status, magtrack_wire::payload::POSE_INVALID_SAMPLE);
    let (sample, _, _) = run.next();
    assert_eq!(engine.process(&sample, 0, || 0).0.status, POSE_LOCKED);
}
