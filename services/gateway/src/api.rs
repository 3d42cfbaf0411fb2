//! The REST routes under `/api/v1` and the OpenAPI document generated from them.

use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::Json;
use axum::body::{Body, Bytes};
use axum::extract::rejection::BytesRejection;
use axum::extract::{FromRequest, Path, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::control::{AcquisitionRequest, TrackMode, TrackerRequest};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};
use utoipa::{Modify, OpenApi, ToSchema};

use crate::AppState;
use crate::bridge::Target;
use crate::error::{ApiError, ErrorBody};

/// `axum::Json` whose rejections are `ApiError`s (400, 413, 415 with `{error, detail}`).
#[derive(Debug)]
pub struct ApiJson<T>(pub T);

impl<S: Send + Sync, T: DeserializeOwned> FromRequest<S> for ApiJson<T> {
    type Rejection = ApiError;
    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        let Json(value) = Json::<Value>::from_request(req, state).await.map_err(ApiError::from)?;
        if !value.is_object() {
            return Err(ApiError::bad_request(format!("body: expected a JSON object, got {}", kind(&value))));
        }
        serde_json::from_value(value).map(ApiJson).map_err(|e| ApiError::bad_request(format!("body: {e}")))
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// A JSON body that may be absent (empty body = `T::default()`).
fn optional_body<T: DeserializeOwned + Default>(body: Result<Bytes, BytesRejection>) -> Result<T, ApiError> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::new(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large", "body: at most 1 MiB allowed")
        } else {
            ApiError::bad_request(format!("body: {}", e.body_text()))
        }
    })?;
    if body.iter().all(|b| b.is_ascii_whitespace()) {
        return Ok(T::default());
    }
    let value: Value = serde_json::from_slice(&body).map_err(|e| ApiError::bad_request(format!("body: {e}")))?;
    match value {
        Value::Null => Ok(T::default()),
        Value::Object(_) => serde_json::from_value(value).map_err(|e| ApiError::bad_request(format!("body: {e}"))),
        other => Err(ApiError::bad_request(format!("body: expected a JSON object or nothing, got {}", kind(&other)))),
    }
}

/// The error replies every route may give (documented once).
#[derive(Debug)]
pub struct Errors;

impl utoipa::IntoResponses for Errors {
    fn responses() -> BTreeMap<String, RefOr<utoipa::openapi::response::Response>> {
        [
            ("400", "Bad input: `detail` names the field and what is allowed"),
            ("401", "State-changing request without the right bearer token"),
            ("404", "Not found"),
            ("405", "Method not allowed"),
            ("409", "Not possible in the current state"),
            ("413", "Body over 1 MiB"),
            ("415", "Body not application/json"),
            ("500", "A service failed"),
            ("503", "A magtrack service is not running, the device is not connected, or the gateway is overloaded"),
            ("504", "The service did not reply in time"),
        ]
        .into_iter()
        .map(|(code, text)| {
            let response = ResponseBuilder::new()
                .description(text)
                .content(
                    "application/json",
                    ContentBuilder::new().schema(Some(Ref::from_schema_name("ErrorBody"))).build(),
                )
                .build();
            (code.to_owned(), RefOr::T(response))
        })
        .collect()
    }
}

// ---- Documents ----

/// Acquisition settings.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct AcquisitionConfigDoc {
    /// Sa/s.
    pub rate_hz: u32,
    /// ±µT.
    pub range_ut: u32,
    /// On-board averaging.
    pub filter: u32,
    /// Streaming on.
    pub streaming: bool,
}

/// A change of any of rate, range, filter (absent fields are kept).
#[derive(Debug, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ConfigPatch {
    /// Sa/s, 1–200.
    #[schema(minimum = 1, maximum = 200)]
    #[serde(default, deserialize_with = "rate_hz")]
    pub rate_hz: Option<u32>,
    /// ±µT: 200 or 500.
    #[schema(inline)]
    #[serde(default)]
    pub range_ut: Option<RangeUt>,
    /// On-board averaging: 1, 2, 4, 8 or 16.
    #[schema(inline)]
    #[serde(default)]
    pub filter: Option<Filter>,
}

/// An integer, also written as a float with no fraction (9787.0), as JSON Schema allows.
fn as_integer(v: &Value) -> Option<u32> {
    v.as_u64()
        .or_else(|| v.as_f64().filter(|f| f.fract() == 0.0 && *f >= 0.0 && *f <= u32::MAX as f64).map(|f| f as u64))
        .and_then(|n| u32::try_from(n).ok())
}

fn integer_named<'de, D: serde::Deserializer<'de>>(d: D, field: &str) -> Result<u32, D::Error> {
    let v = Value::deserialize(d)?;
    as_integer(&v).ok_or_else(|| serde::de::Error::custom(format!("{field}: {v} given; expected an integer")))
}

fn samples<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    integer_named(d, "samples")
}

fn rate_hz<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    match Option::<Value>::deserialize(d)? {
        None | Some(Value::Null) => Ok(None),
        Some(v) => as_integer(&v)
            .map(Some)
            .ok_or_else(|| serde::de::Error::custom(format!("rate_hz: {v} given; allowed an integer 1–200 Sa/s"))),
    }
}

macro_rules! allowed_u32 {
    ($name:ident, $field:literal, [$($v:literal),*], $what:literal) => {
        /// An allowed value.
        #[derive(Debug, Clone, Copy, Serialize)]
        pub struct $name(pub u32);
        impl utoipa::PartialSchema for $name {
            fn schema() -> RefOr<utoipa::openapi::schema::Schema> {
                utoipa::openapi::ObjectBuilder::new()
                    .schema_type(utoipa::openapi::schema::Type::Integer)
                    .enum_values(Some([$($v),*]))
                    .build()
                    .into()
            }
        }
        impl ToSchema for $name {}
        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                let v = integer_named(d, $field)?;
                if [$($v),*].contains(&v) {
                    Ok($name(v))
                } else {
                    Err(serde::de::Error::custom(format!(concat!($field, ": {} given; allowed ", $what), v)))
                }
            }
        }
    };
}
allowed_u32!(RangeUt, "range_ut", [200, 500], "200 or 500 (±µT)");
allowed_u32!(Filter, "filter", [1, 2, 4, 8, 16], "1, 2, 4, 8 or 16");

/// Start a recording.
#[derive(Debug, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RecordingStart {
    /// File name in the recordings folder: 1–128 of A–Z a–z 0–9 . _ -, not starting with a dot.
    /// Default: rec-<UTC time>.mtrec.
    #[schema(pattern = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$")]
    pub name: Option<String>,
}

/// The `format` of a calibration document.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub enum CalibrationFormat {
    /// The only one.
    #[serde(rename = "magtrack-calibration")]
    MagtrackCalibration,
}

/// A calibration document (documented here by its header; the acquisition checks the rest).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct CalibrationDoc {
    /// "magtrack-calibration".
    pub format: CalibrationFormat,
    /// 1.
    #[schema(minimum = 1, maximum = 1)]
    pub version: u32,
}

/// The `format` of a structure document.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub enum StructureFormat {
    /// The only one.
    #[serde(rename = "magtrack-structure")]
    MagtrackStructure,
}

/// A structure document ⟨R⟩ (documented here by its header; the tracker checks the rest:
/// r11_mam2, r12_mm, r22_mm, r13_mam2, r23_mam2, r33_mam2).
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct StructureDoc {
    /// "magtrack-structure".
    pub format: StructureFormat,
    /// 1.
    #[schema(minimum = 1, maximum = 1)]
    pub version: u32,
}

/// One recording file.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct RecordingFile {
    /// File name.
    pub name: String,
    /// Size, bytes.
    pub bytes: u64,
}

/// The recordings folder.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct RecordingList {
    /// The folder the gateway serves.
    pub folder: String,
    /// Its files, by name.
    pub recordings: Vec<RecordingFile>,
    /// The acquisition's recording state (null if it is not running).
    pub state: Option<Value>,
}

/// The tracker's fit mode.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, ToSchema)]
pub enum ModeName {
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

fn direction<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    let v = Value::deserialize(d)?;
    serde_json::from_value(v.clone()).map_err(|_| {
        serde::de::Error::custom(format!("direction: {v} given; allowed three finite numbers, not all zero"))
    })
}

fn mode_name<'de, D: serde::Deserializer<'de>>(d: D) -> Result<ModeName, D::Error> {
    let v = Value::deserialize(d)?;
    serde_json::from_value(v.clone())
        .map_err(|_| serde::de::Error::custom(format!("mode: {v} given; allowed \"15\", \"9\" or \"auto\"")))
}

/// `{"mode": "15" | "9" | "auto"}`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModeDoc {
    /// The mode.
    #[serde(deserialize_with = "mode_name")]
    pub mode: ModeName,
}

/// Identify the structure ⟨R⟩ from the next locked samples.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IdentifyBody {
    /// Samples, 10–100000.
    #[schema(minimum = 10, maximum = 100000)]
    #[serde(deserialize_with = "samples")]
    pub samples: u32,
}

/// Set the gaze reference from a fixation.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GazeBody {
    /// Samples, 1–100000.
    #[schema(minimum = 1, maximum = 100000)]
    #[serde(deserialize_with = "samples")]
    pub samples: u32,
    /// The fixated direction, array frame (any non-zero length; normalised by the tracker).
    #[schema(min_items = 3, max_items = 3)]
    #[serde(deserialize_with = "direction")]
    pub direction: [f64; 3],
}

/// One service's liveness and last status document.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ServiceState {
    /// Its status is younger than 3 s.
    pub alive: bool,
    /// Age of the last status, s (null if none was seen).
    pub age_s: Option<f64>,
    /// The last status document as the service published it (AcquisitionStatus or
    /// TrackerStatus of magtrack-wire), or null.
    pub status: Option<Value>,
}

/// The gateway's own counters.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct GatewayCounters {
    /// Package version.
    pub version: String,
    /// Since start, s.
    pub uptime_s: f64,
    /// HTTP requests served.
    pub requests: u64,
    /// WebSocket clients connected now.
    pub ws_clients: u64,
    /// WebSocket messages sent.
    pub ws_sent: u64,
    /// Messages dropped from full client queues.
    pub ws_dropped: u64,
    /// Clients closed for being stuck (1008).
    pub ws_closed_stuck: u64,
    /// Poses received from magtrack/poses.
    pub poses_received: u64,
    /// Samples received from magtrack/samples.
    pub samples_received: u64,
}

/// Every service.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct StatusDoc {
    /// The gateway.
    pub gateway: GatewayCounters,
    /// magtrack-acquisition.
    pub acquisition: ServiceState,
    /// magtrack-tracker.
    pub tracker: ServiceState,
}

// ---- Routes ----

type ApiResult = Result<Json<Value>, ApiError>;

fn service_state(doc: Option<Value>) -> ServiceState {
    let age_s = doc
        .as_ref()
        .and_then(|d| d.get("time_monotonic_ns")?.as_u64())
        .map(|t| monotonic_ns().saturating_sub(t) as f64 * 1e-9);
    ServiceState { alive: age_s.is_some_and(|a| a < crate::bridge::ALIVE.as_secs_f64()), age_s, status: doc }
}

/// Every service's status and the gateway's counters.
#[utoipa::path(get, path = "/api/v1/status", tag = "status", responses((status = 200, body = StatusDoc), Errors))]
pub async fn status(State(s): State<AppState>) -> Json<StatusDoc> {
    let c = &s.counters;
    Json(StatusDoc {
        gateway: GatewayCounters {
            version: env!("CARGO_PKG_VERSION").to_owned(),
            uptime_s: c.started.elapsed().as_secs_f64(),
            requests: c.requests.load(Ordering::Relaxed),
            ws_clients: c.ws_clients.load(Ordering::Relaxed),
            ws_sent: c.ws_sent.load(Ordering::Relaxed),
            ws_dropped: s.bridge.poses.dropped.load(Ordering::Relaxed)
                + s.bridge.samples.dropped.load(Ordering::Relaxed),
            ws_closed_stuck: c.ws_closed_stuck.load(Ordering::Relaxed),
            poses_received: s.bridge.poses.received.load(Ordering::Relaxed),
            samples_received: s.bridge.samples.received.load(Ordering::Relaxed),
        },
        acquisition: service_state(s.bridge.acquisition_status.borrow().clone()),
        tracker: service_state(s.bridge.tracker_status.borrow().clone()),
    })
}

async fn acq(s: &AppState, r: AcquisitionRequest) -> ApiResult {
    Ok(Json(s.bridge.call(Target::Acquisition, &r, None).await?))
}
async fn trk(s: &AppState, r: TrackerRequest, timeout: Option<Duration>) -> ApiResult {
    Ok(Json(s.bridge.call(Target::Tracker, &r, timeout).await?))
}

/// The acquisition settings.
#[utoipa::path(get, path = "/api/v1/acquisition/config", tag = "acquisition",
    responses((status = 200, body = AcquisitionConfigDoc), Errors))]
pub async fn get_config(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::GetConfig).await
}

/// Change rate, range or filter (absent fields are kept); replies with the settings in effect.
#[utoipa::path(put, path = "/api/v1/acquisition/config", tag = "acquisition", request_body = ConfigPatch,
    security(("bearer" = [])), responses((status = 200, body = AcquisitionConfigDoc), Errors))]
pub async fn put_config(State(s): State<AppState>, ApiJson(p): ApiJson<ConfigPatch>) -> ApiResult {
    if let Some(r) = p.rate_hz
        && !(1..=200).contains(&r)
    {
        return Err(ApiError::invalid("rate_hz", format!("{r} given; allowed 1–200 Sa/s")));
    }
    acq(
        &s,
        AcquisitionRequest::SetConfig {
            rate_hz: p.rate_hz,
            range_ut: p.range_ut.map(|v| v.0),
            filter: p.filter.map(|v| v.0),
        },
    )
    .await
}

/// Start streaming.
#[utoipa::path(post, path = "/api/v1/acquisition/start", tag = "acquisition", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The acquisition's reply"), Errors))]
pub async fn start(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::Start).await
}

/// Stop streaming.
#[utoipa::path(post, path = "/api/v1/acquisition/stop", tag = "acquisition", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The acquisition's reply"), Errors))]
pub async fn stop(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::Stop).await
}

/// Start a calibration session (turn the array in a uniform field, no magnet near).
#[utoipa::path(post, path = "/api/v1/calibration/start", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "`{\"calibrating\": true}`"), Errors))]
pub async fn calibration_start(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::CalibrationStart).await
}

/// Finish the session: fit, apply, reply with the calibration document (409: too few samples,
/// the session goes on).
#[utoipa::path(post, path = "/api/v1/calibration/finish", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The calibration document"), Errors))]
pub async fn calibration_finish(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::CalibrationFinish).await
}

/// The calibration in effect (null: the nominal conversion).
#[utoipa::path(get, path = "/api/v1/calibration", tag = "calibration",
    responses((status = 200, body = Value, description = "The calibration document or null"), Errors))]
pub async fn calibration_get(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::CalibrationGet).await
}

/// A document whose header is `{"format": format, "version": 1, …}`.
fn document(v: Value, format: &str) -> Result<Value, ApiError> {
    if v.get("format").and_then(Value::as_str) != Some(format) {
        return Err(ApiError::invalid(
            "format",
            format!("{} given; expected \"{format}\"", v.get("format").unwrap_or(&Value::Null)),
        ));
    }
    if v.get("version").and_then(Value::as_f64) != Some(1.0) {
        return Err(ApiError::invalid(
            "version",
            format!("{} given; expected 1", v.get("version").unwrap_or(&Value::Null)),
        ));
    }
    Ok(v)
}

/// Apply a calibration document (magtrack-calibration v1).
#[utoipa::path(put, path = "/api/v1/calibration", tag = "calibration", security(("bearer" = [])),
    request_body(content = CalibrationDoc, description = "A magtrack-calibration version 1 document"),
    responses((status = 200, body = Value, description = "The document in effect"), Errors))]
pub async fn calibration_put(State(s): State<AppState>, ApiJson(doc): ApiJson<Value>) -> ApiResult {
    let calibration = document(doc, "magtrack-calibration")?;
    acq(&s, AcquisitionRequest::CalibrationLoad { calibration }).await
}

/// Back to the nominal conversion.
#[utoipa::path(delete, path = "/api/v1/calibration", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "null"), Errors))]
pub async fn calibration_delete(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::CalibrationClear).await
}

/// A recording file name: 1–128 of A–Z a–z 0–9 . _ -, not starting with a dot.
pub fn valid_name(name: &str) -> bool {
    (1..=128).contains(&name.len())
        && !name.starts_with('.')
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b))
}

/// Start recording (body optional).
#[utoipa::path(post, path = "/api/v1/recordings/start", tag = "recordings", security(("bearer" = [])),
    request_body(content = Option<RecordingStart>, description = "Optional"),
    responses((status = 200, body = Value, description = "The recording state"), Errors))]
pub async fn recording_start(State(s): State<AppState>, body: Result<Bytes, BytesRejection>) -> ApiResult {
    let body: RecordingStart = optional_body(body)?;
    if let Some(name) = &body.name
        && !valid_name(name)
    {
        return Err(ApiError::invalid(
            "name",
            format!("{name:?}: allowed 1–128 characters of A–Z a–z 0–9 . _ - (not starting with a dot)"),
        ));
    }
    acq(&s, AcquisitionRequest::RecordingStart { name: body.name }).await
}

/// Stop recording; replies with the finished recording's summary.
#[utoipa::path(post, path = "/api/v1/recordings/stop", tag = "recordings", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "`{file, frames, bytes, duration_s}`"), Errors))]
pub async fn recording_stop(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::RecordingStop).await
}

/// The recordings folder's files (read by the gateway) and the recording state.
#[utoipa::path(get, path = "/api/v1/recordings", tag = "recordings", responses((status = 200, body = RecordingList), Errors))]
pub async fn recordings(State(s): State<AppState>) -> Result<Json<RecordingList>, ApiError> {
    let dir = s.config.recordings.clone();
    let mut list = Vec::new();
    if let Ok(mut entries) = tokio::fs::read_dir(&dir).await {
        while let Ok(Some(e)) = entries.next_entry().await {
            if let (Ok(meta), Some(name)) = (e.metadata().await, e.file_name().to_str())
                && meta.is_file()
                && valid_name(name)
            {
                list.push(RecordingFile { name: name.to_owned(), bytes: meta.len() });
            }
        }
    }
    list.sort_by(|a, b| a.name.cmp(&b.name));
    let state = s.bridge.alive(Target::Acquisition).and_then(|d| d.get("recording").cloned());
    Ok(Json(RecordingList { folder: dir.display().to_string(), recordings: list, state }))
}

/// Download a recording.
#[utoipa::path(get, path = "/api/v1/recordings/{name}", tag = "recordings",
    params(("name" = String, Path, pattern = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$", description = "File name")),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>, description = "The file"), Errors))]
pub async fn recording_download(
    State(s): State<AppState>,
    name: Result<Path<String>, axum::extract::rejection::PathRejection>,
) -> Result<Response, ApiError> {
    let Path(name) = name.map_err(|e| ApiError::bad_request(format!("name: {}", e.body_text())))?;
    if !valid_name(&name) {
        return Err(ApiError::invalid(
            "name",
            format!("{name:?}: allowed 1–128 characters of A–Z a–z 0–9 . _ - (not starting with a dot)"),
        ));
    }
    let path = s.config.recordings.join(&name);
    let file = match tokio::fs::File::open(&path).await {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ApiError::not_found(format!("name: no recording {name:?}")));
        }
        Err(e) => return Err(ApiError::internal(format!("{name}: {e}"))),
    };
    let meta = file.metadata().await.map_err(|e| ApiError::internal(format!("{name}: {e}")))?;
    if !meta.is_file() {
        return Err(ApiError::not_found(format!("name: no recording {name:?}")));
    }
    let stream = futures_util::stream::unfold(file, |mut file| async move {
        use tokio::io::AsyncReadExt;
        let mut buf = vec![0u8; 64 * 1024];
        match file.read(&mut buf).await {
            Ok(0) => None,
            Ok(n) => {
                buf.truncate(n);
                Some((Ok::<_, std::io::Error>(Bytes::from(buf)), file))
            }
            Err(e) => Some((Err(e), file)),
        }
    });
    let mut headers = HeaderMap::new();
    headers.insert(header::CONTENT_TYPE, header::HeaderValue::from_static("application/octet-stream"));
    headers.insert(header::CONTENT_LENGTH, meta.len().into());
    if let Ok(v) = format!("attachment; filename=\"{name}\"").parse() {
        headers.insert(header::CONTENT_DISPOSITION, v);
    }
    Ok((headers, Body::from_stream(stream)).into_response())
}

/// The tracker's mode.
#[utoipa::path(get, path = "/api/v1/tracker/mode", tag = "tracker", responses((status = 200, body = ModeDoc), Errors))]
pub async fn get_mode(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::GetMode, None).await
}

/// Set the tracker's mode.
#[utoipa::path(put, path = "/api/v1/tracker/mode", tag = "tracker", request_body = ModeDoc, security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The tracker's reply"), Errors))]
pub async fn put_mode(State(s): State<AppState>, ApiJson(m): ApiJson<ModeDoc>) -> ApiResult {
    let mode = match m.mode {
        ModeName::Full => TrackMode::Full,
        ModeName::Rigid => TrackMode::Rigid,
        ModeName::Auto => TrackMode::Auto,
    };
    trk(&s, TrackerRequest::SetMode { mode }, None).await
}

/// Deadline of a request that collects `samples` samples: samples / rate + 2 s, at most 120 s.
fn collecting_deadline(s: &AppState, samples: u32) -> Duration {
    let rate = s
        .bridge
        .alive(Target::Acquisition)
        .and_then(|d| d.get("config")?.get("rate_hz")?.as_f64())
        .filter(|r| *r >= 1.0)
        .unwrap_or(1.0);
    Duration::from_secs_f64((samples as f64 / rate + 2.0).min(120.0))
}

/// Identify the structure ⟨R⟩ from the next `samples` locked samples (waits for them).
#[utoipa::path(post, path = "/api/v1/tracker/identify", tag = "tracker", request_body = IdentifyBody, security(("bearer" = [])),
    responses((status = 200, body = Value, description = "⟨R⟩, α β γ and the table"), Errors))]
pub async fn identify(State(s): State<AppState>, ApiJson(b): ApiJson<IdentifyBody>) -> ApiResult {
    if !(10..=100_000).contains(&b.samples) {
        return Err(ApiError::invalid("samples", format!("{} given; allowed 10–100000", b.samples)));
    }
    let deadline = collecting_deadline(&s, b.samples);
    trk(&s, TrackerRequest::IdentifyStructure { samples: b.samples }, Some(deadline)).await
}

/// The structure document in use (or null).
#[utoipa::path(get, path = "/api/v1/tracker/structure", tag = "tracker",
    responses((status = 200, body = Value, description = "A magtrack-structure v1 document or null"), Errors))]
pub async fn get_structure(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::GetStructure, None).await
}

/// Use a structure document.
#[utoipa::path(put, path = "/api/v1/tracker/structure", tag = "tracker", security(("bearer" = [])),
    request_body(content = StructureDoc, description = "A magtrack-structure version 1 document"),
    responses((status = 200, body = Value, description = "The tracker's reply"), Errors))]
pub async fn put_structure(State(s): State<AppState>, ApiJson(doc): ApiJson<Value>) -> ApiResult {
    let structure = document(doc, "magtrack-structure")?;
    trk(&s, TrackerRequest::PutStructure { structure }, None).await
}

/// Set the gaze reference from the next `samples` locked samples of a fixation on `direction`.
#[utoipa::path(post, path = "/api/v1/tracker/gaze-reference", tag = "tracker", request_body = GazeBody, security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The tracker's reply"), Errors))]
pub async fn set_gaze(State(s): State<AppState>, ApiJson(b): ApiJson<GazeBody>) -> ApiResult {
    if !(1..=100_000).contains(&b.samples) {
        return Err(ApiError::invalid("samples", format!("{} given; allowed 1–100000", b.samples)));
    }
    let norm = b.direction.iter().map(|x| x * x).sum::<f64>().sqrt();
    if !norm.is_finite() || norm < 1e-9 {
        return Err(ApiError::invalid("direction", "allowed three finite numbers, not all zero"));
    }
    let deadline = collecting_deadline(&s, b.samples);
    trk(&s, TrackerRequest::SetGazeReference { samples: b.samples, direction: b.direction }, Some(deadline)).await
}

/// Clear the gaze reference.
#[utoipa::path(delete, path = "/api/v1/tracker/gaze-reference", tag = "tracker", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The tracker's reply"), Errors))]
pub async fn clear_gaze(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::ClearGazeReference, None).await
}

/// Drop the lock; the next sample is locked afresh.
#[utoipa::path(post, path = "/api/v1/tracker/reset", tag = "tracker", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The tracker's reply"), Errors))]
pub async fn reset(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::ResetLock, None).await
}

struct SecurityAddon;

impl Modify for SecurityAddon {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The OpenAPI document.
#[derive(OpenApi)]
#[openapi(
    info(title = "magtrack gateway", description = "magtrack's services over HTTP and WebSocket. Units are in the field names. State-changing routes need `Authorization: Bearer <token>`."),
    paths(status, get_config, put_config, start, stop, calibration_start, calibration_finish, calibration_get,
          calibration_put, calibration_delete, recording_start, recording_stop, recordings, recording_download,
          get_mode, put_mode, identify, get_structure, put_structure, set_gaze, clear_gaze, reset,
          crate::ws::poses, crate::ws::samples),
    components(schemas(ErrorBody)),
    modifiers(&SecurityAddon),
)]
#[derive(Debug)]
pub struct ApiDoc;
