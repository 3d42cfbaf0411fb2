//! `/api/v1/calibration/…`: calibration sessions and documents, relayed to
//! `magtrack/acquisition/control`.

use axum::extract::State;
use magtrack_wire::control::AcquisitionRequest;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use utoipa::ToSchema;

use super::{ApiJson, ApiResult, Errors, acq, document};
use crate::AppState;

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
