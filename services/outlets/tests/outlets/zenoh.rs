//! The Zenoh outlet against a real Zenoh subscriber in another session: every pose and sample
//! arrives as the WebSocket's JSON, the status queryable answers, and a client whose router does
//! not answer is shown and retried while the other outlets carry on.

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use magtrack_outlets::outlets::Outlets;
use magtrack_wire::control::Reply;
use magtrack_wire::outlets::{OutletState, OutletsRequest, OutletsSettings, ZenohMode, ZenohSettings};
use magtrack_wire::payload::{POSE_LOCKED, SAMPLE_CALIBRATED};
use magtrack_wire::stream_json::{pose_json, sample_json};
use magtrack_wire::{MAX_SENSORS, Names, Pose, Sample};
use zenoh::Wait;

/// A TCP port free a moment ago.
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn pose(i: u64) -> Pose {
    Pose {
        seq: i,
        device_time_us: i * 5000,
        sample_stream_index: i,
        r_mm: [1.0, 2.0, -25.0 + i as f64 * 1e-3],
        quaternion_wxyz: [1.0, 0.0, 0.0, 0.0],
        rms_nt: 30.0,
        iterations: 3,
        status: POSE_LOCKED,
        ..Pose::unfitted(9)
    }
}

fn sample(i: u64) -> Sample {
    let mut field_ut = [[0.0; 3]; MAX_SENSORS];
    field_ut[3] = [1.5, -2.0, i as f64];
    Sample {
        seq: i,
        device_time_us: i * 5000,
        host_monotonic_ns: 0,
        host_utc_ns: 0,
        published_monotonic_ns: 0,
        stream_index: i,
        field_ut,
        raw_counts: [[0; 3]; MAX_SENSORS],
        sensor_status: [0; MAX_SENSORS],
        config_epoch: 1,
        flags: SAMPLE_CALIBRATED,
        rate_hz: 200,
        range_ut: 800,
        averaging: 1,
        sensor_count: 8,
    }
}

fn zenoh_state(outlets: &mut Outlets) -> OutletState {
    outlets.status().outlets.into_iter().find(|o| o.name == "zenoh").unwrap()
}

/// Ticks `outlets` until `done` holds of the Zenoh outlet's state, up to `within`.
fn tick_until(outlets: &mut Outlets, within: Duration, done: impl Fn(&OutletState) -> bool) -> OutletState {
    let t0 = Instant::now();
    loop {
        outlets.tick(Instant::now());
        let state = zenoh_state(outlets);
        if done(&state) || t0.elapsed() > within {
            return state;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn subscriber_session(port: u16) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    zenoh::open(c).wait().unwrap()
}

#[test]
fn a_subscriber_in_another_session_gets_every_pose_and_sample_and_the_status() {
    let port = free_port();
    let names = Names::new("zenoh-test-a");
    let settings = OutletsSettings {
        zenoh: ZenohSettings {
            enabled: true,
            listen: vec![format!("tcp/127.0.0.1:{port}")],
            multicast_scouting: false,
            ..ZenohSettings::default()
        },
        ..OutletsSettings::default()
    };
    let mut outlets = Outlets::new(settings, &names);
    let state = tick_until(&mut outlets, Duration::from_secs(10), |s| s.enabled);
    assert!(state.enabled, "{state:?}");
    // Nobody subscribes yet: a pose and a sample count as sent (Zenoh drops what nobody wants),
    // not as dropped.
    outlets.offer_sample(&sample(0), Instant::now());
    outlets.offer(&pose(0), "finite", Instant::now());
    outlets.flush();
    let state = zenoh_state(&mut outlets);
    assert_eq!((state.sent, state.dropped, state.samples_sent, state.samples_dropped), (1, 0, 1, 0), "{state:?}");

    let session = subscriber_session(port);
    // Room for the whole burst (the default channel holds 256).
    let fifo = || zenoh::handlers::FifoChannel::new(1024);
    let poses = session.declare_subscriber(names.zenoh_key("poses")).with(fifo()).wait().unwrap();
    let samples = session.declare_subscriber(names.zenoh_key("samples")).with(fifo()).wait().unwrap();
    let state = tick_until(&mut outlets, Duration::from_secs(10), |s| s.target.contains("subscribers matched"));
    assert!(state.target.contains("subscribers matched"), "{state:?}");

    // "subscribers matched" is the poses' subscriber; the samples' one may match a moment later
    // (a race the unoptimised Zenoh of the test build made visible: 1 run in 6 lost the burst's
    // first sample). Probe until a sample arrives, then drain.
    let mut probes = 0u64;
    let probing = Instant::now();
    loop {
        outlets.offer_sample(&sample(9999), Instant::now());
        outlets.flush();
        probes += 1;
        if let Ok(Some(_)) = samples.recv_timeout(Duration::from_millis(50)) {
            break;
        }
        assert!(probing.elapsed() < Duration::from_secs(10), "the samples' subscriber never matched");
    }
    while let Ok(Some(_)) = samples.recv_timeout(Duration::from_millis(50)) {}

    let n = 400u64;
    let now = Instant::now();
    for i in 0..n {
        outlets.offer_sample(&sample(i), now);
        outlets.offer(&pose(i), "finite", now);
        // As the service's loop: what a wake brought is put together.
        outlets.flush();
        if i % 50 == 0 {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut got = Vec::new();
    while got.len() < n as usize && Instant::now() < deadline {
        if let Ok(Some(s)) = poses.recv_timeout(Duration::from_millis(200)) {
            assert_eq!(s.encoding(), &zenoh::bytes::Encoding::APPLICATION_JSON);
            got.push(s.payload().try_to_string().unwrap().into_owned());
        }
    }
    assert_eq!(got.len(), n as usize, "poses received");
    for (i, text) in got.iter().enumerate() {
        assert_eq!(text, &pose_json(&pose(i as u64)), "pose {i}");
    }
    let mut sample_texts = Vec::new();
    while sample_texts.len() < n as usize && Instant::now() < deadline {
        if let Ok(Some(s)) = samples.recv_timeout(Duration::from_millis(200)) {
            sample_texts.push(s.payload().try_to_string().unwrap().into_owned());
        }
    }
    assert_eq!(sample_texts.len(), n as usize, "samples received");
    assert_eq!(sample_texts[7], sample_json(&sample(7)));

    outlets.set_queryable_status(r#"{"outlets":{"pid":1}}"#.into());
    let replies = session.get(names.zenoh_key("status")).wait().unwrap();
    let reply = replies.recv_timeout(Duration::from_secs(5)).unwrap().expect("a status reply");
    let doc: serde_json::Value =
        serde_json::from_str(&reply.result().unwrap().payload().try_to_string().unwrap()).unwrap();
    assert_eq!(doc["outlets"]["pid"], 1);

    let state = zenoh_state(&mut outlets);
    assert_eq!(
        (state.sent, state.dropped, state.samples_sent, state.samples_dropped),
        (n + 1, 0, n + 1 + probes, 0),
        "{state:?}"
    );
    let Reply::Done { value } =
        outlets.request(OutletsRequest::PutZenoh { settings: ZenohSettings::default() }, Instant::now())
    else {
        panic!()
    };
    assert_eq!(value["enabled"], false, "{value}");
}

#[test]
fn a_client_whose_router_does_not_answer_is_shown_and_the_others_carry_on() {
    let osc_rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    osc_rx.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    let mut settings = OutletsSettings::default();
    settings.osc.enabled = true;
    settings.osc.address = osc_rx.local_addr().unwrap().to_string();
    settings.osc.eyes_closed_address = String::new();
    settings.zenoh = ZenohSettings {
        enabled: true,
        mode: ZenohMode::Client,
        connect: vec![format!("tcp/127.0.0.1:{}", free_port())],
        multicast_scouting: false,
        ..ZenohSettings::default()
    };
    let mut outlets = Outlets::new(settings, &Names::new("zenoh-test-b"));
    let state = tick_until(&mut outlets, Duration::from_secs(10), |s| s.last_error.is_some());
    let error = state.last_error.clone().unwrap_or_default();
    assert!(error.contains("cannot open a session") && !error.contains(" at /"), "{state:?}");
    assert!(!state.enabled && state.target.contains("client"), "{state:?}");
    let mut gaze_pose = pose(0);
    gaze_pose.flags = magtrack_wire::payload::POSE_GAZE;
    gaze_pose.gaze = [0.0, 0.0, -1.0];
    for i in 0..5 {
        outlets.offer(&Pose { seq: i, sample_stream_index: i, ..gaze_pose }, "finite", Instant::now());
    }
    let mut buf = [0u8; 256];
    for _ in 0..5 {
        osc_rx.recv(&mut buf).expect("the OSC outlet carries on");
    }
    let state = zenoh_state(&mut outlets);
    assert_eq!((state.sent, state.dropped), (0, 5), "{state:?}");
}
