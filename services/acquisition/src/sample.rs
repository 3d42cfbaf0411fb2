//! The one conversion of a DATA frame into the published `Sample` (counts → µT with the range in
//! effect, the calibration in effect, the flags), used by the live stream, the replay, the
//! offline reading of recordings (export, track, analyze) and calibration sessions alike.

use magtrack_board::{DataFrame, Range, SENSORS, counts_to_ut};
use magtrack_physics::Vec3;
use magtrack_wire::control::AcquisitionConfig;
use magtrack_wire::payload::{SAMPLE_CALIBRATED, SAMPLE_READ_ERROR, SAMPLE_REPLAY, SAMPLE_SATURATED};
use magtrack_wire::{MAX_SENSORS, Sample};

use crate::calibration::Calibration;

/// What a frame's conversion depends on: the settings and the calibration in effect.
#[derive(Debug, Clone)]
pub struct SampleSettings {
    /// The board's settings in effect.
    pub config: AcquisitionConfig,
    /// The field range in effect (`config.range_ut` as a `Range`).
    pub range: Range,
    /// Incremented by every configuration or calibration change.
    pub epoch: u32,
    /// The calibration in effect.
    pub calibration: Option<Calibration>,
    /// The frames are replayed from a recording, not live.
    pub replay: bool,
}

impl SampleSettings {
    /// Settings `config`, epoch 0, no calibration, live.
    pub fn new(config: AcquisitionConfig, range: Range) -> SampleSettings {
        SampleSettings { config, range, epoch: 0, calibration: None, replay: false }
    }

    /// Puts `config` in effect (the range follows when it is a valid one).
    pub fn set_config(&mut self, config: AcquisitionConfig) {
        self.config = config;
        if let Some(r) = range_of(&config) {
            self.range = r;
        }
    }

    /// The sample of `frame`, whose widened sequence is `seq`, received at the host times given.
    /// A sensor with a read error is NaN; a saturated one keeps its (clipped) value; both are
    /// flagged, and the sensor status bits are passed on.
    pub fn sample(&self, frame: &DataFrame, seq: u64, host_monotonic_ns: u64, host_utc_ns: u64) -> Sample {
        let mut flags = if self.replay { SAMPLE_REPLAY } else { 0 };
        if self.calibration.is_some() {
            flags |= SAMPLE_CALIBRATED;
        }
        let raw_ut = frame.field_ut(self.range);
        let mut field_ut = [[0.0; 3]; MAX_SENSORS];
        for (k, field) in field_ut.iter_mut().enumerate().take(SENSORS) {
            let status = frame.status[k];
            if status.saturated() {
                flags |= SAMPLE_SATURATED;
            }
            if status.read_error() {
                flags |= SAMPLE_READ_ERROR;
                *field = [f64::NAN; 3];
                continue;
            }
            *field = match &self.calibration {
                Some(cal) => cal.apply(k, raw_ut[k]),
                None => raw_ut[k],
            };
        }
        Sample {
            seq,
            device_time_us: frame.time_us,
            host_monotonic_ns,
            host_utc_ns,
            published_monotonic_ns: 0,
            stream_index: 0,
            field_ut,
            raw_counts: frame.counts,
            sensor_status: frame.status.map(|s| s.bits()),
            config_epoch: self.epoch,
            flags,
            rate_hz: self.config.rate_hz as u16,
            range_ut: self.config.range_ut as u16,
            averaging: self.config.filter as u16,
            sensor_count: SENSORS as u16,
        }
    }
}

/// The `Range` of a configuration, `None` for a range the board does not have.
pub fn range_of(config: &AcquisitionConfig) -> Option<Range> {
    u16::try_from(config.range_ut).ok().and_then(Range::from_range_ut)
}

/// A sample's uncalibrated field per sensor, µT (what a calibration is fitted to), from its raw
/// counts and range; `None` when a sensor saturated or failed its read.
pub fn raw_field_ut(sample: &Sample) -> Option<Vec<Vec3>> {
    let range = Range::from_range_ut(sample.range_ut)?;
    if !sample.all_sensors_valid() {
        return None;
    }
    let sensors = usize::from(sample.sensor_count).min(MAX_SENSORS);
    Some(sample.raw_counts[..sensors].iter().map(|c| Vec3::from(c.map(|v| counts_to_ut(v, range)))).collect())
}
