//! Bad control values get error replies naming the field and the allowed values, and leave
//! the device as it was (read back with CONFIG_GET through get_config); good ones reconfigure
//! a streaming board (STOP, CONFIG_SET, START). No device → not_connected.

use crate::common;

use std::time::Duration;

use common::*;
use magtrack_wire::control::{AcquisitionConfig, AcquisitionRequest, ErrorKind, Reply};

fn set(rate: Option<u32>, range: Option<u32>, filter: Option<u32>) -> AcquisitionRequest {
    AcquisitionRequest::SetConfig { rate_hz: rate, range_ut: range, filter }
}

#[test]
fn bad_values_are_refused_and_change_nothing() {
    let ns = namespace("control");
    let dir = tempdir();
    let sim = simulator("static", 1.0, 9, None, None, |_| {});
    let ipc = Ipc::new(&ns);
    let _acq = Acquisition::spawn(
        &ns,
        &[
            "--device",
            &path_str(sim.device()),
            "--rate",
            "200",
            "--range",
            "200",
            "--recordings",
            &path_str(dir.path()),
        ],
    );
    ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    let before: AcquisitionConfig = serde_json::from_value(done(ipc.call(&AcquisitionRequest::GetConfig))).unwrap();
    assert_eq!(before, AcquisitionConfig { rate_hz: 200, range_ut: 200, filter: 1, streaming: true });
    for (req, field, allowed) in [
        (set(Some(0), None, None), "rate_hz", "allowed 1–200 Sa/s"),
        (set(Some(500), None, None), "rate_hz", "allowed 1–200 Sa/s"),
        (set(None, Some(300), None), "range_ut", "allowed 200 or 500"),
        (set(None, None, Some(3)), "filter", "allowed 1, 2, 4, 8, 16"),
        (set(Some(100), None, Some(3)), "filter", "allowed 1, 2, 4, 8, 16"),
    ] {
        match ipc.call(&req) {
            Reply::Error(e) => {
                assert_eq!(e.kind, ErrorKind::InvalidValue);
                assert_eq!(e.field.as_deref(), Some(field));
                assert!(e.detail.contains(allowed), "{}", e.detail);
            }
            other => panic!("{req:?} accepted: {other:?}"),
        }
        let now: AcquisitionConfig = serde_json::from_value(done(ipc.call(&AcquisitionRequest::GetConfig))).unwrap();
        assert_eq!(now, before, "device changed by a refused {req:?}");
    }
    // A good change while streaming.
    let after: AcquisitionConfig = serde_json::from_value(done(ipc.call(&set(Some(50), Some(500), Some(4))))).unwrap();
    assert_eq!(after, AcquisitionConfig { rate_hz: 50, range_ut: 500, filter: 4, streaming: true });
    let read: AcquisitionConfig = serde_json::from_value(done(ipc.call(&AcquisitionRequest::GetConfig))).unwrap();
    assert_eq!(read, after);
    let status = ipc.wait_status(Duration::from_secs(4), |s| {
        s.config.rate_hz == 50 && s.measured_rate_hz > 40.0 && s.measured_rate_hz < 60.0
    });
    assert!(status.is_some(), "streams at the new rate");
    let mut samples = Vec::new();
    std::thread::sleep(Duration::from_millis(100));
    ipc.drain(&mut samples);
    assert!(samples.iter().any(|s| s.rate_hz == 50 && s.averaging == 4 && s.range_ut == 500));
    // Recording names.
    match ipc.call(&AcquisitionRequest::RecordingStart { name: Some("../evil".into()) }) {
        Reply::Error(e) => assert_eq!(e.kind, ErrorKind::InvalidValue),
        other => panic!("{other:?}"),
    }
    // Calibration refused with too few samples.
    done(ipc.call(&AcquisitionRequest::CalibrationStart));
    match ipc.call(&AcquisitionRequest::CalibrationFinish) {
        Reply::Error(e) => {
            assert_eq!(e.kind, ErrorKind::Conflict);
            assert!(e.detail.contains("samples"), "{}", e.detail);
        }
        other => panic!("{other:?}"),
    }
    // Enough samples of a static array: too few orientations, which is the session's state
    // (turn the array some more), not a bad request — 409 as for too few samples.
    let deadline = std::time::Instant::now() + Duration::from_secs(15);
    let e = loop {
        std::thread::sleep(Duration::from_millis(500));
        match ipc.call(&AcquisitionRequest::CalibrationFinish) {
            Reply::Error(e) if e.detail.contains("samples collected") && std::time::Instant::now() < deadline => {}
            Reply::Error(e) => break e,
            other => panic!("{other:?}"),
        }
    };
    assert_eq!(e.kind, ErrorKind::Conflict, "{e:?}");
    assert!(e.detail.contains("the session continues"), "{}", e.detail);
    // The session shows its progress, and is cancelled without touching the calibration in
    // effect (issue 15 item 3: DELETE /calibration, the only way out before, removed that).
    let collecting = ipc.wait_status(Duration::from_secs(4), |s| s.calibrating && s.calibration_samples > 100);
    let collecting = collecting.expect("the status shows the session's samples");
    // ...and its progress against what the finish needs (the page's wizard reads it).
    let progress = collecting.calibration_session.expect("a session's progress");
    assert!(progress.samples > 100 && progress.coverage > 0.0 && progress.coverage <= 1.0, "{progress:?}");
    assert!(progress.min_samples > 0 && progress.min_coverage > 0.0 && progress.coverage_bins > 0, "{progress:?}");
    let in_effect = |ipc: &Ipc| match ipc.call(&AcquisitionRequest::CalibrationGet) {
        Reply::Done { value } => value,
        other => panic!("{other:?}"),
    };
    let before = in_effect(&ipc);
    match ipc.call(&AcquisitionRequest::CalibrationCancel) {
        Reply::Done { value } => assert_eq!(value, serde_json::json!({"calibrating": false, "cancelled": true})),
        other => panic!("{other:?}"),
    }
    assert!(
        ipc.wait_status(Duration::from_secs(4), |s| !s.calibrating
            && s.calibration_samples == 0
            && s.calibration_session.is_none())
            .is_some()
    );
    assert_eq!(in_effect(&ipc), before, "the calibration in effect stays");
    match ipc.call(&AcquisitionRequest::CalibrationCancel) {
        Reply::Done { value } => assert_eq!(value["cancelled"], false, "nothing to cancel now"),
        other => panic!("{other:?}"),
    }
    drop(sim);
}

#[test]
fn no_device_is_not_connected() {
    let ns = namespace("control-nodev");
    let dir = tempdir();
    let ipc = Ipc::new(&ns);
    let _acq = Acquisition::spawn(&ns, &["--device", "/nonexistent/board", "--recordings", &path_str(dir.path())]);
    ipc.wait_status(Duration::from_secs(10), |s| !s.connected).expect("status");
    match ipc.call(&set(Some(100), None, None)) {
        Reply::Error(e) => assert_eq!(e.kind, ErrorKind::NotConnected),
        other => panic!("{other:?}"),
    }
    match ipc.call(&set(Some(0), None, None)) {
        Reply::Error(e) => assert_eq!(e.kind, ErrorKind::InvalidValue, "validated first"),
        other => panic!("{other:?}"),
    }
    match ipc.call(&AcquisitionRequest::GetConfig) {
        Reply::Error(e) => assert_eq!(e.kind, ErrorKind::NotConnected),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_calibration_put_before_any_board_connects_becomes_the_first_boards_own() {
    let ns = namespace("unclaimed");
    let dir = tempdir();
    let link = dir.path().join("board");
    let state = dir.path().join("state");
    let ipc = Ipc::new(&ns);
    let _acq = Acquisition::spawn(
        &ns,
        &["--device", &path_str(&link), "--recordings", &path_str(dir.path()), "--state", &path_str(&state)],
    );
    ipc.wait_status(Duration::from_secs(10), |s| !s.connected).expect("running, no board yet");
    let sensors: Vec<_> = (0..8)
        .map(|i| serde_json::json!({"index": i, "offset_ut": [0.5, 0.0, 0.0], "matrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}))
        .collect();
    let doc = serde_json::json!({"format": "magtrack-calibration", "version": 1, "created_utc": "by hand", "sensors": sensors});
    let put = done(ipc.call(&AcquisitionRequest::CalibrationLoad { calibration: doc, force: false }));
    assert_eq!(put["board_serial"], serde_json::Value::Null, "no board to name yet");

    let _sim = simulator("static", 1.0, 21, None, Some(&link), |_| {});
    let status = ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    let serial = status.device_info.as_ref().unwrap()["serial_number"].as_str().unwrap().to_owned();
    let now = done(ipc.call(&AcquisitionRequest::CalibrationGet));
    assert_eq!(now["board_serial"], serial.as_str(), "the board that connected took it: {now}");
    assert_eq!(now["sensors"][3]["offset_ut"][0], 0.5);
    let status = ipc.wait_status(Duration::from_secs(5), |s| s.config_epoch > 0 && s.connected).unwrap();
    assert_eq!(status.calibration_warning, None);
    let saved = std::fs::read_to_string(state.join("state.json")).unwrap();
    assert!(saved.contains(&format!("\"calibration.{serial}\"")), "{saved}");
}
