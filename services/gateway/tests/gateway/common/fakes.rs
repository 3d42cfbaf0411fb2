//! In-test fakes of magtrack-acquisition and magtrack-tracker: control servers answering per
//! the contract (magtrack-wire `control`), status publishers, and pose/sample publishers; and
//! magtrack-outlets' real engine behind its control server, fed no poses (so that whatever
//! address a test sets, nothing is sent anywhere).
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use magtrack_wire::clock::{monotonic_ns, utc_ns};
use magtrack_wire::control::{
    AcquisitionConfig, AcquisitionRequest, AcquisitionStatus, ControlError, ErrorKind, RecordingState, RefineJob,
    RefineJobState, Reply, TrackMode, TrackerRequest, TrackerStatus,
};
use magtrack_wire::payload::{POSE_GAZE, POSE_PRECISION};
use magtrack_wire::{JsonMessage, Names, Pose, Sample, ipc};
use serde_json::{Value, json};

/// Which fakes to run.
#[derive(Debug, Clone)]
pub struct Options {
    pub acquisition: bool,
    pub tracker: bool,
    pub outlets: bool,
    /// Poses per second (0: none).
    pub pose_hz: f64,
    /// Samples per second (0: none).
    pub sample_hz: f64,
    /// Where the fake acquisition writes recordings.
    pub recordings: PathBuf,
    /// Print control requests on stdout.
    pub verbose: bool,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            acquisition: true,
            tracker: true,
            outlets: true,
            pose_hz: 0.0,
            sample_hz: 0.0,
            recordings: std::env::temp_dir(),
            verbose: false,
        }
    }
}

/// What the fakes saw, for the tests to check.
#[derive(Debug)]
pub struct Shared {
    pub config: Mutex<AcquisitionConfig>,
    /// false: config requests reply not_connected.
    pub connected: AtomicBool,
    pub requests: Mutex<Vec<Value>>,
    pub poses_sent: AtomicU64,
}

/// The running fakes; stopped when dropped.
#[derive(Debug)]
pub struct Fakes {
    pub shared: Arc<Shared>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Drop for Fakes {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Fakes {
    pub fn config(&self) -> AcquisitionConfig {
        *self.shared.config.lock().unwrap()
    }
}

/// Starts the fakes in `namespace`; returns once their ports exist.
pub fn start(namespace: &str, options: Options) -> Fakes {
    let names = Names::new(namespace);
    let stop = Arc::new(AtomicBool::new(false));
    let shared = Arc::new(Shared {
        config: Mutex::new(AcquisitionConfig { rate_hz: 200, range_ut: 500, filter: 1, streaming: true }),
        connected: AtomicBool::new(true),
        requests: Mutex::new(Vec::new()),
        poses_sent: AtomicU64::new(0),
    });
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let mut threads = Vec::new();
    let mut expected = 0;
    if options.acquisition {
        let (names, stop, shared, ready, options) =
            (names.clone(), stop.clone(), shared.clone(), ready_tx.clone(), options.clone());
        threads.push(std::thread::spawn(move || acquisition(&names, &stop, &shared, &options, ready)));
        expected += 1;
    }
    if options.tracker {
        let (names, stop, shared, ready, options) =
            (names.clone(), stop.clone(), shared.clone(), ready_tx.clone(), options.clone());
        threads.push(std::thread::spawn(move || tracker(&names, &stop, &shared, &options, ready)));
        expected += 1;
    }
    if options.outlets {
        // The poses files: a folder of their own inside the recordings folder.
        let folder = options.recordings.join("poses");
        let (names, stop, ready) = (names.clone(), stop.clone(), ready_tx.clone());
        threads.push(std::thread::spawn(move || outlets(&names, &stop, folder, ready)));
        expected += 1;
    }
    if options.pose_hz > 0.0 {
        let (names, stop, shared, ready, hz) =
            (names.clone(), stop.clone(), shared.clone(), ready_tx.clone(), options.pose_hz);
        threads.push(std::thread::spawn(move || pose_publisher(&names, &stop, &shared, hz, ready)));
        expected += 1;
    }
    if options.sample_hz > 0.0 {
        let (names, stop, ready, hz) = (names.clone(), stop.clone(), ready_tx.clone(), options.sample_hz);
        threads.push(std::thread::spawn(move || sample_publisher(&names, &stop, hz, ready)));
        expected += 1;
    }
    for _ in 0..expected {
        ready_rx.recv_timeout(Duration::from_secs(20)).expect("fake did not start");
    }
    Fakes { shared, stop, threads }
}

fn conflict(detail: &str) -> Reply {
    Reply::Error(ControlError::new(ErrorKind::Conflict, detail))
}

fn acquisition(
    names: &Names,
    stop: &AtomicBool,
    shared: &Shared,
    options: &Options,
    ready: std::sync::mpsc::Sender<()>,
) {
    let node = ipc::node("fake-acquisition").unwrap();
    let server = ipc::control(&node, &names.acquisition_control()).unwrap().server_builder().create().unwrap();
    let status = ipc::status(&node, &names.acquisition_status()).unwrap().publisher_builder().create().unwrap();
    ready.send(()).unwrap();
    let (mut recording, mut calibrating, mut calibration): (Option<(String, u64, String)>, bool, Option<Value>) =
        (None, false, None);
    // The fake's refinement runs until cancelled, but of a recording whose name contains
    // "quick": that one is done 100 ms after its start.
    let (mut refine, mut refine_started) = (RefineJob::default(), Instant::now());
    let mut next_status = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        while let Some(request) = server.receive().unwrap() {
            let text = request.payload().text().unwrap_or("").to_owned();
            if options.verbose {
                println!("acquisition {text}");
            }
            shared.requests.lock().unwrap().push(serde_json::from_str(&text).unwrap_or(Value::Null));
            let mut config = shared.config.lock().unwrap();
            if refine.state == RefineJobState::Running
                && refine.recording.as_deref().is_some_and(|r| r.contains("quick"))
                && refine_started.elapsed() > Duration::from_millis(100)
            {
                refine.state = RefineJobState::Done;
                refine.refinement = Some(json!({"format": "magtrack-calibration-refinement", "version": 1}));
            }
            let reply = match request.payload().decode::<AcquisitionRequest>() {
                Err(e) => Reply::Error(ControlError::new(ErrorKind::InvalidValue, format!("not a request: {e}"))),
                Ok(r) => match r {
                    AcquisitionRequest::GetConfig
                    | AcquisitionRequest::SetConfig { .. }
                    | AcquisitionRequest::Start
                    | AcquisitionRequest::Stop
                        if !shared.connected.load(Ordering::Relaxed) =>
                    {
                        Reply::Error(ControlError::new(ErrorKind::NotConnected, "the board is not connected"))
                    }
                    AcquisitionRequest::GetConfig => Reply::done(*config),
                    AcquisitionRequest::SetConfig { rate_hz, range_ut, filter } => {
                        if let Some(r) = rate_hz.filter(|r| !(1..=200).contains(r)) {
                            Reply::Error(ControlError::invalid("rate_hz", format!("{r} given; allowed 1–200 Sa/s")))
                        } else {
                            if let Some(r) = rate_hz {
                                config.rate_hz = r;
                            }
                            if let Some(r) = range_ut {
                                config.range_ut = r;
                            }
                            if let Some(f) = filter {
                                config.filter = f;
                            }
                            Reply::done(*config)
                        }
                    }
                    AcquisitionRequest::Start => {
                        config.streaming = true;
                        Reply::done(*config)
                    }
                    AcquisitionRequest::Stop => {
                        config.streaming = false;
                        Reply::done(*config)
                    }
                    AcquisitionRequest::CalibrationStart if calibrating => {
                        conflict("a calibration session is already collecting; finish it first")
                    }
                    AcquisitionRequest::CalibrationStart => {
                        calibrating = true;
                        Reply::done(json!({"calibrating": true}))
                    }
                    AcquisitionRequest::CalibrationFinish if !calibrating => {
                        conflict("no calibration session; send calibration_start first")
                    }
                    AcquisitionRequest::CalibrationFinish => {
                        calibrating = false;
                        let doc = calibration_doc("fake");
                        calibration = Some(doc.clone());
                        Reply::done(doc)
                    }
                    AcquisitionRequest::CalibrationCancel => {
                        let cancelled = std::mem::replace(&mut calibrating, false);
                        Reply::done(json!({"calibrating": false, "cancelled": cancelled}))
                    }
                    AcquisitionRequest::CalibrationGet => Reply::done(calibration.clone()),
                    AcquisitionRequest::CalibrationLoad { calibration: doc, .. } => {
                        if doc.get("format").and_then(Value::as_str) == Some("magtrack-calibration")
                            && doc.get("bad").is_none()
                        {
                            calibration = Some(doc.clone());
                            Reply::done(doc)
                        } else {
                            Reply::Error(ControlError::invalid(
                                "calibration",
                                "expected a magtrack-calibration version 1 document with 8 sensors",
                            ))
                        }
                    }
                    AcquisitionRequest::CalibrationClear => {
                        calibration = None;
                        Reply::Done { value: Value::Null }
                    }
                    AcquisitionRequest::RecordingStart { .. } if recording.is_some() => {
                        conflict("already recording; stop the current recording first")
                    }
                    AcquisitionRequest::RecordingStart { name } => {
                        let name = name.unwrap_or_else(|| format!("rec-{}.mtrec", utc_ns()));
                        let path = options.recordings.join(&name);
                        if path.exists() {
                            conflict(&format!("{name} exists; choose another name"))
                        } else {
                            let _ = std::fs::create_dir_all(&options.recordings);
                            let _ = std::fs::write(&path, b"magtrack-recording fake\n");
                            recording = Some((path.display().to_string(), 0, name.clone()));
                            // As the acquisition replies: the recording's name and its segments.
                            Reply::done(RecordingState {
                                active: true,
                                file: Some(path.display().to_string()),
                                frames: 0,
                                bytes: 24,
                                name: Some(name),
                                segments: 1,
                                ..RecordingState::default()
                            })
                        }
                    }
                    AcquisitionRequest::RecordingStop => match recording.take() {
                        None => conflict("not recording"),
                        Some((file, frames, name)) => Reply::done(json!({"file": file, "frames": frames, "bytes": 24,
                            "duration_s": 1.0, "name": name, "segments": 1})),
                    },
                    AcquisitionRequest::RecordingStatus => Reply::done(RecordingState {
                        active: recording.is_some(),
                        file: recording.as_ref().map(|r| r.0.clone()),
                        name: recording.as_ref().map(|r| r.2.clone()),
                        segments: u32::from(recording.is_some()),
                        frames: 0,
                        bytes: 0,
                        ..RecordingState::default()
                    }),
                    AcquisitionRequest::RecordingList => {
                        Reply::done(json!({"folder": options.recordings, "recordings": []}))
                    }
                    AcquisitionRequest::RefineStart { .. } if refine.state == RefineJobState::Running => {
                        conflict("a refinement is running; wait for it or cancel it (refine_cancel) first")
                    }
                    AcquisitionRequest::RefineStart { recording, .. }
                        if !options.recordings.join(&recording).is_file() =>
                    {
                        Reply::Error(ControlError::new(
                            ErrorKind::NotFound,
                            format!("no recording {recording} in the recordings folder"),
                        ))
                    }
                    AcquisitionRequest::RefineStart { recording, fixed_positions } => {
                        refine = RefineJob {
                            state: RefineJobState::Running,
                            recording: Some(recording),
                            fixed_positions,
                            started_utc: Some("2026-01-01T00:00:00Z".into()),
                            ..RefineJob::default()
                        };
                        refine_started = Instant::now();
                        Reply::done(&refine)
                    }
                    AcquisitionRequest::RefineStatus => Reply::done(&refine),
                    AcquisitionRequest::RefineCancel if refine.state != RefineJobState::Running => {
                        conflict("no refinement is running")
                    }
                    AcquisitionRequest::RefineCancel => {
                        refine.state = RefineJobState::Cancelled;
                        Reply::done(&refine)
                    }
                    AcquisitionRequest::RefineInstall { refinement } => {
                        let doc = refinement.or_else(|| refine.refinement.clone());
                        match doc {
                            None => conflict("no finished refinement to install"),
                            Some(d) if d.get("bad").is_some() => Reply::Error(ControlError::invalid(
                                "refinement",
                                "expected a magtrack-calibration-refinement version 1 document",
                            )),
                            Some(_) => {
                                let doc = calibration_doc("refined");
                                calibration = Some(doc.clone());
                                Reply::done(json!({
                                    "calibration": doc,
                                    "position_offsets_mm": vec![[0.01, -0.02, 0.0]; 8],
                                    "structure": {"format": "magtrack-structure", "version": 1, "method": "refined"},
                                }))
                            }
                        }
                    }
                },
            };
            drop(config);
            let _ = ipc::reply(&request, &reply);
        }
        if Instant::now() >= next_status {
            next_status += Duration::from_millis(200);
            let doc = AcquisitionStatus {
                time_monotonic_ns: monotonic_ns(),
                pid: std::process::id(),
                connected: shared.connected.load(Ordering::Relaxed),
                source: "fake".into(),
                device_info: None,
                config: *shared.config.lock().unwrap(),
                measured_rate_hz: 200.0,
                link: Default::default(),
                samples_published: 0,
                counters: Default::default(),
                recording: RecordingState {
                    active: recording.is_some(),
                    file: recording.as_ref().map(|r| r.0.clone()),
                    name: recording.as_ref().map(|r| r.2.clone()),
                    segments: u32::from(recording.is_some()),
                    frames: 0,
                    bytes: 0,
                    ..RecordingState::default()
                },
                calibration: calibration.clone(),
                calibration_warning: None,
                calibrating,
                calibration_samples: 0,
                // A session's progress as the acquisition reports it (nothing is collected here).
                calibration_session: calibrating.then_some(magtrack_wire::control::CalibrationProgress {
                    samples: 0,
                    coverage: 0.0,
                    isotropy: 0.0,
                    min_samples: 200,
                    min_coverage: 0.4,
                    min_isotropy: 0.2,
                    coverage_bins: 50,
                }),
                config_epoch: 1,
                saved_state: Default::default(),
            };
            let _ = status.send_copy(JsonMessage::encode(&doc).unwrap());
        }
        let _ = node.wait(Duration::from_millis(1));
    }
}

fn tracker(names: &Names, stop: &AtomicBool, shared: &Shared, options: &Options, ready: std::sync::mpsc::Sender<()>) {
    let node = ipc::node("fake-tracker").unwrap();
    let server = ipc::control(&node, &names.tracker_control()).unwrap().server_builder().create().unwrap();
    let status = ipc::status(&node, &names.tracker_status()).unwrap().publisher_builder().create().unwrap();
    ready.send(()).unwrap();
    let (mut mode, mut structure, mut gaze) = (TrackMode::Auto, None::<Value>, false);
    let mut offsets: Option<Vec<[f64; 3]>> = None;
    let mut filter = json!({"kind": "off"});
    let mut ambient = magtrack_wire::control::AmbientChoice::Auto;
    // The shipped array: the sensors and noise the status reports.
    let defaults = magtrack_physics::Config::defaults();
    let mut pending: Vec<(Instant, ipc::ActiveControlRequest, Reply)> = Vec::new();
    let mut next_status = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        while let Some(request) = server.receive().unwrap() {
            let text = request.payload().text().unwrap_or("").to_owned();
            if options.verbose {
                println!("tracker {text}");
            }
            shared.requests.lock().unwrap().push(serde_json::from_str(&text).unwrap_or(Value::Null));
            let now = Instant::now();
            let reply = match request.payload().decode::<TrackerRequest>() {
                Err(e) => Reply::Error(ControlError::new(ErrorKind::InvalidValue, format!("not a request: {e}"))),
                Ok(r) => match r {
                    TrackerRequest::GetMode => Reply::done(json!({"mode": mode, "fitting": 15})),
                    TrackerRequest::SetMode { mode: m } => {
                        mode = m;
                        Reply::done(json!({"mode": mode, "fitting": 15}))
                    }
                    TrackerRequest::IdentifyStructure { samples } => {
                        let doc = json!({"format": "magtrack-structure", "version": 1, "r11_mam2": 2.6, "r12_mm": 3.0,
                            "r22_mm": 18.0, "r13_mam2": 0.4, "r23_mam2": 1.0, "r33_mam2": 0.8, "samples": samples});
                        structure = Some(doc.clone());
                        pending.push((
                            now + Duration::from_millis((samples as u64 * 5).min(500)),
                            request,
                            Reply::done(json!({"structure": doc})),
                        ));
                        continue;
                    }
                    TrackerRequest::GetStructure => Reply::done(structure.clone()),
                    TrackerRequest::PutStructure { structure: doc } => {
                        if doc.get("format").and_then(Value::as_str) == Some("magtrack-structure") {
                            structure = Some(doc.clone());
                            Reply::done(json!({"structure": doc}))
                        } else {
                            Reply::Error(ControlError::invalid(
                                "structure",
                                "expected a magtrack-structure version 1 document",
                            ))
                        }
                    }
                    TrackerRequest::SetGazeReference { samples, .. } => {
                        gaze = true;
                        pending.push((
                            now + Duration::from_millis((samples as u64 * 5).min(500)),
                            request,
                            Reply::done(json!({"gaze_reference": true})),
                        ));
                        continue;
                    }
                    TrackerRequest::ClearGazeReference if !gaze => {
                        Reply::Error(ControlError::new(ErrorKind::NotFound, "no gaze reference is set"))
                    }
                    TrackerRequest::ClearGazeReference => {
                        gaze = false;
                        Reply::Done { value: Value::Null }
                    }
                    TrackerRequest::ResetLock => Reply::done(json!({"lock": "reset", "cancelled": []})),
                    TrackerRequest::CancelIdentify => Reply::done(json!({"cancelled": []})),
                    TrackerRequest::GetFilter => Reply::done(filter.clone()),
                    TrackerRequest::PutFilter { filter: doc } => {
                        filter = doc;
                        Reply::done(filter.clone())
                    }
                    TrackerRequest::PutSensorOffsets { offsets_mm } => {
                        offsets = offsets_mm;
                        Reply::done(json!({"sensor_offsets_mm": offsets}))
                    }
                    TrackerRequest::GetProfile => {
                        Reply::done(json!({"structure": structure, "gaze_reference": null, "filter": filter}))
                    }
                    TrackerRequest::ApplyProfile { settings, check_only } => {
                        if !check_only {
                            structure = Some(settings["structure"].clone()).filter(|s| !s.is_null());
                            filter = settings["filter"].clone();
                        }
                        Reply::done(json!({"structure": structure, "gaze_reference": null, "filter": filter}))
                    }
                    TrackerRequest::GetAmbient => Reply::done(ambient_state(ambient)),
                    TrackerRequest::SetAmbient { model } => {
                        ambient = model;
                        Reply::done(ambient_state(ambient))
                    }
                    TrackerRequest::ExcitationStart
                    | TrackerRequest::ExcitationStatus
                    | TrackerRequest::ExcitationStop => {
                        let running = matches!(r, TrackerRequest::ExcitationStart);
                        Reply::done(magtrack_wire::control::ExcitationReport { running, ..Default::default() })
                    }
                },
            };
            let _ = ipc::reply(&request, &reply);
        }
        let now = Instant::now();
        pending.retain(|(due, request, reply)| {
            if now >= *due {
                let _ = ipc::reply(request, reply);
                false
            } else {
                true
            }
        });
        if now >= next_status {
            next_status += Duration::from_millis(200);
            let doc = TrackerStatus {
                time_monotonic_ns: monotonic_ns(),
                pid: std::process::id(),
                state: magtrack_wire::control::TrackerState::Tracking,
                mode,
                fitting: 15,
                fit_rate_hz: 200.0,
                skipped: 0,
                max_backlog_ms: 100,
                lock_losses: 0,
                mean_iterations: 4.0,
                structure_known: structure.is_some(),
                gaze_reference: gaze,
                gaze_target: gaze.then_some([0.0, 0.0, -1.0]),
                ambient: Some(ambient_state(ambient)),
                poses: shared.poses_sent.load(Ordering::Relaxed),
                field_model: "finite".into(),
                geometry: magtrack_wire::control::SHIPPED_GEOMETRY.into(),
                sensor_offsets_mm: offsets.clone(),
                operations: Vec::new(),
                filter: filter.clone(),
                sensors_mm: defaults.array.sensors_mm.clone(),
                noise_ut: Some(defaults.array.noise_ut),
                disturbance: None,
                calibration_stale: None,
                saved_state: Default::default(),
            };
            let _ = status.send_copy(JsonMessage::encode(&doc).unwrap());
        }
        let _ = node.wait(Duration::from_millis(1));
    }
}

fn outlets(names: &Names, stop: &AtomicBool, folder: PathBuf, ready: std::sync::mpsc::Sender<()>) {
    use magtrack_wire::outlets::{OutletsRequest, OutletsSettings};
    let node = ipc::node("fake-outlets").unwrap();
    let server = ipc::control(&node, &names.outlets_control()).unwrap().server_builder().create().unwrap();
    let status = ipc::status(&node, &names.outlets_status()).unwrap().publisher_builder().create().unwrap();
    ready.send(()).unwrap();
    let mut settings = OutletsSettings::default();
    settings.file.folder = folder.display().to_string();
    let mut engine = magtrack_outlets::outlets::Outlets::new(settings, names);
    let mut next_status = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        while let Some(request) = server.receive().unwrap() {
            let reply = match request.payload().decode::<OutletsRequest>() {
                Ok(r) => engine.request(r, Instant::now()),
                Err(e) => Reply::Error(ControlError::new(ErrorKind::InvalidValue, e.to_string())),
            };
            ipc::reply(&request, &reply).unwrap();
        }
        if Instant::now() >= next_status {
            next_status += Duration::from_millis(200);
            let _ = status.send_copy(JsonMessage::encode(&engine.status()).unwrap());
        }
        let _ = node.wait(Duration::from_millis(1));
    }
}

/// A calibration document the acquisition's rule accepts (8 sensors, identity corrections),
/// marked with `id`.
pub fn calibration_doc(id: &str) -> Value {
    let sensors: Vec<Value> = (0..8)
        .map(|index| json!({"index": index, "offset_ut": [0.0, 0.0, 0.0], "matrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}))
        .collect();
    json!({"format": "magtrack-calibration", "version": 1, "created_utc": "2026-01-01T00:00:00Z", "id": id, "sensors": sensors})
}

/// A refinement document the acquisition's rule accepts (`RefinementDoc::from_value`: 8
/// sensors, identity corrections, in sensor order), made from its own type.
pub fn refinement_doc() -> Value {
    use magtrack_acquisition::refinement::{REFINEMENT_FORMAT, REFINEMENT_VERSION, RefinedSensor, RefinementDoc};
    let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let sensor = |index| RefinedSensor {
        index,
        offset_ut: [0.0; 3],
        matrix: identity,
        position_mm: [0.0; 3],
        offset_sd_ut: [0.01; 3],
        matrix_sd: [[1e-4; 3]; 3],
        position_sd_mm: [0.01; 3],
        rms_ut: 0.02,
    };
    let quality = magtrack_physics::RefineQuality {
        samples: 2000,
        samples_skipped: 0,
        rms_before_ut: 0.05,
        rms_after_ut: 0.02,
        noise_ut: 0.02,
        fitted_noise_ut: 0.02,
        iterations: 4,
        converged: true,
        free_directions: 100,
        unexcited: Vec::new(),
        worst_sd_prior_units: 0.1,
        gauge: Vec::new(),
        positions_refined: true,
    };
    let doc = RefinementDoc {
        format: REFINEMENT_FORMAT.into(),
        version: REFINEMENT_VERSION,
        created_utc: "2026-01-01T00:00:00Z".into(),
        field_model: "finite".into(),
        sensors_mm: (0..8).map(|i| [10.0 * f64::from(i), 0.0, 0.0]).collect(),
        device_info: None,
        inputs: vec!["a.mtrec".into()],
        board_calibration: None,
        structure: [[1.0, 0.0, 0.3], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        structure_axes_xi: None,
        axes: Vec::new(),
        sensors: (0..8).map(sensor).collect(),
        quality,
    };
    serde_json::to_value(doc).unwrap()
}

/// A plausible pose at time `t` s.
pub fn pose_at(seq: u64, t: f64) -> Pose {
    let (s, c) = (t * 1.3).sin_cos();
    let r = [2.0 * s, 1.5 * c, -25.0 + 0.5 * (t * 0.7).sin()];
    let d = [15.0 * c, 10.0 * s, 5.0];
    Pose {
        seq,
        device_time_us: (t * 1e6) as u64,
        sample_host_monotonic_ns: monotonic_ns(),
        sample_host_utc_ns: magtrack_wire::clock::utc_ns(),
        sample_published_monotonic_ns: monotonic_ns(),
        fit_done_monotonic_ns: 0,
        sample_stream_index: seq,
        skipped: 0,
        r_mm: r,
        r2_mm: [r[0] + d[0], r[1] + d[1], r[2] + d[2]],
        d_mm: d,
        m1_mam2: [2.6, 0.1, 0.2],
        m2_mam2: [0.2, 1.3, 0.1],
        b_geo_ut: [40.0 + s, 10.0, -20.0 + c],
        quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        euler_zxz_mrad: [800.0 + 50.0 * s, 300.0 * c, 100.0 * s],
        sd: [0.01; 15],
        rms_nt: 30.0 + 5.0 * s,
        residual_sigma: 1.2 + 0.2 * s,
        e: 0.01,
        f: f64::NAN,
        gaze: [0.0, 0.0, 1.0],
        torsion_deg: 3.0 * s,
        head_tilt_deg: [1.0, 2.0],
        gaze_vs_field_deg: [10.0, 20.0],
        filtered_r_mm: [f64::NAN; 3],
        filtered_quaternion_wxyz: [f64::NAN; 4],
        filtered_gaze: [f64::NAN; 3],
        filtered_torsion_deg: f64::NAN,
        iterations: 4,
        status: 0,
        mode: 15,
        flags: POSE_GAZE | POSE_PRECISION,
    }
}

fn pose_publisher(names: &Names, stop: &AtomicBool, shared: &Shared, hz: f64, ready: std::sync::mpsc::Sender<()>) {
    let node = ipc::node("fake-poses").unwrap();
    let publisher = ipc::StreamPublisher::new(
        &ipc::poses(&node, &names.poses()).unwrap(),
        &ipc::wake(&node, &names.poses_wake()).unwrap(),
    )
    .unwrap();
    ready.send(()).unwrap();
    let period = Duration::from_secs_f64(1.0 / hz);
    let start = Instant::now();
    let mut next = start;
    let mut seq = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let mut pose = pose_at(seq, start.elapsed().as_secs_f64());
        pose.fit_done_monotonic_ns = monotonic_ns();
        let _ = publisher.send(pose);
        shared.poses_sent.fetch_add(1, Ordering::Relaxed);
        seq += 1;
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else {
            next = now;
        }
    }
    drop(node);
}

fn sample_publisher(names: &Names, stop: &AtomicBool, hz: f64, ready: std::sync::mpsc::Sender<()>) {
    let node = ipc::node("fake-samples").unwrap();
    let publisher = ipc::StreamPublisher::new(
        &ipc::samples(&node, &names.samples()).unwrap(),
        &ipc::wake(&node, &names.samples_wake()).unwrap(),
    )
    .unwrap();
    ready.send(()).unwrap();
    let period = Duration::from_secs_f64(1.0 / hz);
    let start = Instant::now();
    let mut seq = 0u64;
    while !stop.load(Ordering::Relaxed) {
        let t = start.elapsed().as_secs_f64();
        let mut field = [[0.0; 3]; 8];
        for (i, f) in field.iter_mut().enumerate() {
            *f = [40.0 + (t + i as f64).sin(), 10.0, -20.0];
        }
        let now = monotonic_ns();
        let sample = Sample {
            seq,
            device_time_us: (t * 1e6) as u64,
            host_monotonic_ns: now,
            host_utc_ns: utc_ns(),
            published_monotonic_ns: now,
            stream_index: seq,
            field_ut: field,
            raw_counts: [[0; 3]; 8],
            sensor_status: [0; 8],
            config_epoch: 1,
            flags: 1,
            rate_hz: 200,
            range_ut: 500,
            averaging: 1,
            sensor_count: 8,
        };
        let _ = publisher.send(sample);
        seq += 1;
        std::thread::sleep(period);
    }
}

/// The fake tracker's ambient state: `model`, no gradient in use.
fn ambient_state(model: magtrack_wire::control::AmbientChoice) -> magtrack_wire::control::AmbientState {
    magtrack_wire::control::AmbientState {
        model,
        gradient_in_use: false,
        gradient_ut_per_m: None,
        gradient_norm_ut_per_m: None,
    }
}
