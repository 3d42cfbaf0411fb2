//! The router against the fakes, called with `tower::ServiceExt::oneshot`: the setup and the
//! request helpers the router tests share.
#![allow(dead_code)]

use std::sync::atomic::{AtomicU32, Ordering};

use axum::Router;
use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use http_body_util::BodyExt;
use magtrack_gateway::{AppState, Config, app};
use serde_json::Value;
use tower::ServiceExt;

use super::fakes;

pub const TOKEN: &str = "test-token-0123456789";

fn namespace() -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!("gw-router-{}-{}", std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

pub struct Setup {
    pub app: Router,
    pub fakes: Option<fakes::Fakes>,
    pub _dir: tempfile::TempDir,
}

pub fn setup(with_fakes: bool) -> Setup {
    setup_with(with_fakes.then(fakes::Options::default))
}

/// The router against the fakes of `options` (their recordings folder: the test's).
pub fn setup_with(options: Option<fakes::Options>) -> Setup {
    setup_config(options, Config::default())
}

/// The router with `config` (its namespace and recordings folder: the test's) against the
/// fakes of `options`.
pub fn setup_config(options: Option<fakes::Options>, config: Config) -> Setup {
    let ns = namespace();
    let dir = tempfile::tempdir().unwrap();
    let fakes = options.map(|o| fakes::start(&ns, fakes::Options { recordings: dir.path().to_owned(), ..o }));
    let config = Config {
        namespace: Some(ns),
        recordings: dir.path().to_owned(),
        poses: dir.path().join("poses"),
        state: config.state.clone().or_else(|| Some(dir.path().join("state"))),
        ..config
    };
    let (_tx, rx) = tokio::sync::watch::channel(false);
    std::mem::forget(_tx);
    let state = AppState::new(config, TOKEN.into(), 8750, rx).unwrap();
    // Let the status subscribers see the fakes' first status.
    std::thread::sleep(std::time::Duration::from_millis(300));
    Setup { app: app(state), fakes, _dir: dir }
}

pub async fn raw(app: &Router, request: Request<Body>) -> (StatusCode, Vec<u8>, axum::http::HeaderMap) {
    let response = app.clone().oneshot(request).await.unwrap();
    let status = response.status();
    let headers = response.headers().clone();
    let body = response.into_body().collect().await.unwrap().to_bytes().to_vec();
    (status, body, headers)
}

/// The body as JSON (a string if it is not JSON, null if empty).
pub fn json_of(body: &[u8]) -> Value {
    if body.is_empty() {
        Value::Null
    } else {
        serde_json::from_slice(body).unwrap_or(Value::String(String::from_utf8_lossy(body).into()))
    }
}

pub async fn call(
    app: &Router,
    method: &str,
    path: &str,
    body: Option<Value>,
    token: Option<&str>,
) -> (StatusCode, Value) {
    let mut b = Request::builder().method(method).uri(path);
    if let Some(t) = token {
        b = b.header(header::AUTHORIZATION, format!("Bearer {t}"));
    }
    let request = match body {
        Some(v) => b.header(header::CONTENT_TYPE, "application/json").body(Body::from(v.to_string())).unwrap(),
        None => b.body(Body::empty()).unwrap(),
    };
    let (status, body, _) = raw(app, request).await;
    (status, json_of(&body))
}

pub fn assert_error(status: StatusCode, body: &Value, expected: StatusCode, code: &str, mentions: &str) {
    assert_eq!(status, expected, "{body}");
    assert_eq!(body["error"], code, "{body}");
    let detail = body["detail"].as_str().unwrap_or_else(|| panic!("no detail: {body}"));
    assert!(detail.contains(mentions), "detail {detail:?} should mention {mentions:?}");
    assert_eq!(body.as_object().unwrap().len(), 2, "only error and detail: {body}");
}
