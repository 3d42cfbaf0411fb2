//! `/api/v1/profiles/…`: named documents of what belongs to a participant or an assembly (the
//! tracker's structure, gaze reference and pose filter), kept by the gateway in the state
//! folder and put in effect by the tracker in one step.

use axum::Json;
use axum::body::Bytes;
use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use magtrack_process::profiles::{ProfileError, ProfileStore, profile_settings};
use magtrack_wire::clock::{rfc3339, utc_ns};
use magtrack_wire::control::TrackerRequest;
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use utoipa::ToSchema;

use super::{ApiResult, Errors, trk};
use crate::AppState;
use crate::error::ApiError;

/// The profiles.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ProfileList {
    /// The folder they are kept in.
    pub folder: String,
    /// Their names, sorted.
    pub profiles: Vec<String>,
}

fn store(s: &AppState) -> Result<ProfileStore, ApiError> {
    match &s.config.state {
        Some(dir) => Ok(ProfileStore::new(dir)),
        None => Err(ApiError::new(
            axum::http::StatusCode::CONFLICT,
            "conflict",
            "profiles are kept in the state folder, and this gateway has none (start it with --state DIR; magtrack up does)",
        )),
    }
}

fn refused(e: ProfileError) -> ApiError {
    match e {
        ProfileError::Name(m) => ApiError::invalid("name", m),
        ProfileError::Document(m) => ApiError::invalid("profile", m),
        ProfileError::Io(e) => ApiError::internal(format!("the profiles folder: {e}")),
    }
}

fn found(s: &AppState, name: &str) -> Result<Value, ApiError> {
    store(s)?.get(name).map_err(refused)?.ok_or_else(|| {
        let known = store(s).and_then(|st| st.list().map_err(refused)).unwrap_or_default();
        ApiError::not_found(format!(
            "no profile {name:?}; there are: {}",
            if known.is_empty() { "none".into() } else { known.join(", ") }
        ))
    })
}

/// The profiles kept.
#[utoipa::path(get, path = "/api/v1/profiles", tag = "profiles", responses((status = 200, body = ProfileList), Errors))]
pub async fn list(State(s): State<AppState>) -> Result<Json<ProfileList>, ApiError> {
    let st = store(&s)?;
    let folder = s.config.state.as_ref().map(|d| d.join("profiles").display().to_string()).unwrap_or_default();
    Ok(Json(ProfileList { folder, profiles: st.list().map_err(refused)? }))
}

/// A profile: `{format: "magtrack-profile", version: 1, name, saved_utc, settings: {structure,
/// gaze_reference, filter}}`.
#[utoipa::path(get, path = "/api/v1/profiles/{name}", tag = "profiles",
    params(("name" = String, Path, description = "1–64 of A–Z a–z 0–9 . _ -, not starting with a dot")),
    responses((status = 200, body = Value, description = "The profile document"), Errors))]
pub async fn get_profile(State(s): State<AppState>, Path(name): Path<String>) -> ApiResult {
    Ok(Json(found(&s, &name)?))
}

/// Keep a profile: without a body, the tracker's structure, gaze reference and filter in effect
/// now; with one, the settings it gives (`{structure, gaze_reference, filter}`, or a profile
/// document), checked by the tracker first. Replaces a profile of that name.
#[utoipa::path(put, path = "/api/v1/profiles/{name}", tag = "profiles", security(("bearer" = [])),
    params(("name" = String, Path, description = "1–64 of A–Z a–z 0–9 . _ -, not starting with a dot")),
    request_body(content = Option<Value>, description = "Optional: `{structure, gaze_reference, filter}` (each null or absent: none), or a profile document"),
    responses((status = 200, body = Value, description = "The profile document kept"), Errors))]
pub async fn put_profile(
    State(s): State<AppState>,
    Path(name): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    let st = store(&s)?;
    magtrack_process::profiles::check_profile_name(&name).map_err(refused)?;
    let given: Option<Value> = super::optional_body(body)?;
    let settings = match given {
        None => trk(&s, TrackerRequest::GetProfile, None).await?.0,
        Some(doc) => {
            let settings = profile_settings(&doc).map_err(refused)?;
            let _checked =
                trk(&s, TrackerRequest::ApplyProfile { settings: settings.clone(), check_only: true }, None).await?;
            settings
        }
    };
    Ok(Json(st.put(&name, settings, &rfc3339(utc_ns())).map_err(refused)?))
}

/// Delete a profile.
#[utoipa::path(delete, path = "/api/v1/profiles/{name}", tag = "profiles", security(("bearer" = [])),
    params(("name" = String, Path, description = "1–64 of A–Z a–z 0–9 . _ -, not starting with a dot")),
    responses((status = 200, body = Value, description = "`{deleted: name}`"), Errors))]
pub async fn delete_profile(State(s): State<AppState>, Path(name): Path<String>) -> ApiResult {
    found(&s, &name)?;
    store(&s)?.delete(&name).map_err(refused)?;
    Ok(Json(json!({"deleted": name})))
}

/// Put a profile in effect: the tracker takes its structure, gaze reference and filter together,
/// in one step (one status change), and cancels an identification or gaze collection running.
#[utoipa::path(post, path = "/api/v1/profiles/{name}/apply", tag = "profiles", security(("bearer" = [])),
    params(("name" = String, Path, description = "1–64 of A–Z a–z 0–9 . _ -, not starting with a dot")),
    responses((status = 200, body = Value, description = "The settings in effect: `{structure, gaze_reference, filter}`"), Errors))]
pub async fn apply_profile(State(s): State<AppState>, Path(name): Path<String>) -> ApiResult {
    let doc = found(&s, &name)?;
    let settings = profile_settings(&doc).map_err(refused)?;
    trk(&s, TrackerRequest::ApplyProfile { settings, check_only: false }, None).await
}
