//! Self-calibration through the acquisition's control, end to end: a session of the simulator's
//! `refine` board recorded, refined on the job thread while the stream goes on, its document
//! written next to the recording and installed (the calibration in effect becomes the board
//! calibration and the refinement composed); a cancelled job, a job that fails, an unknown
//! recording, a second start while one runs, bad documents. And the header of a recording holds
//! the configured (`--geometry`) array.

use crate::common;

use std::time::{Duration, Instant};

use common::*;
use magtrack_physics::{Mat3, Vec3};
use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::control::{AcquisitionRequest, ControlError, ErrorKind, RefineJob, RefineJobState, Reply};
use serde_json::{Value, json};

fn error(reply: Reply) -> ControlError {
    match reply {
        Reply::Error(e) => e,
        Reply::Done { value } => panic!("done: {value}"),
    }
}

fn start(recording: &str) -> AcquisitionRequest {
    AcquisitionRequest::RefineStart { recording: recording.into(), fixed_positions: false }
}

fn job(value: Value) -> RefineJob {
    serde_json::from_value(value).unwrap()
}

/// Polls the job until it is no longer running (at most `timeout`): the job and the stages seen.
fn wait_ended(ipc: &Ipc, timeout: Duration) -> (RefineJob, Vec<String>) {
    let deadline = Instant::now() + timeout;
    let mut stages = Vec::new();
    loop {
        let j = job(done(ipc.call(&AcquisitionRequest::RefineStatus)));
        if let Some(p) = &j.progress
            && stages.last() != Some(&p.stage)
        {
            stages.push(p.stage.clone());
        }
        if j.state != RefineJobState::Running {
            return (j, stages);
        }
        assert!(Instant::now() < deadline, "still running after {timeout:?}: {j:?}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn matrix(v: &Value) -> Mat3 {
    let r: [[f64; 3]; 3] = serde_json::from_value(v.clone()).unwrap();
    Mat3::from_fn(|i, j| r[i][j])
}

#[test]
fn a_recording_is_refined_in_the_background_and_installed() {
    let ns = namespace("refine");
    let dir = tempdir();
    let truth = dir.path().join("truth.jsonl");
    let sim = simulator("refine", 10.0, 5, Some(&truth), None, |s| s.sensors.board_seed = Some(21));
    let ipc = Ipc::new(&ns);
    let _acq = Acquisition::spawn(&ns, &["--device", &path_str(sim.device()), "--recordings", &path_str(dir.path())]);
    ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    // The board's factory calibration, as a precalibrated board has it: the refinement corrects
    // what it leaves.
    let board = true_calibration(&truth);
    done(ipc.call(&AcquisitionRequest::CalibrationLoad { calibration: board.clone(), force: false }));

    // Nothing to refine yet, and names that are not a recording of the folder.
    let e = error(ipc.call(&start("missing.mtrec")));
    assert_eq!(e.kind, ErrorKind::NotFound);
    assert!(e.detail.contains("missing.mtrec") && e.detail.contains("recordings folder"), "{}", e.detail);
    let e = error(ipc.call(&start("../truth.jsonl")));
    assert_eq!((e.kind, e.field.as_deref()), (ErrorKind::InvalidValue, Some("recording")));
    assert!(e.detail.contains("no directories"), "{}", e.detail);
    let e = error(ipc.call(&AcquisitionRequest::RefineInstall { refinement: None }));
    assert_eq!(e.kind, ErrorKind::Conflict);
    assert!(e.detail.contains("no finished refinement"), "{}", e.detail);
    let e = error(ipc.call(&AcquisitionRequest::RefineCancel));
    assert_eq!(e.kind, ErrorKind::Conflict);
    assert_eq!(job(done(ipc.call(&AcquisitionRequest::RefineStatus))).state, RefineJobState::Idle);

    // A short recording: the job fails, saying why.
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("short.mtrec".into()) }));
    let e = error(ipc.call(&start("short.mtrec")));
    assert_eq!(e.kind, ErrorKind::Conflict, "a recording being written is not refined");
    assert!(e.detail.contains("being recorded"), "{}", e.detail);
    std::thread::sleep(Duration::from_millis(150));
    done(ipc.call(&AcquisitionRequest::RecordingStop));
    done(ipc.call(&start("short.mtrec")));
    let (failed, _) = wait_ended(&ipc, Duration::from_secs(30));
    assert_eq!(failed.state, RefineJobState::Failed, "{failed:?}");
    let why = failed.error.unwrap();
    assert!(why.contains("at least 1000"), "{why}");

    // A recording during which the calibration changed: its samples have no one board
    // calibration to compose a refinement with.
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("mixed.mtrec".into()) }));
    std::thread::sleep(Duration::from_millis(100));
    done(ipc.call(&AcquisitionRequest::CalibrationClear));
    std::thread::sleep(Duration::from_millis(100));
    done(ipc.call(&AcquisitionRequest::CalibrationLoad { calibration: board.clone(), force: false }));
    done(ipc.call(&AcquisitionRequest::RecordingStop));
    done(ipc.call(&start("mixed.mtrec")));
    let (failed, _) = wait_ended(&ipc, Duration::from_secs(30));
    assert_eq!(failed.state, RefineJobState::Failed, "{failed:?}");
    let why = failed.error.unwrap();
    assert!(why.contains("the calibration changed during mixed.mtrec"), "{why}");

    // ≈ 40 s of device time: 8,000 samples of the helical motion.
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("session.mtrec".into()) }));
    std::thread::sleep(Duration::from_secs(4));
    let recorded = done(ipc.call(&AcquisitionRequest::RecordingStop));
    eprintln!("refine: recorded {recorded}");

    // The samples published (status) now, newer than this instant.
    let published = |after_ns: u64| {
        ipc.wait_status(Duration::from_secs(3), |s| s.time_monotonic_ns > after_ns).unwrap().samples_published
    };
    let before = published(monotonic_ns());
    let started = Instant::now();
    let running = job(done(ipc.call(&start("session.mtrec"))));
    assert_eq!(running.state, RefineJobState::Running);
    assert_eq!(running.recording.as_deref(), Some("session.mtrec"));
    assert!(running.started_utc.is_some());
    let e = error(ipc.call(&start("short.mtrec")));
    assert_eq!(e.kind, ErrorKind::Conflict, "one job at a time");
    assert!(e.detail.contains("session.mtrec is running"), "{}", e.detail);
    let (finished, stages) = wait_ended(&ipc, Duration::from_secs(120));
    let wall_s = started.elapsed().as_secs_f64();
    let streamed = published(monotonic_ns()) - before;
    eprintln!("refine: {:?} in {wall_s:.1} s (elapsed_s {:.1}); stages {stages:?}", finished.state, finished.elapsed_s);
    assert_eq!(finished.state, RefineJobState::Done, "{:?}", finished.error);
    assert!(stages.contains(&"tracking".to_owned()) && stages.contains(&"iteration".to_owned()), "{stages:?}");
    // The main loop streamed on at the board's rate (×10) while the job ran.
    assert!(streamed as f64 > 1000.0 * wall_s, "{streamed} samples in {wall_s:.1} s");
    let doc = finished.refinement.clone().unwrap();
    let q = &doc["quality"];
    eprintln!("refine: quality {q}");
    assert_eq!(doc["format"], "magtrack-calibration-refinement");
    assert_eq!(doc["inputs"], json!(["session.mtrec"]));
    assert_eq!(doc["board_calibration"]["created_utc"], board["created_utc"]);
    assert!(q["samples"].as_u64().unwrap() > 7000, "{q}");
    assert!(q["rms_after_ut"].as_f64().unwrap() < 0.5 * q["rms_before_ut"].as_f64().unwrap(), "{q}");
    let file = finished.file.clone().unwrap();
    assert_eq!(file, path_str(&dir.path().join("session.mtrec.refinement.json")));
    let written: Value = serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(written, doc);
    assert!(!dir.path().join(".session.mtrec.refinement.json.partial").exists());

    // Bad documents change nothing.
    let mut other_array = doc.clone();
    other_array["sensors_mm"][0][0] = json!(1.0);
    for (bad, says) in
        [(other_array, "another array"), (json!({"format": "x"}), "expected a magtrack-calibration-refinement")]
    {
        let e = error(ipc.call(&AcquisitionRequest::RefineInstall { refinement: Some(bad) }));
        assert_eq!((e.kind, e.field.as_deref()), (ErrorKind::InvalidValue, Some("refinement")));
        assert!(e.detail.contains(says), "{}", e.detail);
    }
    assert_eq!(done(ipc.call(&AcquisitionRequest::CalibrationGet))["created_utc"], board["created_utc"]);

    // Installed: the finished job's document, composed with the board calibration it was made on.
    let installed = done(ipc.call(&AcquisitionRequest::RefineInstall { refinement: None }));
    let calibration = &installed["calibration"];
    assert_eq!(calibration["format"], "magtrack-calibration");
    assert_eq!(done(ipc.call(&AcquisitionRequest::CalibrationGet)), *calibration);
    // The structure refined with the corrections, for the tracker.
    assert_eq!(installed["structure"]["format"], "magtrack-structure");
    assert_eq!(installed["structure"]["method"], "refined");
    for (field, (i, j)) in [("r11_mam2", (0, 0)), ("r12_mm", (0, 1)), ("r23_mam2", (1, 2)), ("r33_mam2", (2, 2))] {
        assert_eq!(installed["structure"][field], doc["structure"][i][j], "{field}");
    }
    let offsets: Vec<[f64; 3]> = serde_json::from_value(installed["position_offsets_mm"].clone()).unwrap();
    assert_eq!(offsets.len(), 8);
    for k in 0..8 {
        let refined = &doc["sensors"][k];
        let b = &board["sensors"][k];
        let (mr, mb) = (matrix(&refined["matrix"]), matrix(&b["matrix"]));
        let composed = matrix(&calibration["sensors"][k]["matrix"]);
        assert!((composed - mr * mb).amax() < 1e-12, "sensor {k}: {composed} vs {}", mr * mb);
        let o: [f64; 3] = serde_json::from_value(calibration["sensors"][k]["offset_ut"].clone()).unwrap();
        let ob: [f64; 3] = serde_json::from_value(b["offset_ut"].clone()).unwrap();
        let or: [f64; 3] = serde_json::from_value(refined["offset_ut"].clone()).unwrap();
        let expected = Vec3::from(ob) + mb.try_inverse().unwrap() * Vec3::from(or);
        assert!((Vec3::from(o) - expected).amax() < 1e-12, "sensor {k} offset");
        let position: [f64; 3] = serde_json::from_value(refined["position_mm"].clone()).unwrap();
        assert_eq!(offsets[k], position);
    }
    // The status shows it as any calibration loaded; the stream is calibrated with it.
    let created = doc["created_utc"].clone();
    let status = ipc
        .wait_status(Duration::from_secs(3), |s| s.calibration.as_ref().is_some_and(|c| c["created_utc"] == created));
    assert!(status.is_some(), "the status shows the refined calibration");

    // A job cancelled while it runs.
    done(ipc.call(&start("session.mtrec")));
    std::thread::sleep(Duration::from_millis(300));
    let cancelling = job(done(ipc.call(&AcquisitionRequest::RefineCancel)));
    assert_eq!(cancelling.state, RefineJobState::Running, "it ends at its next progress report");
    let (cancelled, _) = wait_ended(&ipc, Duration::from_secs(30));
    assert_eq!(cancelled.state, RefineJobState::Cancelled, "{cancelled:?}");
    assert!(cancelled.refinement.is_none() && cancelled.error.is_none());
    assert!(cancelled.elapsed_s < finished.elapsed_s, "{} vs {}", cancelled.elapsed_s, finished.elapsed_s);
    let e = error(ipc.call(&AcquisitionRequest::RefineInstall { refinement: None }));
    assert_eq!(e.kind, ErrorKind::Conflict, "the cancelled job left nothing to install");
    // A document given by the client installs (here the file the first job wrote).
    let again = done(ipc.call(&AcquisitionRequest::RefineInstall { refinement: Some(written) }));
    assert_eq!(again["calibration"], *calibration);
    drop(sim);
}

/// A session the uniform model cannot explain — the `refine` board's helical motion through the
/// `eye-room` preset's room, recorded while its steel chair stands 0.25 m from the array — fails
/// the job, naming the residual and the likely causes, and writes no document.
#[test]
fn a_session_the_room_leaves_unexplained_fails_the_job_and_writes_nothing() {
    let ns = namespace("refine-room");
    let dir = tempdir();
    let truth = dir.path().join("truth.jsonl");
    let sim = simulator("refine", 10.0, 6, Some(&truth), None, |s| {
        s.sensors.board_seed = Some(21);
        let mut room = magtrack_simulator::Scenario::preset("eye-room").unwrap().room.unwrap();
        // The chair a little nearer than the preset's 0.35 m (0.25 m): the job's window is
        // shorter than the CLI test's, and a short window lets the offsets absorb more of it.
        for w in &mut room.objects[0].path {
            if w.at_mm[1] < 1000.0 {
                w.at_mm = [0.0, 240.0, -80.0];
            }
        }
        s.room = Some(room);
    });
    let started = Instant::now();
    let ipc = Ipc::new(&ns);
    let _acq = Acquisition::spawn(&ns, &["--device", &path_str(sim.device()), "--recordings", &path_str(dir.path())]);
    ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    // The board's factory calibration, as in the session above: the room is all that is left.
    done(ipc.call(&AcquisitionRequest::CalibrationLoad { calibration: true_calibration(&truth), force: false }));
    // The chair is at 0.35 m from 20 s to 40 s of device time (×10: 2 s to 4 s from the start).
    std::thread::sleep(Duration::from_millis(2200).saturating_sub(started.elapsed()));
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("room.mtrec".into()) }));
    std::thread::sleep(Duration::from_millis(1600));
    done(ipc.call(&AcquisitionRequest::RecordingStop));
    done(ipc.call(&start("room.mtrec")));
    let (failed, _) = wait_ended(&ipc, Duration::from_secs(120));
    assert_eq!(failed.state, RefineJobState::Failed, "{failed:?}");
    let why = failed.error.unwrap();
    eprintln!("refine, in the room: {why}");
    assert!(why.contains("does not explain the data") && why.contains("σ of residual is left"), "{why}");
    assert!(why.contains("iron") && why.contains("--force"), "{why}");
    assert!(failed.refinement.is_none() && failed.file.is_none(), "nothing is offered to install");
    assert!(!dir.path().join("room.mtrec.refinement.json").exists(), "nothing is written");
    let e = error(ipc.call(&AcquisitionRequest::RefineInstall { refinement: None }));
    assert_eq!(e.kind, ErrorKind::Conflict, "the failed job left nothing to install");
    drop(sim);
}

#[test]
fn recordings_hold_the_configured_array() {
    let ns = namespace("refine-geometry");
    let dir = tempdir();
    let toml = magtrack_physics::config::DEFAULTS_TOML.replace("[0.0, 0.0, 10.0]", "[0.5, 0.0, 10.0]");
    let geometry = dir.path().join("array.toml");
    std::fs::write(&geometry, &toml).unwrap();
    let configured = magtrack_physics::Config::from_toml(&toml).unwrap().array.sensors_mm;
    assert_ne!(configured, magtrack_physics::Config::defaults().array.sensors_mm);
    let sim = simulator("static", 1.0, 6, None, None, |_| {});
    let ipc = Ipc::new(&ns);
    let _acq = Acquisition::spawn(
        &ns,
        &[
            "--device",
            &path_str(sim.device()),
            "--recordings",
            &path_str(dir.path()),
            "--geometry",
            &path_str(&geometry),
        ],
    );
    ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("array.mtrec".into()) }));
    std::thread::sleep(Duration::from_millis(200));
    done(ipc.call(&AcquisitionRequest::RecordingStop));
    let header = magtrack_acquisition::recording::Reader::open(&dir.path().join("array.mtrec")).unwrap().header;
    let recorded: Vec<[f64; 3]> = serde_json::from_value(header.geometry["sensors_mm"].clone()).unwrap();
    assert_eq!(recorded, configured);
    drop(sim);
}
