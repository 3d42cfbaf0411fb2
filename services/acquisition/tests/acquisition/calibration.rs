//! Calibration on the simulator's calibration scenario (the array tumbling in a uniform
//! 48 µT field, no magnet, seeded imperfections): after calibration_finish the spread of |B|
//! is within 2σ of the noise and every sensor's field matches the truth within 3σ rms —
//! in sensor 0's frame: with a uniform field only, the array's absolute orientation and the
//! field's true magnitude are unobservable, so the truth is mapped onto the calibrated
//! sensor 0 by one global rotation and one global scale (fitted, reported) before comparing.
//! The same session recorded and fitted offline (`calibrate_recording`) agrees.

use crate::common;

use std::collections::HashMap;
use std::time::{Duration, Instant};

use common::*;
use magtrack_physics::Vec3;
use magtrack_physics::calibration::procrustes;
use magtrack_wire::control::AcquisitionRequest;
use magtrack_wire::payload::SAMPLE_CALIBRATED;

#[test]
fn calibration_session_makes_the_array_agree_with_the_truth() {
    let ns = namespace("calibration");
    let dir = tempdir();
    let truth = dir.path().join("truth.jsonl");
    let sim = simulator("calibration", 10.0, 21, Some(&truth), None, |_| {});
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
    done(ipc.call(&AcquisitionRequest::RecordingStart { name: Some("cal.mtrec".into()) }));
    done(ipc.call(&AcquisitionRequest::CalibrationStart));
    assert!(ipc.wait_status(Duration::from_secs(2), |s| s.calibrating).is_some());
    std::thread::sleep(Duration::from_secs(9)); // 90 s of device time, 18,000 samples
    let doc = done(ipc.call(&AcquisitionRequest::CalibrationFinish));
    let recorded = done(ipc.call(&AcquisitionRequest::RecordingStop));
    let q = &doc["quality"];
    eprintln!("calibration: quality {q}");
    assert_eq!(doc["format"], "magtrack-calibration");
    assert_eq!(doc["version"], 1);
    // After: calibrated samples with the new epoch.
    let mut samples = Vec::new();
    let start = Instant::now();
    let mut epoch = None;
    while samples.len() < 6_000 && start.elapsed() < Duration::from_secs(20) {
        let mut got = Vec::new();
        ipc.drain(&mut got);
        for s in got {
            if s.flags & SAMPLE_CALIBRATED != 0 {
                let e = *epoch.get_or_insert(s.config_epoch);
                if s.config_epoch == e {
                    samples.push(s);
                }
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    assert!(samples.len() >= 6_000);
    std::thread::sleep(Duration::from_millis(300));
    let (header, lines) = magtrack_simulator::read_truth(&truth).unwrap();
    let sigma = header.noise_ut;
    let frames = magtrack_simulator::truth_frames(&lines);
    let by_seq: HashMap<u64, &magtrack_simulator::TruthFrame> = frames.iter().map(|f| (f.seq, *f)).collect();
    let v = |a: [f64; 3]| Vec3::new(a[0], a[1], a[2]);
    let pairs: Vec<(&magtrack_wire::Sample, &magtrack_simulator::TruthFrame)> =
        samples.iter().map(|s| (s, *by_seq.get(&s.seq).expect("truth of every sample"))).collect();
    // |B| spread per sensor.
    let mut worst_spread: f64 = 0.0;
    for k in 0..8 {
        let mags: Vec<f64> = pairs.iter().map(|(s, _)| v(s.field_ut[k]).norm()).collect();
        let m = mags.iter().sum::<f64>() / mags.len() as f64;
        let sd = (mags.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (mags.len() - 1) as f64).sqrt();
        worst_spread = worst_spread.max(sd);
    }
    // One global rotation and scale from the truth to the calibrated sensor 0.
    let truth0: Vec<Vec3> = pairs.iter().map(|(_, t)| v(t.field_ut[0])).collect();
    let cal0: Vec<Vec3> = pairs.iter().map(|(s, _)| v(s.field_ut[0])).collect();
    let rot = procrustes(&truth0, &cal0);
    let scale = cal0.iter().zip(&truth0).map(|(c, t)| c.dot(&(rot * t))).sum::<f64>()
        / truth0.iter().map(|t| t.norm_squared()).sum::<f64>();
    let mut worst_err: f64 = 0.0;
    for k in 0..8 {
        let e2 = pairs
            .iter()
            .map(|(s, t)| (v(s.field_ut[k]) - scale * (rot * v(t.field_ut[k]))).norm_squared() / 3.0)
            .sum::<f64>()
            / pairs.len() as f64;
        worst_err = worst_err.max(e2.sqrt());
    }
    let angle_deg = ((rot.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
    eprintln!(
        "calibration: {} samples after; worst |B| std {worst_spread:.4} µT (2σ = {:.3}); worst per-axis rms error vs truth {worst_err:.4} µT (3σ = {:.3}); global rotation {angle_deg:.2}°, scale {scale:.5}",
        pairs.len(),
        2.0 * sigma,
        3.0 * sigma
    );
    assert!(worst_spread <= 2.0 * sigma, "|B| spread {worst_spread}");
    assert!(worst_err <= 3.0 * sigma, "field error {worst_err}");
    // Offline, from the recording of the same session.
    let offline = magtrack_acquisition::calibrate_recording(&dir.path().join("cal.mtrec")).unwrap();
    let oq = offline.quality.as_ref().unwrap();
    eprintln!("calibration: offline from {} frames: {oq:?}", recorded["frames"]);
    assert!(oq.rms_after_ut <= 2.0 * sigma);
    let online_rms = q["rms_after_ut"].as_f64().unwrap();
    assert!((oq.rms_after_ut - online_rms).abs() < sigma);
    drop(sim);
}
