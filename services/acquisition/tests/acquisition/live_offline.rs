//! The live path and the offline path convert frames identically: the samples the pipeline
//! publishes while it records are, bit for bit, the samples `recorded_samples` reads back from
//! the recording — saturated and unreadable sensors, gaps, duplicates, u32 wraps, a board
//! restart, a range change and calibrations coming and going included.

use magtrack_acquisition::calibration::Calibration;
use magtrack_acquisition::pipeline::{Pipeline, acquisition_config};
use magtrack_acquisition::recorded_samples;
use magtrack_acquisition::recorder::{Ended, Recorder};
use magtrack_board::{BoardConfig, DataFrame, Range, SensorStatus};
use magtrack_wire::Sample;
use magtrack_wire::control::AcquisitionConfig;
use magtrack_wire::payload::{SAMPLE_CALIBRATED, SAMPLE_READ_ERROR, SAMPLE_SATURATED};

/// Every field of a sample as bits (NaN compares equal to the same NaN), but the publication
/// time, which Ports stamps after the conversion and the recording does not hold.
fn bits(s: &Sample) -> Vec<u64> {
    let mut v = vec![s.seq, s.device_time_us, s.host_monotonic_ns, s.host_utc_ns];
    v.extend(s.field_ut.iter().flatten().map(|x| x.to_bits()));
    v.extend(s.raw_counts.iter().flatten().map(|c| *c as u16 as u64));
    v.extend(s.sensor_status.iter().map(|b| u64::from(*b)));
    v.extend([s.config_epoch, s.flags].map(u64::from));
    v.extend([s.rate_hz, s.range_ut, s.averaging, s.sensor_count].map(u64::from));
    v
}

fn frame(seq: u32, k: u64) -> DataFrame {
    let mut counts = [[0i16; 3]; 8];
    for (i, c) in counts.iter_mut().enumerate() {
        *c = [(k as i16 * 7 + i as i16 * 131) % 4000 - 2000, -(i as i16) * 97 + 300, 1234 - (k as i16 % 50)];
    }
    DataFrame { sequence: seq, time_us: 5000 * k, counts, status: [SensorStatus::OK; 8] }
}

fn calibration(scale: f64) -> Calibration {
    let sensors: Vec<serde_json::Value> = (0..8)
        .map(|i| {
            let a = scale + 0.001 * i as f64;
            serde_json::json!({
                "index": i,
                "offset_ut": [0.5 * i as f64, -1.25, 3.0],
                "matrix": [[a, 0.002, -0.001], [0.0015, 1.0 / a, 0.0], [0.0, -0.003, 1.01]],
            })
        })
        .collect();
    Calibration::from_value(
        serde_json::json!({"format": "magtrack-calibration", "version": 1, "created_utc": "test", "sensors": sensors}),
    )
    .unwrap()
}

#[test]
fn live_and_offline_samples_are_bit_identical() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("session.mtrec");
    let board = BoardConfig::default();
    let mut pipe = Pipeline::new(&board);
    let mut live: Vec<Sample> = Vec::new();
    let mut k = 0u64;
    let mut feed = |pipe: &mut Pipeline, live: &mut Vec<Sample>, seq: u32, edit: &dyn Fn(&mut DataFrame)| {
        k += 1;
        let mut f = frame(seq, k);
        edit(&mut f);
        pipe.on_frame(&f, 1_000_000 + k * 4_999_999, 1_700_000_000_000_000_000 + k * 5_000_123, &mut |s| live.push(s));
    };
    // Before the recording: a connection's config, a wrap and a board restart, so the widened
    // sequence at the recording's start is neither 0 nor the board's own.
    pipe.set_config(acquisition_config(&board.to_raw()));
    for seq in [u32::MAX - 2, u32::MAX - 1, u32::MAX, 0, 1, 5] {
        feed(&mut pipe, &mut live, seq, &|_| {});
    }
    live.clear();
    let start = |pipe: &mut Pipeline, segment| {
        let header = pipe.recording_header("test".into(), None);
        pipe.recorder = Some(Recorder::start(dir.path(), "session.mtrec", segment, header, 0).unwrap());
    };
    start(&mut pipe, 1);
    let no_edit: &dyn Fn(&mut DataFrame) = &|_| {};
    let saturate: &dyn Fn(&mut DataFrame) = &|f| {
        f.counts[3] = [i16::MAX, 10, -20];
        f.status[3] = SensorStatus::from_bits(SensorStatus::SATURATED);
    };
    let unreadable: &dyn Fn(&mut DataFrame) = &|f| f.status[6] = SensorStatus::from_bits(SensorStatus::READ_ERROR);
    let both: &dyn Fn(&mut DataFrame) = &|f| {
        saturate(f);
        unreadable(f);
    };
    let mut seq = 6u32;
    for step in 0..240u32 {
        match step {
            40 => pipe.set_calibration(Some(calibration(1.02))),
            80 => {
                let mut c: AcquisitionConfig = pipe.settings.config;
                c.range_ut = u32::from(Range::Ut200.range_ut());
                c.rate_hz = 100;
                pipe.set_config(c);
            }
            120 => pipe.set_calibration(Some(calibration(0.97))),
            // The process dies (its file as a kill leaves it) and the next opens segment 2.
            140 => {
                drop(pipe.recorder.take());
                start(&mut pipe, 2);
            }
            160 => pipe.set_calibration(None),
            200 => seq = 3, // the board restarted
            _ => {}
        }
        let edit = match step % 9 {
            2 => saturate,
            5 => unreadable,
            7 => both,
            _ => no_edit,
        };
        feed(&mut pipe, &mut live, seq, edit);
        if step % 17 == 0 {
            feed(&mut pipe, &mut live, seq, no_edit); // a duplicate: dropped on both paths
        }
        seq = seq.wrapping_add(if step % 23 == 0 { 3 } else { 1 }); // gaps
    }
    assert!(matches!(pipe.recorder.take().unwrap().stop(), Ended::Stopped(_)));

    let offline = recorded_samples(&path).unwrap();
    assert_eq!(offline.ignored_bytes, 0);
    assert_eq!(offline.segments, [path.clone(), dir.path().join("session.seg002.mtrec")]);
    assert_eq!(offline.samples.len(), live.len());
    assert_eq!(live.len(), 240);
    for (i, (a, b)) in live.iter().zip(&offline.samples).enumerate() {
        assert_eq!(bits(a), bits(b), "sample {i} differs:\n live    {a:?}\n offline {b:?}");
    }
    // The cases the test is about are really in it.
    let count = |flag: u32| live.iter().filter(|s| s.flags & flag != 0).count();
    assert!(count(SAMPLE_SATURATED) > 20 && count(SAMPLE_READ_ERROR) > 20);
    assert_eq!(count(SAMPLE_CALIBRATED), 120);
    assert!(live.iter().any(|s| s.field_ut[6][0].is_nan()));
    assert!(live.iter().any(|s| s.range_ut == 200) && live.iter().any(|s| s.range_ut == 500));
    let epochs: std::collections::BTreeSet<u32> = live.iter().map(|s| s.config_epoch).collect();
    assert_eq!(epochs.len(), 5, "{epochs:?}");
    assert!(live[0].seq > u64::from(u32::MAX), "the widening carried into the recording: {}", live[0].seq);
}
