//! magtrack-acquisition: reads the magnetometer board (a serial device or the simulator's
//! pty) or replays a recording, publishes every DATA frame as a calibrated `Sample`, publishes
//! its status at 2 Hz, answers control requests, records and calibrates.
//!
//! Threads: the main loop owns every iceoryx2 port (they are not `Send`), the board protocol,
//! the recording and the calibration; a reader thread per open device (or the replay thread)
//! decodes bytes into `source::Event`s on a bounded std channel. The main loop blocks on that
//! channel for at most `LOOP_WAIT`, so control requests are answered within milliseconds
//! while frames are handled as they arrive.
//!
//! Modules, one job each: `source` (serial / pty / replay threads), `board` (commands,
//! replies by request id, timeouts, retries), `publish` (iceoryx2 ports), `control` (request
//! handling), `recording` (the file format, writer, reader), `calibration` (the document and
//! its application), `config` (settings).

pub mod board;
pub mod calibration;
pub mod cli;
pub mod config;
pub mod control;
pub mod publish;
pub mod recording;
pub mod source;

use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use magtrack_board::{BoardConfig, BoardInfo, DataFrame, Packet, Range, RawConfig, SENSORS, counts_to_ut};
use magtrack_wire::clock::{monotonic_ns, utc_ns};
use magtrack_wire::control::{AcquisitionConfig, AcquisitionStatus, RecordingState};
use magtrack_wire::payload::{SAMPLE_CALIBRATED, SAMPLE_READ_ERROR, SAMPLE_REPLAY, SAMPLE_SATURATED};
use magtrack_wire::{MAX_SENSORS, Sample};
use serde_json::{Value, json};
use tracing::{debug, info, warn};

pub use calibration::{Calibration, CalibrationDoc, calibrate_recording};
pub use config::{Config, SourceConfig};

use crate::board::Board;
use crate::calibration::Collector;
use crate::publish::Ports;
use crate::recording::{KIND_CALIBRATION, KIND_CONFIG, Record};
use crate::source::{DeviceLink, Event};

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
pub fn run(config: Config, shutdown: Arc<AtomicBool>) -> anyhow::Result<()> {
    let ports = Ports::open(&config.names).map_err(|e| anyhow::anyhow!("cannot open the IPC services: {e}"))?;
    let mut acq = Acquisition::new(config)?;
    acq.run(&ports, &shutdown);
    acq.shutdown(&ports);
    Ok(())
}

/// Counters of the frames.
#[derive(Debug, Default, Clone)]
pub(crate) struct Stats {
    pub frames: u64,
    pub crc_errors: u64,
    pub corrupt_frames: u64,
    pub sequence_gaps: u64,
    pub lost_samples: u64,
    pub reconnects: u64,
    window: VecDeque<u64>,
}

impl Stats {
    fn rate(&mut self, now_ns: u64) -> f64 {
        while self.window.front().is_some_and(|t| *t + 1_000_000_000 < now_ns) {
            self.window.pop_front();
        }
        self.window.len() as f64
    }
}

/// Widens the board's u32 sequence across wraps.
#[derive(Debug, Default, Clone, Copy)]
pub(crate) struct SeqTracker {
    last: Option<u32>,
    wide: u64,
}

impl SeqTracker {
    /// The widened sequence and the samples lost before it; `None` for a duplicate.
    pub fn next(&mut self, seq: u32) -> Option<(u64, u64)> {
        let Some(last) = self.last else {
            self.last = Some(seq);
            self.wide = u64::from(seq);
            return Some((self.wide, 0));
        };
        let d = seq.wrapping_sub(last);
        self.last = Some(seq);
        if d == 0 {
            return None;
        }
        if d < 1 << 31 {
            self.wide += u64::from(d);
            Some((self.wide, u64::from(d - 1)))
        } else {
            // Backwards: the board restarted. Keep the published sequence increasing.
            warn!(from = last, to = seq, "the board's sequence went backwards (board restarted?)");
            self.wide += 1;
            Some((self.wide, 0))
        }
    }
}

/// What happens to every frame: sequence, recording, calibration session, publication.
#[derive(Debug)]
pub(crate) struct Pipeline {
    pub stats: Stats,
    pub config: AcquisitionConfig,
    pub range: Range,
    pub epoch: u32,
    pub calibration: Option<Calibration>,
    /// A `--calibration` given for a replay overrides the recording's own.
    pub calibration_fixed: bool,
    pub collector: Option<Collector>,
    pub recorder: Option<recording::Writer>,
    pub replay: bool,
    seq: SeqTracker,
}

/// The wire form of board settings.
pub fn acquisition_config(raw: &RawConfig) -> AcquisitionConfig {
    AcquisitionConfig {
        rate_hz: u32::from(raw.rate_hz),
        range_ut: u32::from(raw.range_ut),
        filter: u32::from(raw.averaging),
        streaming: raw.streaming,
    }
}

impl Pipeline {
    fn new(board: &BoardConfig) -> Pipeline {
        Pipeline {
            stats: Stats::default(),
            config: acquisition_config(&board.to_raw()),
            range: board.range(),
            epoch: 0,
            calibration: None,
            calibration_fixed: false,
            collector: None,
            recorder: None,
            replay: false,
            seq: SeqTracker::default(),
        }
    }

    fn stamp() -> Value {
        json!({"host_monotonic_ns": monotonic_ns(), "host_utc_ns": utc_ns()})
    }

    fn record_json(&mut self, kind: u8, mut value: Value) {
        if let (Some(w), Some(obj)) = (self.recorder.as_mut(), value.as_object_mut()) {
            if let Value::Object(stamp) = Self::stamp() {
                obj.extend(stamp);
            }
            if let Err(e) = w.write_json(kind, &value) {
                warn!("recording write failed: {e}");
            }
        }
    }

    /// The settings in force changed (or were confirmed after a connection).
    pub fn set_config(&mut self, config: AcquisitionConfig) {
        let changed = config.rate_hz != self.config.rate_hz
            || config.range_ut != self.config.range_ut
            || config.filter != self.config.filter
            || self.epoch == 0;
        self.config = config;
        if let Some(r) = u16::try_from(config.range_ut).ok().and_then(Range::from_range_ut) {
            self.range = r;
        }
        if changed {
            self.epoch += 1;
            self.record_json(KIND_CONFIG, json!({"epoch": self.epoch, "config": config}));
        }
    }

    /// A new calibration (or none) is in effect.
    pub fn set_calibration(&mut self, calibration: Option<Calibration>) {
        self.calibration = calibration;
        self.epoch += 1;
        let doc = self.calibration.as_ref().map(|c| serde_json::to_value(&c.doc).unwrap_or(Value::Null));
        self.record_json(KIND_CALIBRATION, json!({"epoch": self.epoch, "calibration": doc}));
    }

    /// Handles a source event other than a link closing. `link` is the current link.
    pub fn handle(&mut self, event: Event, ports: &Ports, link: Option<u64>) {
        match event {
            Event::Packet { link: l, packet: Packet::Data(frame), host_monotonic_ns, host_utc_ns }
                if Some(l) == link =>
            {
                self.on_frame(&frame, host_monotonic_ns, host_utc_ns, ports);
            }
            Event::Packet { packet, .. } => debug!(?packet, "stray packet ignored"),
            Event::Corrupt { link: l, reason } if Some(l) == link => {
                if reason == magtrack_board::CorruptReason::BadCrc {
                    self.stats.crc_errors += 1;
                } else {
                    self.stats.corrupt_frames += 1;
                }
            }
            Event::Corrupt { .. } | Event::Closed { .. } => {}
            Event::ReplayHeader { header } => {
                if let Ok(c) = serde_json::from_value::<AcquisitionConfig>(header.config.clone()) {
                    self.set_config(c);
                }
                if !self.calibration_fixed {
                    let cal = header
                        .calibration
                        .clone()
                        .filter(|v| !v.is_null())
                        .and_then(|v| Calibration::from_value(v).ok());
                    self.set_calibration(cal);
                }
            }
            Event::Replay { record } => match record {
                Record::Data { host_utc_ns, frame, .. } => self.on_frame(&frame, monotonic_ns(), host_utc_ns, ports),
                Record::Config(v) => {
                    if let Ok(c) = serde_json::from_value::<AcquisitionConfig>(v["config"].clone()) {
                        self.set_config(c);
                    }
                }
                Record::Calibration(v) if !self.calibration_fixed => {
                    let cal = Some(v["calibration"].clone())
                        .filter(|v| !v.is_null())
                        .and_then(|v| Calibration::from_value(v).ok());
                    self.set_calibration(cal);
                }
                _ => {}
            },
            Event::ReplayEnd { ignored, error } => match error {
                Some(e) => warn!("replay failed: {e}"),
                None => info!(frames = self.stats.frames, ignored_bytes = ignored, "replay finished"),
            },
        }
    }

    fn on_frame(&mut self, frame: &DataFrame, host_monotonic_ns: u64, host_utc_ns: u64, ports: &Ports) {
        let Some((seq, lost)) = self.seq.next(frame.sequence) else {
            debug!(seq = frame.sequence, "duplicate DATA frame dropped");
            return;
        };
        self.stats.frames += 1;
        if lost > 0 {
            self.stats.sequence_gaps += 1;
            self.stats.lost_samples += lost;
        }
        self.stats.window.push_back(host_monotonic_ns);
        if self.stats.window.len() > 4096 {
            self.stats.window.pop_front();
        }
        // Recorded before it is published: a consumer never sees a frame the file lacks
        // for longer than one flush interval.
        if let Some(w) = self.recorder.as_mut()
            && let Err(e) = w.write_data(host_monotonic_ns, host_utc_ns, frame)
        {
            warn!("recording write failed: {e}");
        }
        if let Some(c) = self.collector.as_mut() {
            c.push(frame, self.range);
        }
        let mut flags = if self.replay { SAMPLE_REPLAY } else { 0 };
        if self.calibration.is_some() {
            flags |= SAMPLE_CALIBRATED;
        }
        let mut field_ut = [[0.0; 3]; MAX_SENSORS];
        for (k, field) in field_ut.iter_mut().enumerate().take(SENSORS) {
            let st = frame.status[k];
            if st.saturated() {
                flags |= SAMPLE_SATURATED;
            }
            if st.read_error() {
                flags |= SAMPLE_READ_ERROR;
                *field = [f64::NAN; 3];
                continue;
            }
            let raw = frame.counts[k].map(|c| counts_to_ut(c, self.range));
            *field = match &self.calibration {
                Some(cal) => cal.apply(k, raw),
                None => raw,
            };
        }
        ports.publish_sample(Sample {
            seq,
            device_time_us: frame.time_us,
            host_monotonic_ns,
            host_utc_ns,
            published_monotonic_ns: 0,
            field_ut,
            raw_counts: frame.counts,
            sensor_status: frame.status.map(|s| s.bits()),
            config_epoch: self.epoch,
            flags,
            rate_hz: self.config.rate_hz as u16,
            range_ut: self.config.range_ut as u16,
            averaging: self.config.filter as u16,
            sensor_count: SENSORS as u16,
        });
    }

    pub fn recording_state(&self) -> RecordingState {
        match &self.recorder {
            Some(w) => RecordingState {
                active: true,
                file: Some(w.path().display().to_string()),
                frames: w.frames(),
                bytes: w.bytes(),
            },
            None => RecordingState::default(),
        }
    }
}

/// The replay thread.
#[derive(Debug)]
pub(crate) struct Replay {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

/// The service's state, on the main thread.
#[derive(Debug)]
pub(crate) struct Acquisition {
    pub config: Config,
    pub tx: SyncSender<Event>,
    pub rx: Receiver<Event>,
    pub link: Option<DeviceLink>,
    pub link_gen: u64,
    pub board: Board,
    pub info: Option<BoardInfo>,
    /// Settings applied at every connection (streaming = wanted on).
    pub wanted: BoardConfig,
    pub next_attempt: Instant,
    pub backoff: Duration,
    pub connected_once: bool,
    pub replay: Option<Replay>,
    pub pipe: Pipeline,
    last_status: Instant,
}

impl Acquisition {
    fn new(config: Config) -> anyhow::Result<Acquisition> {
        let (tx, rx) = std::sync::mpsc::sync_channel(CHANNEL_BOUND);
        let mut pipe = Pipeline::new(&config.board);
        if let Some(path) = &config.calibration {
            pipe.calibration = Some(Calibration::load(path)?);
            pipe.calibration_fixed = true;
            info!(file = %path.display(), "calibration loaded");
        }
        let mut replay = None;
        if let SourceConfig::Replay { path, as_fast_as_possible } = &config.source {
            pipe.replay = true;
            let stop = Arc::new(AtomicBool::new(false));
            let thread = source::spawn_replay(path.clone(), *as_fast_as_possible, tx.clone(), stop.clone())?;
            replay = Some(Replay { stop, thread: Some(thread) });
        }
        let now = Instant::now();
        Ok(Acquisition {
            wanted: config.board,
            config,
            tx,
            rx,
            link: None,
            link_gen: 0,
            board: Board::default(),
            info: None,
            next_attempt: now,
            backoff: BACKOFF_MIN,
            connected_once: false,
            replay,
            pipe,
            last_status: now - STATUS_INTERVAL,
        })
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
            ports.serve(&mut |req| self.handle(req, ports));
            if self.link.is_none()
                && matches!(self.config.source, SourceConfig::Device(_))
                && Instant::now() >= self.next_attempt
            {
                self.try_connect(ports);
            }
            if let Some(w) = self.pipe.recorder.as_mut()
                && let Err(e) = w.tick()
            {
                warn!("recording flush failed: {e}");
            }
            if self.last_status.elapsed() >= STATUS_INTERVAL {
                self.last_status = Instant::now();
                ports.publish_status(&self.status());
            }
        }
    }

    fn shutdown(&mut self, ports: &Ports) {
        if let Some(w) = self.pipe.recorder.take() {
            let _ = w.finish();
        }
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
        self.pipe.handle(event, ports, current);
    }

    /// Runs a board command on the current link; frames arriving meanwhile go through the
    /// pipeline. A lost link is dropped (and reconnected later).
    pub(crate) fn with_link<T>(
        &mut self,
        ports: &Ports,
        f: impl FnOnce(&mut Board, &mut DeviceLink, &Receiver<Event>, &mut dyn FnMut(Event)) -> Result<T, board::BoardError>,
    ) -> Option<Result<T, board::BoardError>> {
        let Acquisition { link, board, rx, pipe, .. } = self;
        let link = link.as_mut()?;
        let id = link.id;
        let result = f(board, link, rx, &mut |event| pipe.handle(event, ports, Some(id)));
        if let Err(e @ (board::BoardError::Disconnected(_) | board::BoardError::Timeout { .. })) = &result {
            let why = e.to_string();
            self.disconnect(&why);
        }
        Some(result)
    }

    fn disconnect(&mut self, why: &str) {
        if self.link.take().is_some() {
            warn!("device lost: {why}");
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
                debug!(device = %path.display(), "cannot open: {e}");
                schedule(self);
                return;
            }
        };
        let wanted = self.wanted;
        let Acquisition { board, rx, pipe, .. } = self;
        match board.connect(&mut link, rx, wanted, &mut |event| pipe.handle(event, ports, Some(id))) {
            Ok((info, confirmed)) => {
                info!(device = %path.display(), serial = format_args!("{:016X}", info.serial_number), ?confirmed, "connected");
                self.link = Some(link);
                self.info = Some(info);
                if self.connected_once {
                    self.pipe.stats.reconnects += 1;
                }
                self.connected_once = true;
                self.backoff = BACKOFF_MIN;
                self.pipe.set_config(acquisition_config(&confirmed));
            }
            Err(e) => {
                warn!(device = %path.display(), "connection failed: {e}");
                drop(link);
                schedule(self);
            }
        }
    }

    pub(crate) fn device_info(&self) -> Option<Value> {
        self.info.map(|i| {
            json!({
                "protocol_version": i.protocol_version,
                "firmware": format!("{}.{}.{}", i.firmware.major, i.firmware.minor, i.firmware.patch),
                "sensor_count": i.sensor_count,
                "serial_number": format!("{:016X}", i.serial_number),
            })
        })
    }

    pub(crate) fn source_name(&self) -> String {
        match &self.config.source {
            SourceConfig::Device(p) => p.display().to_string(),
            SourceConfig::Replay { path, .. } => format!("replay:{}", path.display()),
        }
    }

    fn status(&mut self) -> AcquisitionStatus {
        let now = monotonic_ns();
        let connected = match &self.config.source {
            SourceConfig::Device(_) => self.link.is_some(),
            SourceConfig::Replay { .. } => {
                self.replay.as_ref().is_some_and(|r| r.thread.as_ref().is_some_and(|t| !t.is_finished()))
            }
        };
        AcquisitionStatus {
            time_monotonic_ns: now,
            pid: std::process::id(),
            connected,
            source: self.source_name(),
            device_info: self.device_info(),
            config: self.pipe.config,
            measured_rate_hz: self.pipe.stats.rate(now),
            frames: self.pipe.stats.frames,
            crc_errors: self.pipe.stats.crc_errors,
            corrupt_frames: self.pipe.stats.corrupt_frames,
            sequence_gaps: self.pipe.stats.sequence_gaps,
            lost_samples: self.pipe.stats.lost_samples,
            reconnects: self.pipe.stats.reconnects,
            recording: self.pipe.recording_state(),
            calibration: self.pipe.calibration.as_ref().map(|c| c.doc.summary()),
            calibrating: self.pipe.collector.is_some(),
            config_epoch: self.pipe.epoch,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_widen_across_wraps_and_count_gaps() {
        let mut t = SeqTracker::default();
        assert_eq!(t.next(u32::MAX - 1), Some((u64::from(u32::MAX) - 1, 0)));
        assert_eq!(t.next(u32::MAX), Some((u64::from(u32::MAX), 0)));
        assert_eq!(t.next(2), Some((u64::from(u32::MAX) + 3, 2)));
        assert_eq!(t.next(2), None);
        assert_eq!(t.next(3), Some((u64::from(u32::MAX) + 4, 0)));
    }
}
