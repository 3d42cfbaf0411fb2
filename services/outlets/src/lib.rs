//! magtrack-outlets: subscribes to `magtrack/poses` (and `magtrack/samples`) and feeds the outlets
//! that are enabled — Lab Streaming Layer, OpenTrack UDP, OSC, Zenoh, poses CSV files — serves
//! `magtrack/outlets/control` and publishes `magtrack/outlets/status`. A failing outlet is shown, never stops the others.

/// The command line.
pub mod cli;
/// The crate's error type.
pub mod error;
/// Lab Streaming Layer through liblsl, loaded at run time.
pub mod lsl;
/// The LSL streams' pushes, on a thread of their own.
pub mod lsl_pusher;
/// From a pose to OpenTrack's six values, VRChat's gaze angles and the LSL streams' samples.
pub mod mapping;
/// The outlets together, free of IPC.
pub mod outlets;
/// A poses CSV written as the poses come.
pub mod pose_file;
/// A UDP destination that survives its faults.
pub mod udp;
/// A Zenoh session publishing the poses and samples, with a status queryable.
pub mod zenoh_link;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use magtrack_process::{ConfigError, Shutdown};
use magtrack_wire::control::{ControlError, ErrorKind, Reply, TrackerStatus};
use magtrack_wire::outlets::{OutletsRequest, OutletsSettings};
use magtrack_wire::{JsonMessage, Names, ipc};

use crate::outlets::Outlets;
pub use error::{Error, Result};

/// The outlets service's configuration.
#[derive(Debug, Clone, clap::Args)]
pub struct Config {
    /// Namespace of the iceoryx2 services (default: $MAGTRACK_NAMESPACE, else none).
    #[arg(long)]
    pub namespace: Option<String>,
    /// A TOML file whose `[outlets]` table sets the outlets (`magtrack up`'s file will do: other
    /// tables are ignored); every outlet off, the file outlet's folder "poses", if absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Longest sleep between polls when no pose wakes the service, µs.
    #[arg(long, default_value_t = 5000)]
    pub poll_us: u64,
    /// Status publications per second.
    #[arg(long, default_value_t = 2.0)]
    pub status_hz: f64,
    /// State folder: the outlets' settings changed at run time are saved there as they change
    /// and restored at start, over the configuration's (default: none, nothing saved).
    #[arg(long)]
    pub state: Option<PathBuf>,
}

/// The `[outlets]` table of the TOML `text` (defaults where it or a key is absent), checked.
pub fn settings_from_toml(text: &str) -> anyhow::Result<OutletsSettings> {
    #[derive(serde::Deserialize)]
    struct File {
        #[serde(default)]
        outlets: OutletsSettings,
    }
    let file: File = toml::from_str(text)?;
    file.outlets.validate().map_err(|e| match e.field {
        Some(f) => anyhow::anyhow!("outlets.{f}: {}", e.detail),
        None => anyhow::anyhow!("outlets: {}", e.detail),
    })?;
    Ok(file.outlets)
}

impl Config {
    fn settings(&self) -> anyhow::Result<OutletsSettings> {
        match &self.config {
            None => Ok(OutletsSettings::default()),
            Some(path) => {
                let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
                settings_from_toml(&text).with_context(|| format!("in {}", path.display()))
            }
        }
    }
}

/// What the outlets read of the acquisition's status (`AcquisitionStatus`): the sample rate in
/// effect, the LSL streams' nominal rate.
#[derive(serde::Deserialize)]
struct RateInEffect {
    config: RateConfig,
}

#[derive(serde::Deserialize)]
struct RateConfig {
    rate_hz: u32,
}

/// How often the other services' status documents are read.
const STATUS_READ_EVERY: Duration = Duration::from_millis(50);

/// Runs the outlets until `shutdown` is set.
pub fn run(config: Config, shutdown: Shutdown) -> anyhow::Result<()> {
    let settings = config.settings().map_err(|e| ConfigError::new(format!("{e:#}")))?;
    let names = config.namespace.as_deref().map(Names::new).unwrap_or_else(Names::from_env);
    let node = ipc::node("magtrack-outlets")?;
    let poses = ipc::poses(&node, &names.poses())?
        .subscriber_builder()
        .buffer_size(ipc::STREAM_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("poses subscriber: {e:?}"))?;
    // Drained always (a few µs a sample); published only by the Zenoh outlet.
    let samples = ipc::samples(&node, &names.samples())?
        .subscriber_builder()
        .buffer_size(ipc::STREAM_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("samples subscriber: {e:?}"))?;
    let wake = ipc::wake(&node, &names.poses_wake())?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("poses wake listener: {e:?}"))?;
    let tracker_status = ipc::status(&node, &names.tracker_status())?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("tracker status subscriber: {e:?}"))?;
    let acquisition_status = ipc::status(&node, &names.acquisition_status())?
        .subscriber_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("acquisition status subscriber: {e:?}"))?;
    let status = ipc::status(&node, &names.outlets_status())?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("status publisher: {e:?}"))?;
    let server = ipc::control(&node, &names.outlets_control())?
        .server_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("control server: {e:?}"))?;
    tracing::info!(service = %names.outlets_control(), "outlets running");

    let mut outlets = Outlets::new(settings, &names);
    outlets.restore(config.state.as_deref(), Instant::now());
    let mut field_model = String::new();
    // The other services' last status documents, for the Zenoh status queryable.
    let (mut acquisition_doc, mut tracker_doc) = (serde_json::Value::Null, serde_json::Value::Null);
    let status_period = Duration::from_secs_f64(1.0 / config.status_hz.clamp(0.1, 10.0));
    let mut next_status = Instant::now();
    let mut last_status_read: Option<Instant> = None;
    while !shutdown.is_requested() {
        // Poses first: their datagrams are the latency-bound ones; the samples (for Zenoh and
        // LSL's field stream) follow in the same wake.
        while let Some(sample) = poses.receive().map_err(|e| anyhow::anyhow!("receive: {e:?}"))? {
            outlets.offer(sample.payload(), &field_model, Instant::now());
        }
        while let Some(sample) = samples.receive().map_err(|e| anyhow::anyhow!("receive samples: {e:?}"))? {
            outlets.offer_sample(sample.payload(), Instant::now());
        }
        outlets.flush();
        // The other services' statuses change seldom: read at most every STATUS_READ_EVERY
        // (each receive also walks the port's connections).
        if last_status_read.is_none_or(|t| t.elapsed() >= STATUS_READ_EVERY) {
            last_status_read = Some(Instant::now());
            while let Some(m) = tracker_status.receive().map_err(|e| anyhow::anyhow!("tracker status: {e:?}"))? {
                if let Ok(doc) = m.payload().decode::<serde_json::Value>() {
                    if let Ok(s) = serde_json::from_value::<TrackerStatus>(doc.clone()) {
                        field_model = s.field_model;
                    }
                    tracker_doc = doc;
                }
            }
            while let Some(m) =
                acquisition_status.receive().map_err(|e| anyhow::anyhow!("acquisition status: {e:?}"))?
            {
                if let Ok(doc) = m.payload().decode::<serde_json::Value>() {
                    if let Ok(s) = serde_json::from_value::<RateInEffect>(doc.clone()) {
                        outlets.set_rate_hz(f64::from(s.config.rate_hz));
                    }
                    acquisition_doc = doc;
                }
            }
        }
        let now = Instant::now();
        while let Some(request) = server.receive().map_err(|e| anyhow::anyhow!("control: {e:?}"))? {
            let reply = match request.payload().decode::<OutletsRequest>() {
                Ok(r) => outlets.request(r, now),
                Err(e) => {
                    Reply::Error(ControlError::new(ErrorKind::InvalidValue, format!("not an outlets request: {e}")))
                }
            };
            if let Err(e) = ipc::reply(&request, &reply) {
                tracing::warn!("reply not sent: {e}");
            }
        }
        outlets.tick(now);
        if now >= next_status {
            next_status += status_period;
            if next_status < now {
                next_status = now + status_period;
            }
            let document = outlets.status();
            let system =
                serde_json::json!({"acquisition": acquisition_doc, "tracker": tracker_doc, "outlets": document});
            outlets.set_queryable_status(system.to_string());
            if let Ok(message) = JsonMessage::encode(&document) {
                let _ = status.send_copy(message);
            }
        }
        // Straight back to the wait: a pose published meanwhile left its wake pending (a second
        // pass over every port after each pose cost more than the pose's outlets).
        let until_status = next_status.saturating_duration_since(Instant::now());
        let _ = ipc::wait_for_wake(&wake, until_status.min(Duration::from_micros(config.poll_us)));
    }
    outlets.close(Instant::now());
    let s = outlets.status();
    tracing::info!(received = s.poses_received, missed = s.poses_missed, "outlets stopped");
    Ok(())
}
