//! The tracking engine on the simulator's motions (helical motor, eye-like) with the exact field of
//! the real disks, sample by sample faster than real time: lock latency, continuity of labels and
//! lock, accuracy against the ground truth, torsion, the finite model against point dipoles, and
//! the control requests.

use magtrack_physics::model::dipole_field;
use magtrack_physics::rotation::log_so3;
use magtrack_physics::{
    Config, GazeReference, Geometry, Imperfection, Mat3, ModelName, RealAssembly, RealMagnets, Structure, Vec3,
};
use magtrack_simulator::motion::Motion;
use magtrack_simulator::{FaultSpec, MotionSpec, Scenario, Window};
use magtrack_tracker::engine::{Engine, Outcome};
use magtrack_wire::control::{Cancellation, Reply, TrackMode, TrackerRequest, TrackerState};
use magtrack_wire::payload::{POSE_ACQUIRED, POSE_DISTURBED, POSE_LOCKED, POSE_TWIN_SWAPPED};
use magtrack_wire::{Pose, Sample};
use nalgebra::{Rotation3, UnitQuaternion};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

struct Run {
    geometry: Geometry,
    /// The paper's disks: what the samples' field is made of.
    magnets: RealMagnets,
    structure: Mat3,
    /// The true triplet's frame → the nominal one (I for ideal magnets).
    to_nominal: Rotation3<f64>,
    motion: Motion,
    rng: ChaCha8Rng,
    rate_hz: f64,
    seq: u64,
    noise_ut: f64,
}

impl Run {
    fn new(scenario: &str, rate_hz: f64) -> Self {
        Self::with_noise(scenario, rate_hz, 0.025)
    }

    fn with_noise(scenario: &str, rate_hz: f64, noise_ut: f64) -> Self {
        Self::with_faults(scenario, rate_hz, noise_ut, &FaultSpec::default())
    }

    /// With the scenario's motion under the dropouts of `faults` (the assembly elsewhere after each).
    fn with_faults(scenario: &str, rate_hz: f64, noise_ut: f64, faults: &FaultSpec) -> Self {
        let mut config = Config::defaults();
        config.array.noise_ut = noise_ut;
        let structure = config.assembly.structure().unwrap();
        let spec: MotionSpec = Scenario::preset(scenario).unwrap().motion;
        let motion = Motion::new(&spec, &config.reference_rigid_pose(), &structure, 0.0, 5).with_dropouts(faults, 11);
        Self {
            geometry: config.geometry().unwrap(),
            magnets: config.assembly.real_magnets().unwrap().unwrap(),
            structure,
            to_nominal: Rotation3::identity(),
            motion,
            rng: ChaCha8Rng::seed_from_u64(9),
            rate_hz,
            seq: 0,
            noise_ut,
        }
    }

    /// On `config`'s array, the shipped disks with `imperfections` (tilted, off strength).
    fn with_real_magnets(scenario: &str, rate_hz: f64, config: &Config, imperfections: &[Imperfection; 2]) -> Self {
        let nominal = config.assembly.structure().unwrap();
        let specs = config.assembly.magnet_specs().unwrap().unwrap();
        let real = RealAssembly::new(specs, &nominal, imperfections).unwrap();
        let spec: MotionSpec = Scenario::preset(scenario).unwrap().motion;
        Self {
            geometry: config.geometry().unwrap(),
            magnets: real.magnets,
            structure: real.structure,
            to_nominal: real.to_nominal,
            motion: Motion::new(&spec, &config.reference_rigid_pose(), &nominal, 0.0, 5),
            rng: ChaCha8Rng::seed_from_u64(9),
            rate_hz,
            seq: 0,
            noise_ut: config.array.noise_ut,
        }
    }

    /// The next sample (exact field of the disks + noise, 25 nT unless given, ideal calibration), the true
    /// rotation and the true (m1, D, m2).
    fn next(&mut self) -> (Sample, Rotation3<f64>, Mat3) {
        let (sample, rotation, truth) = self.next_with_truth();
        (sample, rotation, truth.moment_matrix())
    }

    fn next_with_truth(&mut self) -> (Sample, Rotation3<f64>, magtrack_physics::DualDipole) {
        let t = self.seq as f64 / self.rate_hz;
        let mut state = self.motion.state(t);
        state.rotation *= self.to_nominal;
        let truth = state.dual(&self.structure);
        let mut field = [[0.0; 3]; 8];
        for (k, s) in self.geometry.sensors_mm().iter().enumerate() {
            let b = self.magnets.field_ut(&truth, &state.rotation, s);
            for a in 0..3 {
                let n: f64 = StandardNormal.sample(&mut self.rng);
                field[k][a] = b[a] + n * self.noise_ut;
            }
        }
        let sample = Sample {
            seq: self.seq,
            device_time_us: (t * 1e6) as u64,
            host_monotonic_ns: 0,
            host_utc_ns: 0,
            published_monotonic_ns: 0,
            stream_index: self.seq,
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
        (sample, state.rotation, truth)
    }
}

fn rotation_of(pose: &Pose) -> Rotation3<f64> {
    let [w, x, y, z] = pose.quaternion_wxyz;
    UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
}

fn helical(rate_hz: f64) {
    let mut run = Run::new("helical", rate_hz);
    let configured = Structure::new(run.structure);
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
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Rigid);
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

/// The simulator's dropout fault (the board silent for 0.3 s, then the assembly up to 2 mm away in
/// any orientation), 20 of them in each mode: the first sample after each is a fresh lock with the
/// right labels (m1 where the truth's m1 is), and every sample is locked.
#[test]
fn after_each_simulated_dropout_the_first_sample_is_locked_afresh_with_the_right_labels() {
    let rate_hz = 200.0;
    let dropouts: Vec<Window> = (0..20).map(|k| Window { at_s: 1.0 + 1.5 * k as f64, duration_s: 0.3 }).collect();
    let faults = FaultSpec { dropouts: dropouts.clone(), ..FaultSpec::default() };
    for (scenario, mode) in [("eye", TrackMode::Rigid), ("helical", TrackMode::Full)] {
        let mut run = Run::with_faults(scenario, rate_hz, 0.025, &faults);
        let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), mode);
        let (mut checked, mut silent_before) = (0, false);
        for i in 0..(31.0 * rate_hz) as usize {
            let (sample, _, truth) = run.next_with_truth();
            let t = sample.device_time_us as f64 * 1e-6;
            let silent = dropouts.iter().any(|w| w.contains(t));
            if silent {
                silent_before = true;
                continue; // the board sends nothing; seq and time run on
            }
            let (pose, _) = engine.process(&sample, 0, || 0);
            assert_eq!(pose.status, POSE_LOCKED, "{scenario}, sample {i}: locked");
            let m1_error_mm = (Vec3::from(pose.r_mm) - truth.r_mm).norm();
            let m1_angle_deg = Vec3::from(pose.m1_mam2).angle(&truth.m1_mam2).to_degrees();
            if silent_before {
                assert!(pose.flags & POSE_ACQUIRED != 0, "{scenario}, sample {i}: a fresh lock after the dropout");
                assert!(
                    m1_error_mm < 0.2 && m1_angle_deg < 2.0,
                    "{scenario}, sample {i} (first after a dropout): m1 {m1_error_mm:.3} mm and {m1_angle_deg:.2}° from the truth's m1: the labels are swapped"
                );
                checked += 1;
                silent_before = false;
            }
        }
        eprintln!(
            "{scenario} ({mode:?}): {checked} dropouts, each first sample after one locked afresh with the right labels"
        );
        assert_eq!(checked, dropouts.len(), "{scenario}");
    }
}

/// A sample fitted after skipped ones (the tracker's latency bound) is exempt from the gap rule,
/// but the next one is not: a real dropout right after a skip still locks afresh. The assembly
/// stays put across the dropout, so only the gap rule (not the jump rule) can see it.
#[test]
fn a_real_gap_right_after_a_skip_locks_afresh() {
    let mut run = Run::new("static", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Full);
    for _ in 0..5 {
        let (sample, _, _) = run.next();
        engine.process(&sample, 0, || 0);
    }
    for _ in 0..3 {
        run.next(); // skipped by the tracker: published, not fitted
    }
    let (sample, _, _) = run.next();
    let (pose, _) = engine.process(&sample, 3, || 0);
    assert_eq!(pose.status, POSE_LOCKED);
    assert_eq!(pose.flags & POSE_ACQUIRED, 0, "a skip is no gap: the track continues");
    for _ in 0..100 {
        run.next(); // a board dropout of 0.5 s: seq and time run on, nothing is published
    }
    let (sample, _, _) = run.next();
    let (pose, _) = engine.process(&sample, 0, || 0);
    assert_eq!(pose.status, POSE_LOCKED);
    assert!(pose.flags & POSE_ACQUIRED != 0, "the dropout after the skip is a gap: a fresh lock");
}

#[test]
fn a_field_disturbance_is_flagged_on_the_poses_and_in_the_status_and_clears() {
    let mut run = Run::new("eye", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Full);
    assert!(engine.disturbance().is_none(), "no pose yet");
    let centre = run.geometry.sensors_mm().iter().sum::<Vec3>() / 8.0;
    let mut feed = |engine: &mut Engine, n: usize, extra: &dyn Fn(&Vec3) -> Vec3| {
        (0..n)
            .map(|_| {
                let (mut sample, _, _) = run.next();
                for (b, s) in sample.field_ut.iter_mut().zip(run.geometry.sensors_mm()) {
                    let e = extra(s);
                    (0..3).for_each(|a| b[a] += e[a]);
                }
                engine.process(&sample, 0, || 0).0
            })
            .collect::<Vec<Pose>>()
    };
    let flagged = |poses: &[Pose]| poses.iter().filter(|p| p.flags & POSE_DISTURBED != 0).count();
    let calm = feed(&mut engine, 400, &|_| Vec3::zeros());
    assert_eq!(flagged(&calm), 0);
    let status = engine.disturbance().unwrap();
    assert!(!status.disturbed && status.message.is_none() && status.episodes == 0, "{status:?}");
    assert!((0.5..2.0).contains(&status.residual_sigma), "{status:?}");
    // Iron near the array: a steel chair's induced dipole (0.2 A·m²) 0.15 m from its centre,
    // whose field curves across the array (a first-order gradient alone the ambient model
    // takes out: see the simulator's room tests).
    let iron_mm = centre + Vec3::new(0.0, 150.0, 0.0);
    let near = feed(&mut engine, 200, &|s| dipole_field(&Vec3::new(0.0, 120.0, 160.0), &(s - iron_mm)));
    assert!(flagged(&near[10..]) == 190, "{} of 190 flagged", flagged(&near[10..]));
    assert!(near[100].residual_sigma > 3.0, "ρ {}", near[100].residual_sigma);
    let status = engine.disturbance().unwrap();
    assert!(status.disturbed && status.episodes == 1, "{status:?}");
    assert!(status.message.as_deref().unwrap().contains("field disturbance"), "{status:?}");
    let gone = feed(&mut engine, 200, &|_| Vec3::zeros());
    assert_eq!(flagged(&gone[20..]), 0, "the flag clears once the field is what the model says");
    assert!(!engine.disturbance().unwrap().disturbed);
}

/// What one field model achieves on ten minutes of one scenario.
#[derive(Debug)]
struct Accuracy {
    orientation_deg: f64,
    position_mm: f64,
    torsion_rms_deg: f64,
    residual_sigma: f64,
}

/// `seconds` of `scenario` at 200 Sa/s with per-axis noise `noise_ut`, tracked in `mode` (auto:
/// 15 parameters, then 9 with the ⟨R⟩ it identifies, as `magtrack up` does; rigid: 9 with the
/// configured structure) by both models on the same samples. The gaze reference is taken from the
/// first 20 samples in 9-parameter mode; the truth's from the same samples.
fn compare_models(scenario: &str, mode: TrackMode, seconds: f64, noise_ut: f64) -> Vec<(ModelName, Accuracy)> {
    let rate_hz = 200.0;
    let mut run = Run::with_noise(scenario, rate_hz, noise_ut);
    let mut dipole_config = Config::defaults();
    dipole_config.array.noise_ut = noise_ut;
    dipole_config.assembly.model = Some(ModelName::Dipole);
    let geometries = [run.geometry.clone(), dipole_config.geometry().unwrap()];
    let u0 = Vec3::new(0.0, 0.0, -1.0);
    let fixation = 20u32;
    struct State {
        engine: Engine,
        reference_at: Option<usize>,
        truth_ms: Vec<Mat3>,
        truth_reference: Option<GazeReference>,
        orientation: Vec<f64>,
        position: Vec<f64>,
        residual: Vec<f64>,
        torsion_sq: f64,
        torsion_n: usize,
    }
    let mut states: Vec<State> = geometries
        .iter()
        .map(|g| State {
            engine: Engine::new(g, Structure::new(run.structure), mode),
            reference_at: None,
            truth_ms: Vec::new(),
            truth_reference: None,
            orientation: Vec::new(),
            position: Vec::new(),
            residual: Vec::new(),
            torsion_sq: 0.0,
            torsion_n: 0,
        })
        .collect();
    let n = (seconds * rate_hz) as usize;
    for i in 0..n {
        let (sample, rotation, truth) = run.next_with_truth();
        let m = truth.moment_matrix();
        for st in &mut states {
            let (pose, completions) = st.engine.process(&sample, 0, || 0);
            assert_eq!(pose.status, POSE_LOCKED, "{scenario}, sample {i}");
            if pose.mode != 9 {
                continue;
            }
            if st.reference_at.is_none() {
                let request = TrackerRequest::SetGazeReference { samples: fixation, direction: [u0.x, u0.y, u0.z] };
                assert!(matches!(st.engine.request(request), Outcome::Deferred(_)));
                st.reference_at = Some(i);
                continue;
            }
            if st.truth_ms.len() < fixation as usize {
                st.truth_ms.push(m);
            }
            if !completions.is_empty() {
                st.truth_reference = GazeReference::from_fixation(&st.truth_ms, u0);
            }
            st.orientation.push(log_so3(&(rotation_of(&pose) * rotation.inverse())).norm().to_degrees());
            st.position.push((Vec3::from(pose.r_mm) - truth.r_mm).norm());
            st.residual.push(pose.rms_nt * 1e-3 / run.geometry.noise_ut());
            if let Some(reference) = &st.truth_reference
                && completions.is_empty()
            {
                let want = reference.evaluate(&m).unwrap().torsion_deg;
                st.torsion_sq += (pose.torsion_deg - want).powi(2);
                st.torsion_n += 1;
            }
        }
    }
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    states
        .iter_mut()
        .zip([ModelName::Finite, ModelName::Dipole])
        .map(|(st, name)| {
            assert!(
                st.orientation.len() > n * 9 / 10,
                "{name:?}: only {} samples in 9-parameter mode",
                st.orientation.len()
            );
            assert_eq!(st.engine.lock_losses(), 0, "{name:?}");
            let accuracy = Accuracy {
                orientation_deg: median(&mut st.orientation),
                position_mm: median(&mut st.position),
                torsion_rms_deg: (st.torsion_sq / st.torsion_n as f64).sqrt(),
                residual_sigma: median(&mut st.residual),
            };
            eprintln!(
                "{scenario}, exact disks, σ = {noise_ut} µT, {mode:?}, {} model: {accuracy:?} over {} samples",
                name.as_str(),
                st.torsion_n
            );
            (name, accuracy)
        })
        .collect()
}

fn finite_model_is_accurate_and_dipoles_are_not(scenario: &str) {
    let results = compare_models(scenario, TrackMode::Auto, 600.0, 0.025);
    let (finite, dipole) = (&results[0].1, &results[1].1);
    assert!(finite.orientation_deg <= 0.05, "{scenario}: finite model orientation {finite:?}");
    assert!(finite.position_mm <= 0.02, "{scenario}: finite model position {finite:?}");
    assert!(finite.torsion_rms_deg <= 0.03, "{scenario}: finite model torsion {finite:?}");
    assert!(finite.residual_sigma <= 1.1, "{scenario}: finite model residual {finite:?}");
    // The same data through point dipoles: worse, though at σ = 25 nT and ≈30 mm from the
    // sensors the noise hides much of the model error…
    assert!(dipole.orientation_deg >= 1.2 * finite.orientation_deg, "{scenario}: dipole {dipole:?} vs {finite:?}");
    assert!(dipole.residual_sigma > finite.residual_sigma, "{scenario}: dipole {dipole:?} vs {finite:?}");
    // …so one more minute with σ = 2.5 nT: the finite model's errors fall with the noise, the
    // dipoles' stay at their model bias.
    let results = compare_models(scenario, TrackMode::Rigid, 60.0, 0.0025);
    let (finite, dipole) = (&results[0].1, &results[1].1);
    assert!(dipole.orientation_deg >= 3.0 * finite.orientation_deg, "{scenario}, σ = 2.5 nT: {dipole:?} vs {finite:?}");
    assert!(dipole.residual_sigma >= 3.0 * finite.residual_sigma, "{scenario}, σ = 2.5 nT: {dipole:?} vs {finite:?}");
    assert!(finite.residual_sigma <= 1.1, "{scenario}, σ = 2.5 nT: finite model residual {finite:?}");
}

#[test]
fn exact_disks_helical_ten_minutes_finite_model_against_dipoles() {
    finite_model_is_accurate_and_dipoles_are_not("helical");
}

#[test]
fn exact_disks_eye_like_ten_minutes_finite_model_against_dipoles() {
    finite_model_is_accurate_and_dipoles_are_not("eye");
}

/// Feeds `run` to `engine` until the identification `id` is answered (its triplets, then its
/// axes from their thread, which real time would give a moment: 1 ms a sample once collected).
fn identified(engine: &mut Engine, run: &mut Run, id: u64) -> Option<Reply> {
    for _ in 0..5000 {
        let (sample, _, _) = run.next();
        let (_, done) = engine.process(&sample, 0, || 0);
        if let Some(c) = done.into_iter().next() {
            assert_eq!(c.id, id);
            return Some(c.reply);
        }
        if engine.operations().iter().any(|o| o.collected == o.wanted) {
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    None
}

/// `POST /tracker/identify` identifies the magnets' axes with ⟨R⟩: on the half-size array with
/// both disks 3° off axis, the reply gives each tilt with its sd and the structure in effect
/// holds the axes (version 2).
#[test]
fn an_identification_gives_the_magnets_axes() {
    let tilted = [
        Imperfection { tilt_deg: 3.0, tilt_azimuth_deg: 30.0, strength: 1.03 },
        Imperfection { tilt_deg: 3.0, tilt_azimuth_deg: 200.0, strength: 0.97 },
    ];
    let mut run = Run::with_real_magnets("helical", 200.0, &half_array(), &tilted);
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Rigid);
    let Outcome::Deferred(id) = engine.request(TrackerRequest::IdentifyStructure { samples: 400 }) else {
        panic!("identify is deferred")
    };
    let Some(Reply::Done { value }) = identified(&mut engine, &mut run, id) else { panic!("no identification reply") };
    println!("identify: axes {}", value["axes"]);
    for axis in value["axes"].as_array().unwrap() {
        let (tilt, sd) = (axis["tilt_deg"].as_f64().unwrap(), axis["tilt_sd_deg"].as_f64().unwrap());
        assert!(axis["determined"] == true && axis["used"] == true, "{axis}");
        assert!((tilt - 3.0).abs() < 0.5 && sd < 0.3, "{axis}");
    }
    assert_eq!(value["structure"]["version"], 2, "{}", value["structure"]);
    let Outcome::Now(Reply::Done { value: now }) = engine.request(TrackerRequest::GetStructure) else { panic!() };
    assert_eq!(now["version"], 2, "the structure in effect holds the axes: {now}");
    assert_eq!(now["m1_axis_xi"], value["structure"]["m1_axis_xi"]);
}

#[test]
fn structure_identification_and_bad_requests() {
    let mut run = Run::new("helical", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure::new(Mat3::identity()), TrackMode::Rigid);
    let id = match engine.request(TrackerRequest::IdentifyStructure { samples: 400 }) {
        Outcome::Deferred(id) => id,
        other => panic!("{other:?}"),
    };
    assert_eq!(engine.fitting(), 15, "identification fits the free triplet");
    let Some(Reply::Done { value }) = identified(&mut engine, &mut run, id) else { panic!("no identification reply") };
    // Ideal disks: the axes are the moments' (identified, not significant, the model's rule kept).
    assert_eq!(value["axes"][0]["used"], false, "{}", value["axes"]);
    assert!(value["structure"]["m1_axis_xi"].is_null(), "{}", value["structure"]);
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

/// The shipped array shrunk by half about its centroid: there a 3° tilt of the magnetisation
/// changes the field by more than the noise (on the shipped one it does not, and the axes come out
/// undetermined: see the physics binary's `structure::` tests).
fn half_array() -> Config {
    let mut config = Config::defaults();
    let sensors = &mut config.array.sensors_mm;
    let centroid = sensors.iter().map(|s| Vec3::from(*s)).sum::<Vec3>() / sensors.len() as f64;
    for s in sensors.iter_mut() {
        *s = (centroid + (Vec3::from(*s) - centroid) * 0.5).into();
    }
    config
}

#[test]
fn the_auto_mode_identifies_the_magnets_axes_beside_the_tracking() {
    let tilted = [
        Imperfection { tilt_deg: 3.0, tilt_azimuth_deg: 30.0, strength: 1.03 },
        Imperfection { tilt_deg: 3.0, tilt_azimuth_deg: 200.0, strength: 0.97 },
    ];
    let mut run = Run::with_real_magnets("helical", 200.0, &half_array(), &tilted);
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Auto);
    let structure = |engine: &mut Engine| match engine.request(TrackerRequest::GetStructure) {
        Outcome::Now(Reply::Done { value }) => value,
        other => panic!("{other:?}"),
    };
    let (mut nine, mut axes) = (None, None);
    for i in 0..6000 {
        let (sample, _, _) = run.next();
        let (pose, _) = engine.process(&sample, 0, || 0);
        if nine.is_none() && pose.mode == 9 {
            nine = Some(i);
            // Mode 9 starts with ⟨R⟩ alone; the axes come from the identification's thread.
            assert!(structure(&mut engine)["m1_axis_xi"].is_null());
        }
        if nine.is_some() && structure(&mut engine)["m1_axis_xi"].is_array() {
            axes = Some(i);
            break;
        }
        if nine.is_some() {
            // The thread's work is not the tracker's: give it a moment, as real time would.
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }
    let (nine, axes) = (nine.expect("auto mode never reached 9 parameters"), axes.expect("no axes identified"));
    println!("auto mode: 9 parameters from sample {nine}, the magnets' axes from sample {axes}");
    let doc = structure(&mut engine);
    assert_eq!(doc["version"], 2, "{doc}");
    let identified = Structure::from_file(&serde_json::from_value(doc.clone()).unwrap()).unwrap();
    let tilts = identified.axis_tilts_deg();
    println!("identified tilts {:.2}°, {:.2}° (true 3°)", tilts[0], tilts[1]);
    for tilt in tilts {
        assert!((tilt - 3.0).abs() < 1.0, "tilt {tilt:.2}° where the magnets have 3°: {doc}");
    }
}

#[test]
fn saturated_samples_are_flagged_not_fitted() {
    let mut run = Run::new("static", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Full);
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn sensor_offsets_move_the_array_the_fits_use() {
    let mut run = Run::new("helical", 200.0);
    let configured = run.geometry.clone();
    // The board's sensors sit a few tenths of a millimetre from where they are configured.
    let offsets: Vec<[f64; 3]> = (0..8)
        .map(|k| [0.3 * ((k % 3) as f64 - 1.0), 0.2 * ((k % 2) as f64 - 0.5), 0.25 * (((k + 1) % 3) as f64 - 1.0)])
        .collect();
    let moved: Vec<Vec3> = offsets.iter().map(|o| Vec3::from(*o)).collect();
    run.geometry = configured.with_sensors_moved(&moved).unwrap();
    let mut engine = Engine::new(&configured, Structure::new(run.structure), TrackMode::Rigid);
    let residual_nt = |engine: &mut Engine, run: &mut Run| {
        let mut rms = Vec::new();
        for i in 0..400 {
            let (sample, _, _) = run.next();
            let (pose, _) = engine.process(&sample, 0, || 0);
            if i >= 100 && pose.status == POSE_LOCKED {
                rms.push(pose.rms_nt);
            }
        }
        assert!(rms.len() > 250, "{} locked", rms.len());
        median(rms)
    };
    let before = residual_nt(&mut engine, &mut run);
    match engine.request(TrackerRequest::PutSensorOffsets { offsets_mm: Some(offsets.clone()) }) {
        Outcome::Now(Reply::Done { value }) => assert_eq!(value["sensor_offsets_mm"], serde_json::json!(offsets)),
        other => panic!("{other:?}"),
    }
    assert_eq!(engine.state(), magtrack_wire::control::TrackerState::Acquiring, "the lock starts afresh");
    assert_eq!((engine.mode(), engine.fitting()), (TrackMode::Rigid, 9), "the mode is kept");
    assert_eq!(engine.sensor_offsets_mm(), Some(&offsets[..]));
    assert_eq!(engine.geometry().sensors_mm(), run.geometry.sensors_mm());
    let after = residual_nt(&mut engine, &mut run);
    eprintln!("sensor offsets: median RMS residual {before:.1} nT → {after:.1} nT");
    assert!(after < 35.0 && before > 3.0 * after, "{before} → {after}");

    let mut seven = offsets.clone();
    seven.pop();
    let mut far = offsets.clone();
    far[2] = [0.0, 6.0, 0.0];
    for bad in [seven, far, vec![[f64::NAN, 0.0, 0.0]; 8]] {
        match engine.request(TrackerRequest::PutSensorOffsets { offsets_mm: Some(bad.clone()) }) {
            Outcome::Now(Reply::Error(e)) => {
                assert_eq!(e.field.as_deref(), Some("offsets_mm"), "{e:?}");
                assert!(e.detail.contains("allowed"), "{}", e.detail);
            }
            other => panic!("{bad:?}: {other:?}"),
        }
    }
    assert_eq!(engine.sensor_offsets_mm(), Some(&offsets[..]), "a refused request changes nothing");
    match engine.request(TrackerRequest::PutSensorOffsets { offsets_mm: None }) {
        Outcome::Now(Reply::Done { value }) => assert_eq!(value["sensor_offsets_mm"], serde_json::Value::Null),
        other => panic!("{other:?}"),
    }
    assert_eq!(engine.sensor_offsets_mm(), None);
    assert_eq!(engine.geometry().sensors_mm(), configured.sensors_mm());
}

#[test]
fn an_absurd_structure_is_refused_and_never_locks() {
    let mut run = Run::new("helical", 200.0);
    let absurd = serde_json::json!({"format": "magtrack-structure", "version": 1, "r11_mam2": 1e308, "r12_mm": 1e308,
        "r22_mm": 1e308, "r13_mam2": 1e308, "r23_mam2": 1e308, "r33_mam2": 1e308});
    // Fitting with one anyway (the configured structure of an engine that tracked in 15
    // parameters, switched to 9): the fits overflow, and no pose may claim a lock.
    let r = Mat3::from_element(1e308).upper_triangle();
    let mut engine = Engine::new(&run.geometry, Structure::new(r), TrackMode::Full);
    for _ in 0..50 {
        let (sample, _, _) = run.next();
        engine.process(&sample, 0, || 0);
    }
    assert_eq!(engine.state(), TrackerState::Tracking);
    let _ = engine.request(TrackerRequest::SetMode { mode: TrackMode::Rigid });
    let mut statuses = std::collections::BTreeMap::new();
    for _ in 0..200 {
        let (sample, _, _) = run.next();
        let (pose, _) = engine.process(&sample, 0, || 0);
        *statuses.entry(pose.status).or_insert(0) += 1;
    }
    assert_eq!(statuses.get(&POSE_LOCKED), None, "{statuses:?}");
    // The document is refused, naming the field and its range.
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Rigid);
    match engine.request(TrackerRequest::PutStructure { structure: absurd }) {
        Outcome::Now(Reply::Error(e)) => {
            assert!(e.detail.contains("r11_mam2") && e.detail.contains("allowed"), "{e:?}")
        }
        other => panic!("{other:?}"),
    }
}

/// Issue 15 item 3: a running identification is a resource — shown in the status with its
/// progress, cancelled by `CancelIdentify` and by `ResetLock` (its request answered conflict),
/// after which auto mode fits 9 parameters again with the known structure.
#[test]
fn a_running_identification_is_listed_and_cancelled_by_reset_or_cancel() {
    let mut run = Run::new("helical", 200.0);
    let structure = Structure::new(run.structure);
    let mut engine = Engine::new(&run.geometry, structure, TrackMode::Auto);
    assert!(matches!(
        engine.request(TrackerRequest::PutStructure {
            structure: serde_json::to_value(structure.to_file(None, None)).unwrap()
        }),
        Outcome::Now(Reply::Done { .. })
    ));
    for (cancel, why) in [
        (TrackerRequest::ResetLock, Cancellation::ResetLock),
        (TrackerRequest::CancelIdentify, Cancellation::CancelIdentify),
    ] {
        let Outcome::Deferred(id) = engine.request(TrackerRequest::IdentifyStructure { samples: 100_000 }) else {
            panic!("identify is deferred")
        };
        for _ in 0..50 {
            let (sample, _, _) = run.next();
            engine.process(&sample, 0, || 0);
        }
        let ops = engine.operations();
        assert_eq!(ops.len(), 1, "{ops:?}");
        assert_eq!((ops[0].kind.as_str(), ops[0].wanted), ("identify", 100_000));
        assert!(ops[0].collected >= 40, "progress shown: {ops:?}");
        assert!(ops[0].limit_s > 0.0 && ops[0].limit_s.is_finite(), "bounded: {ops:?}");
        assert_eq!(engine.fitting(), 15, "identification fits 15 parameters");
        let Outcome::Now(Reply::Done { value }) = engine.request(cancel.clone()) else { panic!("{cancel:?} answers") };
        assert_eq!(value["cancelled"], serde_json::json!(["identify"]), "{cancel:?}: {value}");
        let ended = engine.take_ended();
        assert_eq!(ended.len(), 1, "{cancel:?}");
        assert_eq!(ended[0].id, id);
        match &ended[0].reply {
            // The typed reason, and the operation (not a REST route: the gateway says that).
            Reply::Error(e) => {
                assert_eq!(e.cancelled, Some(why), "{e:?}");
                assert_eq!(e.detail, format!("cancelled by {}", why.operation()), "{e:?}");
            }
            other => panic!("{other:?}"),
        }
        assert!(engine.operations().is_empty(), "nothing runs after {cancel:?}");
        assert_eq!(engine.fitting(), 9, "auto mode with a known structure fits 9 again after {cancel:?}");
        // A second identification may start now (it was 409 while one ran).
        assert!(matches!(engine.request(TrackerRequest::CancelIdentify), Outcome::Now(Reply::Done { .. })));
    }
}

/// Issue 16 part 2: the pose filter runs in the tracker (One-Euro by default), its values beside
/// the raw ones; off leaves them NaN; a bad setting is refused naming the field.
#[test]
fn the_pose_filter_fills_the_filtered_values_beside_the_raw_ones() {
    use magtrack_wire::payload::POSE_FILTERED;
    let mut run = Run::new("helical", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Full);
    let (mut filtered, mut locked, mut max_gap_mm) = (0, 0, 0.0f64);
    for _ in 0..400 {
        let (sample, _, _) = run.next();
        let (pose, _) = engine.process(&sample, 0, || 0);
        if pose.status == POSE_LOCKED {
            locked += 1;
            if pose.flags & POSE_FILTERED != 0 {
                filtered += 1;
                let gap = (Vec3::from(pose.filtered_r_mm) - Vec3::from(pose.r_mm)).norm();
                max_gap_mm = max_gap_mm.max(gap);
                let q = pose.filtered_quaternion_wxyz;
                assert!(((q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt() - 1.0).abs() < 1e-9);
            }
        } else {
            assert_eq!(pose.flags & POSE_FILTERED, 0, "no filtered values without a lock");
        }
    }
    eprintln!("filter on: {filtered} of {locked} locked poses filtered, |filtered − raw| ≤ {max_gap_mm:.4} mm");
    assert!(locked > 350 && filtered == locked, "{filtered} of {locked}");
    assert!(max_gap_mm > 0.0 && max_gap_mm < 1.0, "smoothed, not elsewhere: {max_gap_mm}");
    match engine.request(TrackerRequest::PutFilter { filter: serde_json::json!({"kind": "one_euro", "beta": 101}) }) {
        Outcome::Now(Reply::Error(e)) => {
            assert_eq!(e.field.as_deref(), Some("filter"));
            assert!(e.detail.contains("beta"), "{e:?}");
        }
        other => panic!("{other:?}"),
    }
    let Outcome::Now(Reply::Done { value }) =
        engine.request(TrackerRequest::PutFilter { filter: serde_json::json!({"kind": "off"}) })
    else {
        panic!("off is accepted")
    };
    assert_eq!(value, serde_json::json!({"kind": "off"}));
    for _ in 0..20 {
        let (sample, _, _) = run.next();
        let (pose, _) = engine.process(&sample, 0, || 0);
        assert_eq!(pose.flags & POSE_FILTERED, 0);
        assert!(pose.filtered_r_mm.iter().all(|v| v.is_nan()));
    }
}

/// The wizard's measure: nothing runs until it is started; a still assembly excites few
/// correction directions; the helical motion fills them past what a refinement needs, at 50 Sa/s
/// of device time; a stop freezes it.
#[test]
fn the_excitation_measure_fills_with_motion_and_stops() {
    let report = |engine: &mut Engine, request: TrackerRequest| match engine.request(request) {
        Outcome::Now(Reply::Done { value }) => {
            serde_json::from_value::<magtrack_wire::control::ExcitationReport>(value).unwrap()
        }
        other => panic!("{other:?}"),
    };
    let mut still = Run::new("static", 200.0);
    let mut engine = Engine::new(&still.geometry, Structure::new(still.structure), TrackMode::Rigid);
    let idle = report(&mut engine, TrackerRequest::ExcitationStatus);
    assert!(!idle.running && idle.samples == 0 && idle.free == 0, "{idle:?}");
    report(&mut engine, TrackerRequest::ExcitationStart);
    for _ in 0..2000 {
        engine.process(&still.next().0, 0, || 0);
    }
    std::thread::sleep(std::time::Duration::from_millis(600));
    let resting = report(&mut engine, TrackerRequest::ExcitationStatus);

    let mut moving = Run::new("helical", 200.0);
    let mut engine = Engine::new(&moving.geometry, Structure::new(moving.structure), TrackMode::Rigid);
    let started = report(&mut engine, TrackerRequest::ExcitationStart);
    assert!(started.running && started.excited == 0 && started.free > 100, "{started:?}");
    for _ in 0..6000 {
        engine.process(&moving.next().0, 0, || 0);
    }
    let stopped = report(&mut engine, TrackerRequest::ExcitationStop);
    for _ in 0..200 {
        engine.process(&moving.next().0, 0, || 0);
    }
    std::thread::sleep(std::time::Duration::from_millis(600));
    let after = report(&mut engine, TrackerRequest::ExcitationStatus);
    eprintln!(
        "excitation: still 2000 samples {} of {} ({} needed); helical 6000 samples (30 s) {} of {}: {:?}",
        resting.excited, resting.free, resting.needed, stopped.excited, stopped.free, stopped.kinds
    );
    assert!(resting.running && resting.samples == 2000 && !resting.enough, "{resting:?}");
    assert!(!stopped.running && stopped.samples == 6000 && stopped.enough, "{stopped:?}");
    assert!(stopped.excited > resting.excited + 30, "{} vs {}", stopped.excited, resting.excited);
    assert_eq!((after.samples, after.excited, after.running), (6000, stopped.excited, false), "{after:?}");
}

/// The ambient model is chosen at run time and shown: in a 10 µT/m gradient, `auto` takes the
/// gradient out (its size in the state, the `gradient` flag on the poses); `uniform` takes
/// nothing out; the choice is a saved setting.
#[test]
fn the_ambient_model_is_chosen_at_run_time_and_shown() {
    use magtrack_wire::control::{AmbientChoice, AmbientState};
    use magtrack_wire::payload::POSE_GRADIENT;
    let mut run = Run::new("helical", 200.0);
    let mut engine = Engine::new(&run.geometry, Structure::new(run.structure), TrackMode::Rigid)
        .with_ambient(magtrack_physics::AmbientModel::Auto);
    // Symmetric and traceless, µT/m, as a current-free field's: ‖G‖ ≈ 10 µT/m.
    let g = Mat3::new(4.0, 3.0, -2.0, 3.0, -5.0, 1.5, -2.0, 1.5, 1.0);
    let centre = run.geometry.sensors_mm().iter().sum::<Vec3>() / 8.0;
    let sensors = run.geometry.sensors_mm().to_vec();
    let mut feed = |engine: &mut Engine, n: usize| -> Vec<Pose> {
        (0..n)
            .map(|_| {
                let (mut sample, _, _) = run.next();
                for (b, s) in sample.field_ut.iter_mut().zip(&sensors) {
                    let extra = g * (s - centre) * 1e-3;
                    (0..3).for_each(|a| b[a] += extra[a]);
                }
                engine.process(&sample, 0, || 0).0
            })
            .collect()
    };
    let state = |engine: &mut Engine, request: TrackerRequest| match engine.request(request) {
        Outcome::Now(Reply::Done { value }) => serde_json::from_value::<AmbientState>(value).unwrap(),
        other => panic!("{other:?}"),
    };
    let auto = feed(&mut engine, 600);
    let shown = state(&mut engine, TrackerRequest::GetAmbient);
    let norm = shown.gradient_norm_ut_per_m.unwrap_or(0.0);
    println!("ambient auto: {shown:?} (true ‖G‖ {:.2} µT/m)", g.norm());
    assert!(shown.model == AmbientChoice::Auto && shown.gradient_in_use, "{shown:?}");
    assert!((norm - g.norm()).abs() < 0.2 * g.norm(), "‖G‖ shown {norm:.2}, true {:.2}", g.norm());
    assert!(auto[300..].iter().all(|p| p.flags & POSE_GRADIENT != 0), "the poses say the gradient is taken out");
    assert_eq!(engine.ambient(), shown);

    let set = state(&mut engine, TrackerRequest::SetAmbient { model: AmbientChoice::Uniform });
    assert!(set.model == AmbientChoice::Uniform && !set.gradient_in_use, "{set:?}");
    let uniform = feed(&mut engine, 200);
    assert!(uniform.iter().all(|p| p.flags & POSE_GRADIENT == 0));
    assert!(!engine.ambient().gradient_in_use);
    let worse = |poses: &[Pose]| poses.iter().map(|p| p.residual_sigma).sum::<f64>() / poses.len() as f64;
    assert!(worse(&uniform[50..]) > 1.5 * worse(&auto[300..]), "the uniform model leaves the gradient in the residual");

    let saved = engine.saved_settings();
    assert!(saved.contains(&("ambient", serde_json::json!("uniform"))), "{saved:?}");
    engine.restore_setting("ambient", serde_json::json!("gradient")).unwrap();
    assert_eq!(engine.ambient().model, AmbientChoice::Gradient);
    assert!(engine.restore_setting("ambient", serde_json::json!("quadratic")).is_err());
}
