//! Zero-copy payloads: `#[repr(C)]`, no implicit padding (checked below), explicit type names,
//! so a Python ctypes or C++ struct with the same fields in the same order opens the service.
//! Units are in the field names; every float is f64.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Serialize, de::DeserializeOwned};

use crate::error::WireError;

/// Sensors a payload carries (the board's count).
pub const MAX_SENSORS: usize = 8;

/// Sample flag: `field_ut` went through a calibration (else it is the nominal conversion).
pub const SAMPLE_CALIBRATED: u32 = 1 << 0;
/// Sample flag: at least one sensor saturated.
pub const SAMPLE_SATURATED: u32 = 1 << 1;
/// Sample flag: at least one sensor had a read error.
pub const SAMPLE_READ_ERROR: u32 = 1 << 2;
/// Sample flag: replayed from a recording, not live.
pub const SAMPLE_REPLAY: u32 = 1 << 3;

/// One calibrated sample of the whole array, on `magtrack/samples`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("magtrack::Sample")]
#[repr(C)]
pub struct Sample {
    /// The board's sequence number, widened across u32 wraps; gaps mean loss.
    pub seq: u64,
    /// The board's time of the measurement, µs.
    pub device_time_us: u64,
    /// When acquisition received the frame, CLOCK_MONOTONIC ns.
    pub host_monotonic_ns: u64,
    /// When acquisition received the frame, UTC ns since the epoch.
    pub host_utc_ns: u64,
    /// When acquisition published it, CLOCK_MONOTONIC ns (for end-to-end latency).
    pub published_monotonic_ns: u64,
    /// This sample's place in acquisition's published stream: 0, 1, 2, … without gaps (it
    /// starts again at 0 when acquisition restarts). Unlike `seq`, whose gaps are the board
    /// link's losses, a jump here means a consumer did not receive samples that were published.
    pub stream_index: u64,
    /// Calibrated field per sensor in the array frame, µT.
    pub field_ut: [[f64; 3]; MAX_SENSORS],
    /// Raw ADC counts per sensor as the board sent them.
    pub raw_counts: [[i16; 3]; MAX_SENSORS],
    /// Per-sensor status bits (bit 0 saturated, bit 1 read error), as the board sent them.
    pub sensor_status: [u8; MAX_SENSORS],
    /// Incremented by every configuration or calibration change.
    pub config_epoch: u32,
    /// `SAMPLE_*` flags.
    pub flags: u32,
    /// Sample rate in effect, Sa/s.
    pub rate_hz: u16,
    /// Field range in effect, ±µT.
    pub range_ut: u16,
    /// On-board averaging in effect (1, 2, 4, 8, 16).
    pub averaging: u16,
    /// Sensors in use (≤ MAX_SENSORS).
    pub sensor_count: u16,
}

impl Sample {
    /// The sensors in use: `field_ut[..sensor_count]`.
    pub fn fields_ut(&self) -> &[[f64; 3]] {
        &self.field_ut[..usize::from(self.sensor_count).min(MAX_SENSORS)]
    }

    /// No sensor saturated or failed its read: the sample can be fitted. The tracker and the
    /// offline paths (`magtrack track`, `analyze`, `export`, calibration) all use this rule.
    pub fn all_sensors_valid(&self) -> bool {
        self.flags & (SAMPLE_SATURATED | SAMPLE_READ_ERROR) == 0
    }

    /// The board's time of the measurement, s.
    pub fn device_time_s(&self) -> f64 {
        self.device_time_us as f64 * 1e-6
    }
}

/// Published samples a consumer did not receive between two it did, from their
/// `stream_index`: the jump minus one, or after an acquisition restart (the index starts again
/// at 0) the new index itself. The one rule for every consumer's loss count.
pub fn stream_gap(last_index: u64, index: u64) -> u64 {
    if index > last_index { index - last_index - 1 } else { index }
}

/// Pose status: a fit in lock.
pub const POSE_LOCKED: u8 = 0;
/// Pose status: no acceptable solution at this sample.
pub const POSE_NO_LOCK: u8 = 1;
/// Pose status: the sample was invalid (saturated, NaN, wrong count) and not fitted.
pub const POSE_INVALID_SAMPLE: u8 = 2;
/// Pose flag: a fresh lock was taken at this sample.
pub const POSE_ACQUIRED: u16 = 1 << 0;
/// Pose flag: twin labels swapped here to keep D continuous.
pub const POSE_TWIN_SWAPPED: u16 = 1 << 1;
/// Pose flag: `gaze` and `torsion_deg` are valid (a gaze reference is set).
pub const POSE_GAZE: u16 = 1 << 2;
/// Pose flag: `e` and `f` are valid (a structure ⟨R⟩ is known).
pub const POSE_PRECISION: u16 = 1 << 3;
/// Pose flag: the `filtered_*` values are the pose filter's (a filter is on and the pose is
/// locked); without it they are NaN. The unprefixed values are always the raw fit.
pub const POSE_FILTERED: u16 = 1 << 4;
/// Pose flag: the field is disturbed — the fits' normalised residual `residual_sigma` has
/// stayed above what the sensors' noise explains (`magtrack_physics::disturbance`): iron near
/// the array, a gradient, a stale calibration. The pose is still the fit's, to be trusted less.
pub const POSE_DISTURBED: u16 = 1 << 5;
/// Pose flag: the ambient gradient was taken out of this pose's sample before its fit (the
/// `gradient` model, or `auto` while the gradient is significant); the tracker's status gives it.
pub const POSE_GRADIENT: u16 = 1 << 6;

/// One tracked pose, on `magtrack/poses`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("magtrack::Pose")]
#[repr(C)]
pub struct Pose {
    /// The sample's sequence number.
    pub seq: u64,
    /// The sample's device time, µs.
    pub device_time_us: u64,
    /// Acquisition's receive time of the sample, CLOCK_MONOTONIC ns.
    pub sample_host_monotonic_ns: u64,
    /// Acquisition's receive time of the sample, UTC ns since the Unix epoch (the sample's
    /// `host_utc_ns`: to align with other devices; 0 where the source had no host clock, e.g.
    /// a samples CSV tracked offline).
    pub sample_host_utc_ns: u64,
    /// When acquisition published the sample, CLOCK_MONOTONIC ns.
    pub sample_published_monotonic_ns: u64,
    /// When the fit finished (just before publication), CLOCK_MONOTONIC ns.
    pub fit_done_monotonic_ns: u64,
    /// The sample's `stream_index`.
    pub sample_stream_index: u64,
    /// Published samples that got no pose between the previous pose and this one, whatever the
    /// cause (the tracker's latency bound, a full subscriber buffer): the jump of
    /// `sample_stream_index` minus one (after an acquisition restart, the new `sample_stream_index`).
    pub skipped: u64,
    /// Position of m1, mm.
    pub r_mm: [f64; 3],
    /// Position of m2 = r + D, mm.
    pub r2_mm: [f64; 3],
    /// D, mm.
    pub d_mm: [f64; 3],
    /// m1, mA·m².
    pub m1_mam2: [f64; 3],
    /// m2, mA·m².
    pub m2_mam2: [f64; 3],
    /// Ambient field, µT.
    pub b_geo_ut: [f64; 3],
    /// Intrinsic frame → array frame, unit quaternion (w, x, y, z), w ≥ 0.
    pub quaternion_wxyz: [f64; 4],
    /// z-x-z Euler angles (θ, φ, ψ), mrad.
    pub euler_zxz_mrad: [f64; 3],
    /// Standard deviations: 15 mode (r mm, B_geo µT, m1 mA·m², D mm, m2 mA·m²);
    /// 9 mode (r mm, B_geo µT, rotation vector mrad) then zeros.
    pub sd: [f64; 15],
    /// RMS residual, nT.
    pub rms_nt: f64,
    /// The normalised residual √(RSS/(N − p))/σ: ≈ 1 where the model explains the data (NaN
    /// unfitted).
    pub residual_sigma: f64,
    /// SVD anisotropy e of M⟨R⟩⁻¹ (valid with `POSE_PRECISION`).
    pub e: f64,
    /// SVD scale f of M⟨R⟩⁻¹ (valid with `POSE_PRECISION`).
    pub f: f64,
    /// Gaze unit vector, array frame (valid with `POSE_GAZE`).
    pub gaze: [f64; 3],
    /// Torsion about the gaze, degrees (valid with `POSE_GAZE`).
    pub torsion_deg: f64,
    /// The head's tilt from the ambient field's direction: pitch and roll, degrees.
    pub head_tilt_deg: [f64; 2],
    /// The gaze relative to the ambient field: elevation and azimuth, degrees (with `POSE_GAZE`).
    pub gaze_vs_field_deg: [f64; 2],
    /// `r_mm` through the pose filter (with `POSE_FILTERED`).
    pub filtered_r_mm: [f64; 3],
    /// `quaternion_wxyz` through the pose filter, on SO(3) (with `POSE_FILTERED`).
    pub filtered_quaternion_wxyz: [f64; 4],
    /// `gaze` through the pose filter (with `POSE_FILTERED` and `POSE_GAZE`).
    pub filtered_gaze: [f64; 3],
    /// `torsion_deg` through the pose filter, unwrapped (with `POSE_FILTERED` and `POSE_GAZE`).
    pub filtered_torsion_deg: f64,
    /// Solver iterations.
    pub iterations: u32,
    /// `POSE_LOCKED`, `POSE_NO_LOCK` or `POSE_INVALID_SAMPLE`.
    pub status: u8,
    /// 15 or 9.
    pub mode: u8,
    /// `POSE_*` flags.
    pub flags: u16,
}

/// What `Pose::sd` holds in the 15-parameter mode, in order (units in the names).
pub const SD_LABELS_15: [&str; 15] = [
    "r_x_mm",
    "r_y_mm",
    "r_z_mm",
    "b_geo_x_ut",
    "b_geo_y_ut",
    "b_geo_z_ut",
    "m1_x_mam2",
    "m1_y_mam2",
    "m1_z_mam2",
    "d_x_mm",
    "d_y_mm",
    "d_z_mm",
    "m2_x_mam2",
    "m2_y_mam2",
    "m2_z_mam2",
];

/// What `Pose::sd` holds in the 9-parameter mode (the rest of the array is unused).
pub const SD_LABELS_9: [&str; 9] = [
    "r_x_mm",
    "r_y_mm",
    "r_z_mm",
    "b_geo_x_ut",
    "b_geo_y_ut",
    "b_geo_z_ut",
    "rotation_x_mrad",
    "rotation_y_mrad",
    "rotation_z_mrad",
];

impl Pose {
    /// The labels of the `sd` entries this pose's mode fills: `SD_LABELS_9` or `SD_LABELS_15`.
    pub fn sd_labels(&self) -> &'static [&'static str] {
        if self.mode == 9 { &SD_LABELS_9 } else { &SD_LABELS_15 }
    }

    /// The pose of a sample that was not fitted (`mode`: the fit that would have run, 15 or 9).
    /// The sample's sequence and clocks are the caller's to fill.
    pub fn unfitted(mode: u8) -> Self {
        let nan3 = [f64::NAN; 3];
        Self {
            seq: 0,
            device_time_us: 0,
            sample_host_monotonic_ns: 0,
            sample_host_utc_ns: 0,
            sample_published_monotonic_ns: 0,
            fit_done_monotonic_ns: 0,
            sample_stream_index: 0,
            skipped: 0,
            r_mm: nan3,
            r2_mm: nan3,
            d_mm: nan3,
            m1_mam2: nan3,
            m2_mam2: nan3,
            b_geo_ut: nan3,
            quaternion_wxyz: [f64::NAN; 4],
            euler_zxz_mrad: nan3,
            sd: [f64::NAN; 15],
            rms_nt: f64::NAN,
            residual_sigma: f64::NAN,
            e: f64::NAN,
            f: f64::NAN,
            gaze: nan3,
            torsion_deg: f64::NAN,
            head_tilt_deg: [f64::NAN; 2],
            gaze_vs_field_deg: [f64::NAN; 2],
            filtered_r_mm: nan3,
            filtered_quaternion_wxyz: [f64::NAN; 4],
            filtered_gaze: nan3,
            filtered_torsion_deg: f64::NAN,
            iterations: 0,
            status: POSE_INVALID_SAMPLE,
            mode,
            flags: 0,
        }
    }
}

/// Capacity of a JSON message, bytes.
pub const JSON_CAPACITY: usize = 16 * 1024;

/// A JSON document in a fixed buffer: control requests and replies, status.
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("magtrack::JsonMessage")]
#[repr(C)]
pub struct JsonMessage {
    /// Bytes of `bytes` in use.
    pub len: u32,
    /// Zero.
    pub reserved: u32,
    /// UTF-8 JSON, `len` bytes.
    pub bytes: [u8; JSON_CAPACITY],
}

impl JsonMessage {
    /// `value` as JSON.
    pub fn encode<T: Serialize>(value: &T) -> Result<Self, WireError> {
        let text = serde_json::to_vec(value).map_err(|e| WireError::Malformed(e.to_string()))?;
        if text.len() > JSON_CAPACITY {
            return Err(WireError::TooLong { len: text.len(), capacity: JSON_CAPACITY });
        }
        let mut bytes = [0u8; JSON_CAPACITY];
        bytes[..text.len()].copy_from_slice(&text);
        Ok(Self { len: text.len() as u32, reserved: 0, bytes })
    }

    /// The JSON text.
    pub fn text(&self) -> Result<&str, WireError> {
        let len = (self.len as usize).min(JSON_CAPACITY);
        std::str::from_utf8(&self.bytes[..len]).map_err(|e| WireError::Malformed(e.to_string()))
    }

    /// The JSON decoded as `T`.
    pub fn decode<T: DeserializeOwned>(&self) -> Result<T, WireError> {
        if self.len as usize > JSON_CAPACITY {
            return Err(WireError::TooLong { len: self.len as usize, capacity: JSON_CAPACITY });
        }
        serde_json::from_str(self.text()?).map_err(|e| WireError::Malformed(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use std::mem::{offset_of, size_of};

    use super::*;

    #[test]
    fn layouts_have_no_implicit_padding() {
        // The sum of the fields' sizes equals the struct's size: other languages can mirror it.
        assert_eq!(size_of::<Sample>(), 6 * 8 + 24 * 8 + 24 * 2 + 8 + 4 + 4 + 4 * 2);
        assert_eq!(offset_of!(Sample, field_ut), 48);
        assert_eq!(offset_of!(Sample, raw_counts), 240);
        assert_eq!(offset_of!(Sample, rate_hz), 304);
        assert_eq!(size_of::<Pose>(), 480 + 12 * 8);
        assert_eq!(offset_of!(Pose, sample_host_utc_ns), 24);
        assert_eq!(offset_of!(Pose, iterations), 472 + 12 * 8);
        assert_eq!(size_of::<JsonMessage>(), 8 + JSON_CAPACITY);
    }

    #[test]
    fn json_messages_round_trip_and_refuse_overflow() {
        let m = JsonMessage::encode(&serde_json::json!({"op": "start"})).unwrap();
        assert_eq!(m.text().unwrap(), r#"{"op":"start"}"#);
        let back: serde_json::Value = m.decode().unwrap();
        assert_eq!(back["op"], "start");
        let big = "x".repeat(JSON_CAPACITY);
        assert!(matches!(JsonMessage::encode(&big), Err(WireError::TooLong { .. })));
    }
}
