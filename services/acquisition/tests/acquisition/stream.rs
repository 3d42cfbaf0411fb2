//! Simulator pty → acquisition → a subscriber: 10,000 samples at 200 Sa/s (simulator at 10×
//! real time), no gaps, and with the simulator's true calibration loaded the published
//! field matches the truth within the noise.

use crate::common;

use std::time::{Duration, Instant};

use common::*;
use magtrack_wire::control::AcquisitionRequest;
use magtrack_wire::payload::SAMPLE_CALIBRATED;

#[test]
fn ten_thousand_samples_without_gaps_and_calibrated_right() {
    let ns = namespace("stream");
    let dir = tempdir();
    let truth = dir.path().join("truth.jsonl");
    let sim = simulator("static", 10.0, 11, Some(&truth), None, |_| {});
    let ipc = Ipc::new(&ns);
    let device = path_str(sim.device());
    let _acq = Acquisition::spawn(
        &ns,
        &["--device", &device, "--rate", "200", "--range", "200", "--recordings", &path_str(dir.path())],
    );
    let status = ipc.wait_status(Duration::from_secs(10), |s| s.connected).expect("connected");
    assert_eq!(status.config.rate_hz, 200);
    let loaded =
        done(ipc.call(&AcquisitionRequest::CalibrationLoad { calibration: true_calibration(&truth), force: false }));
    assert_eq!(loaded["format"], "magtrack-calibration");
    let started = Instant::now();
    let mut samples = Vec::new();
    let mut first_epoch = None;
    while samples.len() < 10_000 && started.elapsed() < Duration::from_secs(60) {
        let mut got = Vec::new();
        ipc.drain(&mut got);
        for s in got {
            if s.flags & SAMPLE_CALIBRATED == 0 {
                continue;
            }
            let e = *first_epoch.get_or_insert(s.config_epoch);
            assert_eq!(s.config_epoch, e);
            samples.push(s);
        }
        std::thread::sleep(Duration::from_micros(500));
    }
    let elapsed = started.elapsed();
    samples.truncate(10_000);
    assert_eq!(samples.len(), 10_000, "samples in {elapsed:?}");
    for w in samples.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1, "gap or reorder");
    }
    let span_s = (samples[9_999].device_time_us - samples[0].device_time_us) as f64 * 1e-6;
    let rate = 9_999.0 / span_s;
    assert!((rate - 200.0).abs() < 0.5, "device rate {rate}");
    // Against the truth, per axis.
    std::thread::sleep(Duration::from_millis(200));
    let (header, lines) = magtrack_simulator::read_truth(&truth).unwrap();
    let frames = magtrack_simulator::truth_frames(&lines);
    let by_seq: std::collections::HashMap<u64, &magtrack_simulator::TruthFrame> =
        frames.iter().map(|f| (f.seq, *f)).collect();
    let sigma = header.noise_ut;
    let mut sum = 0.0;
    let mut n = 0usize;
    let mut worst: f64 = 0.0;
    for s in &samples {
        let t = by_seq.get(&s.seq).expect("a truth frame per sample");
        for k in 0..8 {
            for a in 0..3 {
                let d = s.field_ut[k][a] - t.field_ut[k][a];
                worst = worst.max(d.abs());
                sum += d * d;
                n += 1;
            }
        }
    }
    let rms = (sum / n as f64).sqrt();
    eprintln!(
        "stream: 10000 samples in {:.2} s real ({:.0} Sa/s real, {rate:.2} Sa/s device); field error rms {rms:.4} µT, worst {worst:.3} µT, noise σ {sigma}",
        elapsed.as_secs_f64(),
        10_000.0 / elapsed.as_secs_f64()
    );
    assert!(rms < 2.0 * sigma, "rms error {rms} vs σ {sigma}");
    let status = ipc.wait_status(Duration::from_secs(2), |_| true).unwrap();
    assert_eq!(status.counters.sequence_gaps, 0);
    assert_eq!(status.counters.crc_errors, 0);
    assert!(status.calibration.is_some());
    drop(sim);
}
