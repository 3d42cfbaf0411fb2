//! The real binaries chained — simulator (pty) → acquisition → tracker → gateway → a WebSocket
//! client — in their own
//! namespace: accuracy against the simulator's ground truth, a recording with no lost sample
//! across a tracker kill, and the stream resuming after kill -9 of the tracker and of the
//! acquisition.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use magtrack_acquisition::recording::{Reader, Record};
use magtrack_simulator::{read_truth, truth_frames};
use magtrack_system_tests::{namespace, spawn, stop, wait_for};
use magtrack_wire::control::{AcquisitionRequest, Reply};
use magtrack_wire::payload::POSE_LOCKED;
use magtrack_wire::{Names, Pose, ipc};
use nalgebra::{Quaternion, UnitQuaternion};

fn quaternion(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
}

/// Reads `count` pose messages from the gateway at `url` on a thread of its own.
fn ws_poses(url: &str, count: usize) -> std::thread::JoinHandle<Vec<serde_json::Value>> {
    let url = format!("{}/api/v1/stream/poses?token=e2e-token", url.replacen("http://", "ws://", 1));
    std::thread::spawn(move || {
        use futures_util::StreamExt;
        let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
        runtime.block_on(async {
            let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.expect("WebSocket connects");
            let mut out = Vec::new();
            while out.len() < count {
                match tokio::time::timeout(Duration::from_secs(20), ws.next()).await {
                    Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(text)))) => {
                        out.push(serde_json::from_str::<serde_json::Value>(&text).unwrap())
                    }
                    Ok(Some(Ok(_))) => {}
                    other => panic!("WebSocket ended early: {other:?}"),
                }
            }
            out
        })
    })
}

#[test]
fn simulator_acquisition_tracker_against_ground_truth_and_restarts() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ns = namespace("pipeline");
    let names = Names::new(&ns);
    let (truth, link, calibration) = (d.join("truth.jsonl"), d.join("board"), d.join("factory.json"));
    let s = |p: &std::path::Path| p.display().to_string();
    let mut simulator = spawn(
        "magtrack-simulator",
        &[
            "--scenario",
            "helical",
            "--seed",
            "3",
            "--truth",
            &s(&truth),
            "--link",
            &s(&link),
            "--factory-calibration",
            &s(&calibration),
        ],
        &ns,
        d,
    );
    assert!(
        wait_for(Duration::from_secs(10), || link.exists().then_some(())).is_some(),
        "the simulator's pty link appears"
    );
    let acquisition_args =
        ["--device", &s(&link), "--calibration", &s(&calibration), "--recordings", &s(&d.join("rec"))];
    let mut acquisition = spawn("magtrack-acquisition", &acquisition_args, &ns, d);
    let mut tracker = spawn("magtrack-tracker", &[], &ns, d);
    let (mut gateway, url) = magtrack_system_tests::spawn_reading(
        "magtrack-gateway",
        &["--listen", "127.0.0.1:0", "--recordings", &s(&d.join("rec")), "--token", "e2e-token"],
        &ns,
        d,
        "listening ",
    );
    let ws_poses = ws_poses(&url, 400);

    let node = ipc::node("e2e-pipeline").unwrap();
    let poses = ipc::poses(&node, &names.poses()).unwrap().subscriber_builder().create().unwrap();
    let control = ipc::control(&node, &names.acquisition_control()).unwrap().client_builder().create().unwrap();
    let mut collected: Vec<Pose> = Vec::new();
    let collect = |seconds: f64, collected: &mut Vec<Pose>| {
        let end = Instant::now() + Duration::from_secs_f64(seconds);
        let mut locked = 0;
        while Instant::now() < end {
            while let Some(p) = poses.receive().unwrap() {
                locked += (p.payload().status == POSE_LOCKED) as usize;
                collected.push(*p.payload());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        locked
    };
    // Running: start a recording once the stream flows.
    assert!(collect(3.0, &mut collected) > 100, "poses flow");
    let reply = ipc::call(
        &node,
        &control,
        &AcquisitionRequest::RecordingStart { name: Some("e2e.rec".into()) },
        Duration::from_secs(3),
    )
    .unwrap();
    assert!(matches!(reply, Reply::Done { .. }), "{reply:?}");
    assert!(collect(4.0, &mut collected) > 600, "poses flow while recording");

    // kill -9 of the tracker: the recording goes on; the stream resumes after its restart.
    tracker.kill().unwrap();
    tracker.wait().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    tracker = spawn("magtrack-tracker", &[], &ns, d);
    assert!(collect(3.0, &mut collected) > 300, "poses resume after the tracker's restart");
    let reply = ipc::call(&node, &control, &AcquisitionRequest::RecordingStop, Duration::from_secs(3)).unwrap();
    assert!(matches!(reply, Reply::Done { .. }), "{reply:?}");

    // kill -9 of the acquisition: the stream resumes after its restart.
    acquisition.kill().unwrap();
    acquisition.wait().unwrap();
    acquisition = spawn("magtrack-acquisition", &acquisition_args, &ns, d);
    assert!(collect(4.0, &mut collected) > 200, "poses resume after the acquisition's restart");

    let ws_poses = ws_poses.join().unwrap();
    for child in [&mut gateway, &mut tracker, &mut acquisition, &mut simulator] {
        assert!(stop(child), "a service did not stop on SIGTERM");
    }

    // The recording: every frame in order, no gap, across the tracker's kill.
    let mut reader = Reader::open(&d.join("rec").join("e2e.rec")).unwrap();
    let seqs: Vec<u64> = reader
        .by_ref()
        .filter_map(|r| match r {
            Record::Data { frame, .. } => Some(frame.sequence as u64),
            _ => None,
        })
        .collect();
    assert!(seqs.len() > 1000, "{} frames recorded", seqs.len());
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "the recording has no gap and no duplicate");

    // Accuracy of the 9-parameter poses against the truth of the same samples.
    let (_, lines) = read_truth(&truth).unwrap();
    let truth: HashMap<u64, _> = truth_frames(&lines).into_iter().map(|f| (f.seq, f.pose.clone())).collect();
    let (mut position_mm, mut angle_deg) = (Vec::new(), Vec::new());
    for p in collected.iter().filter(|p| p.status == POSE_LOCKED && p.mode == 9) {
        let t = &truth[&p.seq];
        let dr = (0..3).map(|i| (p.r_mm[i] - t.r_mm[i]).powi(2)).sum::<f64>().sqrt();
        position_mm.push(dr);
        angle_deg.push(quaternion(p.quaternion_wxyz).angle_to(&quaternion(t.quaternion_wxyz)).to_degrees());
    }
    assert!(position_mm.len() > 1000, "{} 9-parameter poses", position_mm.len());
    position_mm.sort_by(f64::total_cmp);
    angle_deg.sort_by(f64::total_cmp);
    let (p50, a50) = (position_mm[position_mm.len() / 2], angle_deg[angle_deg.len() / 2]);
    eprintln!(
        "pipeline: {} poses, position error median {p50:.4} mm, orientation error median {a50:.4}°",
        position_mm.len()
    );
    assert!(p50 < 0.05, "median position error {p50} mm");
    assert!(a50 < 0.2, "median orientation error {a50}°");

    // The same poses through the gateway's WebSocket, a browser's view of the system.
    let mut ws_errors = Vec::new();
    for p in ws_poses.iter().filter(|p| p["status"] == 0) {
        let t = &truth[&p["seq"].as_u64().unwrap()];
        let r: Vec<f64> = p["r_mm"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
        ws_errors.push((0..3).map(|i| (r[i] - t.r_mm[i]).powi(2)).sum::<f64>().sqrt());
    }
    assert!(ws_errors.len() > 300, "{} locked poses over the WebSocket", ws_errors.len());
    ws_errors.sort_by(f64::total_cmp);
    let ws50 = ws_errors[ws_errors.len() / 2];
    eprintln!("pipeline: WebSocket, {} poses, position error median {ws50:.4} mm", ws_errors.len());
    assert!(ws50 < 0.05, "median position error over the WebSocket {ws50} mm");

    // The recording, offline: export → track, and analyze straight from it.
    let rec = d.join("rec").join("e2e.rec");
    let csv = d.join("samples.csv");
    let magtrack = |args: &[&str]| {
        let out = std::process::Command::new(magtrack_system_tests::binary("magtrack"))
            .args(args)
            .current_dir(d)
            .output()
            .unwrap();
        assert!(out.status.success(), "magtrack {args:?}: {}", String::from_utf8_lossy(&out.stderr));
        out
    };
    magtrack(&["export", &s(&rec), "--csv", &s(&csv)]);
    let exported = std::fs::read_to_string(&csv).unwrap();
    assert_eq!(exported.lines().count(), seqs.len() + 1, "one CSV row per recorded frame");
    magtrack(&["track", "--input", &s(&csv), "--output", &s(&d.join("poses.csv")), "--mode", "auto"]);
    let poses_csv = std::fs::read_to_string(d.join("poses.csv")).unwrap();
    let status_column = poses_csv.lines().next().unwrap().split(',').position(|c| c == "status").unwrap();
    let locked = poses_csv.lines().skip(1).filter(|l| l.split(',').nth(status_column) == Some("0")).count();
    assert_eq!(locked, seqs.len(), "every exported sample tracks in lock offline");
    magtrack(&["analyze", &s(&rec), "--out", &s(&d.join("report"))]);
    assert!(d.join("report").join("index.html").exists());
}
