//! The tracking engine, free of IPC: one `Sample` in, one `Pose` out, plus the tracker's
//! control requests — mode, structure identification, gaze reference — some of which complete
//! only after N more samples (their replies are returned when they do).

use std::sync::mpsc;

use magtrack_physics::filter::{FilterKind, FilterSettings, GazeFilter, PoseFilter};
use magtrack_physics::stats::Summary;
use magtrack_physics::structure::{StructureEstimator, StructureFile, qr, triplet_angles};
use magtrack_physics::track::SampleTime;
use magtrack_physics::{
    AmbientModel, DisturbanceOptions, Estimate, FitMode, GazeReference, Geometry, IDENTIFY_MAX_SAMPLES, Identification,
    IdentifyOptions, Mat3, RigidPose, Status, Structure, Tracker, TrackerOptions, Vec3, identify,
};
use magtrack_wire::control::{
    AmbientChoice, AmbientState, Cancellation, ControlError, Disturbance, ErrorKind, ModeState, Reply,
    RunningOperation, TrackMode, TrackerRequest, TrackerState, collect_limit_s,
};
use magtrack_wire::payload::{POSE_ACQUIRED, POSE_FILTERED, POSE_GAZE, POSE_LOCKED};
use magtrack_wire::{Pose, Sample};
use nalgebra::{Quaternion, UnitQuaternion};
use serde_json::json;

use crate::excitation::Excitation;
use crate::pose::pose_of;

/// Samples of the auto mode's stability windows, and their tolerance.
pub const AUTO_WINDOW: usize = 200;
/// Relative (Frobenius) agreement of the two windows' median ⟨R⟩.
pub const AUTO_TOLERANCE: f64 = 0.01;

/// A request that completes after more samples: its id and what to reply then.
#[derive(Debug)]
pub struct Completion {
    /// The id `request` returned.
    pub id: u64,
    /// The reply.
    pub reply: Reply,
}

/// What `request` did: replied at once, or will reply with this id later.
#[derive(Debug, PartialEq)]
pub enum Outcome {
    /// The reply now.
    Now(Reply),
    /// The reply comes as a `Completion` with this id.
    Deferred(u64),
}

#[derive(Debug)]
struct Collect {
    id: u64,
    wanted: usize,
    ms: Vec<Mat3>,
    /// Samples' fields for the identification of the magnets' axes (evenly spaced, at most
    /// `IDENTIFY_MAX_SAMPLES`).
    fields: Vec<Vec<Vec3>>,
    started: std::time::Instant,
}

/// An identification whose triplets are in: the magnets' axes are identified over its samples
/// on a thread of its own (`physics::identify`), and its request is answered when they are.
#[derive(Debug)]
struct IdentifyJob {
    id: u64,
    job: mpsc::Receiver<Option<Identification>>,
    /// The triplets' reply, which the axes complete.
    table: serde_json::Value,
    /// The median ⟨R⟩ the axes are identified with (and the fits use meanwhile).
    median: Structure,
    wanted: usize,
    started: std::time::Instant,
}

#[derive(Debug)]
struct GazeCollect {
    id: u64,
    wanted: usize,
    direction: Vec3,
    ms: Vec<Mat3>,
    started: std::time::Instant,
}

/// A collection's progress as the status shows it.
fn running(kind: &str, collected: usize, wanted: usize, started: std::time::Instant) -> RunningOperation {
    RunningOperation {
        kind: kind.into(),
        collected: collected as u32,
        wanted: wanted as u32,
        elapsed_s: started.elapsed().as_secs_f64(),
        limit_s: collect_limit_s(wanted as u32),
    }
}

/// The reply of a collection over its time bound (`collect_limit_s`).
fn timed_out() -> ControlError {
    ControlError::new(ErrorKind::Conflict, "timeout: too few locked samples arrived in time")
}

/// The engine.
#[derive(Debug)]
pub struct Engine {
    /// The array as configured.
    configured_geometry: Geometry,
    /// The array the fits use: the configured one with `offsets_mm` applied.
    geometry: Geometry,
    /// The sensor offsets in effect (`put_sensor_offsets`), mm.
    offsets_mm: Option<Vec<[f64; 3]>>,
    tracker: Tracker,
    requested: TrackMode,
    configured: Structure,
    structure: Option<Structure>,
    stability: StructureEstimator,
    /// The auto mode's identification of the magnets' axes over its stable windows, on a thread
    /// of its own (≈ 0.15 s of work: on the tracker's thread it skipped samples under load), and
    /// the ⟨R⟩ it refines (its result is taken only while that is still the structure in use).
    axes_job: Option<(mpsc::Receiver<[Vec3; 2]>, Mat3)>,
    identify: Option<Collect>,
    identify_job: Option<IdentifyJob>,
    gaze_collect: Option<GazeCollect>,
    /// Replies of collections ended early, for `take_ended`.
    ended: Vec<Completion>,
    /// The pose filter's settings, and its state for the pose and for gaze/torsion.
    filter: FilterSettings,
    pose_filter: PoseFilter,
    gaze_filter: GazeFilter,
    gaze: Option<GazeReference>,
    next_id: u64,
    state: TrackerState,
    /// The fits' settings (the disturbance flag's among them), kept when the array moves.
    options: TrackerOptions,
    /// The last locked pose's normalised residual, the flag, and its rises.
    residual_sigma: f64,
    disturbed: bool,
    disturbances: u64,
    /// The gradient the last locked fit's sample had taken out (ambient `gradient`, `auto`).
    gradient_ut_per_m: Option<Mat3>,
    /// The self-calibration wizard's measure of the motion (`excitation_start`).
    excitation: Option<Excitation>,
}

impl Engine {
    /// An engine for `geometry`, fitting `mode`; `configured` is the assembly's nominal structure
    /// (used by mode 9 until one is identified or loaded).
    pub fn new(geometry: &Geometry, configured: Structure, mode: TrackMode) -> Self {
        let options = TrackerOptions::for_noise(geometry.noise_ut());
        Self {
            configured_geometry: geometry.clone(),
            geometry: geometry.clone(),
            offsets_mm: None,
            tracker: Tracker::new(geometry, FitMode::Full15, options),
            requested: mode,
            configured,
            structure: None,
            stability: StructureEstimator::new(AUTO_WINDOW, AUTO_TOLERANCE),
            axes_job: None,
            identify: None,
            identify_job: None,
            gaze_collect: None,
            ended: Vec::new(),
            filter: FilterSettings::default(),
            pose_filter: PoseFilter::new(&FilterSettings::default()),
            gaze_filter: GazeFilter::new(&FilterSettings::default()),
            gaze: None,
            next_id: 1,
            state: TrackerState::Waiting,
            options,
            residual_sigma: f64::NAN,
            disturbed: false,
            disturbances: 0,
            gradient_ut_per_m: None,
            excitation: None,
        }
    }

    /// The same engine with the disturbance flag set by `disturbance`.
    pub fn with_disturbance(mut self, disturbance: DisturbanceOptions) -> Self {
        self.options.disturbance = disturbance;
        self.tracker = Tracker::new(&self.geometry, FitMode::Full15, self.options);
        self
    }

    /// The engine with the fits assuming `ambient` ([`magtrack_physics::ambient`]).
    pub fn with_ambient(mut self, ambient: AmbientModel) -> Self {
        self.options.ambient = ambient;
        self.tracker.set_ambient(ambient);
        self
    }

    /// The ambient model and the gradient it takes out now.
    pub fn ambient(&self) -> AmbientState {
        let model = match self.options.ambient {
            AmbientModel::Uniform => AmbientChoice::Uniform,
            AmbientModel::Gradient => AmbientChoice::Gradient,
            AmbientModel::Auto => AmbientChoice::Auto,
        };
        let g = self.gradient_ut_per_m;
        AmbientState {
            model,
            gradient_in_use: g.is_some(),
            gradient_ut_per_m: g.map(|g| [0, 1, 2].map(|i| [g[(i, 0)], g[(i, 1)], g[(i, 2)]])),
            gradient_norm_ut_per_m: g.map(|g| g.norm()),
        }
    }

    /// The field-disturbance state (null before the first locked pose).
    pub fn disturbance(&self) -> Option<Disturbance> {
        self.residual_sigma.is_finite().then(|| {
            Disturbance::new(self.disturbed, self.residual_sigma, self.disturbance_threshold(), self.disturbances)
        })
    }

    /// The flag's threshold for the fits being made, σ.
    fn disturbance_threshold(&self) -> f64 {
        let dof = (3 * self.geometry.len()).saturating_sub(usize::from(self.fitting()));
        self.options.disturbance.threshold_for(dof)
    }

    /// "waiting", "acquiring", "tracking" or "lost".
    pub fn state(&self) -> TrackerState {
        self.state
    }

    /// The requested mode.
    pub fn mode(&self) -> TrackMode {
        self.requested
    }

    /// 15 or 9: what the next fit will be.
    pub fn fitting(&self) -> u8 {
        self.fit_mode().parameters()
    }

    /// Lock losses so far.
    pub fn lock_losses(&self) -> u64 {
        self.tracker.lock_losses()
    }

    /// An identified or loaded ⟨R⟩ is in use.
    pub fn structure_known(&self) -> bool {
        self.structure.is_some()
    }

    /// A gaze reference is set.
    pub fn gaze_reference(&self) -> bool {
        self.gaze.is_some()
    }

    /// The direction the gaze reference's fixation looked along, if one is set.
    pub fn gaze_target(&self) -> Option<[f64; 3]> {
        self.gaze.map(|g| [g.u0.x, g.u0.y, g.u0.z])
    }

    /// The sensor offsets in effect, mm (None: as configured).
    pub fn sensor_offsets_mm(&self) -> Option<&[[f64; 3]]> {
        self.offsets_mm.as_deref()
    }

    /// The array the fits use.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Moves the sensors by `offsets_mm` from their configured positions (None: back to them).
    /// The tracker starts afresh on the new array; mode, structure and gaze reference stay.
    fn put_sensor_offsets(&mut self, offsets_mm: Option<Vec<[f64; 3]>>) -> Reply {
        let moved = match &offsets_mm {
            None => self.configured_geometry.clone(),
            Some(offsets) => {
                if offsets.len() != self.configured_geometry.len() {
                    return invalid(
                        "offsets_mm",
                        format!(
                            "{} offsets given; allowed one per sensor ({})",
                            offsets.len(),
                            self.configured_geometry.len()
                        ),
                    );
                }
                let vectors: Vec<Vec3> = offsets.iter().map(|o| Vec3::from(*o)).collect();
                match self.configured_geometry.with_sensors_moved(&vectors) {
                    Ok(g) => g,
                    Err(e) => return invalid("offsets_mm", format!("{e}; the moved array is not a valid one")),
                }
            }
        };
        // The fits' state (lock, predictions) belongs to the old array.
        let options = TrackerOptions {
            disturbance: self.options.disturbance,
            ambient: self.options.ambient,
            ..TrackerOptions::for_noise(moved.noise_ut())
        };
        self.tracker = Tracker::new(&moved, self.fit_mode(), options);
        self.options = options;
        self.geometry = moved;
        self.offsets_mm = offsets_mm;
        self.stability.clear();
        self.state = TrackerState::Acquiring;
        Reply::done(json!({"sensor_offsets_mm": self.offsets_mm}))
    }

    fn fit_mode(&self) -> FitMode {
        if self.identify.is_some() {
            // Identification needs the free triplet: under 9 parameters R⁽ⁿ⁾ would be ⟨R⟩ itself.
            return FitMode::Full15;
        }
        match (self.requested, self.structure) {
            (TrackMode::Full, _) | (TrackMode::Auto, None) => FitMode::Full15,
            (TrackMode::Rigid, s) => FitMode::Rigid9(s.unwrap_or(self.configured)),
            (TrackMode::Auto, Some(s)) => FitMode::Rigid9(s),
        }
    }

    /// Tracks one sample: the pose to publish and the requests that completed with it.
    /// `skipped`: the published samples before this one that get no pose (see `Pose::skipped`).
    pub fn process(
        &mut self,
        sample: &Sample,
        skipped: u64,
        fit_done: impl FnOnce() -> u64,
    ) -> (Pose, Vec<Completion>) {
        let mode = self.fit_mode();
        if mode != self.tracker.mode() {
            self.tracker.set_mode(mode);
        }
        let k = sample.sensor_count as usize;
        let usable = k == self.geometry.len() && sample.all_sensors_valid();
        let field: Option<Vec<Vec3>> = usable.then(|| sample.field_ut[..k].iter().map(|b| Vec3::from(*b)).collect());
        let estimate = field.as_ref().map(|field| {
            // seq and device time let the tracker see a gap in the measurement (a board dropout,
            // link losses, a restart) and lock afresh rather than warm-start from an unrelated
            // pose. Samples the tracker itself did not fit (`skipped`: its latency bound, a full
            // buffer) are no such gap: the board measured throughout, and only the jump rule
            // judges the warm start. Counting them as gaps made a tracker that fell behind lock
            // afresh at every pose and fall further behind (a debug build: 78 poses in 40 s).
            // The time is kept all the same: the next sample's gap is judged from this one.
            let at = SampleTime { seq: sample.seq, device_time_us: sample.device_time_us };
            if skipped > 0 {
                self.tracker.update_at_after_skipped(field, at)
            } else {
                self.tracker.update_at(field, at)
            }
        });
        if let Some(e) = &estimate {
            if e.disturbed && !self.disturbed {
                self.disturbances += 1;
                tracing::warn!(
                    "{}",
                    Disturbance::new(true, e.residual_sigma, self.disturbance_threshold(), self.disturbances)
                        .message
                        .unwrap_or_default()
                );
            } else if !e.disturbed && self.disturbed {
                tracing::info!("field disturbance cleared");
            }
            self.disturbed = e.disturbed;
            if e.residual_sigma.is_finite() {
                self.residual_sigma = e.residual_sigma;
            }
            if e.status == Status::Locked {
                self.gradient_ut_per_m = e.gradient_ut_per_m;
            }
        }
        self.take_identified_axes();
        if let (Some(x), Some(e), Some(field)) = (&mut self.excitation, &estimate, &field)
            && e.status == Status::Locked
        {
            let pose = RigidPose { r_mm: e.pose.r_mm, b_geo_ut: e.pose.b_geo_ut, rotation: e.rotation };
            x.observe(&pose, field, sample.device_time_us);
        }
        let mut completions = match &estimate {
            Some(e) => self.observe(e, field),
            None => Vec::new(),
        };
        completions.extend(self.take_identify_job());
        self.state = match estimate.map(|e| e.status) {
            Some(Status::Locked) => TrackerState::Tracking,
            Some(Status::NoLock) if self.state == TrackerState::Tracking => TrackerState::Lost,
            Some(Status::NoLock) => TrackerState::Acquiring,
            _ => self.state,
        };
        let mut pose = self.pose(sample, skipped, estimate.as_ref());
        self.smooth(&mut pose);
        pose.fit_done_monotonic_ns = fit_done();
        (pose, completions)
    }

    /// The auto mode's identified axes, once its thread is done, if ⟨R⟩ is still the one they were
    /// identified with (not reset, replaced or loaded meanwhile). The axes only: ⟨R⟩ stays the one
    /// mode 9 started with, since a gaze reference may already have been taken under it (taking
    /// the window's refined ⟨R⟩ too moved the helical run's torsion from 0.0291° to 0.0305° rms).
    fn take_identified_axes(&mut self) {
        let Some((job, from)) = &self.axes_job else { return };
        match job.try_recv() {
            Ok(axes) => {
                if let Some(s) = self.structure
                    && s.r == *from
                {
                    let identified = Structure::with_axes(s.r, axes);
                    let [t1, t2] = identified.axis_tilts_deg();
                    tracing::info!("auto mode: the magnets' axes identified, {t1:.2}° and {t2:.2}° from their moments");
                    self.structure = Some(identified);
                }
                self.axes_job = None;
            }
            Err(mpsc::TryRecvError::Disconnected) => self.axes_job = None,
            Err(mpsc::TryRecvError::Empty) => {}
        }
    }

    /// Starts the identification of the axes over the stable windows' samples, on its thread.
    fn identify_axes(&mut self, median: Structure) {
        let (estimator, geometry) = (self.stability.clone(), self.geometry.clone());
        let (done, job) = mpsc::channel();
        let spawned = std::thread::Builder::new().name("identify-axes".into()).spawn(move || {
            // No significant tilt, or no identification: the model's rule stays.
            if let Some((Structure { axes_xi: Some(axes), .. }, Some(_))) = estimator.stable_identified(&geometry) {
                let _ = done.send(axes);
            }
        });
        match spawned {
            Ok(_) => self.axes_job = Some((job, median.r)),
            Err(e) => tracing::warn!("auto mode: no thread to identify the magnets' axes ({e}); ⟨R⟩ alone is used"),
        }
    }

    /// Starts the identification of the magnets' axes over `c`'s samples with the median ⟨R⟩, on
    /// its thread; the reply now only if no thread could be had (the triplets' alone).
    fn start_identify_job(&mut self, c: &Collect, median: Structure, table: serde_json::Value) -> Option<Reply> {
        let samples = c.fields.clone();
        let geometry = self.geometry.clone();
        let (done, job) = mpsc::channel();
        let spawned = std::thread::Builder::new().name("identify".into()).spawn(move || {
            let options = IdentifyOptions::default();
            let _ = done.send(identify(&geometry, &samples, &median, &options, &mut |_| true).ok());
        });
        match spawned {
            Ok(_) => {
                let (id, wanted, started) = (c.id, c.wanted, c.started);
                self.identify_job = Some(IdentifyJob { id, job, table, median, wanted, started });
                None
            }
            Err(e) => {
                tracing::warn!("identify: no thread to identify the magnets' axes ({e}); ⟨R⟩ alone");
                Some(Reply::done(with_axes(table, None)))
            }
        }
    }

    /// The identification's reply once its axes are in: the axes in effect where they were
    /// significant and ⟨R⟩ is still the one they were identified with.
    fn take_identify_job(&mut self) -> Option<Completion> {
        let job = self.identify_job.as_ref()?;
        let identified = match job.job.try_recv() {
            Ok(identified) => identified,
            Err(mpsc::TryRecvError::Empty) => return None,
            Err(mpsc::TryRecvError::Disconnected) => None,
        };
        let job = self.identify_job.take()?;
        let mut table = job.table;
        if let Some(id) = &identified
            && let Some(axes) = id.structure.axes_xi
            && self.structure.is_some_and(|s| s.r == job.median.r)
        {
            let structure = Structure::with_axes(job.median.r, axes);
            self.structure = Some(structure);
            let samples = table["samples"].as_u64();
            table["structure"] = json!(structure.to_file(Some("median ⟨R⟩, identified axes"), samples));
        }
        Some(Completion { id: job.id, reply: Reply::done(with_axes(table, identified.as_ref())) })
    }

    /// Feeds the collecting requests and the auto mode with a locked estimate (and its sample's
    /// field, which the auto mode's identification of the axes uses).
    fn observe(&mut self, e: &Estimate, field: Option<Vec<Vec3>>) -> Vec<Completion> {
        let mut done = Vec::new();
        if e.status != Status::Locked {
            self.stability.clear();
            return done;
        }
        let m = e.pose.moment_matrix();
        let identify_field = if self.identify.is_some() && e.parameters == 15 { field.clone() } else { None };
        if e.parameters == 15
            && self.requested == TrackMode::Auto
            && self.structure.is_none()
            && self.identify.is_none()
            && let Some(d) = qr(&m)
        {
            // ⟨R⟩ at once (mode 9 starts with it); the magnets' axes follow from a thread
            // (physics::identify takes ≈ 0.15 s for 400 samples, which on the tracker's thread
            // skipped 23 samples under the reliability suite's load).
            match field {
                Some(field) => self.stability.push_with_sample(d.r, &field),
                None => self.stability.push(d.r),
            }
            if let Some(s) = self.stability.stable() {
                self.structure = Some(s);
                self.identify_axes(s);
            }
        }
        if let Some(c) = &mut self.identify
            && e.parameters == 15
        {
            // The axes' samples evenly spaced over the window, at most IDENTIFY_MAX_SAMPLES kept.
            if c.ms.len().is_multiple_of(c.wanted.div_ceil(IDENTIFY_MAX_SAMPLES).max(1)) {
                c.fields.extend(identify_field);
            }
            c.ms.push(m);
            if c.ms.len() >= c.wanted {
                let c = self.identify.take().unwrap();
                match identification(&c.ms) {
                    Some((structure, table)) => {
                        self.structure = Some(structure);
                        if let Some(reply) = self.start_identify_job(&c, structure, table) {
                            done.push(Completion { id: c.id, reply });
                        }
                    }
                    None => done.push(Completion {
                        id: c.id,
                        reply: Reply::Error(ControlError::new(
                            ErrorKind::Internal,
                            "the collected triplets were degenerate",
                        )),
                    }),
                }
            }
        }
        if let Some(g) = &mut self.gaze_collect {
            g.ms.push(m);
            if g.ms.len() >= g.wanted {
                let g = self.gaze_collect.take().unwrap();
                let reply = match GazeReference::from_fixation(&g.ms, g.direction) {
                    Some(r) => {
                        self.gaze = Some(r);
                        Reply::done(json!({"samples": g.ms.len(), "direction": [r.u0.x, r.u0.y, r.u0.z]}))
                    }
                    None => Reply::Error(ControlError::new(
                        ErrorKind::Internal,
                        "the fixation's mean (m1, D, m2) is singular",
                    )),
                };
                done.push(Completion { id: g.id, reply });
            }
        }
        done
    }

    fn pose(&self, sample: &Sample, skipped: u64, e: Option<&Estimate>) -> Pose {
        let fitted = match e {
            Some(e) => {
                // e and f need a 15-parameter fit (the 9-parameter one is ⟨R⟩ by construction).
                let precision = (e.parameters == 15)
                    .then(|| self.structure.and_then(|s| s.precision(&e.pose.moment_matrix())))
                    .flatten();
                pose_of(e, precision.as_ref(), self.gaze.as_ref())
            }
            None => Pose::unfitted(self.fitting()),
        };
        Pose {
            seq: sample.seq,
            device_time_us: sample.device_time_us,
            sample_host_monotonic_ns: sample.host_monotonic_ns,
            sample_host_utc_ns: sample.host_utc_ns,
            sample_published_monotonic_ns: sample.published_monotonic_ns,
            sample_stream_index: sample.stream_index,
            skipped,
            ..fitted
        }
    }

    /// Fills the pose's `filtered_*` values; the filter starts afresh at every fresh lock and
    /// after any pose without a lock (a new track is not the old one's continuation).
    fn smooth(&mut self, pose: &mut Pose) {
        if pose.status != POSE_LOCKED || pose.flags & POSE_ACQUIRED != 0 {
            self.pose_filter.reset();
            self.gaze_filter.reset();
        }
        if pose.status != POSE_LOCKED || self.filter.kind == FilterKind::Off {
            return;
        }
        let [w, x, y, z] = pose.quaternion_wxyz;
        let q = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
        let (r, q) = self.pose_filter.filter(pose.device_time_us, Vec3::from(pose.r_mm), q);
        pose.filtered_r_mm = r.into();
        pose.filtered_quaternion_wxyz = [q.w, q.i, q.j, q.k];
        if pose.flags & POSE_GAZE != 0 {
            let (g, t) = self.gaze_filter.filter(pose.device_time_us, Vec3::from(pose.gaze), pose.torsion_deg);
            pose.filtered_gaze = g.into();
            pose.filtered_torsion_deg = t;
        }
        pose.flags |= POSE_FILTERED;
    }

    /// The pose filter's settings as a document.
    pub fn filter_settings(&self) -> serde_json::Value {
        serde_json::to_value(self.filter).unwrap_or_default()
    }

    /// The settings the tracker saves (`magtrack_process::SavedSettings`), by name: the mode,
    /// the structure (put, identified, or found by the auto mode), the gaze reference, the
    /// pose filter and the sensor offsets of an installed refinement.
    pub fn saved_settings(&self) -> Vec<(&'static str, serde_json::Value)> {
        let profile = self.profile();
        vec![
            ("mode", serde_json::to_value(self.requested).unwrap_or_default()),
            ("structure", profile["structure"].clone()),
            ("gaze_reference", profile["gaze_reference"].clone()),
            ("filter", profile["filter"].clone()),
            ("sensor_offsets_mm", serde_json::to_value(&self.offsets_mm).unwrap_or_default()),
            ("ambient", serde_json::to_value(self.ambient().model).unwrap_or_default()),
        ]
    }

    /// What a profile holds, as in effect now: `{structure, gaze_reference, filter}`.
    pub fn profile(&self) -> serde_json::Value {
        json!({
            "structure": self.structure.map(|s| s.to_file(None, None)),
            "gaze_reference": self.gaze.map(|g| json!({"m0": g.m0, "u0": g.u0})),
            "filter": self.filter_settings(),
        })
    }

    /// Puts a profile's settings in effect together, each checked first (nothing changes if one
    /// fails); a running identification or gaze collection, which would replace them when done,
    /// is cancelled.
    fn apply_profile(&mut self, settings: &serde_json::Value, check_only: bool) -> Reply {
        let field = |k: &str| settings.get(k).cloned().unwrap_or_default();
        let structure = match field("structure") {
            serde_json::Value::Null => None,
            v => match serde_json::from_value::<StructureFile>(v)
                .map_err(|e| e.to_string())
                .and_then(|f| Structure::from_file(&f).map_err(|e| e.to_string()))
            {
                Ok(s) => Some(s),
                Err(e) => return invalid("structure", e),
            },
        };
        let gaze = match gaze_reference_of(field("gaze_reference")) {
            Ok(g) => g,
            Err(e) => return invalid("gaze_reference", e),
        };
        let filter = match field("filter") {
            serde_json::Value::Null => FilterSettings::default(),
            v => match FilterSettings::from_json(v) {
                Ok(f) => f,
                Err(e) => return invalid("filter", e.to_string()),
            },
        };
        if check_only {
            return Reply::done(json!({"checked": true}));
        }
        let why = Cancellation::ApplyProfile.error();
        let cancelled = [self.cancel_identify(why.clone()), self.cancel_gaze_collect(why)];
        self.ended.extend(cancelled.into_iter().flatten());
        self.structure = structure;
        if structure.is_none() {
            self.stability.clear();
        }
        self.gaze = gaze;
        self.filter = filter;
        self.pose_filter = PoseFilter::new(&filter);
        self.gaze_filter = GazeFilter::new(&filter);
        Reply::done(self.profile())
    }

    /// Restores one of `saved_settings` through the request that sets it (so a saved value is
    /// checked as one from the API is); why it does not apply, if it does not.
    pub fn restore_setting(&mut self, key: &str, value: serde_json::Value) -> Result<(), String> {
        let request = match key {
            "mode" => TrackerRequest::SetMode { mode: serde_json::from_value(value).map_err(|e| e.to_string())? },
            "structure" if value.is_null() => {
                self.structure = None;
                return Ok(());
            }
            "structure" => TrackerRequest::PutStructure { structure: value },
            "gaze_reference" => {
                self.gaze = gaze_reference_of(value)?;
                return Ok(());
            }
            "filter" => TrackerRequest::PutFilter { filter: value },
            "ambient" => {
                TrackerRequest::SetAmbient { model: serde_json::from_value(value).map_err(|e| e.to_string())? }
            }
            "sensor_offsets_mm" => TrackerRequest::PutSensorOffsets {
                offsets_mm: serde_json::from_value(value).map_err(|e| e.to_string())?,
            },
            _ => return Err("not a tracker setting".into()),
        };
        match self.request(request) {
            Outcome::Now(Reply::Error(e)) => Err(e.detail),
            _ => Ok(()),
        }
    }

    /// Handles a control request.
    pub fn request(&mut self, request: TrackerRequest) -> Outcome {
        // The contract's limits, the same the gateway checks before it relays a request.
        if let Err(e) = request.validate() {
            return Outcome::Now(Reply::Error(e));
        }
        match request {
            TrackerRequest::GetMode => {
                Outcome::Now(Reply::done(ModeState { mode: self.requested, fitting: self.fitting() }))
            }
            TrackerRequest::SetMode { mode } => {
                self.requested = mode;
                if mode == TrackMode::Auto && self.structure.is_none() {
                    self.stability.clear();
                }
                Outcome::Now(Reply::done(ModeState { mode, fitting: self.fitting() }))
            }
            TrackerRequest::IdentifyStructure { samples } => {
                if self.identify.is_some() || self.identify_job.is_some() {
                    return Outcome::Now(Reply::Error(ControlError::new(
                        ErrorKind::Conflict,
                        "an identification is already running",
                    )));
                }
                let id = self.id();
                self.identify = Some(Collect {
                    id,
                    wanted: samples as usize,
                    ms: Vec::with_capacity(samples as usize),
                    fields: Vec::new(),
                    started: std::time::Instant::now(),
                });
                Outcome::Deferred(id)
            }
            TrackerRequest::GetStructure => Outcome::Now(Reply::done(self.structure.map(|s| s.to_file(None, None)))),
            TrackerRequest::PutStructure { structure } => match serde_json::from_value::<StructureFile>(structure)
                .map_err(|e| e.to_string())
                .and_then(|f| Structure::from_file(&f).map_err(|e| e.to_string()))
            {
                Ok(s) => {
                    self.structure = Some(s);
                    Outcome::Now(Reply::done(s.to_file(None, None)))
                }
                Err(e) => Outcome::Now(invalid(
                    "structure",
                    format!("{e}; expected a magtrack-structure document (version 1, or 2 with the axes)"),
                )),
            },
            TrackerRequest::SetGazeReference { samples, direction } => {
                let u = Vec3::from(direction);
                let id = self.id();
                let cancelled = self.cancel_gaze_collect(Cancellation::SetGazeReference.error());
                self.gaze_collect = Some(GazeCollect {
                    id,
                    wanted: samples as usize,
                    direction: u,
                    ms: Vec::new(),
                    started: std::time::Instant::now(),
                });
                self.ended.extend(cancelled);
                Outcome::Deferred(id)
            }
            TrackerRequest::ClearGazeReference => {
                self.gaze = None;
                let cancelled = self.cancel_gaze_collect(Cancellation::ClearGazeReference.error());
                let names: Vec<&str> = cancelled.iter().map(|_| "gaze_reference").collect();
                self.ended.extend(cancelled);
                Outcome::Now(Reply::done(json!({"gaze_reference": null, "cancelled": names})))
            }
            TrackerRequest::CancelIdentify => {
                let cancelled = self.cancel_identify(Cancellation::CancelIdentify.error());
                let names: Vec<&str> = cancelled.iter().map(|_| "identify").collect();
                self.ended.extend(cancelled);
                Outcome::Now(Reply::done(json!({"cancelled": names})))
            }
            TrackerRequest::ResetLock => {
                self.tracker.reset();
                self.state = TrackerState::Acquiring;
                let why = Cancellation::ResetLock.error();
                let mut names = Vec::new();
                for (name, c) in
                    [("identify", self.cancel_identify(why.clone())), ("gaze_reference", self.cancel_gaze_collect(why))]
                {
                    if let Some(c) = c {
                        names.push(name);
                        self.ended.push(c);
                    }
                }
                Outcome::Now(Reply::done(json!({"lock": "reset", "cancelled": names})))
            }
            TrackerRequest::PutSensorOffsets { offsets_mm } => Outcome::Now(self.put_sensor_offsets(offsets_mm)),
            TrackerRequest::GetFilter => Outcome::Now(Reply::done(self.filter_settings())),
            TrackerRequest::GetProfile => Outcome::Now(Reply::done(self.profile())),
            TrackerRequest::ApplyProfile { settings, check_only } => {
                Outcome::Now(self.apply_profile(&settings, check_only))
            }
            TrackerRequest::GetAmbient => Outcome::Now(Reply::done(self.ambient())),
            TrackerRequest::SetAmbient { model } => {
                let ambient = match model {
                    AmbientChoice::Uniform => AmbientModel::Uniform,
                    AmbientChoice::Gradient => AmbientModel::Gradient,
                    AmbientChoice::Auto => AmbientModel::Auto,
                };
                if ambient != self.options.ambient {
                    self.options.ambient = ambient;
                    self.tracker.set_ambient(ambient);
                    self.gradient_ut_per_m = None;
                }
                Outcome::Now(Reply::done(self.ambient()))
            }
            TrackerRequest::ExcitationStart => {
                let structure = self.structure.unwrap_or(self.configured);
                let mut x = Excitation::new(&self.geometry, &structure);
                let report = x.report();
                self.excitation = Some(x);
                Outcome::Now(Reply::done(report))
            }
            TrackerRequest::ExcitationStatus => {
                Outcome::Now(Reply::done(self.excitation.as_mut().map(Excitation::report).unwrap_or_default()))
            }
            TrackerRequest::ExcitationStop => {
                let report = self.excitation.as_mut().map(|x| {
                    x.stop();
                    x.report()
                });
                Outcome::Now(Reply::done(report.unwrap_or_default()))
            }
            TrackerRequest::PutFilter { filter } => {
                let settings = FilterSettings::from_json(filter).map_err(|e| e.to_string());
                match settings {
                    Ok(f) => {
                        self.filter = f;
                        self.pose_filter = PoseFilter::new(&f);
                        self.gaze_filter = GazeFilter::new(&f);
                        Outcome::Now(Reply::done(self.filter_settings()))
                    }
                    Err(e) => Outcome::Now(invalid("filter", e)),
                }
            }
        }
    }

    /// Ends a running identification with `why`; its completion, if one ran.
    fn cancel_identify(&mut self, why: ControlError) -> Option<Completion> {
        let id = self.identify.take().map(|c| c.id).or_else(|| self.identify_job.take().map(|j| j.id));
        id.map(|id| Completion { id, reply: Reply::Error(why) })
    }

    /// Ends a running gaze collection with `why`; its completion, if one ran.
    fn cancel_gaze_collect(&mut self, why: ControlError) -> Option<Completion> {
        self.gaze_collect.take().map(|g| Completion { id: g.id, reply: Reply::Error(why) })
    }

    /// The replies of collections that ended without their samples (cancelled, or over their
    /// time bound `collect_limit_s`, checked here): the service sends them at once.
    pub fn take_ended(&mut self) -> Vec<Completion> {
        let over = |started: std::time::Instant, wanted: usize| {
            started.elapsed().as_secs_f64() > collect_limit_s(wanted as u32)
        };
        if self.identify.as_ref().is_some_and(|c| over(c.started, c.wanted))
            && let Some(c) = self.cancel_identify(timed_out())
        {
            self.ended.push(c);
        }
        if self.gaze_collect.as_ref().is_some_and(|g| over(g.started, g.wanted))
            && let Some(g) = self.cancel_gaze_collect(timed_out())
        {
            self.ended.push(g);
        }
        if let Some(c) = self.take_identify_job() {
            self.ended.push(c);
        }
        std::mem::take(&mut self.ended)
    }

    /// The long-running operations in progress.
    pub fn operations(&self) -> Vec<RunningOperation> {
        let mut out = Vec::new();
        if let Some(c) = &self.identify {
            out.push(running("identify", c.ms.len(), c.wanted, c.started));
        }
        if let Some(j) = &self.identify_job {
            out.push(running("identify", j.wanted, j.wanted, j.started));
        }
        if let Some(g) = &self.gaze_collect {
            out.push(running("gaze_reference", g.ms.len(), g.wanted, g.started));
        }
        out
    }

    fn id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }
}

/// A gaze reference as `profile` writes it (`{m0, u0}`; null: none).
fn gaze_reference_of(value: serde_json::Value) -> Result<Option<GazeReference>, String> {
    #[derive(serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct Written {
        m0: Mat3,
        u0: Vec3,
    }
    if value.is_null() {
        return Ok(None);
    }
    let w: Written =
        serde_json::from_value(value).map_err(|e| format!("{e}; expected {{\"m0\": [9 numbers], \"u0\": [3]}}"))?;
    GazeReference::from_fixation(&[w.m0], w.u0).map(Some).ok_or_else(|| "a singular m0 or a zero u0".to_owned())
}

fn invalid(field: &str, detail: String) -> Reply {
    Reply::Error(ControlError::invalid(field, detail))
}

/// The identification's reply `table` with what its window said of each magnet's axis (`null`
/// where it was not identified: the model's rule stays).
fn with_axes(mut table: serde_json::Value, identified: Option<&Identification>) -> serde_json::Value {
    table["axes"] = match identified {
        Some(id) => json!(id.axes.map(|a| json!({
            "tilt_deg": a.tilt_deg,
            "tilt_sd_deg": a.tilt_sd_deg,
            "determined": a.determined,
            "used": a.significant,
        }))),
        None => serde_json::Value::Null,
    };
    table
}

/// ⟨R⟩ (median) of the collected triplets and the Table II summary.
fn identification(ms: &[Mat3]) -> Option<(Structure, serde_json::Value)> {
    let rs: Vec<Mat3> = ms.iter().filter_map(|m| qr(m).map(|d| d.r)).collect();
    let median = Structure::median(&rs)?;
    let mean = Structure::mean(&rs)?;
    let column = |f: &dyn Fn(&Mat3) -> f64| Summary::of(&rs.iter().map(f).collect::<Vec<_>>());
    let angles: Vec<_> = rs.iter().map(triplet_angles).collect();
    let ang = |f: &dyn Fn(&magtrack_physics::structure::TripletAngles) -> f64| {
        Summary::of(&angles.iter().map(f).collect::<Vec<_>>())
    };
    let table = json!({
        "samples": rs.len(),
        "structure": median.to_file(Some("median"), Some(rs.len() as u64)),
        "structure_mean": mean.to_file(Some("mean"), Some(rs.len() as u64)),
        "angles_rad": {
            "alpha": triplet_angles(&median.r).alpha_rad,
            "beta": triplet_angles(&median.r).beta_rad,
            "gamma": triplet_angles(&median.r).gamma_rad,
        },
        "table": {
            "m1_mam2": column(&|r| r[(0, 0)]),
            "m2_mam2": column(&|r| Vec3::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]).norm()),
            "d_mm": column(&|r| Vec3::new(r[(0, 1)], r[(1, 1)], 0.0).norm()),
            "alpha_rad": ang(&|a| a.alpha_rad),
            "beta_rad": ang(&|a| a.beta_rad),
            "gamma_rad": ang(&|a| a.gamma_rad),
            "r11_mam2": column(&|r| r[(0, 0)]),
            "r12_mm": column(&|r| r[(0, 1)]),
            "r22_mm": column(&|r| r[(1, 1)]),
            "r13_mam2": column(&|r| r[(0, 2)]),
            "r23_mam2": column(&|r| r[(1, 2)]),
            "r33_mam2": column(&|r| r[(2, 2)]),
        },
    });
    Some((median, table))
}
