//! `/api/v1/tracker/…`: the tracker's mode, structure ⟨R⟩, gaze reference and lock, relayed
//! to `magtrack/tracker/control`.

use std::time::Duration;

use axum::Json;
use axum::extract::State;
use magtrack_wire::control::{
    AmbientChoice, AmbientState, ControlError, GAZE_SAMPLES, IDENTIFY_SAMPLES, ModeState, TrackMode, TrackerRequest,
};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use utoipa::ToSchema;
use utoipa::openapi::Schema;

use super::openapi::integer_within;
use super::{ApiJson, ApiResult, Errors, document, integer_field, merged, trk};
use crate::AppState;
use crate::error::ApiError;
use magtrack_physics::Structure;
use magtrack_physics::filter::FilterSettings;
use magtrack_physics::structure::StructureFile;

/// `{"mode": "15" | "9" | "auto"}`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ModeDoc {
    /// The mode.
    #[serde(deserialize_with = "mode")]
    #[schema(schema_with = super::openapi::mode_spelling)]
    pub mode: TrackMode,
}

/// `{"model": "uniform" | "gradient" | "auto"}`.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct AmbientDoc {
    /// The ambient model of the fits.
    #[serde(deserialize_with = "ambient_model")]
    pub model: AmbientChoice,
}

fn ambient_model<'de, D: serde::Deserializer<'de>>(d: D) -> Result<AmbientChoice, D::Error> {
    let v = Value::deserialize(d)?;
    serde_json::from_value(v.clone())
        .map_err(|_| serde::de::Error::custom(format!("model: {v} given; allowed \"uniform\", \"gradient\", \"auto\"")))
}

/// Identify the structure ⟨R⟩ from the next locked samples.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct IdentifyBody {
    /// Samples.
    #[schema(schema_with = identify_samples_schema)]
    #[serde(deserialize_with = "samples")]
    pub samples: u32,
}

/// Set the gaze reference from a fixation.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct GazeBody {
    /// Samples.
    #[schema(schema_with = gaze_samples_schema)]
    #[serde(deserialize_with = "samples")]
    pub samples: u32,
    /// The fixated direction, array frame (any non-zero length; normalised by the tracker).
    #[schema(min_items = 3, max_items = 3)]
    #[serde(deserialize_with = "direction")]
    pub direction: [f64; 3],
}

fn identify_samples_schema() -> Schema {
    integer_within(&IDENTIFY_SAMPLES, false, "Samples")
}
fn gaze_samples_schema() -> Schema {
    integer_within(&GAZE_SAMPLES, false, "Samples")
}

fn samples<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    integer_field(d, "samples", "expected an integer")
}

fn direction<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    let v = Value::deserialize(d)?;
    serde_json::from_value(v.clone()).map_err(|_| {
        serde::de::Error::custom(format!("direction: {v} given; allowed three finite numbers, not all zero"))
    })
}

fn mode<'de, D: serde::Deserializer<'de>>(d: D) -> Result<TrackMode, D::Error> {
    let v = Value::deserialize(d)?;
    serde_json::from_value(v.clone())
        .map_err(|_| serde::de::Error::custom(format!("mode: {}", ControlError::mode(v).detail)))
}

/// Deadline of a request that collects `samples` samples: samples / rate + 2 s, at most 120 s.
fn collecting_deadline(s: &AppState, samples: u32) -> Duration {
    let rate = s.bridge.acquisition().map(|a| f64::from(a.config.rate_hz)).filter(|r| *r >= 1.0).unwrap_or(1.0);
    Duration::from_secs_f64((samples as f64 / rate + 2.0).min(120.0))
}

/// The tracker's mode.
#[utoipa::path(get, path = "/api/v1/tracker/mode", tag = "tracker", responses((status = 200, body = ModeState), Errors))]
pub async fn get_mode(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::GetMode, None).await
}

/// The ambient model of the fits and the gradient it takes out of the samples now.
#[utoipa::path(get, path = "/api/v1/tracker/ambient", tag = "tracker", responses((status = 200, body = AmbientState), Errors))]
pub async fn get_ambient(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::GetAmbient, None).await
}

/// Choose the ambient model: `uniform` (the paper's), `gradient` (plus a first-order gradient
/// estimated over the stream) or `auto` (the gradient taken out only while it is significant;
/// the default). A new gradient estimate starts from zero.
#[utoipa::path(put, path = "/api/v1/tracker/ambient", tag = "tracker", request_body = AmbientDoc, security(("bearer" = [])),
    responses((status = 200, body = AmbientState, description = "The model in effect"), Errors))]
pub async fn put_ambient(State(s): State<AppState>, ApiJson(a): ApiJson<AmbientDoc>) -> ApiResult {
    trk(&s, TrackerRequest::SetAmbient { model: a.model }, None).await
}

/// Set the tracker's mode.
#[utoipa::path(put, path = "/api/v1/tracker/mode", tag = "tracker", request_body = ModeDoc, security(("bearer" = [])),
    responses((status = 200, body = ModeState, description = "The mode and the fit it runs now"), Errors))]
pub async fn put_mode(State(s): State<AppState>, ApiJson(m): ApiJson<ModeDoc>) -> ApiResult {
    trk(&s, TrackerRequest::SetMode { mode: m.mode }, None).await
}

/// Identify the structure ⟨R⟩ from the next `samples` locked samples (waits for them).
#[utoipa::path(post, path = "/api/v1/tracker/identify", tag = "tracker", request_body = IdentifyBody, security(("bearer" = [])),
    responses((status = 200, body = Value, description = "⟨R⟩, α β γ and the table"), Errors))]
pub async fn identify(State(s): State<AppState>, ApiJson(b): ApiJson<IdentifyBody>) -> ApiResult {
    let deadline = collecting_deadline(&s, b.samples);
    trk(&s, TrackerRequest::IdentifyStructure { samples: b.samples }, Some(deadline)).await
}

/// Cancel a running identification (its own request is answered 409, "cancelled"); the
/// reply lists what was cancelled (`{"cancelled": ["identify"]}`, or `[]`).
#[utoipa::path(delete, path = "/api/v1/tracker/identify", tag = "tracker", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "What was cancelled"), Errors))]
pub async fn cancel_identify(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::CancelIdentify, None).await
}

/// The structure document in use (or null).
#[utoipa::path(get, path = "/api/v1/tracker/structure", tag = "tracker",
    responses((status = 200, body = Value, description = "A magtrack-structure document (version 1, or 2 with the magnets' axes) or null"), Errors))]
pub async fn get_structure(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::GetStructure, None).await
}

/// Use a structure document. Its values must make a structure the fits can use (400 naming the
/// field and the allowed range otherwise): finite; |m1| = r11_mam2 and |m2| 0.01–1000 mA·m²;
/// |D| 0.5–200 mm; not coplanar (r22_mm / |D| and |r33_mam2| / |m2| at least 0.001; r33_mam2
/// negative for a left-handed triplet); version 2 adds each magnet's cylinder axis (`m1_axis_xi`,
/// `m2_axis_xi`, both, within 20° of its moment or of across it).
#[utoipa::path(put, path = "/api/v1/tracker/structure", tag = "tracker", security(("bearer" = [])),
    request_body(content = StructureFile, description = "A magtrack-structure document, version 1 or 2 (with the axes)"),
    responses((status = 200, body = Value, description = "The tracker's reply"), Errors))]
pub async fn put_structure(State(s): State<AppState>, ApiJson(doc): ApiJson<Value>) -> ApiResult {
    let structure = document(doc, "magtrack-structure")?;
    // The tracker applies the same rule; checked here too so that nothing absurd is relayed.
    let file: StructureFile =
        serde_json::from_value(structure.clone()).map_err(|e| ApiError::invalid("structure", e))?;
    Structure::from_file(&file)?;
    trk(&s, TrackerRequest::PutStructure { structure }, None).await
}

/// The pose filter's settings.
#[utoipa::path(get, path = "/api/v1/tracker/filter", tag = "tracker",
    responses((status = 200, body = FilterSettings, description = "`{\"kind\": \"off\"}` or `{\"kind\": \"one_euro\", \"min_cutoff_hz\", \"beta\", \"d_cutoff_hz\"}`"), Errors))]
pub async fn get_filter(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::GetFilter, None).await
}

/// Set the pose filter: `{"kind": "off"}`, or the One-Euro filter (Casiez et al., CHI 2012)
/// `{"kind": "one_euro", "min_cutoff_hz": 0.01–100, "beta": 0–100, "d_cutoff_hz": 0.01–100}`
/// (`kind` is required; a missing parameter keeps its current value, or takes its default when
/// the kind changes: 2 Hz, 17, 45 Hz). The poses keep their raw values and carry the filtered
/// ones beside them (`filtered`).
#[utoipa::path(put, path = "/api/v1/tracker/filter", tag = "tracker", security(("bearer" = [])),
    request_body(content = FilterSettings, description = "The filter's settings"),
    responses((status = 200, body = FilterSettings, description = "The settings in effect"), Errors))]
pub async fn put_filter(State(s): State<AppState>, ApiJson(body): ApiJson<Map<String, Value>>) -> ApiResult {
    let Json(current) = trk(&s, TrackerRequest::GetFilter, None).await?;
    // `kind` is required (the schema's): the parameters of another kind are not the current one's.
    let doc = match body.get("kind") {
        Some(kind) if current.get("kind") == Some(kind) => merged(&current, body)?,
        _ => Value::Object(body),
    };
    // The tracker applies the same check; done here too so that nothing absurd is relayed.
    let settings = FilterSettings::from_json(doc)?;
    // Relayed as written canonically: the tracker reads the same document.
    let filter = serde_json::to_value(settings).map_err(|e| ApiError::internal(e.to_string()))?;
    trk(&s, TrackerRequest::PutFilter { filter }, None).await
}

/// Set the gaze reference from the next `samples` locked samples of a fixation on `direction`.
#[utoipa::path(post, path = "/api/v1/tracker/gaze-reference", tag = "tracker", request_body = GazeBody, security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The tracker's reply"), Errors))]
pub async fn set_gaze(State(s): State<AppState>, ApiJson(b): ApiJson<GazeBody>) -> ApiResult {
    let deadline = collecting_deadline(&s, b.samples);
    trk(&s, TrackerRequest::SetGazeReference { samples: b.samples, direction: b.direction }, Some(deadline)).await
}

/// Clear the gaze reference, and cancel a gaze collection running (its request is answered
/// 409); reply `{"gaze_reference": null, "cancelled": [...]}`.
#[utoipa::path(delete, path = "/api/v1/tracker/gaze-reference", tag = "tracker", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The cleared reference and what was cancelled"), Errors))]
pub async fn clear_gaze(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::ClearGazeReference, None).await
}

/// Drop the lock; the next sample is locked afresh. Cancels a running identification and gaze
/// collection (their requests are answered 409); reply `{"lock": "reset", "cancelled": [...]}`.
#[utoipa::path(post, path = "/api/v1/tracker/reset", tag = "tracker", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The reset and what was cancelled"), Errors))]
pub async fn reset(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::ResetLock, None).await
}
