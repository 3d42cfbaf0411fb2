//! The bearer token: every state-changing request (PUT, POST, DELETE) needs
//! `Authorization: Bearer <token>` (the scheme case-insensitive, RFC 9110 §11.1), compared in
//! constant time. GETs are open.

use axum::extract::{Request, State};
use axum::http::{Method, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use subtle::ConstantTimeEq;

use crate::AppState;
use crate::error::ApiError;

/// `given` equals `expected`, compared in constant time (for equal lengths).
pub fn token_matches(expected: &str, given: &str) -> bool {
    expected.as_bytes().ct_eq(given.as_bytes()).into()
}

/// 32 random bytes, hex.
pub fn generate_token() -> String {
    let bytes: [u8; 32] = rand::random();
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The credentials of an `Authorization` value of the Bearer scheme: RFC 9110 §11.4 allows
/// any case for the scheme and one or more spaces before the credentials (`None`: another
/// scheme, or nothing after it).
pub fn bearer_credentials(value: &str) -> Option<&str> {
    let (scheme, rest) = value.split_once(' ')?;
    let token = rest.trim_matches(' ');
    (scheme.eq_ignore_ascii_case("bearer") && !token.is_empty()).then_some(token)
}

/// The middleware.
pub async fn require_token(State(state): State<AppState>, request: Request, next: Next) -> Response {
    if matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS) {
        return next.run(request).await;
    }
    let given = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
    match given.and_then(bearer_credentials) {
        None => ApiError::unauthorized(
            "Authorization: missing; state-changing requests need the header Authorization: Bearer <token>",
        )
        .into_response(),
        Some(token) if token_matches(&state.token, token) => next.run(request).await,
        Some(_) => ApiError::unauthorized("Authorization: wrong token").into_response(),
    }
}
