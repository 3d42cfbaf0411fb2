//! Shared test helpers: the simulator in-process, the acquisition binary as a child process
//! in its own namespace, an IPC client for control, samples and status.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::port::subscriber::Subscriber;
use magtrack_simulator::{Scenario, SimConfig, Simulator};
use magtrack_wire::control::{AcquisitionRequest, AcquisitionStatus, Reply};
use magtrack_wire::ipc::{self, IpcNode, Service};
use magtrack_wire::{JsonMessage, Names, Sample};

/// A unique namespace for a test.
pub fn namespace(test: &str) -> String {
    format!("test-{test}-{}", std::process::id())
}

/// Starts the simulator in this process.
pub fn simulator(
    scenario: &str,
    speed: f64,
    seed: u64,
    truth: Option<&Path>,
    link: Option<&Path>,
    edit: impl FnOnce(&mut Scenario),
) -> Simulator {
    let mut s = Scenario::preset(scenario).unwrap();
    edit(&mut s);
    let mut config = SimConfig::new(s);
    config.speed = speed;
    config.seed = seed;
    config.truth = truth.map(Path::to_path_buf);
    config.link = link.map(Path::to_path_buf);
    Simulator::start(config).unwrap()
}

/// The acquisition binary, killed when dropped.
pub struct Acquisition {
    pub child: Child,
}

impl Acquisition {
    pub fn spawn(ns: &str, args: &[&str]) -> Acquisition {
        let child = Command::new(env!("CARGO_BIN_EXE_magtrack-acquisition"))
            .args(args)
            .env("MAGTRACK_NAMESPACE", ns)
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
            .stdin(Stdio::null())
            .spawn()
            .unwrap();
        Acquisition { child }
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// SIGTERM and wait for the exit status.
    pub fn terminate(&mut self) -> std::process::ExitStatus {
        let _ = Command::new("kill").arg("-TERM").arg(self.child.id().to_string()).status();
        self.child.wait().unwrap()
    }
}

impl Drop for Acquisition {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A client of the acquisition's services.
pub struct Ipc {
    pub names: Names,
    pub node: IpcNode,
    pub client: Client<Service, JsonMessage, (), JsonMessage, ()>,
    pub samples: Subscriber<Service, Sample, ()>,
    pub status: Subscriber<Service, JsonMessage, ()>,
}

impl Ipc {
    pub fn new(ns: &str) -> Ipc {
        let names = Names::new(ns);
        let node = ipc::node(&format!("test-client-{}", std::process::id())).unwrap();
        let client = ipc::control(&node, &names.acquisition_control()).unwrap().client_builder().create().unwrap();
        let samples = ipc::samples(&node, &names.samples()).unwrap().subscriber_builder().create().unwrap();
        let status = ipc::status(&node, &names.acquisition_status()).unwrap().subscriber_builder().create().unwrap();
        Ipc { names, node, client, samples, status }
    }

    /// A request and its reply (retried while no server answers, up to 10 s).
    pub fn call(&self, request: &AcquisitionRequest) -> Reply {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match ipc::call(&self.node, &self.client, request, Duration::from_secs(3)) {
                Ok(r) => return r,
                Err(e) if Instant::now() < deadline => {
                    let _ = e;
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => panic!("no reply to {request:?}: {e}"),
            }
        }
    }

    /// Every sample waiting.
    pub fn drain(&self, out: &mut Vec<Sample>) {
        while let Some(s) = self.samples.receive().unwrap() {
            out.push(*s.payload());
        }
    }

    /// The newest status, waiting up to `timeout` for one satisfying `pred`.
    pub fn wait_status(
        &self,
        timeout: Duration,
        pred: impl Fn(&AcquisitionStatus) -> bool,
    ) -> Option<AcquisitionStatus> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            while let Some(m) = self.status.receive().unwrap() {
                if let Ok(s) = m.payload().decode::<AcquisitionStatus>()
                    && pred(&s)
                {
                    return Some(s);
                }
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }
}

/// The `done` value of a reply, panicking on an error.
pub fn done(reply: Reply) -> serde_json::Value {
    match reply {
        Reply::Done { value } => value,
        Reply::Error(e) => panic!("error reply: {e:?}"),
    }
}

/// A calibration document from the simulator's true imperfections: matrix A⁻¹, offset o.
pub fn true_calibration(truth: &Path) -> serde_json::Value {
    let (header, _) = magtrack_simulator::read_truth(truth).unwrap();
    let sensors: Vec<serde_json::Value> = header
        .sensors
        .iter()
        .map(|s| {
            let e = s.error();
            let inv = e.matrix.try_inverse().unwrap();
            serde_json::json!({
                "index": s.index,
                "offset_ut": s.offset_ut,
                "matrix": magtrack_simulator::truth::rows(&inv),
            })
        })
        .collect();
    serde_json::json!({"format": "magtrack-calibration", "version": 1, "created_utc": "test", "sensors": sensors})
}

/// A temporary directory for a test.
pub fn tempdir() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

pub fn path_str(p: &Path) -> String {
    p.display().to_string()
}

pub fn pbuf(p: &Path, name: &str) -> PathBuf {
    p.join(name)
}
