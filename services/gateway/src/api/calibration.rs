//! `/api/v1/calibration/…`: calibration sessions and documents, relayed to
//! `magtrack/acquisition/control`.

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use magtrack_acquisition::calibration::{Calibration, CalibrationDoc};
use magtrack_acquisition::refinement::{REFINEMENT_FORMAT, RefinementDoc};
use magtrack_wire::control::{AcquisitionRequest, ExcitationReport, RefineBody, RefineJob, TrackerRequest};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use utoipa::{IntoParams, ToSchema};

use super::{ApiJson, ApiResult, Errors, acq, document, optional_body, trk};
use crate::AppState;
use crate::error::ApiError;

/// What installing a refinement put in effect.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct RefineInstalled {
    /// The calibration document now in effect in the acquisition (board calibration and
    /// refinement composed).
    pub calibration: Value,
    /// The sensors' position corrections, mm, one [x, y, z] per sensor.
    pub position_offsets_mm: Vec<[f64; 3]>,
    /// The structure ⟨R⟩ refined with the corrections (a magtrack-structure v1 document).
    pub structure: Value,
    /// The tracker's replies, `{"sensor_offsets_mm": …, "structure": …}`; null if it failed.
    pub tracker: Option<Value>,
    /// Why the tracker did not take the positions (e.g. not running), null if it did: the
    /// calibration is installed all the same; PUT again once the tracker runs.
    pub tracker_error: Option<String>,
}

/// Start measuring, from the tracker's locked fits that follow, how far the motion excites the
/// self-calibration's correction directions (the refinement's own test; started afresh if one
/// runs). Record the session meanwhile; the wizard of the page does both. Ends by itself after
/// 15 min.
#[utoipa::path(post, path = "/api/v1/calibration/excitation", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = ExcitationReport, description = "The measure, started"), Errors))]
pub async fn excitation_start(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::ExcitationStart, None).await
}

/// The excitation so far: free and excited correction directions, by kind, the fewest a
/// refinement accepts, and the first directions not yet excited (`running` false: none runs).
#[utoipa::path(get, path = "/api/v1/calibration/excitation", tag = "calibration",
    responses((status = 200, body = ExcitationReport, description = "The measure"), Errors))]
pub async fn excitation_status(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::ExcitationStatus, None).await
}

/// Stop measuring the excitation; reply: its last report.
#[utoipa::path(delete, path = "/api/v1/calibration/excitation", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = ExcitationReport, description = "The measure, stopped"), Errors))]
pub async fn excitation_stop(State(s): State<AppState>) -> ApiResult {
    trk(&s, TrackerRequest::ExcitationStop, None).await
}

/// Start a calibration session (turn the array in a uniform field, no magnet near).
#[utoipa::path(post, path = "/api/v1/calibration/start", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "`{\"calibrating\": true}`"), Errors))]
pub async fn calibration_start(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::CalibrationStart).await
}

/// Cancel the session: its samples are dropped, the calibration in effect stays (unlike
/// `DELETE /api/v1/calibration`, which removes that). Reply `{"calibrating": false, "cancelled":
/// true}` (`false`: there was no session).
#[utoipa::path(post, path = "/api/v1/calibration/cancel", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "Whether a session was cancelled"), Errors))]
pub async fn calibration_cancel(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::CalibrationCancel).await
}

/// Finish the session: fit, apply, reply with the calibration document (409 without a session,
/// and while it has too few samples or orientations: the session goes on).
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

/// Apply a calibration document (magtrack-calibration v1) as the connected board's: it is
/// stamped with the board's serial (`board_serial`) and saved as that board's calibration. A
/// document of another board (its `board_serial` is not the connected board's) is refused with
/// 409 naming both, unless `?force=true`.
#[utoipa::path(put, path = "/api/v1/calibration", tag = "calibration", security(("bearer" = [])), params(ForceQuery),
    request_body(content = CalibrationDoc, description = "A magtrack-calibration version 1 document: 8 sensors, each offset within ±500 µT per axis, each matrix's gains (singular values) 0.5–2 and condition number at most 3 (`magtrack_physics::calibration::check_correction`)"),
    responses((status = 200, body = Value, description = "The document in effect"), Errors))]
pub async fn calibration_put(
    State(s): State<AppState>,
    query: Result<Query<ForceQuery>, QueryRejection>,
    ApiJson(doc): ApiJson<Value>,
) -> ApiResult {
    let Query(q) = query
        .map_err(|e| ApiError::invalid("force", format!("{}; allowed: ?force=true or ?force=false", e.body_text())))?;
    let calibration = document(doc, "magtrack-calibration")?;
    // The acquisition applies the same rule; checked here too so that nothing absurd is relayed.
    Calibration::from_value(calibration.clone()).map_err(|e| ApiError::invalid("calibration", e))?;
    acq(&s, AcquisitionRequest::CalibrationLoad { calibration, force: q.force }).await
}

/// `?force=true`: apply a calibration of another board (its `board_serial` is not the
/// connected board's) as this board's.
#[derive(Debug, Default, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(default, deny_unknown_fields)]
pub struct ForceQuery {
    /// Apply it although it is another board's.
    pub force: bool,
}

/// Back to the nominal conversion.
#[utoipa::path(delete, path = "/api/v1/calibration", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "null"), Errors))]
pub async fn calibration_delete(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::CalibrationClear).await
}

/// Start refining a recording in the background (self-calibration: every sensor's residual
/// offset, response and position from the tracking data). 409 while a job runs, 404 for an
/// unknown recording.
#[utoipa::path(post, path = "/api/v1/calibration/refine", tag = "calibration", request_body = RefineBody,
    security(("bearer" = [])), responses((status = 202, body = RefineJob, description = "The job, running"), Errors))]
pub async fn refine_start(
    State(s): State<AppState>,
    ApiJson(b): ApiJson<RefineBody>,
) -> Result<(StatusCode, Json<Value>), ApiError> {
    acq(&s, b.request()).await.map(|job| (StatusCode::ACCEPTED, job))
}

/// The refinement job: idle, running (with its progress), done (with the document), failed
/// (with why) or cancelled.
#[utoipa::path(get, path = "/api/v1/calibration/refine", tag = "calibration",
    responses((status = 200, body = RefineJob, description = "The job"), Errors))]
pub async fn refine_status(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::RefineStatus).await
}

/// Cancel the running refinement (409 if none runs).
#[utoipa::path(delete, path = "/api/v1/calibration/refine", tag = "calibration", security(("bearer" = [])),
    responses((status = 200, body = RefineJob, description = "The job, ending cancelled"), Errors))]
pub async fn refine_cancel(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::RefineCancel).await
}

/// Install a refinement: the finished job's (no body), or the document given. The acquisition
/// applies its corrections composed with the board calibration; then the tracker moves the
/// sensors to the refined positions and takes the refined structure ⟨R⟩ (if it cannot,
/// `tracker_error` says why and the calibration stays installed). 409: no finished job and no
/// document.
#[utoipa::path(put, path = "/api/v1/calibration/refine", tag = "calibration", security(("bearer" = [])),
    request_body(content = Option<RefinementDoc>, description = "A magtrack-calibration-refinement version 1 document (the acquisition's type), or nothing"),
    responses((status = 200, body = RefineInstalled, description = "What is in effect"), Errors))]
pub async fn refine_install(State(s): State<AppState>, body: Result<Bytes, BytesRejection>) -> ApiResult {
    let refinement = match optional_body::<Value>(body)? {
        Value::Null => None,
        // The acquisition's own rule, before it is relayed (the acquisition checks it again
        // against its geometry and calibration).
        v => Some(document(v, REFINEMENT_FORMAT).and_then(|v| {
            RefinementDoc::from_value(v.clone()).map(|_| v).map_err(|e| ApiError::invalid("refinement", e))
        })?),
    };
    let Json(installed) = acq(&s, AcquisitionRequest::RefineInstall { refinement }).await?;
    let offsets: Vec<[f64; 3]> = serde_json::from_value(installed["position_offsets_mm"].clone())
        .map_err(|e| ApiError::internal(format!("magtrack-acquisition: position_offsets_mm: {e}")))?;
    let structure = installed["structure"].clone();
    // The positions, then ⟨R⟩: both were refined with the corrections the acquisition now
    // applies, and the tracker fits the corrected stream well only with both.
    let tracker_part = async {
        let positions = TrackerRequest::PutSensorOffsets { offsets_mm: Some(offsets.clone()) };
        let Json(moved) = trk(&s, positions, None).await.map_err(|e| {
            format!("neither the sensor positions nor the structure were applied: {} ({})", e.detail, e.code)
        })?;
        let Json(fitted) =
            trk(&s, TrackerRequest::PutStructure { structure: structure.clone() }, None).await.map_err(|e| {
                format!("the sensor positions were applied, the structure was not: {} ({})", e.detail, e.code)
            })?;
        Ok::<_, String>(json!({"sensor_offsets_mm": moved["sensor_offsets_mm"], "structure": fitted}))
    };
    // The calibration is in effect already; the tracker's part is reported, not a failure.
    let (tracker, tracker_error) = match tracker_part.await {
        Ok(v) => (Some(v), None),
        Err(e) => (None, Some(e)),
    };
    Ok(Json(json!({
        "calibration": installed["calibration"],
        "position_offsets_mm": offsets,
        "structure": structure,
        "tracker": tracker,
        "tracker_error": tracker_error,
    })))
}
