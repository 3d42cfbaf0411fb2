//! The real binaries chained — simulator (pty) → acquisition → tracker — in their own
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
use magtrack_wire::{Names, Pose, services};
use nalgebra::{Quaternion, UnitQuaternion};

fn quaternion(q: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]))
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

    let node = services::node("e2e-pipeline").unwrap();
    let poses = services::poses(&node, &names.poses()).unwrap().subscriber_builder().create().unwrap();
    let control = services::control(&node, &names.acquisition_control()).unwrap().client_builder().create().unwrap();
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
    let reply = services::call(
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
    let reply = services::call(&node, &control, &AcquisitionRequest::RecordingStop, Duration::from_secs(3)).unwrap();
    assert!(matches!(reply, Reply::Done { .. }), "{reply:?}");

    // kill -9 of the acquisition: the stream resumes after its restart.
    acquisition.kill().unwrap();
    acquisition.wait().unwrap();
    acquisition = spawn("magtrack-acquisition", &acquisition_args, &ns, d);
    assert!(collect(4.0, &mut collected) > 200, "poses resume after the acquisition's restart");

    for child in [&mut tracker, &mut acquisition, &mut simulator] {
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
}
