//! What happens to every frame, live or replayed: sequence widening, loss counters, the
//! recording, the calibration session, the conversion to a `Sample` and its publication.

use std::collections::VecDeque;

use magtrack_board::{BoardConfig, CorruptReason, DataFrame, Packet, RawConfig};
use magtrack_wire::Sample;
use magtrack_wire::clock::{monotonic_ns, utc_ns};
use magtrack_wire::control::{AcquisitionConfig, ControlError, FrameCounters, RecordingState};
use serde_json::{Value, json};
use tracing::{debug, error, info};

use crate::calibration::{Calibration, Collector, rfc3339};
use crate::recorder::{Ended, Recorder};
use crate::recording::{self, Header, KIND_CALIBRATION, KIND_CONFIG, Record};
use crate::sample::SampleSettings;
use crate::sequence::SeqTracker;
use crate::source::Event;

/// Counters of the frames, and the receive times of the last second's.
#[derive(Debug, Default, Clone)]
pub struct Stats {
    pub counters: FrameCounters,
    window: VecDeque<u64>,
}

impl Stats {
    /// Frames received in the last second before `now_ns`.
    pub fn rate(&mut self, now_ns: u64) -> f64 {
        while self.window.front().is_some_and(|t| *t + 1_000_000_000 < now_ns) {
            self.window.pop_front();
        }
        self.window.len() as f64
    }

    /// The last frame's receive time, CLOCK_MONOTONIC ns.
    pub fn last_frame_ns(&self) -> Option<u64> {
        self.window.back().copied()
    }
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

/// The frame pipeline's state.
#[derive(Debug)]
pub struct Pipeline {
    pub stats: Stats,
    /// Settings, epoch and calibration in effect: what a frame's conversion depends on.
    pub settings: SampleSettings,
    /// A `--calibration` given for a replay overrides the recording's own.
    pub calibration_fixed: bool,
    pub collector: Option<Collector>,
    pub recorder: Option<Recorder>,
    /// The state of the recording that stopped on a write error, and that error (until the
    /// next start).
    pub failed: Option<(RecordingState, ControlError)>,
    /// The widening of the board's sequence (its state starts every recording).
    pub seq: SeqTracker,
    /// The configured sensor array, whose positions and noise every recording's header holds.
    pub physics: magtrack_physics::Config,
}

impl Pipeline {
    /// A pipeline for a board configured as `board`, before any connection.
    pub fn new(board: &BoardConfig) -> Pipeline {
        Pipeline {
            stats: Stats::default(),
            settings: SampleSettings::new(acquisition_config(&board.to_raw()), board.range()),
            calibration_fixed: false,
            collector: None,
            recorder: None,
            failed: None,
            seq: SeqTracker::default(),
            physics: magtrack_physics::Config::defaults(),
        }
    }

    fn record_json(&mut self, kind: u8, mut value: Value) {
        if let (Some(w), Some(obj)) = (self.recorder.as_mut(), value.as_object_mut()) {
            obj.insert("host_monotonic_ns".into(), json!(monotonic_ns()));
            obj.insert("host_utc_ns".into(), json!(utc_ns()));
            if let Err(e) = w.writer.write_json(kind, &value) {
                self.fail_recording(&e);
            }
        }
    }

    /// Ends the recording on write error `e` (logged once, there); the stream goes on.
    pub fn fail_recording(&mut self, e: &std::io::Error) {
        if let Some(r) = self.recorder.take() {
            self.end_recording(r.fail(e));
        }
    }

    /// Keeps what a failed recording leaves for the status; `Ended::Stopped` passes through.
    pub fn end_recording(&mut self, ended: Ended) -> Ended {
        if let Ended::Failed(state, error) = &ended {
            self.failed = Some((state.clone(), error.clone()));
        }
        ended
    }

    /// Flushes and syncs the recording on schedule and checks the free space.
    pub fn tick_recording(&mut self) {
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.tick()
        {
            self.fail_recording(&e);
        }
    }

    /// The settings in force changed (or were confirmed after a connection).
    pub fn set_config(&mut self, config: AcquisitionConfig) {
        let old = self.settings.config;
        let changed = config.rate_hz != old.rate_hz
            || config.range_ut != old.range_ut
            || config.filter != old.filter
            || self.settings.epoch == 0;
        self.settings.set_config(config);
        if changed {
            self.settings.epoch += 1;
            self.record_json(KIND_CONFIG, json!({"epoch": self.settings.epoch, "config": config}));
        }
    }

    /// A new calibration (or none) is in effect.
    pub fn set_calibration(&mut self, calibration: Option<Calibration>) {
        self.settings.calibration = calibration;
        self.settings.epoch += 1;
        let doc = self.settings.calibration.as_ref().map(Calibration::to_value);
        self.record_json(KIND_CALIBRATION, json!({"epoch": self.settings.epoch, "calibration": doc}));
    }

    /// Handles a source event other than a link closing; `link` is the current link and
    /// `publish` sends a sample on.
    pub fn handle(&mut self, event: Event, publish: &mut dyn FnMut(Sample), link: Option<u64>) {
        match event {
            Event::Packet { link: l, packet: Packet::Data(frame), host_monotonic_ns, host_utc_ns }
                if Some(l) == link =>
            {
                self.on_frame(&frame, host_monotonic_ns, host_utc_ns, publish);
            }
            Event::Packet { packet, .. } => debug!(?packet, "stray packet ignored"),
            Event::Corrupt { link: l, reason } if Some(l) == link => {
                if reason == CorruptReason::BadCrc {
                    self.stats.counters.crc_errors += 1;
                } else {
                    self.stats.counters.corrupt_frames += 1;
                }
            }
            Event::Corrupt { .. } | Event::Closed { .. } => {}
            // The replay thread checked these (a malformed one ends the replay, `spawn_replay`).
            Event::ReplayHeader { config, calibration } => {
                self.set_config(config);
                if !self.calibration_fixed {
                    self.set_calibration(calibration.map(|c| *c));
                }
            }
            Event::ReplayConfig { config } => self.set_config(config),
            Event::ReplayCalibration { calibration } => {
                if !self.calibration_fixed {
                    self.set_calibration(calibration.map(|c| *c));
                }
            }
            Event::Replay { record } => {
                if let Record::Data { host_utc_ns, frame, .. } = record {
                    self.on_frame(&frame, monotonic_ns(), host_utc_ns, publish);
                }
            }
            Event::ReplayEnd { ignored, error } => match error {
                Some(e) => error!("replay failed: {e}"),
                None => info!(frames = self.stats.counters.frames, ignored_bytes = ignored, "replay finished"),
            },
        }
    }

    /// A DATA frame: counted, recorded, collected, converted and published (duplicates dropped).
    pub fn on_frame(
        &mut self,
        frame: &DataFrame,
        host_monotonic_ns: u64,
        host_utc_ns: u64,
        publish: &mut dyn FnMut(Sample),
    ) {
        let Some((seq, lost)) = self.seq.next(frame.sequence) else {
            debug!(seq = frame.sequence, "duplicate DATA frame dropped");
            return;
        };
        self.stats.counters.frames += 1;
        if lost > 0 {
            self.stats.counters.sequence_gaps += 1;
            self.stats.counters.lost_samples += lost;
        }
        self.stats.window.push_back(host_monotonic_ns);
        if self.stats.window.len() > 4096 {
            self.stats.window.pop_front();
        }
        // Recorded before it is published: a consumer never sees a frame the file lacks
        // for longer than one flush interval.
        if let Some(r) = self.recorder.as_mut()
            && let Err(e) = r.writer.write_data(host_monotonic_ns, host_utc_ns, frame)
        {
            self.fail_recording(&e);
        }
        let sample = self.settings.sample(frame, seq, host_monotonic_ns, host_utc_ns);
        if let Some(c) = self.collector.as_mut() {
            c.push(&sample);
        }
        publish(sample);
    }

    /// The header of a recording started now from `source`: the settings, calibration, epoch
    /// and sequence widening in effect, so a reader converts its frames as they are published.
    pub fn recording_header(&self, source: String, device_info: Option<Value>) -> Header {
        let array = &self.physics.array;
        let now = utc_ns();
        Header {
            format: recording::FORMAT.into(),
            version: u32::from(recording::VERSION),
            created_utc: rfc3339(now),
            created_utc_ns: now,
            source,
            device_info,
            geometry: json!({"sensors_mm": array.sensors_mm, "noise_ut": array.noise_ut}),
            config: serde_json::to_value(self.settings.config).unwrap_or(Value::Null),
            calibration: self.settings.calibration.as_ref().map(Calibration::to_value),
            config_epoch: self.settings.epoch,
            sequence: Some(self.seq),
            recording: None,
            segment: None,
        }
    }

    /// The recording in progress, else the one that stopped on an error, else nothing.
    pub fn recording_state(&self) -> RecordingState {
        match (&self.recorder, &self.failed) {
            (Some(r), _) => r.state(),
            (None, Some((state, _))) => state.clone(),
            (None, None) => RecordingState::default(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_header_holds_the_configured_array() {
        let mut pipe = Pipeline::new(&BoardConfig::default());
        let mut physics = magtrack_physics::Config::defaults();
        for (k, s) in physics.array.sensors_mm.iter_mut().enumerate() {
            s[0] += 0.5 * k as f64;
        }
        physics.array.noise_ut = 0.031;
        pipe.physics = physics.clone();
        let header = pipe.recording_header("test".into(), None);
        let recorded: Vec<[f64; 3]> = serde_json::from_value(header.geometry["sensors_mm"].clone()).unwrap();
        assert_eq!(recorded, physics.array.sensors_mm);
        assert_eq!(header.geometry["noise_ut"], 0.031);
    }
}
