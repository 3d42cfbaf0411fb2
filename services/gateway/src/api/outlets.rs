//! `/api/v1/outlets/…`: the outlets' state and settings, relayed to `magtrack/outlets/control`,
//! and the poses files, listed and downloaded by the gateway itself.

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use axum::response::Response;
use magtrack_wire::outlets::{
    LslBody, OpenTrackSettings, OscSettings, OutletState, OutletsRequest, OutletsSettings, OutletsStatus, ZenohSettings,
};
use serde::{Deserialize, Serialize};
use serde_json::{Map, Value};
use utoipa::ToSchema;

use super::recordings::{serve_file, served_files};
use super::{ApiJson, ApiResult, Errors, merged, optional_body, out};
use crate::AppState;
use crate::error::ApiError;

/// Start a poses file.
#[derive(Debug, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FileStart {
    /// File name in the poses folder: 1–121 of A–Z a–z 0–9 . _ -, not starting with a dot
    /// (the recording-name rule, `check_new_recording_name`). Default: poses-<UTC time>.csv.
    #[schema(pattern = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,120}$")]
    pub name: Option<String>,
}

/// One poses file.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct PosesFile {
    /// File name.
    pub name: String,
    /// Size, bytes.
    pub bytes: u64,
}

/// The poses folder.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct PosesFileList {
    /// The folder the gateway serves.
    pub folder: String,
    /// Its files, by name.
    pub files: Vec<PosesFile>,
}

/// The outlets' settings in effect, asked of the outlets service (its status document may be
/// half a second old: a PUT right after another would merge into the settings before it).
async fn current(s: &AppState) -> Result<OutletsSettings, ApiError> {
    let Json(status) = out(s, OutletsRequest::Get).await?;
    serde_json::from_value::<OutletsStatus>(status)
        .map(|status| status.settings)
        .map_err(|e| ApiError::internal(format!("the outlets' status: {e}")))
}

/// Every outlet's settings and state (sent, dropped, last error), and the poses the outlets
/// service received and missed.
#[utoipa::path(get, path = "/api/v1/outlets", tag = "outlets", responses((status = 200, body = OutletsStatus), Errors))]
pub async fn get_outlets(State(s): State<AppState>) -> ApiResult {
    out(&s, OutletsRequest::Get).await
}

/// Set the Lab Streaming Layer outlet (enable, disable, filtered, field stream); its counters start afresh.
#[utoipa::path(put, path = "/api/v1/outlets/lsl", tag = "outlets", request_body = LslBody,
    security(("bearer" = [])), responses((status = 200, body = OutletState, description = "The outlet after the change"), Errors))]
pub async fn put_lsl(State(s): State<AppState>, ApiJson(body): ApiJson<Map<String, Value>>) -> ApiResult {
    let body: LslBody = merged(&LslBody::of(&current(&s).await?.lsl), body)?;
    out(&s, OutletsRequest::PutLsl { settings: body.settings() }).await
}

/// Set the OpenTrack UDP outlet (enable, disable, address, source); its counters start afresh.
#[utoipa::path(put, path = "/api/v1/outlets/opentrack", tag = "outlets", request_body = OpenTrackSettings,
    security(("bearer" = [])), responses((status = 200, body = OutletState, description = "The outlet after the change"), Errors))]
pub async fn put_opentrack(State(s): State<AppState>, ApiJson(body): ApiJson<Map<String, Value>>) -> ApiResult {
    let settings = merged(&current(&s).await?.opentrack, body)?;
    out(&s, OutletsRequest::PutOpentrack { settings }).await
}

/// Set the OSC outlet (enable, disable, address, OSC addresses); its counters start afresh.
#[utoipa::path(put, path = "/api/v1/outlets/osc", tag = "outlets", request_body = OscSettings,
    security(("bearer" = [])), responses((status = 200, body = OutletState, description = "The outlet after the change"), Errors))]
pub async fn put_osc(State(s): State<AppState>, ApiJson(body): ApiJson<Map<String, Value>>) -> ApiResult {
    let settings = merged(&current(&s).await?.osc, body)?;
    out(&s, OutletsRequest::PutOsc { settings }).await
}

/// Set the Zenoh outlet (enable, disable, mode, endpoints, samples); its session is opened afresh
/// and its counters start afresh.
#[utoipa::path(put, path = "/api/v1/outlets/zenoh", tag = "outlets", request_body = ZenohSettings,
    security(("bearer" = [])), responses((status = 200, body = OutletState, description = "The outlet after the change"), Errors))]
pub async fn put_zenoh(State(s): State<AppState>, ApiJson(body): ApiJson<Map<String, Value>>) -> ApiResult {
    let settings = merged(&current(&s).await?.zenoh, body)?;
    out(&s, OutletsRequest::PutZenoh { settings }).await
}

/// Start writing the poses to a CSV file (body optional), the columns of `magtrack track` with
/// the UTC time; complete rows reach the disk within 0.1 s.
#[utoipa::path(post, path = "/api/v1/outlets/file/start", tag = "outlets", security(("bearer" = [])),
    request_body(content = Option<FileStart>, description = "Optional"),
    responses((status = 200, body = OutletState, description = "The file outlet, writing"), Errors))]
pub async fn file_start(State(s): State<AppState>, body: Result<Bytes, BytesRejection>) -> ApiResult {
    let body: FileStart = optional_body(body)?;
    out(&s, OutletsRequest::FileStart { name: body.name }).await
}

/// Stop the poses file; reply `{path, rows}`.
#[utoipa::path(post, path = "/api/v1/outlets/file/stop", tag = "outlets", security(("bearer" = [])),
    responses((status = 200, body = serde_json::Value, description = "`{path, rows}` of the closed file"), Errors))]
pub async fn file_stop(State(s): State<AppState>) -> ApiResult {
    out(&s, OutletsRequest::FileStop).await
}

/// The poses folder's files (regular files only).
#[utoipa::path(get, path = "/api/v1/outlets/file/files", tag = "outlets", responses((status = 200, body = PosesFileList), Errors))]
pub async fn files(State(s): State<AppState>) -> Json<PosesFileList> {
    let folder = &s.config.poses;
    let files = served_files(folder).await.into_iter().map(|(name, bytes)| PosesFile { name, bytes }).collect();
    Json(PosesFileList { folder: folder.display().to_string(), files })
}

/// Download a poses file (one being written: its complete rows so far).
#[utoipa::path(get, path = "/api/v1/outlets/file/files/{name}", tag = "outlets",
    params(("name" = String, Path, pattern = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,127}$", description = "File name")),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>, description = "The file"), Errors))]
pub async fn download(
    State(s): State<AppState>,
    name: Result<Path<String>, axum::extract::rejection::PathRejection>,
) -> Result<Response, ApiError> {
    let Path(name) = name.map_err(|e| ApiError::bad_request(format!("name: {}", e.body_text())))?;
    serve_file(&s.config.poses, &name).await
}
