//! The bearer token: every state-changing request (PUT, POST, DELETE) needs
//! `Authorization: Bearer <token>`, compared in constant time. GETs are open.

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

/// The middleware.
pub async fn require_token(State(state): State<AppState>, request: Request, next: Next) -> Response {
    if matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS) {
        return next.run(request).await;
    }
    let given = request.headers().get(header::AUTHORIZATION).and_then(|v| v.to_str().ok());
    match given.and_then(|v| v.strip_prefix("Bearer ")) {
        None => ApiError::unauthorized(
            "Authorization: missing; state-changing requests need the header Authorization: Bearer <token>",
        )
        .into_response(),
        Some(token) if token_matches(&state.token, token.trim()) => next.run(request).await,
        Some(_) => ApiError::unauthorized("Authorization: wrong token").into_response(),
    }
}
