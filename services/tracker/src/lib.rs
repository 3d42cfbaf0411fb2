//! magtrack-tracker: subscribes to `magtrack/samples`, fits every sample in order (beyond a
//! latency bound it skips the oldest, and each pose counts what it lacks), publishes
//! `magtrack/poses`, serves `magtrack/tracker/control` and publishes `magtrack/tracker/status`.

/// The queue of received samples and the latency bound.
pub mod backlog;
/// The command line and the process set-up.
pub mod cli;
/// One sample in, one pose out, and the control requests (free of IPC).
pub mod engine;
/// The self-calibration wizard's live measure of the motion's excitation.
pub mod excitation;
/// The one projection of a fit onto the published `Pose`.
pub mod pose;
/// Whether the board calibration has gone stale (a minute of residual above the model's).
pub mod staleness;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use magtrack_physics::{AmbientModel, Config as PhysicsConfig, DisturbanceOptions, Structure};
use magtrack_process::{SavedSettings, Shutdown};
use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::control::{ControlError, ErrorKind, Reply, TrackMode, TrackerRequest, TrackerStatus};
use magtrack_wire::payload::{POSE_DISTURBED, POSE_LOCKED};
use magtrack_wire::saved::SettingSource;
use magtrack_wire::{JsonMessage, Names, ipc};

use crate::backlog::Backlog;
use crate::engine::{Engine, Outcome};
use crate::staleness::Staleness;

/// The tracker's configuration.
#[derive(Debug, Clone, clap::Args)]
pub struct Config {
    /// Namespace of the iceoryx2 services (default: $MAGTRACK_NAMESPACE, else none).
    #[arg(long)]
    pub namespace: Option<String>,
    /// Configuration TOML (sensor array, assembly); the shipped defaults if absent.
    #[arg(long)]
    pub geometry: Option<PathBuf>,
    /// Structure JSON (magtrack-structure v1) to start with.
    #[arg(long)]
    pub structure: Option<PathBuf>,
    /// Fit mode at start: 15, 9 or auto.
    #[arg(long, default_value = "auto", value_parser = parse_mode)]
    pub mode: TrackMode,
    /// Longest sleep between polls when no sample wakes the tracker, µs: bounds the delay of
    /// control replies and of samples from publishers that do not notify.
    #[arg(long, default_value_t = 5000)]
    pub poll_us: u64,
    /// The latency bound, ms: the tracker fits every sample in order, and skips (oldest first)
    /// those that waited longer than this since their publication (0: fit only the newest).
    #[arg(long, default_value_t = backlog::DEFAULT_MAX_BACKLOG_MS, value_parser = clap::value_parser!(u64).range(0..=10_000))]
    pub max_backlog_ms: u64,
    /// Status publications per second.
    #[arg(long, default_value_t = 2.0)]
    pub status_hz: f64,
    /// The field-disturbance flag's threshold on the normalised residual over the last 10 fits,
    /// σ (0: from the χ² distribution, at a false-alarm rate of 10⁻⁹ a window: ≈ 1.36 σ for
    /// 9-parameter fits of 8 sensors, 1.47 σ for 15).
    #[arg(long, default_value_t = 0.0, value_parser = parse_disturbance_sigma)]
    pub disturbance_sigma: f64,
    /// The ambient field the fits assume: uniform (the paper's), gradient (plus a first-order
    /// gradient estimated over the last 0.1 s), or auto (the gradient where the data need it).
    #[arg(long, default_value = "auto", value_parser = parse_ambient)]
    pub ambient: AmbientModel,
    /// State folder: the settings changed at run time (mode, structure, gaze reference, filter,
    /// sensor offsets) are saved there as they change and restored at start (default: none,
    /// nothing saved).
    #[arg(long)]
    pub state: Option<PathBuf>,
    /// A profile (in the state folder's profiles/) to put in effect at start, over the saved
    /// settings: its structure, gaze reference and filter (then saved as any change is).
    #[arg(long, requires = "state")]
    pub profile: Option<String>,
}

/// Where a tracker setting that is not saved came from.
fn configured_source(config: &Config, key: &str) -> SettingSource {
    let given = match key {
        "mode" => config.mode != TrackMode::Auto,
        "structure" => config.structure.is_some(),
        "ambient" => config.ambient != AmbientModel::Auto,
        _ => false,
    };
    if given { SettingSource::File } else { SettingSource::Default }
}

fn parse_ambient(text: &str) -> Result<AmbientModel, String> {
    text.parse()
}

fn parse_disturbance_sigma(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(v) if v == 0.0 || (1.0..=1000.0).contains(&v) => Ok(v),
        _ => Err(format!("{text:?}: give 0 (from the χ² distribution) or a threshold of 1–1000 σ")),
    }
}

fn parse_mode(text: &str) -> Result<TrackMode, String> {
    text.parse::<TrackMode>().map_err(|e| e.detail)
}

/// Runs the tracker until `shutdown` is set.
pub fn run(config: Config, shutdown: Shutdown) -> anyhow::Result<()> {
    // The geometry and the starting structure: what fails here does not heal by a restart.
    let (geometry, mut engine) = (|| -> anyhow::Result<_> {
        let physics = match &config.geometry {
            Some(path) => PhysicsConfig::from_toml(
                &std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?,
            )
            .with_context(|| format!("in {}", path.display()))?,
            None => PhysicsConfig::defaults(),
        };
        let geometry = physics.geometry()?;
        tracing::info!(field_model = geometry.field_model().name().as_str(), "tracker field model");
        for note in physics.assembly.magnet_notes() {
            if note.contains("WARNING") {
                tracing::warn!("{note}");
            } else {
                tracing::info!("{note}");
            }
        }
        let configured = Structure::new(physics.assembly.structure()?);
        let disturbance = DisturbanceOptions {
            threshold_sigma: (config.disturbance_sigma > 0.0).then_some(config.disturbance_sigma),
            ..DisturbanceOptions::default()
        };
        let mut engine =
            Engine::new(&geometry, configured, config.mode).with_disturbance(disturbance).with_ambient(config.ambient);
        if let Some(path) = &config.structure {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            let value: serde_json::Value =
                serde_json::from_str(&text).with_context(|| format!("in {}", path.display()))?;
            if let Outcome::Now(Reply::Error(e)) = engine.request(TrackerRequest::PutStructure { structure: value }) {
                anyhow::bail!("{}: {}", path.display(), e.detail);
            }
        }
        Ok((geometry, engine))
    })()
    .map_err(|e| magtrack_process::ConfigError::new(format!("{e:#}")))?;
    // The saved settings override the configuration's; one that no longer applies is dropped.
    let mut saved = SavedSettings::open(config.state.as_deref(), "tracker");
    for (key, value) in saved.restored() {
        match engine.restore_setting(&key, value) {
            Ok(()) => tracing::info!(setting = key.as_str(), "restored"),
            Err(why) => saved.reject(&key, &why),
        }
    }
    saved.observe(engine.saved_settings());
    if let (Some(name), Some(dir)) = (&config.profile, &config.state) {
        // A missing or refused profile is the configuration's fault: no restart heals it.
        let store = magtrack_process::profiles::ProfileStore::new(dir);
        let doc = store
            .get(name)
            .map_err(|e| magtrack_process::ConfigError::new(format!("--profile {name}: {e}")))?
            .ok_or_else(|| {
                let known = store.list().unwrap_or_default();
                magtrack_process::ConfigError::new(format!(
                    "--profile {name}: no such profile in {}; there are: {}",
                    dir.join("profiles").display(),
                    if known.is_empty() { "none".into() } else { known.join(", ") }
                ))
            })?;
        let settings = magtrack_process::profiles::profile_settings(&doc)
            .map_err(|e| magtrack_process::ConfigError::new(format!("--profile {name}: {e}")))?;
        if let Outcome::Now(Reply::Error(e)) =
            engine.request(TrackerRequest::ApplyProfile { settings, check_only: false })
        {
            return Err(magtrack_process::ConfigError::new(format!("--profile {name}: {}", e.detail)).into());
        }
        tracing::info!(profile = name.as_str(), "profile applied");
        saved.observe(engine.saved_settings());
    }
    let geometry_source = config
        .geometry
        .as_ref()
        .map_or_else(|| magtrack_wire::control::SHIPPED_GEOMETRY.to_owned(), |p| p.display().to_string());
    let names = config.namespace.as_deref().map(Names::new).unwrap_or_else(Names::from_env);
    let node = ipc::node("magtrack-tracker")?;
    let subscriber = ipc::samples(&node, &names.samples())?
        .subscriber_builder()
        .buffer_size(ipc::STREAM_BUFFER)
        .create()
        .map_err(|e| anyhow::anyhow!("samples subscriber: {e:?}"))?;
    let publisher =
        ipc::StreamPublisher::new(&ipc::poses(&node, &names.poses())?, &ipc::wake(&node, &names.poses_wake())?)?;
    let wake = ipc::wake(&node, &names.samples_wake())?
        .listener_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("samples wake listener: {e:?}"))?;
    let status = ipc::status(&node, &names.tracker_status())?
        .publisher_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("status publisher: {e:?}"))?;
    let server = ipc::control(&node, &names.tracker_control())?
        .server_builder()
        .create()
        .map_err(|e| anyhow::anyhow!("control server: {e:?}"))?;
    tracing::info!(services = %names.poses(), "tracker running");

    let mut pending = Vec::new();
    let mut poses = 0u64;
    let mut backlog = Backlog::new(config.max_backlog_ms);
    let status_period = Duration::from_secs_f64(1.0 / config.status_hz.clamp(0.1, 10.0));
    let mut next_status = Instant::now();
    let mut window = RateWindow::default();
    let mut staleness = Staleness::default();
    while !shutdown.is_requested() {
        // Everything waiting leaves the subscriber's buffer at once (it overwrites its oldest
        // when full); one fit per turn keeps control and status responsive under a backlog.
        while let Some(sample) = subscriber.receive().map_err(|e| anyhow::anyhow!("receive: {e:?}"))? {
            backlog.push(*sample.payload());
        }
        let mut busy = false;
        if let Some((sample, skipped)) = backlog.next(monotonic_ns()) {
            busy = true;
            let (pose, completions) = engine.process(&sample, skipped, monotonic_ns);
            let undisturbed_lock = pose.status == POSE_LOCKED && pose.flags & POSE_DISTURBED == 0;
            staleness.push(pose.device_time_us, pose.residual_sigma, undisturbed_lock);
            publisher.send(pose)?;
            poses += 1;
            window.add(pose.iterations);
            if !completions.is_empty() {
                saved.observe(engine.saved_settings());
            }
            for c in completions {
                if let Some(i) = pending.iter().position(|(id, _)| *id == c.id) {
                    let (_, request): (u64, _) = pending.swap_remove(i);
                    respond(&request, &c.reply);
                }
            }
        }
        while let Some(request) = server.receive().map_err(|e| anyhow::anyhow!("control: {e:?}"))? {
            busy = true;
            match request.payload().decode::<TrackerRequest>() {
                Ok(req) => match engine.request(req) {
                    Outcome::Now(reply) => {
                        // Saved before the reply: a setting acknowledged survives a kill.
                        saved.observe(engine.saved_settings());
                        respond(&request, &reply)
                    }
                    Outcome::Deferred(id) => pending.push((id, request)),
                },
                Err(e) => respond(
                    &request,
                    &Reply::Error(ControlError::new(ErrorKind::InvalidValue, format!("not a tracker request: {e}"))),
                ),
            }
        }
        // Collections cancelled or over their time bound: answer their requests now.
        for c in engine.take_ended() {
            if let Some(i) = pending.iter().position(|(id, _)| *id == c.id) {
                let (_, request): (u64, _) = pending.swap_remove(i);
                respond(&request, &c.reply);
            }
        }
        // A client that gave up on a collecting request: forget the request (the collection
        // goes on, shown in the status, until done, cancelled or over its time bound).
        pending.retain(|(_, request)| request.is_connected());
        if Instant::now() >= next_status {
            next_status += status_period;
            // What the tracker found on its own (the auto mode's structure and axes).
            saved.observe(engine.saved_settings());
            let (rate, iterations) = window.take();
            let doc = TrackerStatus {
                time_monotonic_ns: monotonic_ns(),
                pid: std::process::id(),
                state: engine.state(),
                mode: engine.mode(),
                fitting: engine.fitting(),
                fit_rate_hz: rate,
                skipped: backlog.skipped_total(),
                max_backlog_ms: config.max_backlog_ms,
                lock_losses: engine.lock_losses(),
                mean_iterations: iterations,
                structure_known: engine.structure_known(),
                gaze_reference: engine.gaze_reference(),
                gaze_target: engine.gaze_target(),
                poses,
                field_model: geometry.field_model().name().as_str().to_owned(),
                geometry: geometry_source.clone(),
                sensor_offsets_mm: engine.sensor_offsets_mm().map(<[_]>::to_vec),
                operations: engine.operations(),
                filter: engine.filter_settings(),
                sensors_mm: engine.geometry().sensors_mm().iter().map(|p| [p.x, p.y, p.z]).collect(),
                noise_ut: Some(engine.geometry().noise_ut()),
                disturbance: engine.disturbance(),
                ambient: Some(engine.ambient()),
                saved_state: saved.status(|key| configured_source(&config, key)),
                calibration_stale: staleness.suggestion(engine.disturbance().is_some_and(|d| d.disturbed)),
            };
            if let Ok(message) = JsonMessage::encode(&doc) {
                let _ = status.send_copy(message);
            }
        }
        if !busy {
            // Sleep until the next sample wakes us; the timeout bounds how late control
            // requests, status and samples of a publisher that does not notify are seen.
            let until_status = next_status.saturating_duration_since(Instant::now());
            // A signal interrupts the wait; the shutdown flag is checked at the loop's top.
            let _ = ipc::wait_for_wake(&wake, until_status.min(Duration::from_micros(config.poll_us)));
        }
    }
    tracing::info!(poses, skipped = backlog.skipped_total(), "tracker stopped");
    Ok(())
}

fn respond(request: &ipc::ActiveControlRequest, reply: &Reply) {
    if let Err(e) = ipc::reply(request, reply) {
        tracing::warn!("reply not sent: {e}");
    }
}

/// Fits and iterations over the time since the last `take`.
#[derive(Debug)]
struct RateWindow {
    since: Instant,
    fits: u64,
    iterations: u64,
}

impl Default for RateWindow {
    fn default() -> Self {
        Self { since: Instant::now(), fits: 0, iterations: 0 }
    }
}

impl RateWindow {
    fn add(&mut self, iterations: u32) {
        self.fits += 1;
        self.iterations += iterations as u64;
    }

    /// (fits per second, mean iterations), and a new window.
    fn take(&mut self) -> (f64, f64) {
        let dt = self.since.elapsed().as_secs_f64().max(1e-3);
        let out = (self.fits as f64 / dt, if self.fits > 0 { self.iterations as f64 / self.fits as f64 } else { 0.0 });
        *self = Self::default();
        out
    }
}
