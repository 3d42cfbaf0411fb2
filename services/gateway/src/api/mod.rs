//! The REST routes under `/api/v1`: the route table, and what every handler shares — the JSON
//! body extractors, the documented error replies, and the relay of a checked request to a
//! service. The handlers live with their subject in the submodules.

pub mod acquisition;
pub mod calibration;
pub mod openapi;
pub mod outlets;
pub mod profiles;
pub mod recordings;
pub mod status;
pub mod tracker;

use std::collections::BTreeMap;
use std::time::Duration;

use axum::Json;
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{FromRequest, Request};
use axum::http::StatusCode;
use axum::routing::{MethodRouter, get, post};
use magtrack_wire::control::{AcquisitionRequest, Cancellation, TrackerRequest};
use magtrack_wire::outlets::OutletsRequest;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use utoipa::openapi::{ContentBuilder, Ref, RefOr, ResponseBuilder};

pub use self::openapi::ApiDoc;
use crate::AppState;
use crate::bridge::Target;
use crate::error::ApiError;

/// The routes that answer promptly (bounded by the request timeout), and those that may take
/// long: downloads stream for as long as they take, collecting requests wait for their samples.
pub fn routes() -> (Router<AppState>, Router<AppState>) {
    let short = [
        ("/api/v1/status", get(status::status)),
        ("/api/v1/acquisition/config", get(acquisition::get_config).put(acquisition::put_config)),
        ("/api/v1/acquisition/start", post(acquisition::start)),
        ("/api/v1/acquisition/stop", post(acquisition::stop)),
        ("/api/v1/calibration/start", post(calibration::calibration_start)),
        ("/api/v1/calibration/finish", post(calibration::calibration_finish)),
        ("/api/v1/calibration/cancel", post(calibration::calibration_cancel)),
        (
            "/api/v1/calibration",
            get(calibration::calibration_get).put(calibration::calibration_put).delete(calibration::calibration_delete),
        ),
        (
            "/api/v1/calibration/refine",
            post(calibration::refine_start)
                .get(calibration::refine_status)
                .delete(calibration::refine_cancel)
                .put(calibration::refine_install),
        ),
        (
            "/api/v1/calibration/excitation",
            post(calibration::excitation_start)
                .get(calibration::excitation_status)
                .delete(calibration::excitation_stop),
        ),
        ("/api/v1/recordings/start", post(recordings::recording_start)),
        ("/api/v1/recordings/stop", post(recordings::recording_stop)),
        ("/api/v1/recordings", get(recordings::recordings)),
        ("/api/v1/tracker/mode", get(tracker::get_mode).put(tracker::put_mode)),
        ("/api/v1/tracker/structure", get(tracker::get_structure).put(tracker::put_structure)),
        ("/api/v1/tracker/reset", post(tracker::reset)),
        ("/api/v1/tracker/filter", get(tracker::get_filter).put(tracker::put_filter)),
        ("/api/v1/tracker/ambient", get(tracker::get_ambient).put(tracker::put_ambient)),
        ("/api/v1/outlets", get(outlets::get_outlets)),
        ("/api/v1/outlets/lsl", axum::routing::put(outlets::put_lsl)),
        ("/api/v1/outlets/opentrack", axum::routing::put(outlets::put_opentrack)),
        ("/api/v1/outlets/zenoh", axum::routing::put(outlets::put_zenoh)),
        ("/api/v1/outlets/osc", axum::routing::put(outlets::put_osc)),
        ("/api/v1/outlets/file/start", post(outlets::file_start)),
        ("/api/v1/outlets/file/stop", post(outlets::file_stop)),
        ("/api/v1/outlets/file/files", get(outlets::files)),
        ("/api/v1/profiles", get(profiles::list)),
        (
            "/api/v1/profiles/{name}",
            get(profiles::get_profile).put(profiles::put_profile).delete(profiles::delete_profile),
        ),
        ("/api/v1/profiles/{name}/apply", post(profiles::apply_profile)),
        ("/api/v1/stream/poses", get(crate::ws::poses)),
        ("/api/v1/stream/samples", get(crate::ws::samples)),
    ];
    let long = [
        ("/api/v1/recordings/{name}", get(recordings::recording_download)),
        ("/api/v1/outlets/file/files/{name}", get(outlets::download)),
        ("/api/v1/tracker/identify", post(tracker::identify).delete(tracker::cancel_identify)),
        ("/api/v1/tracker/gaze-reference", post(tracker::set_gaze).delete(tracker::clear_gaze)),
    ];
    (router(short), router(long))
}

fn router<const N: usize>(routes: [(&str, MethodRouter<AppState>); N]) -> Router<AppState> {
    routes.into_iter().fold(Router::new(), |r, (path, method)| r.route(path, method))
}

/// What a relayed request answers: the service's reply value.
pub(crate) type ApiResult = Result<Json<Value>, ApiError>;

/// Checks `r` against the contract's limits, then asks the acquisition.
pub(crate) async fn acq(s: &AppState, r: AcquisitionRequest) -> ApiResult {
    r.validate().map_err(ApiError::from).map_err(in_routes)?;
    Ok(Json(s.bridge.call(Target::Acquisition, &r, None).await.map_err(in_routes)?))
}

/// Checks `r` against the contract's limits, then asks the tracker (within `timeout`, or the
/// default).
pub(crate) async fn trk(s: &AppState, r: TrackerRequest, timeout: Option<Duration>) -> ApiResult {
    r.validate().map_err(ApiError::from)?;
    Ok(Json(s.bridge.call(Target::Tracker, &r, timeout).await?))
}

/// Checks `r` against the contract's limits, then asks the outlets service.
pub(crate) async fn out(s: &AppState, r: OutletsRequest) -> ApiResult {
    r.validate().map_err(ApiError::from)?;
    Ok(Json(s.bridge.call(Target::Outlets, &r, None).await?))
}

/// The route that cancels as `c` did: a collecting request's error names it
/// (`ControlError::cancelled`).
pub(crate) fn cancellation_route(c: Cancellation) -> &'static str {
    match c {
        Cancellation::CancelIdentify => "DELETE /api/v1/tracker/identify",
        Cancellation::ClearGazeReference => "DELETE /api/v1/tracker/gaze-reference",
        Cancellation::ResetLock => "POST /api/v1/tracker/reset",
        Cancellation::SetGazeReference => "POST /api/v1/tracker/gaze-reference",
        Cancellation::ApplyProfile => "POST /api/v1/profiles/{name}/apply",
    }
}

/// The acquisition's operations its messages name (e.g. "send calibration_start first"), and
/// the route that does the same: a REST client is told the route. (The tracker's messages name
/// no operation; its cancellations are typed, `cancellation_route`.)
const ROUTES_OF_OPERATIONS: [(&str, &str); 12] = [
    ("set_config", "PUT /api/v1/acquisition/config"),
    ("calibration_start", "POST /api/v1/calibration/start"),
    ("calibration_finish", "POST /api/v1/calibration/finish"),
    ("calibration_load", "PUT /api/v1/calibration"),
    ("calibration_clear", "DELETE /api/v1/calibration"),
    ("recording_start", "POST /api/v1/recordings/start"),
    ("recording_stop", "POST /api/v1/recordings/stop"),
    ("refine_start", "POST /api/v1/calibration/refine"),
    ("refine_status", "GET /api/v1/calibration/refine"),
    ("refine_cancel", "DELETE /api/v1/calibration/refine"),
    ("refine_install", "PUT /api/v1/calibration/refine"),
    ("calibration_cancel", "POST /api/v1/calibration/cancel"),
];

/// `e` with every operation its detail names (as a whole word) replaced by its route.
fn in_routes(mut e: ApiError) -> ApiError {
    let word = |c: char| c.is_ascii_alphanumeric() || c == '_';
    for (operation, route) in ROUTES_OF_OPERATIONS {
        let mut out = String::with_capacity(e.detail.len());
        let mut rest = e.detail.as_str();
        while let Some(i) = rest.find(operation) {
            let (before, after) = (&rest[..i], &rest[i + operation.len()..]);
            let whole = !before.ends_with(word) && !after.starts_with(word);
            out.push_str(before);
            out.push_str(if whole { route } else { operation });
            rest = after;
        }
        out.push_str(rest);
        e.detail = out;
    }
    e
}

/// The rule of every PUT of settings (API.md): the body's keys replace theirs in `current`, the
/// settings in effect; every key the body leaves out keeps its current value. The result is read
/// as `T` (an unknown key is a 400 naming it). A page or client that shows only some keys thus
/// cannot erase the others (a Zenoh `listen` from the configuration file).
pub(crate) fn merged<T: Serialize + DeserializeOwned>(current: &T, body: Map<String, Value>) -> Result<T, ApiError> {
    let mut value = serde_json::to_value(current).map_err(|e| ApiError::internal(e.to_string()))?;
    let Value::Object(fields) = &mut value else {
        return Err(ApiError::internal("the settings in effect are not a JSON object"));
    };
    fields.extend(body);
    serde_json::from_value(value).map_err(|e| ApiError::bad_request(format!("body: {e}")))
}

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
pub(crate) fn optional_body<T: DeserializeOwned + Default>(body: Result<Bytes, BytesRejection>) -> Result<T, ApiError> {
    let body = body.map_err(|e| {
        if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ApiError::body_too_large()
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

/// An integer, also written as a float with no fraction (9787.0), as JSON Schema allows.
fn as_integer(v: &Value) -> Option<u32> {
    v.as_u64()
        .or_else(|| v.as_f64().filter(|f| f.fract() == 0.0 && *f >= 0.0 && *f <= u32::MAX as f64).map(|f| f as u64))
        .and_then(|n| u32::try_from(n).ok())
}

/// An integer field; `expected` completes "…given; " in the error.
fn integer_field<'de, D: serde::Deserializer<'de>>(d: D, field: &str, expected: &str) -> Result<u32, D::Error> {
    let v = Value::deserialize(d)?;
    as_integer(&v).ok_or_else(|| serde::de::Error::custom(format!("{field}: {v} given; {expected}")))
}

/// An optional integer field (absent or null: `None`).
fn optional_integer_field<'de, D: serde::Deserializer<'de>>(
    d: D,
    field: &str,
    expected: &str,
) -> Result<Option<u32>, D::Error> {
    match Option::<Value>::deserialize(d)? {
        None | Some(Value::Null) => Ok(None),
        Some(v) => {
            as_integer(&v).map(Some).ok_or_else(|| serde::de::Error::custom(format!("{field}: {v} given; {expected}")))
        }
    }
}

/// A document whose header is `{"format": format, "version": 1, …}`.
pub(crate) fn document(v: Value, format: &str) -> Result<Value, ApiError> {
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

/// The error replies every route may give (documented once).
#[derive(Debug)]
pub struct Errors;

impl utoipa::IntoResponses for Errors {
    fn responses() -> BTreeMap<String, RefOr<utoipa::openapi::response::Response>> {
        let too_large = format!(
            "Body over {} bytes, or a request whose compact JSON exceeds the {}-byte control message that carries it to the service",
            crate::BODY_LIMIT_BYTES,
            magtrack_wire::payload::JSON_CAPACITY
        );
        [
            ("400", "Bad input: `detail` names the field and what is allowed"),
            ("401", "State-changing request without the right bearer token"),
            ("404", "Not found"),
            ("405", "Method not allowed"),
            ("409", "Not possible in the current state"),
            ("413", too_large.as_str()),
            ("415", "Body not application/json"),
            ("421", "The Host header names another host (DNS rebinding); `detail` lists the allowed ones"),
            ("500", "A service failed"),
            ("503", "A magtrack service is not running, the device is not connected, or the gateway is overloaded"),
            ("504", "The service did not reply in time"),
            ("507", "The recordings folder is full or has less free space than a recording needs"),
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
