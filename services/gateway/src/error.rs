//! The one error type of the gateway: every failure becomes `{"error": code, "detail": text}`
//! with a status code (see docs/src/reference/api.md for the table).

use axum::Json;
use axum::extract::rejection::JsonRejection;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use magtrack_wire::control::{ControlError, ErrorKind};
use serde::Serialize;
use utoipa::ToSchema;

/// The body of every error reply.
#[derive(Debug, Clone, Serialize, serde::Deserialize, ToSchema)]
pub struct ErrorBody {
    /// A stable code: invalid_value, unauthorized, forbidden, not_found, method_not_allowed,
    /// conflict, payload_too_large, unsupported_media_type, misdirected_request,
    /// service_unavailable, overloaded,
    /// timeout, insufficient_storage, internal.
    pub error: String,
    /// What was wrong and, for bad input, the field and what is allowed.
    pub detail: String,
}

/// A failed request.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{status} {code}: {detail}")]
pub struct ApiError {
    /// The HTTP status.
    pub status: StatusCode,
    /// The `error` code.
    pub code: &'static str,
    /// The `detail`.
    pub detail: String,
}

impl ApiError {
    /// Any error.
    pub fn new(status: StatusCode, code: &'static str, detail: impl Into<String>) -> Self {
        Self { status, code, detail: detail.into() }
    }
    /// 400: an invalid value of `field`.
    pub fn invalid(field: &str, detail: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "invalid_value", format!("{field}: {detail}"))
    }
    /// 400 without a particular field.
    pub fn bad_request(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "invalid_value", detail)
    }
    /// 401.
    pub fn unauthorized(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::UNAUTHORIZED, "unauthorized", detail)
    }
    /// 403.
    pub fn forbidden(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::FORBIDDEN, "forbidden", detail)
    }
    /// 404.
    pub fn not_found(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", detail)
    }
    /// 413: `detail` says which limit (see `BODY_LIMIT_BYTES`, `JSON_CAPACITY`).
    pub fn payload_too_large(detail: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large", format!("body: {detail}"))
    }
    /// 413: a body over `BODY_LIMIT_BYTES`, wherever it was noticed.
    pub fn body_too_large() -> Self {
        Self::payload_too_large(format!(
            "at most {} bytes allowed (and a document's compact JSON must fit a {}-byte control message)",
            crate::BODY_LIMIT_BYTES,
            magtrack_wire::payload::JSON_CAPACITY
        ))
    }
    /// 503: a magtrack service is not running.
    pub fn unavailable(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::SERVICE_UNAVAILABLE, "service_unavailable", detail)
    }
    /// 500.
    pub fn internal(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", detail)
    }
}

impl From<ControlError> for ApiError {
    fn from(e: ControlError) -> Self {
        let detail = match (&e.field, e.cancelled) {
            // A REST client cancels by a route, not by the control operation the detail names.
            (_, Some(c)) => format!("cancelled by {}", crate::api::cancellation_route(c)),
            (Some(f), None) if !e.detail.starts_with(f.as_str()) => format!("{f}: {}", e.detail),
            _ => e.detail.clone(),
        };
        let (status, code) = match e.kind {
            ErrorKind::InvalidValue => (StatusCode::BAD_REQUEST, "invalid_value"),
            ErrorKind::Conflict => (StatusCode::CONFLICT, "conflict"),
            ErrorKind::NotFound => (StatusCode::NOT_FOUND, "not_found"),
            ErrorKind::NotConnected => (StatusCode::SERVICE_UNAVAILABLE, "not_connected"),
            ErrorKind::InsufficientStorage => (StatusCode::INSUFFICIENT_STORAGE, "insufficient_storage"),
            ErrorKind::Internal => (StatusCode::INTERNAL_SERVER_ERROR, "internal"),
        };
        Self::new(status, code, detail)
    }
}

impl From<magtrack_physics::Error> for ApiError {
    fn from(e: magtrack_physics::Error) -> Self {
        match e {
            magtrack_physics::Error::Invalid { what, detail } => Self::invalid(what, detail),
            other => Self::bad_request(other.to_string()),
        }
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        match r.status() {
            StatusCode::PAYLOAD_TOO_LARGE => Self::body_too_large(),
            StatusCode::UNSUPPORTED_MEDIA_TYPE => Self::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                "body: expected Content-Type: application/json",
            ),
            // Syntax and data errors alike: 400, with serde's message (it names the field).
            _ => Self::bad_request(format!("body: {}", r.body_text())),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response =
            (self.status, Json(ErrorBody { error: self.code.to_owned(), detail: self.detail })).into_response();
        if self.status == StatusCode::UNAUTHORIZED {
            response.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        response
    }
}

/// The code for a status the gateway did not make itself (axum's and tower's own rejections).
pub fn code_for(status: StatusCode) -> &'static str {
    match status {
        StatusCode::BAD_REQUEST => "invalid_value",
        StatusCode::UNAUTHORIZED => "unauthorized",
        StatusCode::FORBIDDEN => "forbidden",
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::CONFLICT => "conflict",
        StatusCode::PAYLOAD_TOO_LARGE => "payload_too_large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        StatusCode::MISDIRECTED_REQUEST => "misdirected_request",
        StatusCode::REQUEST_TIMEOUT | StatusCode::GATEWAY_TIMEOUT => "timeout",
        StatusCode::SERVICE_UNAVAILABLE => "service_unavailable",
        StatusCode::INSUFFICIENT_STORAGE => "insufficient_storage",
        s if s.is_client_error() => "invalid_value",
        _ => "internal",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_507() {
        let e = ApiError::from(ControlError::new(ErrorKind::InsufficientStorage, "disk full: no space"));
        assert_eq!(
            (e.status.as_u16(), e.code, e.detail.as_str()),
            (507, "insufficient_storage", "disk full: no space")
        );
        assert_eq!(code_for(StatusCode::INSUFFICIENT_STORAGE), "insufficient_storage");
    }

    #[test]
    fn a_cancelled_collection_names_the_route_that_cancelled_it() {
        use magtrack_wire::control::Cancellation;
        for (c, route) in [
            (Cancellation::CancelIdentify, "DELETE /api/v1/tracker/identify"),
            (Cancellation::ClearGazeReference, "DELETE /api/v1/tracker/gaze-reference"),
            (Cancellation::ResetLock, "POST /api/v1/tracker/reset"),
            (Cancellation::SetGazeReference, "POST /api/v1/tracker/gaze-reference"),
        ] {
            let e = ApiError::from(c.error());
            assert_eq!((e.status.as_u16(), e.code), (409, "conflict"));
            assert_eq!(e.detail, format!("cancelled by {route}"));
        }
    }
}
