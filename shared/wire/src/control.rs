//! Control requests, their typed replies and the status documents, carried as JSON in a
//! `JsonMessage`, and the limits every value is checked against (`validate`). The gateway
//! relays these as they are; Python reads them with `json`.

use std::fmt::Display;
use std::ops::RangeInclusive;

use serde::{Deserialize, Serialize};
use serde_json::Value;

// The one home of the allowed values: acquisition, tracker and gateway all check against
// these, so an HTTP client, a Python client and the service never disagree.

/// Sample rates, Sa/s.
pub const RATE_HZ: RangeInclusive<u32> = 1..=200;
/// Field ranges, ±µT.
pub const RANGES_UT: [u32; 2] = [200, 500];
/// On-board averaging factors.
pub const FILTERS: [u32; 5] = [1, 2, 4, 8, 16];
/// Locked samples a structure identification may collect.
pub const IDENTIFY_SAMPLES: RangeInclusive<u32> = 10..=100_000;
/// Locked samples a gaze reference may collect.
pub const GAZE_SAMPLES: RangeInclusive<u32> = 1..=100_000;
/// Shortest gaze direction accepted (it is normalised, so only zero is meaningless).
pub const MIN_DIRECTION_NORM: f64 = 1e-9;

/// A request to `magtrack/acquisition/control`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "op", rename_all = "snake_case", deny_unknown_fields)]
pub enum AcquisitionRequest {
    /// Reply: `AcquisitionConfig`.
    GetConfig,
    /// Change any of rate, range, filter; reply: the new `AcquisitionConfig`.
    SetConfig {
        /// Sa/s, within [`RATE_HZ`].
        #[serde(default)]
        rate_hz: Option<u32>,
        /// ±µT, one of [`RANGES_UT`].
        #[serde(default)]
        range_ut: Option<u32>,
        /// On-board averaging, one of [`FILTERS`].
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
    /// Abandon the session's samples; the calibration in effect stays.
    CalibrationCancel,
    /// Reply: the calibration in effect (or null).
    CalibrationGet,
    /// Apply a calibration document.
    CalibrationLoad {
        /// The calibration document.
        calibration: Value,
        /// Apply it even though it is another board's (its `board_serial` is not the connected
        /// board's): it becomes this board's.
        #[serde(default)]
        force: bool,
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
    /// Start a self-calibration of `recording` (a recording in the recordings folder) in the
    /// background; reply: the job's `RefineJob` (running). One job at a time.
    RefineStart {
        /// File name of the recording (its first segment) in the recordings folder.
        recording: String,
        /// Keep the sensors at their configured positions.
        #[serde(default)]
        fixed_positions: bool,
    },
    /// Reply: the job's `RefineJob`.
    RefineStatus,
    /// Cancel the running job; reply: its `RefineJob`.
    RefineCancel,
    /// Install a refinement: its corrections composed with the board calibration and applied
    /// as `calibration_load` applies one; reply: `{"calibration": the document in effect,
    /// "position_offsets_mm": [[x, y, z], …], "structure": the refined ⟨R⟩ (magtrack-structure
    /// v1)}` (the positions and the structure are the tracker's to apply).
    RefineInstall {
        /// A `magtrack-calibration-refinement` v1 document; absent: the finished job's.
        #[serde(default)]
        refinement: Option<Value>,
    },
}

impl AcquisitionRequest {
    /// Checks the request's values against the limits; requests without values always pass.
    pub fn validate(&self) -> Result<(), ControlError> {
        match self {
            AcquisitionRequest::SetConfig { rate_hz, range_ut, filter } => {
                validate_config(*rate_hz, *range_ut, *filter)
            }
            AcquisitionRequest::RefineStart { recording, .. } => {
                check_recording_name(recording).map_err(|e| ControlError { field: Some("recording".into()), ..e })
            }
            _ => Ok(()),
        }
    }
}

/// The body of `POST /api/v1/calibration/refine`: refine a recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RefineBody {
    /// File name of a recording in the recordings folder (its first segment): 1–128 of
    /// A–Z a–z 0–9 . _ -, not starting with a dot.
    #[cfg_attr(feature = "openapi", schema(pattern = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$"))]
    #[serde(deserialize_with = "refine_recording")]
    pub recording: String,
    /// Keep the sensors at their configured positions (default false: refine them too).
    #[serde(default, deserialize_with = "refine_fixed_positions")]
    pub fixed_positions: bool,
}

impl RefineBody {
    /// The request relayed to the acquisition (which checks it: `AcquisitionRequest::validate`).
    pub fn request(&self) -> AcquisitionRequest {
        AcquisitionRequest::RefineStart { recording: self.recording.clone(), fixed_positions: self.fixed_positions }
    }
}

// serde's own messages for a wrong type do not name the field.
fn refine_recording<'de, D: serde::Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    let v = Value::deserialize(d)?;
    v.as_str()
        .map(str::to_owned)
        .ok_or_else(|| serde::de::Error::custom(format!("recording: {v} given; expected the file name of a recording")))
}

fn refine_fixed_positions<'de, D: serde::Deserializer<'de>>(d: D) -> Result<bool, D::Error> {
    let v = Value::deserialize(d)?;
    v.as_bool().ok_or_else(|| serde::de::Error::custom(format!("fixed_positions: {v} given; expected true or false")))
}

/// Checks the values of a `set_config` (absent ones are kept, so always pass) in wire order
/// (rate, range, filter): the first bad one is reported.
pub fn validate_config(rate_hz: Option<u32>, range_ut: Option<u32>, filter: Option<u32>) -> Result<(), ControlError> {
    if let Some(v) = rate_hz.filter(|v| !RATE_HZ.contains(v)) {
        return Err(ControlError::rate_hz(v));
    }
    if let Some(v) = range_ut.filter(|v| !RANGES_UT.contains(v)) {
        return Err(ControlError::range_ut(v));
    }
    if let Some(v) = filter.filter(|v| !FILTERS.contains(v)) {
        return Err(ControlError::filter(v));
    }
    Ok(())
}

/// Acquisition settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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

/// The ambient field the fits assume, as the messages spell it (`magtrack_physics::AmbientModel`):
/// `uniform` (the paper's), `gradient` (plus a first-order gradient shared by the recent
/// samples), `auto` (the gradient taken out only while it is significant).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "lowercase")]
pub enum AmbientChoice {
    /// A uniform field per sample.
    Uniform,
    /// Plus a first-order gradient, always.
    Gradient,
    /// Plus the gradient while it is significant.
    Auto,
}

/// The ambient model in effect and what it takes out of the samples now.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct AmbientState {
    /// The model chosen.
    pub model: AmbientChoice,
    /// The gradient is taken out of the samples now (the last locked pose's; its poses carry
    /// the `gradient` flag).
    pub gradient_in_use: bool,
    /// That gradient, ∂B_i/∂x_j in µT/m (rows i), array frame; null when none is in use.
    #[serde(default)]
    pub gradient_ut_per_m: Option<[[f64; 3]; 3]>,
    /// Its size (Frobenius norm), µT/m; null when none is in use.
    #[serde(default)]
    pub gradient_norm_ut_per_m: Option<f64>,
}

/// The tracker's fit mode as the control messages spell it ("15", "9", "auto"); read from the
/// integers 15 and 9 too, as the pose stream's `mode` spells the fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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

impl TrackMode {
    /// Every mode, in the order the messages list them.
    pub const ALL: [TrackMode; 3] = [TrackMode::Full, TrackMode::Rigid, TrackMode::Auto];

    /// The name the control messages (and the command line) use: "15", "9" or "auto".
    pub fn name(self) -> &'static str {
        match self {
            TrackMode::Full => "15",
            TrackMode::Rigid => "9",
            TrackMode::Auto => "auto",
        }
    }
}

impl Display for TrackMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl<'de> Deserialize<'de> for TrackMode {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Spelled {
            Text(String),
            Number(u64),
        }
        let text = match Spelled::deserialize(d)
            .map_err(|_| serde::de::Error::custom(ControlError::mode("a value of another type").detail))?
        {
            Spelled::Text(t) => t,
            Spelled::Number(n) => n.to_string(),
        };
        text.parse::<TrackMode>().map_err(|e| serde::de::Error::custom(e.detail))
    }
}

/// The tracker's mode and the fit it runs now (`GetMode`, `SetMode` reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ModeState {
    /// The requested mode.
    pub mode: TrackMode,
    /// The parameters being fitted now: 15 or 9 (auto fits 15 until ⟨R⟩ is known; an
    /// identification fits 15).
    pub fitting: u8,
}

impl std::str::FromStr for TrackMode {
    type Err = ControlError;
    fn from_str(s: &str) -> Result<Self, ControlError> {
        TrackMode::ALL.into_iter().find(|m| m.name() == s).ok_or_else(|| ControlError::mode(format!("{s:?}")))
    }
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
        /// Samples, within [`IDENTIFY_SAMPLES`].
        samples: u32,
    },
    /// Reply: the structure document in use (or null).
    GetStructure,
    /// Use a structure document.
    PutStructure {
        /// A magtrack-structure document (version 1, or 2 with the magnets' axes).
        structure: Value,
    },
    /// Set the gaze reference from the next `samples` locked samples of a fixation on `direction`.
    SetGazeReference {
        /// Samples, within [`GAZE_SAMPLES`].
        samples: u32,
        /// The fixated direction, array frame (normalised by the tracker).
        direction: [f64; 3],
    },
    /// Clear the gaze reference (and cancel a gaze collection running).
    ClearGazeReference,
    /// Cancel a running identification (its request is answered `conflict`, "cancelled").
    CancelIdentify,
    /// Reply: the pose filter's settings (`{"kind": "off"}` or `{"kind": "one_euro", …}`).
    GetFilter,
    /// Set the pose filter (a magtrack-physics `FilterSettings` document, checked by the tracker).
    PutFilter {
        /// `{"kind": "off"}` or `{"kind": "one_euro", "min_cutoff_hz", "beta", "d_cutoff_hz"}`.
        filter: Value,
    },
    /// Drop the lock; the next sample is locked afresh. Cancels a running identification and
    /// gaze collection: both collect from the track being reset.
    ResetLock,
    /// Move the sensors by `offsets_mm` from their configured positions (a refinement's
    /// position corrections); null clears. The lock is reset; mode and structure are kept.
    PutSensorOffsets {
        /// One offset per sensor, mm, each at most [`MAX_SENSOR_OFFSET_MM`] long.
        #[serde(default)]
        offsets_mm: Option<Vec<[f64; 3]>>,
    },
    /// Reply: what a profile holds, as in effect now: `{structure, gaze_reference, filter}`
    /// (each null where there is none).
    GetProfile,
    /// Put a profile's settings in effect together, in one step (one status change): each of
    /// `structure`, `gaze_reference`, `filter` given (null: none; the filter: off); all are
    /// checked before any is applied. `check_only`: check, apply nothing.
    ApplyProfile {
        /// `{structure, gaze_reference, filter}`.
        settings: Value,
        /// Only check.
        #[serde(default)]
        check_only: bool,
    },
    /// Reply: `AmbientState`.
    GetAmbient,
    /// Choose the ambient model of the fits (a new gradient estimate starts from zero); reply:
    /// `AmbientState`.
    SetAmbient {
        /// uniform, gradient or auto.
        model: AmbientChoice,
    },
    /// Start (or start afresh) measuring how far the motion excites the self-calibration's
    /// correction directions, from the locked fits that follow; reply: `ExcitationReport`.
    ExcitationStart,
    /// Reply: `ExcitationReport` (state idle when none runs).
    ExcitationStatus,
    /// Stop measuring; reply: the last `ExcitationReport`.
    ExcitationStop,
}

/// Longest sensor offset `put_sensor_offsets` accepts, mm: a refinement corrects assembly
/// tolerances, not a sensor elsewhere on the board.
pub const MAX_SENSOR_OFFSET_MM: f64 = 5.0;

impl TrackerRequest {
    /// Checks the request's values against the limits; requests without values always pass.
    pub fn validate(&self) -> Result<(), ControlError> {
        match self {
            TrackerRequest::IdentifyStructure { samples } => samples_within("samples", *samples, &IDENTIFY_SAMPLES),
            TrackerRequest::SetGazeReference { samples, direction } => {
                samples_within("samples", *samples, &GAZE_SAMPLES)?;
                let norm = direction.iter().map(|x| x * x).sum::<f64>().sqrt();
                if !norm.is_finite() || norm < MIN_DIRECTION_NORM {
                    return Err(ControlError::invalid("direction", "allowed three finite numbers, not all zero"));
                }
                Ok(())
            }
            TrackerRequest::PutSensorOffsets { offsets_mm: Some(offsets) } => {
                for (k, o) in offsets.iter().enumerate() {
                    let norm = o.iter().map(|x| x * x).sum::<f64>().sqrt();
                    if !norm.is_finite() || norm > MAX_SENSOR_OFFSET_MM {
                        return Err(ControlError::invalid(
                            "offsets_mm",
                            format!(
                                "sensor {k}: {o:?} given; allowed three finite numbers at most {MAX_SENSOR_OFFSET_MM} mm long"
                            ),
                        ));
                    }
                }
                Ok(())
            }
            _ => Ok(()),
        }
    }
}

fn samples_within(field: &str, samples: u32, allowed: &RangeInclusive<u32>) -> Result<(), ControlError> {
    if allowed.contains(&samples) {
        Ok(())
    } else {
        Err(ControlError::invalid(field, format!("{samples} given; allowed {}–{}", allowed.start(), allowed.end())))
    }
}

/// The rule of every name that becomes a file in one of magtrack's folders (recordings, poses
/// files, profiles): 1–`max` of A–Z a–z 0–9 . _ -, not starting with a dot — no directories, no
/// hidden files, nothing a shell or a URL must quote.
pub fn is_plain_file_name(name: &str, max: usize) -> bool {
    (1..=max).contains(&name.len())
        && !name.starts_with('.')
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b))
}

/// Longest recording file name, characters.
pub const RECORDING_NAME_MAX: usize = 128;

/// Checks a recording's file name: 1–`RECORDING_NAME_MAX` of A–Z a–z 0–9 . _ -, not starting
/// with a dot (so no directories, no hidden files). The acquisition and the gateway both use it.
pub fn check_recording_name(name: &str) -> Result<(), ControlError> {
    if is_plain_file_name(name, RECORDING_NAME_MAX) {
        Ok(())
    } else {
        Err(ControlError::invalid(
            "name",
            format!(
                "{name:?}: allowed 1–{RECORDING_NAME_MAX} characters of A–Z a–z 0–9 . _ - (no directories, not starting with a dot)"
            ),
        ))
    }
}

/// The longest name `check_new_recording_name` admits: its 999th segment's name
/// (`NAME.seg999.ext`) must fit in `RECORDING_NAME_MAX`.
pub const NEW_RECORDING_NAME_MAX: usize = RECORDING_NAME_MAX - SEGMENT_INFIX.len() - 3;

/// `check_new_recording_name`'s characters and length as a regular expression: the OpenAPI
/// document's pattern for a new recording's or poses file's name (written out in the schema
/// attributes, which take only literals; a gateway test compares them). The segment-name rule
/// is not in it.
pub const NEW_RECORDING_NAME_PATTERN: &str = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,120}$";

/// The infix of a recording's later segments: segment k ≥ 2 of `NAME.ext` is `NAME.segKKK.ext`
/// (`NAME.segKKK` when the name has no extension), three digits at least.
pub const SEGMENT_INFIX: &str = ".seg";

/// The file name of segment `segment` (1-based) of the recording `name`: the name itself for
/// the first, `NAME.seg002.ext`, `NAME.seg003.ext`, … after it.
pub fn segment_name(name: &str, segment: u32) -> String {
    if segment <= 1 {
        return name.to_owned();
    }
    match name.rfind('.').filter(|&i| i > 0) {
        Some(i) => format!("{}{SEGMENT_INFIX}{segment:03}{}", &name[..i], &name[i..]),
        None => format!("{name}{SEGMENT_INFIX}{segment:03}"),
    }
}

/// The recording a file belongs to and its segment number: `("NAME.ext", k)` for
/// `NAME.segKKK.ext` (k ≥ 2), the file itself and 1 for any other name.
pub fn segment_of(file: &str) -> (String, u32) {
    let parsed = file.rfind(SEGMENT_INFIX).filter(|&i| i > 0).and_then(|i| {
        let rest = &file[i + SEGMENT_INFIX.len()..];
        let digits_end = rest.find('.').unwrap_or(rest.len());
        let segment: u32 = rest[..digits_end].parse().ok()?;
        let name = format!("{}{}", &file[..i], &rest[digits_end..]);
        // Only the exact spelling `segment_name` makes is a segment.
        (segment >= 2 && segment_name(&name, segment) == file).then_some((name, segment))
    });
    parsed.unwrap_or_else(|| (file.to_owned(), 1))
}

/// Checks the name of a recording to start: [`check_recording_name`], not itself the name of a
/// later segment, and short enough that its segments' names pass too.
pub fn check_new_recording_name(name: &str) -> Result<(), ControlError> {
    check_recording_name(name)?;
    if segment_of(name).1 > 1 {
        return Err(ControlError::invalid(
            "name",
            format!(
                "{name:?}: names of the form NAME{SEGMENT_INFIX}NNN.ext are the segments of NAME.ext; choose another"
            ),
        ));
    }
    let longest = segment_name(name, 999);
    if longest.len() > RECORDING_NAME_MAX {
        return Err(ControlError::invalid(
            "name",
            format!(
                "{name:?}: at most {} characters allowed, so that its segments ({longest:?}) fit in {RECORDING_NAME_MAX}",
                RECORDING_NAME_MAX - (longest.len() - name.len())
            ),
        ));
    }
    Ok(())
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
    /// The recordings folder is full or below the free space a recording needs (507).
    InsufficientStorage,
    /// The service failed (500).
    Internal,
}

/// The request that cancelled a collecting one (an identification, a gaze collection). A client
/// is told how it would cancel so: `detail` names the operation; the gateway names its route.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Cancellation {
    /// `cancel_identify`.
    CancelIdentify,
    /// `clear_gaze_reference`.
    ClearGazeReference,
    /// `reset_lock`.
    ResetLock,
    /// `set_gaze_reference`: a new gaze collection replaced the running one.
    SetGazeReference,
    /// `apply_profile`: a profile's structure and gaze reference replaced what was collected.
    ApplyProfile,
}

impl Cancellation {
    /// The control operation (the `op` of its `TrackerRequest`).
    pub fn operation(self) -> &'static str {
        match self {
            Cancellation::CancelIdentify => "cancel_identify",
            Cancellation::ClearGazeReference => "clear_gaze_reference",
            Cancellation::ResetLock => "reset_lock",
            Cancellation::SetGazeReference => "set_gaze_reference",
            Cancellation::ApplyProfile => "apply_profile",
        }
    }

    /// The collecting request's error: 409, "cancelled by `by`" (`by`: the operation, or the
    /// route a REST client knows it by).
    pub fn error(self) -> ControlError {
        ControlError {
            cancelled: Some(self),
            ..ControlError::new(ErrorKind::Conflict, format!("cancelled by {}", self.operation()))
        }
    }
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
    /// A collecting request that another cancelled: which one (`Cancellation::error`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cancelled: Option<Cancellation>,
}

impl ControlError {
    /// An invalid value of `field`.
    pub fn invalid(field: &str, detail: impl Into<String>) -> Self {
        Self { kind: ErrorKind::InvalidValue, field: Some(field.to_owned()), detail: detail.into(), cancelled: None }
    }

    /// A failure of `kind` with no particular field.
    pub fn new(kind: ErrorKind, detail: impl Into<String>) -> Self {
        Self { kind, field: None, detail: detail.into(), cancelled: None }
    }

    /// A `rate_hz` outside `RATE_HZ` (`given` as the client wrote it).
    pub fn rate_hz(given: impl Display) -> Self {
        Self::invalid("rate_hz", format!("{given} given; allowed {}–{} Sa/s", RATE_HZ.start(), RATE_HZ.end()))
    }

    /// A `range_ut` not in `RANGES_UT`.
    pub fn range_ut(given: impl Display) -> Self {
        Self::invalid("range_ut", format!("{given} given; allowed {} (±µT)", one_of(&RANGES_UT, " or ")))
    }

    /// A `filter` not in `FILTERS`.
    pub fn filter(given: impl Display) -> Self {
        Self::invalid("filter", format!("{given} given; allowed {}", one_of(&FILTERS, ", ")))
    }

    /// A `mode` that is none of `TrackMode::ALL`.
    pub fn mode(given: impl Display) -> Self {
        Self::invalid(
            "mode",
            format!("{given} given; allowed {}", one_of(&TrackMode::ALL.map(|m| format!("{:?}", m.name())), " or ")),
        )
    }
}

/// `values` as a sentence: "200 or 500" with `last` = " or ", "1, 2, 4, 8, 16" with ", ".
fn one_of(values: &[impl Display], last: &str) -> String {
    let text: Vec<String> = values.iter().map(ToString::to_string).collect();
    match text.split_last() {
        Some((l, rest)) if !rest.is_empty() => format!("{}{last}{l}", rest.join(", ")),
        _ => text.concat(),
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
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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
    /// The recording's name (its first segment's file name), while it is active or after it
    /// stopped on an error.
    #[serde(default)]
    pub name: Option<String>,
    /// Segments of the recording so far (1 + the acquisition restarts it survived; `file` is
    /// the last); `frames` and `bytes` count that last segment.
    #[serde(default)]
    pub segments: u32,
    /// Why the recording stopped on its own (a write error, e.g. "disk full: …"); cleared by
    /// the next start.
    #[serde(default)]
    pub error: Option<String>,
}

/// The acquisition's counters of frames and losses, counted where they happen.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FrameCounters {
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
}

/// The board link's health (JSON: the lower-case name).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum LinkState {
    /// Samples arrive at the configured rate, corruption within bounds (or streaming is off).
    #[default]
    Ok,
    /// Connected, but over the last seconds the rate fell below `LINK_MIN_RATE_FRACTION` of
    /// the configured one, or more than `LINK_MAX_CORRUPT_FRACTION` of the frames were corrupt.
    Degraded,
    /// No device, or no frame for `LINK_SILENT_S` while streaming.
    Down,
}

/// A link is degraded below this fraction of the configured rate.
pub const LINK_MIN_RATE_FRACTION: f64 = 0.9;
/// A link is degraded above this fraction of corrupt frames (CRC or framing).
pub const LINK_MAX_CORRUPT_FRACTION: f64 = 0.01;
/// The window the link's rate and corruption are judged over, s.
pub const LINK_WINDOW_S: f64 = 3.0;
/// A streaming link silent this long is down, s.
pub const LINK_SILENT_S: f64 = 1.0;

/// The link's state and why.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct LinkHealth {
    /// ok, degraded or down.
    pub state: LinkState,
    /// Why (measured figures against the limits); empty when ok and streaming.
    #[serde(default)]
    pub reason: String,
    /// Frames per second over the window.
    #[serde(default)]
    pub rate_hz: f64,
    /// Fraction of the window's frames that were corrupt (CRC or framing).
    #[serde(default)]
    pub corrupt_fraction: f64,
}

/// Acquisition status, on `magtrack/acquisition/status` (1–10 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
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
    /// The link's health over the last seconds.
    #[serde(default)]
    pub link: LinkHealth,
    /// Samples published on `magtrack/samples` since this process started (the next
    /// `stream_index`).
    #[serde(default)]
    pub samples_published: u64,
    /// What arrived and what was lost (flattened: the fields stand in the status itself).
    #[serde(flatten)]
    pub counters: FrameCounters,
    /// The recording.
    pub recording: RecordingState,
    /// The calibration in effect: its id/date and quality, or null.
    #[serde(default)]
    pub calibration: Option<Value>,
    /// Why the calibration in effect is not the connected board's own (none saved for it and
    /// none configured: the nominal conversion; the configured one is another board's), or null.
    #[serde(default)]
    pub calibration_warning: Option<String>,
    /// A calibration session is collecting samples.
    pub calibrating: bool,
    /// Samples the session has collected (0 without one).
    #[serde(default)]
    pub calibration_samples: u64,
    /// The session's progress towards a finish that succeeds (null without a session).
    #[serde(default)]
    pub calibration_session: Option<CalibrationProgress>,
    /// Configuration epoch.
    pub config_epoch: u32,
    /// The saved state: its document, and where each setting came from.
    #[serde(default)]
    pub saved_state: crate::saved::SavedStateStatus,
}

/// How far a calibration session is, against what its finish checks (the thresholds of
/// `magtrack_physics::calibration::CalibrationOptions`, measured as the finish measures them:
/// sensor 0's raw field directions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CalibrationProgress {
    /// Samples collected.
    pub samples: u64,
    /// Fraction of the direction bins visited so far, 0–1.
    pub coverage: f64,
    /// Isotropy of the directions so far (3 × the smallest eigenvalue of their scatter; 0 for
    /// one plane, 1 for the whole sphere).
    pub isotropy: f64,
    /// Samples a finish needs.
    pub min_samples: u64,
    /// Coverage a finish needs.
    pub min_coverage: f64,
    /// Isotropy a finish needs.
    pub min_isotropy: f64,
    /// Number of direction bins of `coverage`.
    pub coverage_bins: u32,
}

/// Where the tracker is, in the status (JSON: the lower-case name).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum TrackerState {
    /// No sample has arrived yet.
    Waiting,
    /// Samples arrive; no lock yet (or the lock was reset).
    Acquiring,
    /// In lock.
    Tracking,
    /// The lock was lost; the next samples try to lock afresh.
    Lost,
}

/// `TrackerStatus::geometry` when no geometry file was given: shared/physics/defaults.toml's
/// array and magnets.
pub const SHIPPED_GEOMETRY: &str = "shipped default";

/// Tracker status, on `magtrack/tracker/status` (1–10 Hz).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct TrackerStatus {
    /// When this status was made, CLOCK_MONOTONIC ns.
    pub time_monotonic_ns: u64,
    /// The process id.
    pub pid: u32,
    /// Where the tracker is: waiting, acquiring, tracking or lost.
    pub state: TrackerState,
    /// The requested mode.
    pub mode: TrackMode,
    /// The parameters being fitted now (15 or 9).
    pub fitting: u8,
    /// Fits per second over the last second.
    pub fit_rate_hz: f64,
    /// Published samples that got no pose, since start (the sum of the poses' `skipped`).
    pub skipped: u64,
    /// The latency bound, ms: the tracker fits every sample in order and skips (oldest first)
    /// those that waited longer than this since their publication.
    #[serde(default)]
    pub max_backlog_ms: u64,
    /// Lock losses since start.
    pub lock_losses: u64,
    /// Mean solver iterations over the last second.
    pub mean_iterations: f64,
    /// A structure ⟨R⟩ is known.
    pub structure_known: bool,
    /// A gaze reference is set.
    pub gaze_reference: bool,
    /// The gaze reference's target: the unit direction fixated while it was taken, array frame
    /// (null without one).
    #[serde(default)]
    pub gaze_target: Option<[f64; 3]>,
    /// Poses published.
    pub poses: u64,
    /// The field model of the fits: "dipole" (point dipoles) or "finite" (finite magnets).
    #[serde(default)]
    pub field_model: String,
    /// The sensor array and assembly's configuration file (`--geometry`), or [`SHIPPED_GEOMETRY`]
    /// without one: a real board of another geometry then tracks wrongly.
    #[serde(default)]
    pub geometry: String,
    /// The sensors' offsets from their configured positions in effect (`put_sensor_offsets`),
    /// mm; null: as configured.
    #[serde(default)]
    pub sensor_offsets_mm: Option<Vec<[f64; 3]>>,
    /// The long-running operations in progress (an identification, a gaze collection).
    #[serde(default)]
    pub operations: Vec<RunningOperation>,
    /// The pose filter's settings (`GetFilter`'s document).
    #[serde(default)]
    pub filter: Value,
    /// The sensors' positions the fits use, mm, in the array frame (the configured geometry
    /// moved by `sensor_offsets_mm`).
    #[serde(default)]
    pub sensors_mm: Vec<[f64; 3]>,
    /// The configured per-axis sensor noise (1 σ), µT: the σ of the uncertainties, and the
    /// figure to compare a pose's residual `rms_nt` with (null: not known).
    #[serde(default)]
    pub noise_ut: Option<f64>,
    /// Whether the field is disturbed, and how much (null: no pose yet).
    #[serde(default)]
    pub disturbance: Option<Disturbance>,
    /// The ambient model and the gradient it takes out now (null from an older tracker).
    #[serde(default)]
    pub ambient: Option<AmbientState>,
    /// A suggestion to refine the board calibration again: the fits' median normalised residual
    /// has stayed above 1.3 σ over the last minute with no disturbance flagged (a drifting
    /// board, a bumped sensor); null otherwise.
    #[serde(default)]
    pub calibration_stale: Option<String>,
    /// The saved state: its document, and where each setting came from.
    #[serde(default)]
    pub saved_state: crate::saved::SavedStateStatus,
}

/// The field-disturbance state as of the last locked pose: the poses' `disturbed` flag and
/// normalised residual, the threshold in use, and how often the flag has risen.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Disturbance {
    /// The last pose's `disturbed` flag.
    pub disturbed: bool,
    /// The last locked pose's normalised residual √(RSS/(N − p))/σ (≈ 1: the model explains
    /// the data).
    pub residual_sigma: f64,
    /// The flag's threshold on the window's RMS normalised residual, σ (`--disturbance-sigma`,
    /// else from the χ² distribution).
    pub threshold_sigma: f64,
    /// Times the flag has risen since start.
    pub episodes: u64,
    /// A sentence for the user while disturbed, naming the likely causes.
    pub message: Option<String>,
}

impl Disturbance {
    /// The state with its message: the one wording the status, the page and the logs show.
    pub fn new(disturbed: bool, residual_sigma: f64, threshold_sigma: f64, episodes: u64) -> Self {
        let message = disturbed.then(|| {
            format!(
                "field disturbance: residual {residual_sigma:.1} σ (flag above {threshold_sigma:.2} σ) — iron or \
                 a magnetised object near the array, a field gradient, or a stale board calibration?"
            )
        });
        Self { disturbed, residual_sigma, threshold_sigma, episodes, message }
    }
}

/// A long-running tracker operation in progress: what it is, how far, and its time bound.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RunningOperation {
    /// `identify` (cancel: `DELETE /api/v1/tracker/identify`) or `gaze_reference` (cancel:
    /// `DELETE /api/v1/tracker/gaze-reference`); `POST /api/v1/tracker/reset` cancels both.
    pub kind: String,
    /// Locked samples collected so far.
    pub collected: u32,
    /// Locked samples wanted.
    pub wanted: u32,
    /// Seconds since it started.
    pub elapsed_s: f64,
    /// Seconds after its start at which it is abandoned (`timeout`) if not done.
    pub limit_s: f64,
}

/// The time bound of a collection of `wanted` locked samples, s: at least
/// `COLLECT_MIN_RATE_HZ` locked samples a second on average, plus `COLLECT_GRACE_S`.
pub fn collect_limit_s(wanted: u32) -> f64 {
    f64::from(wanted) / COLLECT_MIN_RATE_HZ + COLLECT_GRACE_S
}

/// The slowest average locked-sample rate a collection waits for, Sa/s.
pub const COLLECT_MIN_RATE_HZ: f64 = 20.0;
/// Added to a collection's time bound, s (the lock itself, a short dropout).
pub const COLLECT_GRACE_S: f64 = 10.0;

/// How far the motion so far excites the self-calibration's correction directions, by the
/// refinement's own test (`magtrack_physics::ExcitationMeter`): what the wizard shows while a
/// session is recorded.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ExcitationReport {
    /// Measuring (from `excitation_start` to `excitation_stop`).
    pub running: bool,
    /// Locked samples taken in.
    pub samples: u64,
    /// Time since the start, s.
    pub elapsed_s: f64,
    /// Free correction directions (after the gauge).
    pub free: u32,
    /// Of them, the ones the samples determine to the refinement's limit.
    pub excited: u32,
    /// The fewest excited directions a refinement accepts.
    pub needed: u32,
    /// `excited >= needed`: a refinement of these samples would not be refused as unexcited.
    pub enough: bool,
    /// By kind of correction: offsets, responses, positions, structure.
    pub kinds: Vec<ExcitationKind>,
    /// The first few directions not yet excited, named by what they move most.
    pub unexcited: Vec<String>,
}

/// The excitation of one kind of correction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct ExcitationKind {
    /// offsets, responses, positions or structure.
    pub kind: String,
    /// Free directions that move this kind most.
    pub free: u32,
    /// Of them, excited.
    pub excited: u32,
}

/// Where a self-calibration job is (JSON: the lower-case name).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum RefineJobState {
    /// No job since the acquisition started.
    #[default]
    Idle,
    /// Reading the recording or refining.
    Running,
    /// Finished; `refinement` is the document.
    Done,
    /// Ended on an error; `error` says why.
    Failed,
    /// Cancelled by `refine_cancel`.
    Cancelled,
}

/// How far a running job is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RefineProgress {
    /// "reading" (the recording), "tracking" (the starting poses) or "iteration" (the fit).
    pub stage: String,
    /// Samples tracked, or the iteration.
    pub done: u64,
    /// Samples to track (both passes), or the iteration cap.
    pub total: u64,
    /// RMS residual before the iteration, µT (iterations only).
    #[serde(default)]
    pub rms_ut: Option<f64>,
}

/// A self-calibration job (`refine_start`, `refine_status`, `refine_cancel`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct RefineJob {
    /// idle, running, done, failed or cancelled.
    pub state: RefineJobState,
    /// The recording refined.
    #[serde(default)]
    pub recording: Option<String>,
    /// The sensors were kept at their configured positions.
    #[serde(default)]
    pub fixed_positions: bool,
    /// When the job started, RFC 3339 UTC.
    #[serde(default)]
    pub started_utc: Option<String>,
    /// Time since the start (running) or the job's duration (ended), s.
    #[serde(default)]
    pub elapsed_s: f64,
    /// While running: where it is.
    #[serde(default)]
    pub progress: Option<RefineProgress>,
    /// When done: the `magtrack-calibration-refinement` v1 document.
    #[serde(default)]
    pub refinement: Option<Value>,
    /// When done: the document's file, next to the recording.
    #[serde(default)]
    pub file: Option<String>,
    /// When failed: why.
    #[serde(default)]
    pub error: Option<String>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cancellation_names_the_operation_of_its_request() {
        for (c, request) in [
            (Cancellation::CancelIdentify, TrackerRequest::CancelIdentify),
            (Cancellation::ClearGazeReference, TrackerRequest::ClearGazeReference),
            (Cancellation::ResetLock, TrackerRequest::ResetLock),
            (
                Cancellation::SetGazeReference,
                TrackerRequest::SetGazeReference { samples: 50, direction: [0.0, 0.0, -1.0] },
            ),
            (Cancellation::ApplyProfile, TrackerRequest::ApplyProfile { settings: Value::Null, check_only: false }),
        ] {
            assert_eq!(serde_json::to_value(&request).unwrap()["op"], c.operation(), "{c:?}");
            let e = c.error();
            assert_eq!((e.kind, e.cancelled), (ErrorKind::Conflict, Some(c)));
            let back: ControlError = serde_json::from_value(serde_json::to_value(&e).unwrap()).unwrap();
            assert_eq!(back, e, "the reason crosses the wire");
        }
    }

    #[test]
    fn segment_names_round_trip() {
        assert_eq!(segment_name("run.mtrec", 1), "run.mtrec");
        assert_eq!(segment_name("run.mtrec", 2), "run.seg002.mtrec");
        assert_eq!(segment_name("run", 12), "run.seg012");
        assert_eq!(segment_name("a.b.mtrec", 1000), "a.b.seg1000.mtrec");
        for (name, k) in [("run.mtrec", 2), ("run", 7), ("a.b.mtrec", 1000), ("x-1_y.rec", 999)] {
            assert_eq!(segment_of(&segment_name(name, k)), (name.to_owned(), k));
        }
        for own in ["run.mtrec", "run.seg2.mtrec", "run.seg001.mtrec", ".seg002.mtrec", "run.seg+02.mtrec"] {
            assert_eq!(segment_of(own), (own.to_owned(), 1), "{own}");
        }
        assert!(check_new_recording_name("run.mtrec").is_ok());
        let e = check_new_recording_name("run.seg002.mtrec").unwrap_err();
        assert!(e.detail.contains("segments of NAME.ext"), "{}", e.detail);
        assert!(check_new_recording_name(&"a".repeat(NEW_RECORDING_NAME_MAX)).is_ok());
        assert!(check_new_recording_name(&"a".repeat(NEW_RECORDING_NAME_MAX + 1)).is_err());
        assert!(NEW_RECORDING_NAME_PATTERN.ends_with(&format!("{{0,{}}}$", NEW_RECORDING_NAME_MAX - 1)));
        let e = check_new_recording_name(&"a".repeat(RECORDING_NAME_MAX)).unwrap_err();
        assert!(e.detail.contains("at most 121 characters"), "{}", e.detail);
    }

    #[test]
    fn recording_names_are_restricted() {
        assert!(check_recording_name("run-1_a.mtrec").is_ok());
        assert!(check_recording_name(&"a".repeat(RECORDING_NAME_MAX)).is_ok());
        let long = "a".repeat(RECORDING_NAME_MAX + 1);
        for bad in ["", "../x", "a/b", ".hidden", "a b", "é", long.as_str()] {
            let e = check_recording_name(bad).unwrap_err();
            assert_eq!(e.field.as_deref(), Some("name"), "{bad}");
            assert!(e.detail.contains("allowed 1–128 characters"), "{}", e.detail);
        }
    }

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

    #[test]
    fn a_status_of_before_the_page_fields_still_reads() {
        // A tracker of before `sensors_mm` and `noise_ut` (the gateway may outlive it).
        let t: TrackerStatus = serde_json::from_str(
            r#"{"time_monotonic_ns":1,"pid":2,"state":"tracking","mode":"auto","fitting":9,"fit_rate_hz":200.0,
                "skipped":0,"lock_losses":0,"mean_iterations":3.0,"structure_known":true,"gaze_reference":false,"poses":5}"#,
        )
        .unwrap();
        assert_eq!((t.sensors_mm.len(), t.noise_ut), (0, None));
    }

    #[test]
    fn limits_name_the_field_the_value_and_what_is_allowed() {
        let set = |rate_hz, range_ut, filter| AcquisitionRequest::SetConfig { rate_hz, range_ut, filter }.validate();
        assert_eq!(set(Some(1), Some(200), Some(16)), Ok(()));
        assert_eq!(set(None, None, None), Ok(()));
        assert_eq!(set(Some(0), None, None), Err(ControlError::invalid("rate_hz", "0 given; allowed 1–200 Sa/s")));
        assert_eq!(
            set(Some(100), Some(300), None),
            Err(ControlError::invalid("range_ut", "300 given; allowed 200 or 500 (±µT)"))
        );
        assert_eq!(set(None, None, Some(3)), Err(ControlError::invalid("filter", "3 given; allowed 1, 2, 4, 8, 16")));
        // The first bad field in wire order is the one reported.
        assert_eq!(set(Some(500), Some(300), Some(3)).unwrap_err().field.as_deref(), Some("rate_hz"));

        let identify = |samples| TrackerRequest::IdentifyStructure { samples }.validate();
        assert_eq!(identify(10), Ok(()));
        assert_eq!(identify(5), Err(ControlError::invalid("samples", "5 given; allowed 10–100000")));
        let gaze = |samples, direction| TrackerRequest::SetGazeReference { samples, direction }.validate();
        assert_eq!(gaze(1, [0.0, 0.0, 2.0]), Ok(()));
        assert_eq!(gaze(0, [0.0, 0.0, 1.0]), Err(ControlError::invalid("samples", "0 given; allowed 1–100000")));
        assert_eq!(gaze(5, [0.0; 3]).unwrap_err().field.as_deref(), Some("direction"));
        assert_eq!(gaze(5, [f64::NAN, 0.0, 1.0]).unwrap_err().field.as_deref(), Some("direction"));
    }

    #[test]
    fn refine_requests_read_and_are_checked() {
        let r: AcquisitionRequest = serde_json::from_str(r#"{"op":"refine_start","recording":"a.mtrec"}"#).unwrap();
        assert_eq!(r, AcquisitionRequest::RefineStart { recording: "a.mtrec".into(), fixed_positions: false });
        assert_eq!(r.validate(), Ok(()));
        let i: AcquisitionRequest = serde_json::from_str(r#"{"op":"refine_install"}"#).unwrap();
        assert_eq!(i, AcquisitionRequest::RefineInstall { refinement: None });
        for bad in ["../a.mtrec", "a/b", ".hidden", ""] {
            let e = AcquisitionRequest::RefineStart { recording: bad.into(), fixed_positions: true }
                .validate()
                .unwrap_err();
            assert_eq!(e.field.as_deref(), Some("recording"), "{bad}");
            assert!(e.detail.contains("no directories"), "{}", e.detail);
        }
        let t: TrackerRequest = serde_json::from_str(r#"{"op":"put_sensor_offsets"}"#).unwrap();
        assert_eq!(t, TrackerRequest::PutSensorOffsets { offsets_mm: None });
        assert_eq!(t.validate(), Ok(()));
        let put = |o: Vec<[f64; 3]>| TrackerRequest::PutSensorOffsets { offsets_mm: Some(o) }.validate();
        assert_eq!(put(vec![[0.1, -0.2, 0.0]; 8]), Ok(()));
        for bad in [[6.0, 0.0, 0.0], [3.0, 3.0, 3.0], [f64::NAN, 0.0, 0.0], [f64::INFINITY, 0.0, 0.0]] {
            let mut offsets = vec![[0.0; 3]; 8];
            offsets[5] = bad;
            let e = put(offsets).unwrap_err();
            assert_eq!(e.field.as_deref(), Some("offsets_mm"));
            assert!(e.detail.starts_with("sensor 5:") && e.detail.contains("at most 5 mm"), "{}", e.detail);
        }
        let job = serde_json::to_value(RefineJob::default()).unwrap();
        assert_eq!(job["state"], "idle");
    }

    #[test]
    fn modes_read_and_print_as_the_messages_spell_them() {
        for m in TrackMode::ALL {
            assert_eq!(m.to_string().parse::<TrackMode>(), Ok(m));
            assert_eq!(serde_json::to_value(m).unwrap(), Value::String(m.to_string()));
        }
        assert_eq!("12".parse::<TrackMode>().unwrap_err().detail, r#""12" given; allowed "15", "9" or "auto""#);
    }
}
