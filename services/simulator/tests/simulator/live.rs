//! The simulator binary on its pty, driven with the real serialport crate and magtrack-board's
//! decoder: streaming rate and order, range changes, calibration against the truth file,
//! NACKs that change nothing, and the link faults.

use crate::common;

use std::collections::HashMap;
use std::time::{Duration, Instant};

use common::{Host, Sim, ack_for};
use magtrack_board::{BoardConfig, NackCode, Packet, Range, RawConfig, SENSORS};
use magtrack_physics::Vec3;
use magtrack_simulator::{TruthFrame, read_truth, truth_frames};

const CONFIG_SET: u8 = 0x03;
const START: u8 = 0x04;
const STOP: u8 = 0x05;

fn raw(rate_hz: u16, range_ut: u16, averaging: u8, streaming: bool) -> RawConfig {
    RawConfig { rate_hz, range_ut, averaging, streaming }
}

/// Per-axis rms of (calibrated frame − truth) over frames of one range, skipping saturated
/// sensors; returns (rms per axis, values compared).
fn calibration_rms(
    frames: &[magtrack_board::DataFrame],
    truth: &HashMap<u64, &TruthFrame>,
    errors: &[magtrack_simulator::SensorError],
    range: Range,
) -> ([f64; 3], usize) {
    let mut ss = [0.0; 3];
    let mut n = 0;
    for f in frames {
        let t = truth.get(&u64::from(f.sequence)).expect("every frame has its truth line");
        assert_eq!(t.range_ut, range.range_ut());
        let field = f.field_ut(range);
        for s in 0..SENSORS {
            if f.status[s].saturated() {
                continue;
            }
            let b = errors[s].calibrate_ut(&Vec3::from(field[s]));
            for a in 0..3 {
                ss[a] += (b[a] - t.field_ut[s][a]).powi(2);
            }
            n += 1;
        }
    }
    (ss.map(|v| (v / n as f64).sqrt()), n)
}

#[test]
fn streams_200_hz_in_real_time_and_applies_the_range() {
    let dir = tempfile::tempdir().unwrap();
    let truth_path = dir.path().join("truth.jsonl");
    let (sim, device) = Sim::spawn(&["--scenario", "static", "--seed", "11", "--truth", truth_path.to_str().unwrap()]);
    let mut host = Host::open(&device);
    assert!(ack_for(&host.command(|request_id| Packet::Stop { request_id }), STOP));
    match host.command(|request_id| Packet::InfoGet { request_id }) {
        Packet::Info { info, .. } => {
            assert_eq!(info.protocol_version, 1);
            assert_eq!(usize::from(info.sensor_count), SENSORS);
        }
        other => panic!("INFO_GET answered {other:?}"),
    }
    assert_eq!(host.config_get(), BoardConfig::DEFAULT.to_raw());
    assert!(ack_for(&host.config_set(raw(200, 500, 1, false)), CONFIG_SET));
    assert!(ack_for(&host.command(|request_id| Packet::Start { request_id }), START));

    let mut frames = Vec::new();
    let mut arrivals = Vec::new();
    while frames.len() < 2000 {
        let (at, f) = host.next_data(Duration::from_secs(2)).expect("DATA keeps coming");
        arrivals.push(at);
        frames.push(f);
    }
    for w in frames.windows(2) {
        assert_eq!(w[1].sequence, w[0].sequence.wrapping_add(1), "sequence gap");
        assert_eq!(w[1].time_us - w[0].time_us, 5000, "device clock period");
    }
    let elapsed = arrivals[1999].duration_since(arrivals[0]).as_secs_f64();
    let rate = 1999.0 / elapsed;
    eprintln!("measured rate over 2000 frames: {rate:.3} Sa/s ({elapsed:.4} s)");
    assert!((rate - 200.0).abs() / 200.0 < 0.01, "rate {rate} Sa/s");

    // Range change: refused while streaming (Busy, nothing changes), applied after STOP.
    match host.config_set(raw(200, 200, 1, true)) {
        Packet::Nack { code: NackCode::Busy, .. } => {}
        other => panic!("range change while streaming answered {other:?}"),
    }
    assert_eq!(host.config_get(), raw(200, 500, 1, true));
    assert!(ack_for(&host.command(|request_id| Packet::Stop { request_id }), STOP));
    assert!(ack_for(&host.config_set(raw(200, 200, 1, false)), CONFIG_SET));
    assert_eq!(host.config_get(), raw(200, 200, 1, false));
    host.drain(Duration::from_millis(50));
    assert!(ack_for(&host.command(|request_id| Packet::Start { request_id }), START));
    assert_eq!(host.config_get(), raw(200, 200, 1, true));
    let mut frames200 = Vec::new();
    while frames200.len() < 200 {
        frames200.push(host.next_data(Duration::from_secs(2)).expect("DATA after the range change").1);
    }
    assert!(frames200[0].sequence > frames[1999].sequence, "sequence continues across STOP/START");
    assert!(ack_for(&host.command(|request_id| Packet::Stop { request_id }), STOP));
    host.drain(Duration::from_millis(100));
    sim.terminate();

    // Count scaling: the same (static) field reads 2.5× the counts at ±200 µT as at ±500 µT.
    let mean = |fs: &[magtrack_board::DataFrame], s: usize, a: usize| {
        fs.iter().map(|f| f64::from(f.counts[s][a])).sum::<f64>() / fs.len() as f64
    };
    let (s, a) = (0..SENSORS)
        .flat_map(|s| (0..3).map(move |a| (s, a)))
        .max_by(|x, y| mean(&frames, x.0, x.1).abs().total_cmp(&mean(&frames, y.0, y.1).abs()))
        .unwrap();
    let ratio = mean(&frames200, s, a) / mean(&frames, s, a);
    assert!((ratio - 2.5).abs() < 0.01, "count ratio {ratio} at sensor {s} axis {a}");

    // Calibrated with the true imperfections, the data match the true field within the noise.
    let (header, lines) = read_truth(&truth_path).unwrap();
    let errors: Vec<_> = header.sensors.iter().map(|s| s.error()).collect();
    let truth: HashMap<u64, &TruthFrame> = truth_frames(&lines).into_iter().map(|f| (f.seq, f)).collect();
    for (fs, range) in [(&frames, Range::Ut500), (&frames200, Range::Ut200)] {
        let (rms, n) = calibration_rms(fs, &truth, &errors, range);
        let lsb = range.ut_per_count();
        let expected = (header.noise_ut.powi(2) + lsb * lsb / 12.0).sqrt();
        eprintln!("range {range:?}: rms error per axis {rms:?} µT over {n} sensor readings; expected {expected:.4}");
        assert!(n > 0);
        for r in rms {
            assert!(r <= 2.0 * expected, "rms {r} µT > 2 × {expected}");
            assert!(r >= 0.5 * expected, "rms {r} µT suspiciously small");
        }
    }
}

#[test]
fn bad_commands_get_the_right_nack_and_change_nothing() {
    let (sim, device) = Sim::spawn(&["--scenario", "static", "--speed", "4"]);
    let mut host = Host::open(&device);
    let good = raw(50, 200, 4, false);
    assert!(ack_for(&host.config_set(good), CONFIG_SET));
    assert_eq!(host.config_get(), good);
    let cases = [
        (raw(0, 200, 4, false), NackCode::RateOutOfRange),
        (raw(500, 200, 4, false), NackCode::RateOutOfRange),
        (raw(50, 300, 4, false), NackCode::RangeInvalid),
        (raw(50, 200, 3, false), NackCode::AveragingInvalid),
        (raw(0, 300, 3, true), NackCode::RateOutOfRange),
    ];
    for (config, want) in cases {
        match host.config_set(config) {
            Packet::Nack { code, command, .. } => {
                assert_eq!(code, want, "{config:?}");
                assert_eq!(command, CONFIG_SET);
            }
            other => panic!("{config:?} answered {other:?}"),
        }
        assert_eq!(host.config_get(), good, "state changed by the refused {config:?}");
    }

    // A CONFIG_SET cut short but with a valid CRC: Malformed, type and request id echoed.
    let id = 0x4242;
    let mut short = Packet::ConfigSet { request_id: id, config: good }.to_bytes();
    short.truncate(6);
    short.extend_from_slice(&crc32fast::hash(&short).to_le_bytes());
    let mut frame = vec![0x00];
    frame.extend_from_slice(&cobs::encode_vec(&short));
    frame.push(0x00);
    match host.exchange(&frame, id) {
        Packet::Nack { code: NackCode::Malformed, command: CONFIG_SET, .. } => {}
        other => panic!("short CONFIG_SET answered {other:?}"),
    }
    assert_eq!(host.config_get(), good);

    // A frame whose tail was lost: BadCrc with request id 0.
    let whole = magtrack_board::encode(&Packet::ConfigSet { request_id: 7, config: raw(1, 500, 1, true) });
    let mut cut = whole[..whole.len() - 4].to_vec();
    cut.push(0x00);
    // Cut mid-body, the COBS code bytes point past the end: the board's rule (magtrack-board)
    // says which NACK that is; it must carry request id 0 and command 0.
    let want = magtrack_board::nack_for_corrupt(&magtrack_board::decode_frame(&cut).unwrap_err());
    assert!(matches!(want, Packet::Nack { code: NackCode::Malformed | NackCode::BadCrc, .. }));
    let got = host.exchange(&cut, 0);
    assert_eq!(got, want, "truncated frame");
    assert!(matches!(got, Packet::Nack { request_id: 0, command: 0, .. }));
    assert_eq!(host.config_get(), good);

    // An unknown type: UnknownType with the id echoed.
    let mut unknown = vec![0x33, 0x10, 0x00];
    unknown.extend_from_slice(&crc32fast::hash(&unknown).to_le_bytes());
    let mut frame = vec![0x00];
    frame.extend_from_slice(&cobs::encode_vec(&unknown));
    frame.push(0x00);
    match host.exchange(&frame, 0x0010) {
        Packet::Nack { code: NackCode::UnknownType, command: 0x33, .. } => {}
        other => panic!("unknown type answered {other:?}"),
    }
    assert_eq!(host.config_get(), good);

    // Busy while streaming; the stream's sequence is not disturbed by the refusal.
    assert!(ack_for(&host.command(|request_id| Packet::Start { request_id }), START));
    let first = host.next_data(Duration::from_secs(2)).unwrap().1;
    match host.config_set(raw(100, 200, 4, true)) {
        Packet::Nack { code: NackCode::Busy, .. } => {}
        other => panic!("rate change while streaming answered {other:?}"),
    }
    assert_eq!(host.config_get(), raw(50, 200, 4, true));
    let mut last = first;
    for _ in 0..20 {
        let f = host.next_data(Duration::from_secs(2)).unwrap().1;
        assert_eq!(f.sequence, last.sequence + 1);
        assert_eq!(f.time_us - last.time_us, 20_000);
        last = f;
    }
    sim.terminate();
}

#[test]
fn faults_show_as_gaps_corrupt_frames_and_a_new_pty() {
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("board");
    let truth_path = dir.path().join("truth.jsonl");
    // Device time runs 2× real time: the disconnect comes 2 s (real) after start, for 0.5 s.
    let (mut sim, device) = Sim::spawn(&[
        "--scenario",
        "circular",
        "--speed",
        "2",
        "--link",
        link.to_str().unwrap(),
        "--truth",
        truth_path.to_str().unwrap(),
        "--drop-rate",
        "0.05",
        "--corrupt-rate",
        "0.0005",
        "--disconnect",
        "4:1",
    ]);
    assert_eq!(std::fs::read_link(&link).unwrap(), device);
    let mut host = Host::open(&link);
    assert!(ack_for(&host.command(|request_id| Packet::Stop { request_id }), STOP));
    assert!(ack_for(&host.config_set(raw(200, 500, 1, true)), CONFIG_SET));

    let mut gaps = 0u32;
    let mut last: Option<u32> = None;
    let mut frames = 0;
    let started = Instant::now();
    while let Some((_, f)) = host.next_data(Duration::from_secs(3)) {
        if let Some(l) = last {
            assert!(f.sequence > l, "sequence goes forward");
            gaps += f.sequence - l - 1;
        }
        last = Some(f.sequence);
        frames += 1;
        assert!(started.elapsed() < Duration::from_secs(10), "no disconnect came");
    }
    assert!(host.hung_up, "the pty hung up at the disconnect");
    eprintln!("before the disconnect: {frames} frames, {gaps} missing, {} corrupt items", host.corrupt);
    assert!(frames > 300, "{frames} frames");
    assert!(gaps > 0, "drops show as sequence gaps");
    assert!(host.corrupt > 0, "corrupted bytes show as corrupt decoder items");
    let last_before = last.unwrap();
    drop(host);

    // The new pty: announced on stdout, the link re-pointed, and it works.
    let new_device = sim.next_device(Duration::from_secs(5)).expect("a second device line");
    // (The kernel may hand out the same /dev/pts number again.)
    assert_eq!(std::fs::read_link(&link).unwrap(), new_device);
    let mut host = Host::open(&link);
    assert!(ack_for(&host.command(|request_id| Packet::Stop { request_id }), STOP));
    host.drain(Duration::from_millis(50));
    assert!(ack_for(&host.config_set(raw(200, 500, 1, true)), CONFIG_SET));
    let f = host.next_data(Duration::from_secs(2)).expect("DATA on the new pty").1;
    assert!(f.sequence > last_before + 150, "samples of the disconnect are counted: {} vs {last_before}", f.sequence);
    let mut n = 0;
    while n < 100 {
        host.next_data(Duration::from_secs(2)).expect("DATA keeps coming on the new pty");
        n += 1;
    }
    sim.terminate();
    let (_, lines) = read_truth(&truth_path).unwrap();
    let events: Vec<_> = lines
        .iter()
        .filter_map(|l| match l {
            magtrack_simulator::TruthLine::Event(e) => Some(e.event.as_str()),
            _ => None,
        })
        .collect();
    assert_eq!(events, ["disconnect", "reconnect"]);
    assert!(truth_frames(&lines).iter().any(|f| f.corrupted));
    assert!(!link.exists(), "the link is removed at exit");
}
