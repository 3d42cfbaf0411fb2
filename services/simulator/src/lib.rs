//! magtrack-simulator: a simulated magnetometer board speaking protocol v1 on a pseudo-terminal,
//! with seeded sensor imperfections, scenarios, faults and ground truth, and an offline CSV mode.
//! Other crates start it in-process (`Simulator::start`) or spawn the binary.

/// The command line and the process set-up.
pub mod cli;
/// The emulated board: commands, DATA on a device clock, faults on the link.
pub mod emulated_board;
/// The pseudo-terminal standing in for the board's USB serial device.
pub mod link;
/// The true state of the world at device time t, per scenario kind.
pub mod motion;
/// The offline mode: a scenario as a samples CSV and its truth.
pub mod offline;
/// The room: head motion, a gradient, magnetised objects.
pub mod room;
/// One sample: the world, the true field per sensor, the readings.
pub mod sampler;
/// Scenario files and presets.
pub mod scenario;
/// The sensor model: offsets, gains, misalignment, residuals, position errors, noise, quantisation.
pub mod sensor;
/// Ground truth as JSON lines.
pub mod truth;

use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::Context;
use magtrack_board::{BoardInfo, FirmwareVersion, PROTOCOL_VERSION, SENSORS};
use magtrack_process::Shutdown;

pub use emulated_board::{BoardOptions, RunSummary, SimEvent, run_board};
pub use offline::write_samples_csv;
pub use sampler::{Measurement, Sampler};
pub use scenario::{FaultSpec, MagnetFieldSpec, MotionSpec, Scenario, TrueField, Window};
pub use sensor::{ResidualError, SensorError, SensorModel};
pub use truth::{TruthFrame, TruthHeader, TruthLine, TruthWriter, read_truth, truth_frames};

/// Everything a simulator run needs.
#[derive(Clone, Debug)]
pub struct SimConfig {
    pub scenario: Scenario,
    /// Sensor array, assembly and reference pose (magtrack-physics configuration).
    pub physics: magtrack_physics::Config,
    pub seed: u64,
    /// Device time per real time (live mode).
    pub speed: f64,
    /// Stable symlink to the current pty (live mode).
    pub link: Option<PathBuf>,
    /// Ground-truth JSON-lines file.
    pub truth: Option<PathBuf>,
}

impl SimConfig {
    /// A scenario with the shipped physics defaults, seed 1, real time, no link, no truth.
    pub fn new(scenario: Scenario) -> SimConfig {
        SimConfig {
            scenario,
            physics: magtrack_physics::Config::defaults(),
            seed: 1,
            speed: 1.0,
            link: None,
            truth: None,
        }
    }

    /// The INFO the simulated board reports; the serial number derives from the board's seed.
    pub fn board_info(&self) -> BoardInfo {
        BoardInfo {
            protocol_version: PROTOCOL_VERSION,
            firmware: FirmwareVersion { major: 0, minor: 1, patch: 0 },
            sensor_count: SENSORS as u8,
            serial_number: 0x5349_4d00_0000_0000
                | (self.scenario.sensors.board_seed.unwrap_or(self.seed) & 0xFFFF_FFFF),
        }
    }
}

/// Runs the live board until `shutdown` is set (the binary's main loop).
pub fn run(config: &SimConfig, shutdown: &Shutdown, on_event: &mut dyn FnMut(&SimEvent)) -> anyhow::Result<RunSummary> {
    let mut sampler = Sampler::new(&config.scenario, &config.physics, config.seed, false)?;
    let mut truth = match &config.truth {
        Some(path) => {
            let mut w = TruthWriter::create(path)?;
            w.write(&TruthLine::Sensors(sampler.truth_header()))?;
            Some(w)
        }
        None => None,
    };
    let options = BoardOptions {
        speed: config.speed,
        faults: config.scenario.faults.clone(),
        link: config.link.clone(),
        info: config.board_info(),
        seed: config.seed,
    };
    run_board(&mut sampler, &options, truth.as_mut(), shutdown.flag(), on_event)
}

/// The offline mode: `samples` samples at `rate_hz` to a samples CSV (and the truth file).
pub fn run_offline(config: &SimConfig, rate_hz: u16, samples: u64, csv: &Path) -> anyhow::Result<()> {
    let mut sampler = Sampler::new(&config.scenario, &config.physics, config.seed, true)?;
    let mut truth = config.truth.as_deref().map(TruthWriter::create).transpose()?;
    write_samples_csv(&mut sampler, rate_hz, samples, csv, truth.as_mut())
}

/// A live simulator on its own thread, for other crates' tests.
#[derive(Debug)]
pub struct Simulator {
    shutdown: Shutdown,
    events: mpsc::Receiver<SimEvent>,
    device: PathBuf,
    thread: Option<JoinHandle<anyhow::Result<RunSummary>>>,
}

impl Simulator {
    /// Starts the board and waits (up to 5 s) for its first pty.
    pub fn start(config: SimConfig) -> anyhow::Result<Simulator> {
        let shutdown = Shutdown::new();
        let (tx, events) = mpsc::channel();
        let thread = std::thread::Builder::new().name("simulator".into()).spawn({
            let shutdown = shutdown.clone();
            move || run(&config, &shutdown, &mut |e| drop(tx.send(e.clone())))
        })?;
        let mut sim = Simulator { shutdown, events, device: PathBuf::new(), thread: Some(thread) };
        match sim.events.recv_timeout(Duration::from_secs(5)) {
            Ok(SimEvent::Device(path)) => sim.device = path,
            _ => {
                let err = sim.stop().err();
                return Err(err.unwrap_or_else(|| anyhow::anyhow!("the simulator opened no pty")));
            }
        }
        Ok(sim)
    }

    /// The pty the board was last seen on.
    pub fn device(&self) -> &Path {
        &self.device
    }

    /// The next event (a disconnect, a new pty), waiting up to `timeout`.
    pub fn next_event(&mut self, timeout: Duration) -> Option<SimEvent> {
        let event = self.events.recv_timeout(timeout).ok()?;
        if let SimEvent::Device(path) = &event {
            self.device = path.clone();
        }
        Some(event)
    }

    /// Stops the board and returns its counters.
    pub fn stop(mut self) -> anyhow::Result<RunSummary> {
        self.shutdown.request();
        let thread = self.thread.take().context("already stopped")?;
        thread.join().map_err(|_| anyhow::anyhow!("the simulator thread panicked"))?
    }
}

impl Drop for Simulator {
    fn drop(&mut self) {
        self.shutdown.request();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}
