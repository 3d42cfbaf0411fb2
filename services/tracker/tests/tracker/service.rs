//! The real tracker binary over real iceoryx2 shared memory: a test publisher plays the
//! acquisition service; poses come back; control requests are answered; kill -9 and restart
//! of the tracker, and a restarted publisher, are survived.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use magtrack_physics::Config;
use magtrack_simulator::Scenario;
use magtrack_simulator::motion::Motion;
use magtrack_wire::control::{Reply, SHIPPED_GEOMETRY, TrackerRequest, TrackerStatus};
use magtrack_wire::payload::POSE_LOCKED;
use magtrack_wire::{Names, Sample, ipc};

fn spawn_tracker(namespace: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_magtrack-tracker"))
        .env("MAGTRACK_NAMESPACE", namespace)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

struct Source {
    motion: Motion,
    geometry: magtrack_physics::Geometry,
    structure: magtrack_physics::Mat3,
    seq: u64,
}

impl Source {
    fn new() -> Self {
        let config = Config::defaults();
        let structure = config.assembly.structure().unwrap();
        let motion = Motion::new(
            &Scenario::preset("helical").unwrap().motion,
            &config.reference_rigid_pose(),
            &structure,
            0.0,
            1,
        );
        Self { motion, geometry: config.geometry().unwrap(), structure, seq: 0 }
    }

    fn sample(&mut self) -> Sample {
        let t = self.seq as f64 / 200.0;
        let truth = self.motion.state(t).dual(&self.structure);
        let mut field = [[0.0; 3]; 8];
        for (k, b) in self.geometry.predict(&truth).iter().enumerate() {
            field[k] = [b.x, b.y, b.z];
        }
        let now = magtrack_wire::clock::monotonic_ns();
        let s = Sample {
            seq: self.seq,
            device_time_us: (t * 1e6) as u64,
            host_monotonic_ns: now,
            host_utc_ns: magtrack_wire::clock::utc_ns(),
            published_monotonic_ns: now,
            stream_index: self.seq,
            field_ut: field,
            raw_counts: [[0; 3]; 8],
            sensor_status: [0; 8],
            config_epoch: 1,
            flags: 1,
            rate_hz: 200,
            range_ut: 200,
            averaging: 1,
            sensor_count: 8,
        };
        self.seq += 1;
        s
    }
}

#[test]
fn the_tracker_binary_tracks_answers_and_survives_restarts() {
    let namespace = format!("test-tracker-{}", std::process::id());
    let names = Names::new(&namespace);
    let node = ipc::node("tracker-test").unwrap();
    let samples = ipc::samples(&node, &names.samples()).unwrap();
    let wake = ipc::wake(&node, &names.samples_wake()).unwrap();
    let mut publisher = ipc::StreamPublisher::new(&samples, &wake).unwrap();
    let poses = ipc::poses(&node, &names.poses()).unwrap().subscriber_builder().create().unwrap();
    let client = ipc::control(&node, &names.tracker_control()).unwrap().client_builder().create().unwrap();
    let mut source = Source::new();
    let status = ipc::status(&node, &names.tracker_status()).unwrap().subscriber_builder().create().unwrap();
    let mut tracker = spawn_tracker(&namespace);

    // Play at 200 Sa/s until `until` says stop; returns the poses received.
    let mut play = |publisher: &ipc::StreamPublisher<Sample>, seconds: f64, stop_at_lock: bool| {
        let start = Instant::now();
        let mut got = Vec::new();
        let mut n = 0u64;
        while start.elapsed().as_secs_f64() < seconds {
            let due = start + Duration::from_secs_f64(n as f64 / 200.0);
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
            publisher.send(source.sample()).unwrap();
            n += 1;
            while let Some(p) = poses.receive().unwrap() {
                got.push((*p.payload(), start.elapsed()));
            }
            if stop_at_lock && got.iter().any(|(p, _)| p.status == POSE_LOCKED) {
                break;
            }
        }
        got
    };

    // The tracker starts up, locks and tracks.
    let got = play(&publisher, 3.0, false);
    let locked: Vec<_> = got.iter().filter(|(p, _)| p.status == POSE_LOCKED).collect();
    assert!(locked.len() > 300, "{} locked poses of {}", locked.len(), got.len());
    let latencies: Vec<u64> =
        locked.iter().map(|(p, _)| p.fit_done_monotonic_ns - p.sample_published_monotonic_ns).collect();
    eprintln!("sample → pose latency, max {:.0} µs", *latencies.iter().max().unwrap() as f64 / 1e3);

    // Started without --geometry: its status says the shipped default geometry is in use.
    let mut last = None;
    while let Some(m) = status.receive().unwrap() {
        last = Some(m.payload().decode::<TrackerStatus>().unwrap());
    }
    let last = last.expect("a tracker status within 3 s");
    assert_eq!(last.geometry, SHIPPED_GEOMETRY);

    // Control: mode, then an identification answered after its samples.
    let reply = ipc::call(&node, &client, &TrackerRequest::GetMode, Duration::from_secs(2)).unwrap();
    assert!(matches!(reply, Reply::Done { .. }), "{reply:?}");
    let bad =
        ipc::call(&node, &client, &TrackerRequest::IdentifyStructure { samples: 1 }, Duration::from_secs(2)).unwrap();
    assert!(matches!(bad, Reply::Error(ref e) if e.field.as_deref() == Some("samples")), "{bad:?}");
    let pending = client
        .loan_uninit()
        .unwrap()
        .write_payload(magtrack_wire::JsonMessage::encode(&TrackerRequest::IdentifyStructure { samples: 100 }).unwrap())
        .send()
        .unwrap();
    play(&publisher, 1.0, false);
    let response = pending.receive().unwrap().expect("identification answered after 100 samples");
    let reply: Reply = response.payload().decode().unwrap();
    assert!(matches!(reply, Reply::Done { ref value } if value["samples"] == 100), "{reply:?}");

    // kill -9 and restart: back in lock within a second.
    tracker.kill().unwrap();
    tracker.wait().unwrap();
    tracker = spawn_tracker(&namespace);
    let restarted = Instant::now();
    let got = play(&publisher, 5.0, true);
    let first = got.iter().find(|(p, _)| p.status == POSE_LOCKED).expect("locked after restart");
    let relock = restarted.elapsed().min(first.1 + Duration::from_millis(1));
    eprintln!("back in lock {:.0} ms after the restart", relock.as_secs_f64() * 1e3);
    assert!(relock < Duration::from_secs(1), "relock took {relock:?}");

    // The publisher (acquisition) restarts: the stream resumes.
    drop(publisher);
    publisher = ipc::StreamPublisher::new(&samples, &wake).unwrap();
    let got = play(&publisher, 1.0, false);
    assert!(got.iter().filter(|(p, _)| p.status == POSE_LOCKED).count() > 100, "stream resumed");

    tracker.kill().unwrap();
    tracker.wait().unwrap();
}
