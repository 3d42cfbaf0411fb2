//! `/api/v1/recordings/…`: start and stop a recording (relayed to the acquisition), and the
//! recordings folder, listed and downloaded by the gateway itself.

use axum::Json;
use axum::body::{Body, Bytes};
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, header};
use axum::response::{IntoResponse, Response};
use magtrack_wire::control::{
    AcquisitionRequest, RecordingState, check_new_recording_name, check_recording_name, segment_of,
};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::{ApiResult, Errors, acq, optional_body};
use crate::AppState;
use crate::bridge::Target;
use crate::error::ApiError;

/// How long `GET /recordings` waits for the acquisition's recording state before it shows the
/// last status's.
const RECORDING_STATUS_TIMEOUT: std::time::Duration = std::time::Duration::from_millis(500);

/// Start a recording.
#[derive(Debug, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct RecordingStart {
    /// File name in the recordings folder: 1–121 of A–Z a–z 0–9 . _ -, not starting with a dot
    /// (`check_new_recording_name`: its segments' names must fit in 128), not of the form
    /// NAME.segNNN.ext. Default: rec-<UTC time>.mtrec.
    #[schema(pattern = r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,120}$")]
    pub name: Option<String>,
}

/// One recording file.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct RecordingFile {
    /// File name.
    pub name: String,
    /// Size, bytes.
    pub bytes: u64,
    /// The recording it is a segment of (its first segment's name; the file's own name for
    /// a first segment or an unsegmented recording).
    pub recording: String,
    /// Its segment number, 1-based (`NAME.segKKK.ext` is segment KKK of `NAME.ext`).
    pub segment: u32,
}

/// The recordings folder.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct RecordingList {
    /// The folder the gateway serves.
    pub folder: String,
    /// Its files, by name: every segment a file of its own (a recording's segments sort
    /// together after its first).
    pub recordings: Vec<RecordingFile>,
    /// The acquisition's recording state (null if it is not running).
    pub state: Option<RecordingState>,
}

fn check_name(name: &str) -> Result<(), ApiError> {
    check_recording_name(name).map_err(ApiError::from)
}

/// Start recording (body optional).
#[utoipa::path(post, path = "/api/v1/recordings/start", tag = "recordings", security(("bearer" = [])),
    request_body(content = Option<RecordingStart>, description = "Optional"),
    responses((status = 200, body = Value, description = "The recording state"), Errors))]
pub async fn recording_start(State(s): State<AppState>, body: Result<Bytes, BytesRejection>) -> ApiResult {
    let body: RecordingStart = optional_body(body)?;
    if let Some(name) = &body.name {
        check_new_recording_name(name).map_err(ApiError::from)?;
    }
    acq(&s, AcquisitionRequest::RecordingStart { name: body.name }).await
}

/// Stop recording; replies with the finished recording's summary (a recording that stopped on a
/// write error: 507 for a full disk, else 409, naming the error and what it kept).
#[utoipa::path(post, path = "/api/v1/recordings/stop", tag = "recordings", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "`{file, frames, bytes, duration_s, name, segments}`; 507 or 409 if it had stopped on a write error"), Errors))]
pub async fn recording_stop(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::RecordingStop).await
}

/// The recordings folder's files (read by the gateway; regular files only: `DirEntry::metadata`
/// does not follow symbolic links, and links are not served) and the recording state.
#[utoipa::path(get, path = "/api/v1/recordings", tag = "recordings", responses((status = 200, body = RecordingList), Errors))]
pub async fn recordings(State(s): State<AppState>) -> Result<Json<RecordingList>, ApiError> {
    let dir = s.config.recordings.clone();
    let mut list: Vec<RecordingFile> = served_files(&dir)
        .await
        .into_iter()
        .map(|(name, bytes)| {
            let (recording, segment) = segment_of(&name);
            RecordingFile { name, bytes, recording, segment }
        })
        .collect();
    list.sort_by(|a, b| (&a.recording, a.segment).cmp(&(&b.recording, b.segment)));
    // The acquisition is asked, not read from its last status (published at 2 Hz): a list read
    // just after a stop shows the recording stopped. The status is the fallback if it does not answer.
    let state = match s.bridge.acquisition() {
        None => None,
        Some(status) => s
            .bridge
            .call(Target::Acquisition, &AcquisitionRequest::RecordingStatus, Some(RECORDING_STATUS_TIMEOUT))
            .await
            .ok()
            .and_then(|v| serde_json::from_value(v).ok())
            .or(Some(status.recording)),
    };
    Ok(Json(RecordingList { folder: dir.display().to_string(), recordings: list, state }))
}

/// Opens the file `name` (a checked name: no directories) of `folder`: a regular file inside
/// it, never a symbolic link or what one points to. The file opened is the one looked at (same
/// device and inode), so a link swapped in between is refused as well.
async fn open_served(folder: &std::path::Path, name: &str) -> Result<(tokio::fs::File, std::fs::Metadata), ApiError> {
    use std::os::unix::fs::MetadataExt;
    let absent = || {
        ApiError::not_found(format!(
            "name: no file {name:?} in the folder (only regular files of the folder are served, no symbolic links)"
        ))
    };
    let failed = |e: std::io::Error| ApiError::internal(format!("{name}: {e}"));
    let path = folder.join(name);
    let looked = match tokio::fs::symlink_metadata(&path).await {
        Ok(m) if m.file_type().is_file() => m,
        Ok(_) => return Err(absent()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(absent()),
        Err(e) => return Err(failed(e)),
    };
    let file = match tokio::fs::File::open(&path).await {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Err(absent()),
        Err(e) => return Err(failed(e)),
    };
    let meta = file.metadata().await.map_err(failed)?;
    if !meta.is_file() || (meta.dev(), meta.ino()) != (looked.dev(), looked.ino()) {
        return Err(absent());
    }
    Ok((file, meta))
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
    serve_file(&s.config.recordings, &name).await
}

/// The files of `folder` whose names are recording names, regular files only (`DirEntry::metadata`
/// does not follow symbolic links, and links are not served): (name, bytes).
pub(crate) async fn served_files(folder: &std::path::Path) -> Vec<(String, u64)> {
    let mut list = Vec::new();
    if let Ok(mut entries) = tokio::fs::read_dir(folder).await {
        while let Ok(Some(e)) = entries.next_entry().await {
            if let (Ok(meta), Some(name)) = (e.metadata().await, e.file_name().to_str())
                && meta.is_file()
                && check_recording_name(name).is_ok()
            {
                list.push((name.to_owned(), meta.len()));
            }
        }
    }
    list.sort();
    list
}

/// The file `name` of `folder` as a download (a checked name; `open_served`'s rules).
pub(crate) async fn serve_file(folder: &std::path::Path, name: &str) -> Result<Response, ApiError> {
    check_name(name)?;
    let (file, meta) = open_served(folder, name).await?;
    // The length looked at, even if the file grows meanwhile (one being written): the body
    // matches its Content-Length.
    let file = tokio::io::AsyncReadExt::take(file, meta.len());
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
