//! magtrack-gateway: magtrack's iceoryx2 services as a local HTTP/WebSocket API — REST under
//! `/api/v1` (OpenAPI at `/api/openapi.json`, Swagger UI at `/api/docs`), pose and sample
//! streams over WebSocket, and a browser page at `/`. See docs/src/reference/api.md.
//!
//! This file assembles the application (`app`: routes, limits, auth, CORS) and runs it
//! (`run`). The parts:

/// The REST routes, one file per subject, and the OpenAPI document.
pub mod api;
/// The bearer token: generation and the check on state-changing requests.
pub mod auth;
/// The iceoryx2 threads: streams, status, control calls.
pub mod bridge;
/// The command line.
pub mod cli;
/// The settings.
pub mod config;
/// The one error type, `{error, detail}` with a status.
pub mod error;
/// Each stream's fan-out to the WebSocket clients' queues.
pub mod fanout;
/// The Host check (DNS rebinding).
pub mod host;
/// The browser page.
pub mod page;
/// The WebSocket streams.
pub mod ws;

use std::ops::Deref;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use axum::Router;
use axum::error_handling::HandleErrorLayer;
use axum::extract::Request;
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use magtrack_process::Shutdown;
use magtrack_wire::Names;
use tokio::sync::watch;
use tower::ServiceBuilder;
use tower::limit::GlobalConcurrencyLimitLayer;
use tower_http::cors::CorsLayer;
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::trace::TraceLayer;
use utoipa_swagger_ui::SwaggerUi;

pub use crate::bridge::Bridge;
pub use crate::config::Config;
pub use crate::error::ApiError;

/// Largest request body, bytes. Every body is a document for a control message of
/// `JSON_CAPACITY` bytes, checked exactly when the message is encoded (413); the body may be
/// four times that so that a pretty-printed document whose compact form fits is taken.
pub const BODY_LIMIT_BYTES: usize = 4 * magtrack_wire::payload::JSON_CAPACITY;

/// The gateway's own counters.
#[derive(Debug)]
pub struct Counters {
    /// When the gateway started.
    pub started: Instant,
    /// HTTP requests.
    pub requests: AtomicU64,
    /// WebSocket clients connected now.
    pub ws_clients: AtomicU64,
    /// WebSocket messages sent.
    pub ws_sent: AtomicU64,
    /// Clients closed for being stuck.
    pub ws_closed_stuck: AtomicU64,
}

impl Default for Counters {
    fn default() -> Self {
        Self {
            started: Instant::now(),
            requests: AtomicU64::new(0),
            ws_clients: AtomicU64::new(0),
            ws_sent: AtomicU64::new(0),
            ws_closed_stuck: AtomicU64::new(0),
        }
    }
}

/// Decrements a counter when dropped.
pub(crate) struct Leave<'a>(pub &'a AtomicU64);

impl Drop for Leave<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

/// What every handler sees.
#[derive(Debug)]
pub struct Inner {
    /// The configuration.
    pub config: Config,
    /// The bearer token.
    pub token: String,
    /// Allowed browser origins (CORS and WebSocket).
    pub origins: Vec<String>,
    /// Allowed Host values.
    pub hosts: host::AllowedHosts,
    /// The iceoryx2 bridge.
    pub bridge: Bridge,
    /// Counters.
    pub counters: Counters,
    /// Becomes true at shutdown.
    pub shutdown: watch::Receiver<bool>,
}

/// The shared state (cheap to clone).
#[derive(Debug, Clone)]
pub struct AppState(Arc<Inner>);

impl Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

impl AppState {
    /// State for a gateway bound on `port`; starts the bridge. `shutdown` turning true closes
    /// the WebSocket clients with 1001.
    pub fn new(config: Config, token: String, port: u16, shutdown: watch::Receiver<bool>) -> anyhow::Result<Self> {
        let names = config.namespace.as_deref().map(Names::new).unwrap_or_else(Names::from_env);
        let bridge = Bridge::start(&names, config.control_timeout())?;
        let origins = config.origins(port);
        let hosts = host::AllowedHosts::new(config.listen, port, &config.allowed_hosts);
        Ok(Self(Arc::new(Inner { config, token, origins, hosts, bridge, counters: Counters::default(), shutdown })))
    }
}

async fn handle_error(err: tower::BoxError) -> ApiError {
    if err.is::<tower::timeout::error::Elapsed>() {
        ApiError::new(StatusCode::GATEWAY_TIMEOUT, "timeout", "the request took too long")
    } else if err.is::<tower::load_shed::error::Overloaded>() {
        ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "overloaded", "too many requests in progress; retry later")
    } else {
        ApiError::internal(err.to_string())
    }
}

/// Gives every error reply that is not already JSON (axum's and tower's own: 405, 413, …)
/// the `{error, detail}` shape.
async fn error_shape(response: Response) -> Response {
    let status = response.status();
    let is_json = response
        .headers()
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.starts_with("application/json"));
    if !(status.is_client_error() || status.is_server_error()) || is_json {
        return response;
    }
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        // tower-http's own reply (a Content-Length over the limit) does not name the limit.
        return ApiError::body_too_large().into_response();
    }
    let (parts, body) = response.into_parts();
    let text = axum::body::to_bytes(body, 64 * 1024).await.unwrap_or_default();
    let mut detail = String::from_utf8_lossy(&text).trim().to_owned();
    if detail.is_empty() {
        detail = status.canonical_reason().unwrap_or("error").to_owned();
    }
    let mut fixed = ApiError::new(status, error::code_for(status), detail).into_response();
    for (name, value) in parts.headers.iter() {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            fixed.headers_mut().insert(name.clone(), value.clone());
        }
    }
    fixed
}

async fn count(state: axum::extract::State<AppState>, request: Request, next: Next) -> Response {
    state.counters.requests.fetch_add(1, Ordering::Relaxed);
    next.run(request).await
}

async fn not_found() -> ApiError {
    ApiError::not_found("no such route; see /api/openapi.json")
}

async fn method_not_allowed() -> ApiError {
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        "method not allowed on this route; see /api/openapi.json",
    )
}

/// The whole application.
pub fn app(state: AppState) -> Router {
    let timeout = |d: Duration| ServiceBuilder::new().layer(HandleErrorLayer::new(handle_error)).timeout(d);
    let (short, long) = api::routes();
    let short =
        short.route("/", get(page::index)).layer(timeout(Duration::from_secs(state.config.request_timeout_s.max(1))));
    // Downloads stream for as long as they take; collecting requests wait for their samples.
    let long = long.layer(timeout(Duration::from_secs(125)));
    let origins: Vec<HeaderValue> = state.origins.iter().filter_map(|o| o.parse().ok()).collect();
    let cors = CorsLayer::new()
        .allow_origin(origins)
        .allow_methods([Method::GET, Method::PUT, Method::POST, Method::DELETE])
        .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE]);
    Router::new()
        .merge(short)
        .merge(long)
        .merge(SwaggerUi::new("/api/docs").external_url_unchecked("/api/openapi.json", api::openapi::document()))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn_with_state(state.clone(), auth::require_token))
        // Before the token and the body: a foreign Host gets nothing else.
        .layer(middleware::from_fn_with_state(state.clone(), host::require_own_host))
        .layer(RequestBodyLimitLayer::new(BODY_LIMIT_BYTES))
        .layer(
            ServiceBuilder::new()
                .layer(HandleErrorLayer::new(handle_error))
                .load_shed()
                .layer(GlobalConcurrencyLimitLayer::new(state.config.max_concurrent.max(1))),
        )
        .layer(middleware::map_response(error_shape))
        .layer(middleware::from_fn_with_state(state.clone(), count))
        .layer(cors)
        .layer(TraceLayer::new_for_http())
        .with_state(state)
}

/// Binds, prints `token <hex>` (if generated) and `listening http://ADDR`, serves until
/// `shutdown` is requested, then closes the WebSocket clients (1001) and stops within ~4 s.
pub async fn run(config: Config, shutdown: Shutdown) -> anyhow::Result<()> {
    use axum::serve::ListenerExt;
    use std::io::Write;
    let listener = tokio::net::TcpListener::bind(config.listen).await?;
    let addr = listener.local_addr()?;
    let token = match config.token.clone().filter(|t| !t.is_empty()) {
        Some(t) => t,
        None => {
            let t = auth::generate_token();
            println!("token {t}");
            t
        }
    };
    let (tx, rx) = watch::channel(false);
    let state = {
        let config = config.clone();
        let rx = rx.clone();
        tokio::task::spawn_blocking(move || AppState::new(config, token, addr.port(), rx)).await??
    };
    println!("listening http://{addr}");
    let _ = std::io::stdout().flush();
    tracing::info!(%addr, "gateway listening");
    let listener = listener.tap_io(|tcp| {
        let _ = tcp.set_nodelay(true);
    });
    let tx_signal = tx.clone();
    let server = axum::serve(listener, app(state.clone())).with_graceful_shutdown(async move {
        // The request is a flag (set by a signal handler or the embedding process): look at
        // it often enough that a stop is never noticeably late.
        while !shutdown.is_requested() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let _ = tx_signal.send(true);
    });
    let mut stopping = rx.clone();
    tokio::select! {
        r = server => r?,
        // In-flight HTTP requests get 3 s after the signal; then we go anyway.
        _ = async { let _ = stopping.wait_for(|s| *s).await; tokio::time::sleep(Duration::from_secs(3)).await } => {
            tracing::warn!("requests still in flight at shutdown; leaving them");
        }
    }
    let _ = tx.send(true);
    let deadline = Instant::now() + Duration::from_millis(1500);
    while state.counters.ws_clients.load(Ordering::Relaxed) > 0 && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let bridge_state = state.clone();
    let _ =
        tokio::time::timeout(Duration::from_secs(1), tokio::task::spawn_blocking(move || bridge_state.bridge.stop()))
            .await;
    tracing::info!("gateway stopped");
    Ok(())
}
