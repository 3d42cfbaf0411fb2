//! The real outlets binary over real iceoryx2: a test publisher plays the tracker; UDP
//! receivers play OpenTrack and an OSC server; the control service starts a poses file; the
//! process is killed (SIGKILL) while it writes, and every complete row reads back.

use std::net::UdpSocket;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use magtrack_outlets::mapping::{opentrack_values, vrchat_pitch_yaw_deg};
use magtrack_wire::control::Reply;
use magtrack_wire::outlets::{OpenTrackSource, OutletsRequest, OutletsStatus};
use magtrack_wire::payload::{POSE_GAZE, POSE_LOCKED, POSE_NO_LOCK};
use magtrack_wire::{Names, Pose, ipc};

fn spawn_outlets(namespace: &str, config: &std::path::Path) -> Child {
    Command::new(env!("CARGO_BIN_EXE_magtrack-outlets"))
        .args(["--config", config.to_str().unwrap()])
        .env("MAGTRACK_NAMESPACE", namespace)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

/// A locked pose at sample `i` (every tenth without a lock), moving and looking around.
fn pose(i: u64) -> Pose {
    let t = i as f64 / 200.0;
    let (yaw, pitch) = ((t * 2.0).sin() * 0.3, (t * 3.0).cos() * 0.2);
    let gaze = [pitch.sin(), -yaw.sin() * pitch.cos(), -yaw.cos() * pitch.cos()];
    let half = t.sin() * 0.2;
    Pose {
        seq: i,
        device_time_us: i * 5000,
        sample_host_utc_ns: magtrack_wire::clock::utc_ns(),
        sample_stream_index: i,
        r_mm: [1.0 + t.sin(), 2.0, -25.0 + t.cos()],
        quaternion_wxyz: [half.cos(), half.sin(), 0.0, 0.0],
        gaze,
        torsion_deg: 3.0 * t.sin(),
        rms_nt: 30.0,
        iterations: 3,
        status: if i % 10 == 9 { POSE_NO_LOCK } else { POSE_LOCKED },
        flags: POSE_GAZE,
        ..Pose::unfitted(9)
    }
}

/// A UDP receiver reading on its own thread (a socket's buffer holds only a few hundred small
/// datagrams): `take` waits until none came for 300 ms and returns what came since the last.
struct Receiver {
    address: std::net::SocketAddr,
    got: Arc<Mutex<Vec<Vec<u8>>>>,
}

impl Receiver {
    fn new() -> Self {
        let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
        socket.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        let got = Arc::new(Mutex::new(Vec::new()));
        let (address, sink) = (socket.local_addr().unwrap(), got.clone());
        std::thread::spawn(move || {
            let mut buf = [0u8; 1024];
            let until = Instant::now() + Duration::from_secs(120);
            while Instant::now() < until {
                if let Ok(n) = socket.recv(&mut buf) {
                    sink.lock().unwrap().push(buf[..n].to_vec());
                }
            }
        });
        Self { address, got }
    }

    fn take(&self) -> Vec<Vec<u8>> {
        let mut last = usize::MAX;
        loop {
            std::thread::sleep(Duration::from_millis(300));
            let n = self.got.lock().unwrap().len();
            if n == last {
                return std::mem::take(&mut *self.got.lock().unwrap());
            }
            last = n;
        }
    }
}

fn call(node: &ipc::IpcNode, client: &ipc::ControlClient, request: &OutletsRequest) -> serde_json::Value {
    match ipc::call(node, client, request, Duration::from_secs(2)).unwrap() {
        Reply::Done { value } => value,
        Reply::Error(e) => panic!("{request:?}: {e:?}"),
    }
}

#[test]
fn every_locked_pose_reaches_opentrack_and_osc_and_a_killed_file_keeps_its_rows() {
    let namespace = format!("outlets-test-{}", std::process::id());
    let names = Names::new(&namespace);
    let dir = tempfile::tempdir().unwrap();
    let (opentrack, osc) = (Receiver::new(), Receiver::new());
    let unreachable = UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
    let config = dir.path().join("magtrack.toml");
    let folder = dir.path().join("poses");
    std::fs::write(
        &config,
        format!(
            "[gateway]\nlisten = \"127.0.0.1:1\"\n\n[outlets.opentrack]\nenabled = true\naddress = \"{}\"\nsource = \"gaze\"\n\
             [outlets.osc]\nenabled = true\naddress = \"{}\"\neyes_closed_address = \"\"\n[outlets.file]\nfolder = \"{}\"\n",
            opentrack.address,
            osc.address,
            folder.display()
        ),
    )
    .unwrap();

    let node = ipc::node("outlets-test").unwrap();
    let publisher = ipc::StreamPublisher::new(
        &ipc::poses(&node, &names.poses()).unwrap(),
        &ipc::wake(&node, &names.poses_wake()).unwrap(),
    )
    .unwrap();
    let client: ipc::ControlClient =
        ipc::control(&node, &names.outlets_control()).unwrap().client_builder().create().unwrap();
    let mut child = spawn_outlets(&namespace, &config);
    // Wait until the service answers.
    let deadline = Instant::now() + Duration::from_secs(20);
    while ipc::call(&node, &client, &OutletsRequest::Get, Duration::from_millis(200)).is_err() {
        assert!(Instant::now() < deadline, "the outlets service did not answer");
    }

    // 1. 400 poses at 200 Hz: every locked one reaches both receivers, values as mapped.
    let poses: Vec<Pose> = (0..400).map(pose).collect();
    for p in &poses {
        publisher.send(*p).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let got = opentrack.take();
    let want: Vec<[f64; 6]> = poses.iter().filter_map(|p| opentrack_values(p, OpenTrackSource::Gaze, true)).collect();
    assert_eq!(want.len(), 360);
    assert_eq!(got.len(), want.len(), "one datagram per locked pose");
    for (d, w) in got.iter().zip(&want) {
        assert_eq!(d.len(), 48);
        let v: Vec<f64> = d.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(&v[..], &w[..]);
    }
    let got = osc.take();
    assert_eq!(got.len(), 360);
    for (d, p) in got.iter().zip(poses.iter().filter(|p| p.status == POSE_LOCKED)) {
        let (_, packet) = rosc::decoder::decode_udp(d).unwrap();
        let rosc::OscPacket::Message(m) = packet else { panic!("not a message") };
        assert_eq!(m.addr, "/tracking/eye/CenterPitchYaw");
        let want = vrchat_pitch_yaw_deg(p, true).unwrap();
        let got: Vec<f64> = m.args.iter().map(|a| f64::from(a.clone().float().unwrap())).collect();
        assert!((got[0] - want[0]).abs() < 1e-4 && (got[1] - want[1]).abs() < 1e-4, "{got:?} {want:?}");
    }

    // 2. One outlet re-pointed at nothing: shown in its state, the other carries on.
    let broken = magtrack_wire::outlets::OpenTrackSettings {
        enabled: true,
        address: unreachable.to_string(),
        ..Default::default()
    };
    call(&node, &client, &OutletsRequest::PutOpentrack { settings: broken });
    for p in (400..600).map(pose) {
        publisher.send(p).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(osc.take().len(), 180);
    let status: OutletsStatus = serde_json::from_value(call(&node, &client, &OutletsRequest::Get)).unwrap();
    let (ot, os) = (&status.outlets[1], &status.outlets[2]);
    assert!(ot.dropped > 0 && ot.last_error.as_deref().unwrap_or("").contains("nothing listens"), "{ot:?}");
    assert_eq!(ot.sent + ot.dropped, 180, "{ot:?}");
    assert_eq!((os.sent, os.dropped, os.last_error.as_deref()), (540, 0, None), "{os:?}");
    assert_eq!((status.poses_received, status.poses_missed), (600, 0));

    // 3. A poses file, and a SIGKILL while it is written: every complete row reads back.
    call(&node, &client, &OutletsRequest::FileStart { name: Some("run.csv".into()) });
    for p in (600..1000).map(pose) {
        publisher.send(p).unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let text = std::fs::read_to_string(folder.join("run.csv")).unwrap();
    let mut reader = csv::ReaderBuilder::new().from_reader(text.as_bytes());
    let header = reader.headers().unwrap().clone();
    assert_eq!(header.iter().collect::<Vec<_>>(), magtrack_wire::csv::poses_header());
    let seqs: Vec<u64> = reader.records().map(|r| r.unwrap()[0].parse().unwrap()).collect();
    // Rows wait at most 0.1 s (20 poses) in memory: at least 400 − 20 − a margin reached the disk,
    // in order, none torn.
    assert!(seqs.len() >= 360, "{} rows", seqs.len());
    assert!(seqs.iter().zip(600..).all(|(s, i)| *s == i), "rows in order from 600");
    assert!(text.ends_with('\n'), "whole rows only");
}
