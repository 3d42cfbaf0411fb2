//! The service: its state on the main thread, the main loop (events, control, reconnection,
//! status at 2 Hz) and its shutdown.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use magtrack_board::{BoardConfig, BoardInfo};
use magtrack_process::{SavedSettings, Shutdown};
use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::control::{AcquisitionStatus, LinkState, RecordingState};
use magtrack_wire::saved::SettingSource;
use serde_json::{Value, json};
use tracing::{info, warn};

use crate::board_client::{BoardClient, BoardError};
use crate::calibration::Calibration;
use crate::config::{Config, SourceConfig};
use crate::link_health::{LinkMonitor, LinkView};
use crate::pipeline::{Pipeline, acquisition_config};
use crate::publish::Ports;
use crate::recorder::{self, Recorder};
use crate::recording::REPLAY_SOURCE_PREFIX;
use crate::refine_job::Refiner;
use crate::source::{self, DeviceLink, Event};

/// Longest the main loop waits for an event before it looks at control and status.
pub const LOOP_WAIT: Duration = Duration::from_millis(2);
/// Status interval (2 Hz).
pub const STATUS_INTERVAL: Duration = Duration::from_millis(500);
/// First reconnection delay; doubled after each failure up to `BACKOFF_MAX`.
pub const BACKOFF_MIN: Duration = Duration::from_millis(100);
/// Longest reconnection delay.
pub const BACKOFF_MAX: Duration = Duration::from_secs(1);
/// Events the source threads may queue.
pub const CHANNEL_BOUND: usize = 16_384;

/// Runs the service until `shutdown` is set.
pub fn run(config: Config, shutdown: Shutdown) -> anyhow::Result<()> {
    let ports = Ports::open(&config.names).map_err(|e| anyhow::anyhow!("cannot open the IPC services: {e}"))?;
    let mut acq = Acquisition::new(config)?;
    acq.run(&ports, shutdown.flag());
    acq.shutdown(&ports);
    Ok(())
}

/// The replay thread.
#[derive(Debug)]
pub struct Replay {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// The service's state, on the main thread.
#[derive(Debug)]
pub struct Acquisition {
    pub config: Config,
    pub tx: SyncSender<Event>,
    pub rx: Receiver<Event>,
    pub link: Option<DeviceLink>,
    pub link_gen: u64,
    pub board: BoardClient,
    pub info: Option<BoardInfo>,
    /// Settings applied at every connection (streaming = wanted on).
    pub wanted: BoardConfig,
    pub next_attempt: Instant,
    pub backoff: Duration,
    pub connected_once: bool,
    /// Why the device is not connected (the last open, connect or link error), for the status
    /// and to log each new reason once.
    pub not_connected_why: Option<String>,
    pub replay: Option<Replay>,
    pub pipe: Pipeline,
    /// The configured array (`--geometry`): what a refinement is made and installed for.
    pub geometry: magtrack_physics::Geometry,
    /// The self-calibration job.
    pub refiner: Refiner,
    last_status: Instant,
    link_monitor: LinkMonitor,
    /// The settings changed at run time, saved and restored (`--state`; none for a replay).
    saved: SavedSettings,
    /// The calibration `--calibration` gave: for the board it names, or any board if it names none.
    configured_calibration: Option<Calibration>,
    /// The board whose calibration was last put in effect at a connection (its serial).
    calibrated_board: Option<String>,
    /// Why the calibration in effect is not the connected board's own, if it is not.
    calibration_warning: Option<String>,
    /// The calibration in effect was put at run time with no board connected: the next board to
    /// connect takes it as its own.
    pub(crate) unclaimed_calibration: bool,
}

impl Acquisition {
    fn new(config: Config) -> anyhow::Result<Acquisition> {
        let (tx, rx) = std::sync::mpsc::sync_channel(CHANNEL_BOUND);
        let mut pipe = Pipeline::new(&config.board);
        pipe.physics = config.geometry.clone();
        let geometry = config.geometry.geometry()?;
        if let Some(path) = &config.calibration {
            pipe.settings.calibration = Some(Calibration::load(path)?);
            pipe.calibration_fixed = true;
            info!(file = %path.display(), "calibration loaded");
        }
        let mut replay = None;
        if let SourceConfig::Replay { path, as_fast_as_possible } = &config.source {
            pipe.settings.replay = true;
            let stop = Arc::new(AtomicBool::new(false));
            let thread = source::spawn_replay(
                path.clone(),
                *as_fast_as_possible,
                !pipe.calibration_fixed,
                tx.clone(),
                stop.clone(),
            )?;
            replay = Some(Replay { stop, thread: Some(thread) });
        }
        let now = Instant::now();
        let mut acq = Acquisition {
            wanted: config.board,
            config,
            tx,
            rx,
            link: None,
            link_gen: 0,
            board: BoardClient::default(),
            info: None,
            next_attempt: now,
            backoff: BACKOFF_MIN,
            connected_once: false,
            not_connected_why: None,
            replay,
            pipe,
            geometry,
            refiner: Refiner::default(),
            last_status: now - STATUS_INTERVAL,
            link_monitor: LinkMonitor::default(),
            saved: SavedSettings::open(None, "acquisition"),
            configured_calibration: None,
            calibrated_board: None,
            calibration_warning: None,
            unclaimed_calibration: false,
        };
        acq.configured_calibration = acq.pipe.settings.calibration.clone();
        if acq.replay.is_none() {
            acq.restore_saved();
        }
        acq.continue_recording();
        Ok(acq)
    }

    /// A recording the previous process left active (it died without a clean shutdown)
    /// continues in its next segment; the frames come once the device is connected, after
    /// the configuration record that connection writes.
    fn continue_recording(&mut self) {
        let folder = self.config.recordings.clone();
        // Segments whose creation a kill interrupted: never renamed, never listed.
        if let Ok(entries) = std::fs::read_dir(&folder) {
            for e in entries.flatten() {
                if e.file_name().to_str().is_some_and(|n| n.starts_with('.') && n.ends_with(".partial")) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let Some(marker) = recorder::read_marker(&folder) else { return };
        let segment =
            recorder::segments_in(&folder, &marker.name).last().map_or(1, |(_, k)| k + 1).max(marker.segment + 1);
        let header = self.pipe.recording_header(self.source_name(), None);
        match Recorder::start(&folder, &marker.name, segment, header, self.config.min_free_bytes) {
            Ok(r) => {
                info!(recording = marker.name, segment, "the active recording continues");
                self.pipe.recorder = Some(r);
            }
            Err(error) => {
                warn!(recording = marker.name, segment, "the active recording cannot continue: {}", error.detail);
                recorder::remove_marker(&folder);
                let state = RecordingState {
                    active: false,
                    file: None,
                    frames: 0,
                    bytes: 0,
                    name: Some(marker.name),
                    segments: segment - 1,
                    error: Some(error.detail.clone()),
                };
                self.pipe.failed = Some((state, error));
            }
        }
    }

    fn run(&mut self, ports: &Ports, shutdown: &AtomicBool) {
        while !shutdown.load(Ordering::Relaxed) {
            match self.rx.recv_timeout(LOOP_WAIT) {
                Ok(event) => {
                    self.dispatch(event, ports);
                    for _ in 0..4096 {
                        match self.rx.try_recv() {
                            Ok(event) => self.dispatch(event, ports),
                            Err(_) => break,
                        }
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => {} // we hold a sender: cannot happen
            }
            ports.serve(&mut |req| {
                let reply = self.handle(req, ports);
                // Saved before the reply: a setting acknowledged survives a kill.
                self.saved.observe(self.saved_settings());
                reply
            });
            if self.link.is_none()
                && matches!(self.config.source, SourceConfig::Device(_))
                && Instant::now() >= self.next_attempt
            {
                self.try_connect(ports);
            }
            self.pipe.tick_recording();
            if self.last_status.elapsed() >= STATUS_INTERVAL {
                self.last_status = Instant::now();
                ports.publish_status(&self.status(ports.samples_published()));
            }
        }
    }

    fn shutdown(&mut self, ports: &Ports) {
        // A clean shutdown (SIGTERM, SIGINT: `magtrack up` stopped with Ctrl-C) ends the
        // recording; only a process that dies without this (a crash, SIGKILL) leaves its
        // marker for the next one to continue.
        if let Some(r) = self.pipe.recorder.take() {
            self.pipe.end_recording(r.stop());
        }
        self.refiner.stop();
        if let Some(mut r) = self.replay.take() {
            r.stop.store(true, Ordering::Relaxed);
            while self.rx.try_recv().is_ok() {}
            if let Some(t) = r.thread.take() {
                let _ = t.join();
            }
        }
        if self.link.is_some() && self.wanted.streaming() {
            let _ = self.with_link(ports, |board, link, rx, other| board.stop(link, rx, other));
        }
        self.link = None;
        info!("stopped");
    }

    pub(crate) fn dispatch(&mut self, event: Event, ports: &Ports) {
        let current = self.link.as_ref().map(|l| l.id);
        if let Event::Closed { link, why } = &event {
            if Some(*link) == current {
                self.disconnect(why);
            }
            return;
        }
        self.pipe.handle(event, &mut |s| ports.publish_sample(s), current);
    }

    /// Runs a board command on the current link; frames arriving meanwhile go through the
    /// pipeline. A lost link is dropped (and reconnected later).
    pub(crate) fn with_link<T>(
        &mut self,
        ports: &Ports,
        f: impl FnOnce(&mut BoardClient, &mut DeviceLink, &Receiver<Event>, &mut dyn FnMut(Event)) -> Result<T, BoardError>,
    ) -> Option<Result<T, BoardError>> {
        let Acquisition { link, board, rx, pipe, .. } = self;
        let link = link.as_mut()?;
        let id = link.id;
        let result = f(board, link, rx, &mut |event| pipe.handle(event, &mut |s| ports.publish_sample(s), Some(id)));
        if let Err(e @ (BoardError::Disconnected(_) | BoardError::Timeout { .. })) = &result {
            let why = e.to_string();
            self.disconnect(&why);
        }
        Some(result)
    }

    fn disconnect(&mut self, why: &str) {
        if self.link.take().is_some() {
            warn!("device lost: {why}");
            self.not_connected_why = Some(format!("device lost: {why}"));
        }
        self.backoff = BACKOFF_MIN;
        self.next_attempt = Instant::now() + BACKOFF_MIN;
    }

    fn try_connect(&mut self, ports: &Ports) {
        let SourceConfig::Device(path) = &self.config.source else {
            return;
        };
        let path = path.clone();
        self.link_gen += 1;
        let id = self.link_gen;
        let schedule = |acq: &mut Acquisition| {
            acq.next_attempt = Instant::now() + acq.backoff;
            acq.backoff = (acq.backoff * 2).min(BACKOFF_MAX);
        };
        let mut link = match DeviceLink::open(&path, id, self.tx.clone()) {
            Ok(l) => l,
            Err(e) => {
                self.not_connected(format!("cannot open {}: {e}", path.display()));
                schedule(self);
                return;
            }
        };
        let wanted = self.wanted;
        let Acquisition { board, rx, pipe, .. } = self;
        match board
            .connect(&mut link, rx, wanted, &mut |event| pipe.handle(event, &mut |s| ports.publish_sample(s), Some(id)))
        {
            Ok((info, confirmed)) => {
                info!(device = %path.display(), serial = format_args!("{:016X}", info.serial_number), ?confirmed, "connected");
                self.link = Some(link);
                self.info = Some(info);
                self.apply_board_calibration(&info.serial_text());
                if self.connected_once {
                    self.pipe.stats.counters.reconnects += 1;
                }
                self.connected_once = true;
                self.not_connected_why = None;
                self.backoff = BACKOFF_MIN;
                self.pipe.set_config(acquisition_config(&confirmed));
            }
            Err(e) => {
                self.not_connected(format!("connection to {} failed: {e}", path.display()));
                drop(link);
                schedule(self);
            }
        }
    }

    /// Notes why the device is not connected; a reason differing from the last is logged once
    /// (a missing device is retried every few seconds, and says so once, not at every try; the
    /// link's change to down is the warning, with this reason).
    fn not_connected(&mut self, why: String) {
        if self.not_connected_why.as_deref() != Some(why.as_str()) {
            info!("{why}; retrying");
        }
        self.not_connected_why = Some(why);
    }

    pub(crate) fn device_info(&self) -> Option<Value> {
        self.info.map(|i| {
            json!({
                "protocol_version": i.protocol_version,
                "firmware": format!("{}.{}.{}", i.firmware.major, i.firmware.minor, i.firmware.patch),
                "sensor_count": i.sensor_count,
                "serial_number": i.serial_text(),
            })
        })
    }

    pub(crate) fn source_name(&self) -> String {
        match &self.config.source {
            SourceConfig::Device(p) => p.display().to_string(),
            SourceConfig::Replay { path, .. } => format!("{REPLAY_SOURCE_PREFIX}{}", path.display()),
        }
    }

    fn status(&mut self, samples_published: u64) -> AcquisitionStatus {
        let now = monotonic_ns();
        let connected = match &self.config.source {
            SourceConfig::Device(_) => self.link.is_some(),
            SourceConfig::Replay { .. } => {
                self.replay.as_ref().is_some_and(|r| r.thread.as_ref().is_some_and(|t| !t.is_finished()))
            }
        };
        let config = self.pipe.settings.config;
        let view = LinkView {
            now_ns: now,
            connected,
            streaming: config.streaming,
            rate_hz: config.rate_hz,
            epoch: self.pipe.settings.epoch,
            last_frame_ns: self.pipe.stats.last_frame_ns(),
        };
        let (mut link, changed) = self.link_monitor.judge(view, &self.pipe.stats.counters);
        if !connected && let (SourceConfig::Device(_), Some(why)) = (&self.config.source, &self.not_connected_why) {
            link.reason = format!("not connected: {why}");
        }
        if changed {
            match link.state {
                LinkState::Ok => info!("link ok {}", link.reason),
                _ => warn!(state = ?link.state, "link {}", link.reason),
            }
        }
        AcquisitionStatus {
            time_monotonic_ns: now,
            pid: std::process::id(),
            connected,
            source: self.source_name(),
            device_info: self.device_info(),
            config: self.pipe.settings.config,
            measured_rate_hz: self.pipe.stats.rate(now),
            link,
            samples_published,
            counters: self.pipe.stats.counters,
            recording: self.pipe.recording_state(),
            calibration: self.pipe.settings.calibration.as_ref().map(|c| c.doc.summary()),
            calibrating: self.pipe.collector.is_some(),
            calibration_samples: self.pipe.collector.as_ref().map_or(0, |c| c.len() as u64),
            calibration_session: self.pipe.collector.as_ref().map(|c| c.progress()),
            config_epoch: self.pipe.settings.epoch,
            calibration_warning: self.calibration_warning.clone(),
            saved_state: self.saved_state(),
        }
    }

    /// The settings the acquisition saves, by name: the board's (rate, range, averaging) and,
    /// with a board connected, the calibration in effect as that board's (loaded, fitted,
    /// refined, or cleared: null), under `calibration.<its serial>`.
    pub(crate) fn saved_settings(&self) -> Vec<(String, Value)> {
        let raw = self.wanted.to_raw();
        let mut out = vec![(
            "board".to_owned(),
            json!({"rate_hz": raw.rate_hz, "range_ut": raw.range_ut, "filter": raw.averaging}),
        )];
        if let Some(serial) = &self.calibrated_board {
            let calibration = self.pipe.settings.calibration.as_ref().map(Calibration::to_value);
            out.push((calibration_key(serial), calibration.unwrap_or(Value::Null)));
        }
        out
    }

    /// The serial of the board connected (or last connected), whose calibration is in effect.
    pub(crate) fn board_serial(&self) -> Option<String> {
        self.info.map(|i| i.serial_text())
    }

    /// At a connection: the board's own calibration in effect — the one saved for it, else
    /// `--calibration`'s if that is of this board or of none, else the nominal conversion with
    /// a warning. A calibration of another board is never applied silently.
    fn apply_board_calibration(&mut self, serial: &str) {
        if self.calibrated_board.as_deref() == Some(serial) {
            return; // a reconnection of the same board: what is in effect stays
        }
        self.calibrated_board = Some(serial.to_owned());
        let key = calibration_key(serial);
        let saved = match self.saved.value(&key).cloned() {
            Some(Value::Null) => Some(None),
            Some(v) => match Calibration::from_value(v) {
                Ok(c) => Some(Some(c)),
                Err(e) => {
                    self.saved.reject(&key, &e.to_string());
                    None
                }
            },
            None => None,
        };
        if saved.is_none() && self.unclaimed_calibration {
            // Put while no board was connected: this board's now, stamped and saved as its own.
            self.unclaimed_calibration = false;
            self.calibration_warning = None;
            if let Some(c) = &mut self.pipe.settings.calibration {
                c.doc.board_serial = Some(serial.to_owned());
            }
            let value = self.pipe.settings.calibration.as_ref().map(Calibration::to_value).unwrap_or(Value::Null);
            self.saved.save(&key, value);
            return;
        }
        let (calibration, warning) = match (saved, &self.configured_calibration) {
            (Some(c), _) => (c, None),
            (None, Some(c)) if c.doc.board_serial.as_deref().is_none_or(|s| s == serial) => (Some(c.clone()), None),
            (None, Some(c)) => (
                None,
                Some(format!(
                    "the configured calibration is board {}'s, not this board's ({serial}): the nominal conversion \
                     is used; calibrate this board (POST /api/v1/calibration/start)",
                    c.doc.board_serial.as_deref().unwrap_or_default()
                )),
            ),
            (None, None) => (
                None,
                Some(format!(
                    "board {serial} has no calibration of its own: the nominal conversion is used; calibrate it \
                     (POST /api/v1/calibration/start)"
                )),
            ),
        };
        if let Some(w) = &warning {
            warn!("{w}");
        }
        self.calibration_warning = warning;
        if self.pipe.settings.calibration.as_ref().map(|c| &c.doc) != calibration.as_ref().map(|c| &c.doc) {
            self.pipe.calibration_fixed = true;
            self.pipe.set_calibration(calibration);
        }
        self.saved.observe(self.saved_settings());
    }

    /// The status' saved state; the board's calibration is listed as `calibration`.
    fn saved_state(&self) -> magtrack_wire::saved::SavedStateStatus {
        let mut state = self.saved.status(|key| self.configured_source(key));
        let calibration = self.calibrated_board.as_deref().map(calibration_key);
        state.sources = std::mem::take(&mut state.sources)
            .into_iter()
            .map(|(k, v)| if Some(&k) == calibration.as_ref() { ("calibration".to_owned(), v) } else { (k, v) })
            .collect();
        state
    }

    /// Opens the state folder and restores what it holds, over the command line's values; a
    /// saved value that does not apply is dropped with a warning, the command line's stands.
    fn restore_saved(&mut self) {
        self.saved = SavedSettings::open(self.config.state.as_deref(), "acquisition");
        for (key, value) in self.saved.restored() {
            let restored = match key.as_str() {
                "board" => serde_json::from_value::<SavedBoard>(value).map_err(|e| e.to_string()).and_then(|b| {
                    let raw = crate::control::requested_config(
                        &self.wanted.to_raw(),
                        Some(b.rate_hz),
                        Some(b.range_ut),
                        Some(b.filter),
                    )
                    .map_err(|e| e.detail)?;
                    self.wanted = raw.validate().map_err(|code| format!("refused: {code:?}"))?;
                    Ok(())
                }),
                // A board's calibration is put in effect when that board connects.
                k if k.starts_with(CALIBRATION_KEY_PREFIX) => continue,
                _ => Err("not an acquisition setting".into()),
            };
            match restored {
                Ok(()) => info!(setting = key.as_str(), "restored"),
                Err(why) => self.saved.reject(&key, &why),
            }
        }
        self.saved.observe(self.saved_settings());
    }

    /// Where a setting that is not saved came from.
    fn configured_source(&self, key: &str) -> SettingSource {
        let raw = self.config.board.to_raw();
        let given = match key {
            "board" => {
                (raw.rate_hz, raw.range_ut, raw.averaging)
                    != (crate::cli::DEFAULT_RATE_HZ, crate::cli::DEFAULT_RANGE_UT, crate::cli::DEFAULT_FILTER)
            }
            _ if key.starts_with(CALIBRATION_KEY_PREFIX) => {
                self.configured_calibration.is_some()
                    && self.configured_calibration.as_ref().map(|c| &c.doc)
                        == self.pipe.settings.calibration.as_ref().map(|c| &c.doc)
            }
            _ => false,
        };
        if given { SettingSource::File } else { SettingSource::Default }
    }
}

/// The saved calibrations' keys: `calibration.<board serial>`.
const CALIBRATION_KEY_PREFIX: &str = "calibration.";

fn calibration_key(serial: &str) -> String {
    format!("{CALIBRATION_KEY_PREFIX}{serial}")
}

/// The saved board settings.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct SavedBoard {
    rate_hz: u32,
    range_ut: u32,
    filter: u32,
}
