//! Control requests, their typed replies and the status documents, carried as JSON in a
//! `JsonMessage`. The gateway relays these as they are; Python reads them with `json`.

use serde::{Deserialize, Serialize};
use serde_json::Value;

/// A request to `magtrack/acquisition/control`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum AcquisitionRequest {
    /// Reply: `AcquisitionConfig`.
    GetConfig,
    /// Change any of rate, range, filter; reply: the new `AcquisitionConfig`.
    SetConfig {
        /// Sa/s, 1–200.
        #[serde(default)]
        rate_hz: Option<u32>,
        /// ±µT, 200 or 500.
        #[serde(default)]
        range_ut: Option<u32>,
        /// On-board averaging, 1, 2, 4, 8 or 16.
        #[serde(default)]
        filter: Option<u32>,
    },
    /// Start streaming.
    Start,
    /// Stop streaming.
    Stop,
    /// Start collecting a calibration session (the array turned in a uniform field, no magnet).
    CalibrationStart,
    /// Finish: fit, apply and reply with the calibration document.
    CalibrationFinish,
    /// Reply: the calibration in effect (or null).
    CalibrationGet,
    /// Apply a calibration document.
    CalibrationLoad {
        /// The calibration document.
        calibration: Value,
    },
    /// Back to the nominal conversion.
    CalibrationClear,
    /// Start recording (to `path`, or a new file in the recordings folder).
    RecordingStart {
        /// File name within the recordings folder (no directories).
        #[serde(default)]
        name: Option<String>,
    },
    /// Stop recording; reply: the finished recording's summary.
    RecordingStop,
    /// Reply: `RecordingState`.
    RecordingStatus,
    /// Reply: the recordings in the folder.
    RecordingList,
}

/// Acquisition settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct AcquisitionConfig {
    /// Sa/s.
    pub rate_hz: u32,
    /// ±µT.
    pub range_ut: u32,
    /// On-board averaging.
    pub filter: u32,
    /// Streaming on.
    pub streaming: bool,
}

/// The tracker's fit mode as the control messages spell it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum TrackMode {
    /// 15 parameters.
    #[serde(rename = "15")]
    Full,
    /// 9 parameters with the known structure.
    #[serde(rename = "9")]
    Rigid,
    /// 15 until ⟨R⟩ is stable, then 9.
    #[serde(rename = "auto")]
    Auto,
}

/// A request to `magtrack/tracker/control`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum TrackerRequest {
    /// Reply: `{"mode": …}`.
    GetMode,
    /// Set the mode.
    SetMode {
        /// 15, 9 or auto.
        mode: TrackMode,
    },
    /// Identify ⟨R⟩ from the next `samples` locked samples; reply: ⟨R⟩, α β γ and the table.
    IdentifyStructure {
        /// Samples, 10–100000.
        samples: u32,
    },
    /// Reply: the structure document in use (or null).
    GetStructure,
    /// Use a structure document.
    PutStructure {
        /// A magtrack-structure v1 document.
        structure: Value,
    },
    /// Set the gaze reference from the next `samples` locked samples of a fixation on `direction`.
    SetGazeReference {
        /// Samples, 1–100000.
        samples: u32,
        /// The fixated direction, array frame (normalised by the tracker).
        direction: [f64; 3],
    },
    /// Clear the gaze reference.
    ClearGazeReference,
    /// Drop the lock; the next sample is locked afresh.
    ResetLock,
}

/// What kind of failure a control request met; the gateway maps it to an HTTP status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// A value outside its allowed set (400).
    InvalidValue,
    /// Not possible in the current state, e.g. already recording (409).
    Conflict,
    /// The device is not connected (503).
    NotConnected,
    /// Something asked for does not exist (404).
    NotFound,
    /// The service failed (500).
    Internal,
}

/// A failed request: what kind, which field, and a sentence naming what is allowed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ControlError {
    /// The kind.
    pub kind: ErrorKind,
    /// The offending field, where there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// What was wrong and what is allowed.
    pub detail: String,
}

impl ControlError {
    /// An invalid value of `field`.
    pub fn invalid(field: &str, detail: impl Into<String>) -> Self {
        Self { kind: ErrorKind::InvalidValue, field: Some(field.to_owned()), detail: detail.into() }
    }

    /// A failure of `kind` with no particular field.
    pub fn new(kind: ErrorKind, detail: impl Into<String>) -> Self {
        Self { kind, field: None, detail: detail.into() }
    }
}

/// The reply to every control request.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "result", rename_all = "snake_case")]
pub enum Reply {
    /// Done; `value` is the request's documented result (or null).
    Done {
        /// The result.
        value: Value,
    },
    /// Not done, and why.
    Error(ControlError),
}

impl Reply {
    /// Done with a serialisable value.
    pub fn done(value: impl Serialize) -> Self {
        Reply::Done { value: serde_json::to_value(value).unwrap_or(Value::Null) }
    }
}

/// The recording state.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct RecordingState {
    /// Recording now.
    pub active: bool,
    /// The file being written, if any.
    #[serde(default)]
    pub file: Option<String>,
    /// Frames written to it.
    pub frames: u64,
    /// Bytes written to it.
    pub bytes: u64,
}

/// Acquisition status, on `magtrack/acquisition/status` (1–10 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AcquisitionStatus {
    /// When this status was made, CLOCK_MONOTONIC ns (alive check).
    pub time_monotonic_ns: u64,
    /// The process id.
    pub pid: u32,
    /// The device answers.
    pub connected: bool,
    /// The source: a device path or a recording.
    pub source: String,
    /// INFO of the board, if known.
    #[serde(default)]
    pub device_info: Option<Value>,
    /// Settings in effect.
    pub config: AcquisitionConfig,
    /// Measured sample rate over the last second, Sa/s.
    pub measured_rate_hz: f64,
    /// DATA frames received.
    pub frames: u64,
    /// Frames that failed their CRC.
    pub crc_errors: u64,
    /// Frames otherwise corrupt (COBS, length, type).
    pub corrupt_frames: u64,
    /// Gaps in the sequence numbers.
    pub sequence_gaps: u64,
    /// Samples missing in those gaps.
    pub lost_samples: u64,
    /// Reconnections to the device.
    pub reconnects: u64,
    /// The recording.
    pub recording: RecordingState,
    /// The calibration in effect: its id/date and quality, or null.
    #[serde(default)]
    pub calibration: Option<Value>,
    /// A calibration session is collecting samples.
    pub calibrating: bool,
    /// Configuration epoch.
    pub config_epoch: u32,
}

/// Tracker status, on `magtrack/tracker/status` (1–10 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackerStatus {
    /// When this status was made, CLOCK_MONOTONIC ns.
    pub time_monotonic_ns: u64,
    /// The process id.
    pub pid: u32,
    /// "waiting" (no samples), "acquiring", "tracking" or "lost".
    pub state: String,
    /// The requested mode.
    pub mode: TrackMode,
    /// The parameters being fitted now (15 or 9).
    pub fitting: u8,
    /// Fits per second over the last second.
    pub fit_rate_hz: f64,
    /// Samples skipped (lossy queue) since start.
    pub skipped: u64,
    /// Lock losses since start.
    pub lock_losses: u64,
    /// Mean solver iterations over the last second.
    pub mean_iterations: f64,
    /// A structure ⟨R⟩ is known.
    pub structure_known: bool,
    /// A gaze reference is set.
    pub gaze_reference: bool,
    /// Poses published.
    pub poses: u64,
    /// The field model of the fits: "dipole" (point dipoles) or "finite" (finite magnets).
    #[serde(default)]
    pub field_model: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn requests_and_replies_read_as_documented() {
        let r: AcquisitionRequest = serde_json::from_str(r#"{"op":"set_config","rate_hz":200}"#).unwrap();
        assert_eq!(r, AcquisitionRequest::SetConfig { rate_hz: Some(200), range_ut: None, filter: None });
        let t: TrackerRequest = serde_json::from_str(r#"{"op":"set_mode","mode":"9"}"#).unwrap();
        assert_eq!(t, TrackerRequest::SetMode { mode: TrackMode::Rigid });
        assert!(serde_json::from_str::<AcquisitionRequest>(r#"{"op":"set_config","rate":200}"#).is_err());
        let e = Reply::Error(ControlError::invalid("rate_hz", "500 given; allowed 1–200 Sa/s"));
        assert_eq!(
            serde_json::to_string(&e).unwrap(),
            r#"{"result":"error","kind":"invalid_value","field":"rate_hz","detail":"500 given; allowed 1–200 Sa/s"}"#
        );
    }
}
