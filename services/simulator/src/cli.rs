//! The simulator's command line (`magtrack-simulator`, and `magtrack up` runs the same): a board
//! on a pseudo-terminal (first stdout line `device /dev/pts/N`, again after each reconnect), or
//! `--csv` for an offline samples CSV.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::{Scenario, SimConfig, SimEvent, Window};
use anyhow::Context;
use clap::Parser;
use magtrack_process::Shutdown;

/// A simulated magtrack magnetometer board (protocol v1) with ground truth.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Cli {
    /// Built-in scenario (static, circular, helical, eye, calibration, refine, refine-eye,
    /// eye-real-magnets, eye-room) or a scenario TOML file.
    #[arg(long, default_value = "static")]
    scenario: String,
    /// Configuration TOML (sensor array, assembly, reference pose); the shipped defaults if absent.
    #[arg(long)]
    geometry: Option<PathBuf>,
    /// Seed of every random choice (imperfections, noise, eye schedule, faults).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seed of the board alone (imperfections, residuals, serial number; overrides the
    /// scenario's `board_seed`): another --seed with the same --board-seed is another session of
    /// the same board.
    #[arg(long)]
    board_seed: Option<u64>,
    /// Device time per real time (e.g. 10 = ten times faster than real time).
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Keep a symlink here pointing at the current pty.
    #[arg(long)]
    link: Option<PathBuf>,
    /// Ground-truth JSON-lines file.
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Write the board's factory calibration (the document that inverts its true sensor
    /// imperfections, for the acquisition's --calibration) to this file before starting.
    #[arg(long)]
    factory_calibration: Option<PathBuf>,
    /// Offline mode: write a samples CSV (calibrated field + noise) and exit.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Samples to write in the offline mode.
    #[arg(long, default_value_t = 1000)]
    samples: u64,
    /// Sample rate of the offline mode, Sa/s.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u16).range(1..))]
    rate: u16,
    /// Per-axis noise σ of one conversion, µT (overrides the scenario).
    #[arg(long)]
    noise_ut: Option<f64>,
    /// Fault: probability that a sample is not sent (overrides the scenario).
    #[arg(long)]
    drop_rate: Option<f64>,
    /// Fault: probability per byte sent of being corrupted (overrides the scenario).
    #[arg(long)]
    corrupt_rate: Option<f64>,
    /// Fault: no data from AT_S for DURATION_S (device time); repeatable, adds to the scenario's.
    #[arg(long, value_parser = Window::parse)]
    stall: Vec<Window>,
    /// Fault: pty closed at AT_S, a new one after DURATION_S; repeatable, adds to the scenario's.
    #[arg(long, value_parser = Window::parse)]
    disconnect: Vec<Window>,
    /// Fault: no data from AT_S for DURATION_S, after which the assembly is elsewhere (shifted and
    /// turned: the scenario's dropout_shift_mm, dropout_turn_deg); repeatable, adds to the scenario's.
    #[arg(long, value_parser = Window::parse)]
    dropout: Vec<Window>,
}

fn config_from(cli: &Cli) -> anyhow::Result<SimConfig> {
    let mut scenario = Scenario::load(&cli.scenario)?;
    if let Some(n) = cli.noise_ut {
        scenario.sensors.noise_ut = Some(n);
    }
    if let Some(b) = cli.board_seed {
        scenario.sensors.board_seed = Some(b);
    }
    if let Some(p) = cli.drop_rate {
        scenario.faults.drop_rate = p;
    }
    if let Some(p) = cli.corrupt_rate {
        scenario.faults.corrupt_byte_rate = p;
    }
    scenario.faults.stalls.extend(cli.stall.iter().copied());
    scenario.faults.disconnects.extend(cli.disconnect.iter().copied());
    scenario.faults.dropouts.extend(cli.dropout.iter().copied());
    scenario.validate()?;
    let physics = match &cli.geometry {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            magtrack_physics::Config::from_toml(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => magtrack_physics::Config::defaults(),
    };
    anyhow::ensure!(cli.speed.is_finite() && cli.speed > 0.0, "--speed must be a positive number");
    Ok(SimConfig {
        scenario,
        physics,
        seed: cli.seed,
        speed: cli.speed,
        link: cli.link.clone(),
        truth: cli.truth.clone(),
    })
}

fn run(cli: &Cli, shutdown: Shutdown) -> anyhow::Result<()> {
    // Nothing in the options heals by restarting.
    let config = config_from(cli).map_err(|e| magtrack_process::ConfigError::new(format!("{e:#}")))?;
    if let Some(path) = &cli.factory_calibration {
        let sampler = crate::Sampler::new(&config.scenario, &config.physics, config.seed, false)?;
        let mut doc =
            crate::truth::factory_calibration(&sampler.truth_header()).context("a sensor matrix is singular")?;
        // Whose it is: the acquisition applies a calibration to its own board only.
        doc["board_serial"] = config.board_info().serial_text().into();
        let tmp = path.with_extension("tmp");
        std::fs::write(&tmp, serde_json::to_string_pretty(&doc)?)
            .with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))?;
    }
    if let Some(csv) = &cli.csv {
        crate::run_offline(&config, cli.rate, cli.samples, csv)?;
        tracing::info!(samples = cli.samples, csv = %csv.display(), "samples written");
        return Ok(());
    }
    let summary = crate::run(&config, &shutdown, &mut |event| {
        if let SimEvent::Device(path) = event {
            let mut out = std::io::stdout().lock();
            let _ = writeln!(out, "device {}", path.display());
            let _ = out.flush();
        }
    })?;
    tracing::info!(?summary, "stopped");
    Ok(())
}

/// Runs the command line `args` (the program name first) to its exit code.
pub fn main(args: impl IntoIterator<Item = std::ffi::OsString>) -> ExitCode {
    let cli = Cli::parse_from(args);
    magtrack_process::service_main("magtrack-simulator", |shutdown| run(&cli, shutdown))
}
