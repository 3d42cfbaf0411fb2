//! The WebSocket streams `/api/v1/stream/poses` and `/api/v1/stream/samples`: JSON text
//! messages (docs/src/reference/api.md), one bounded latest-wins queue per client, stuck clients closed (1008),
//! every client closed with 1001 at shutdown.
//!
//! A client that stops reading is found by its pongs, not by its socket: the kernel buffers
//! megabytes (ours and the client's) before a write blocks, which took 15–25 s. A ping goes out
//! every `PING_INTERVAL`; one unanswered for the stall limit closes the client.

use std::collections::{HashMap, VecDeque};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade, close_code};
use axum::extract::{Query, State};
use axum::http::HeaderMap;
use axum::response::Response;
use futures_util::{SinkExt, StreamExt};

use crate::AppState;
use crate::error::ApiError;
use crate::fanout::{ClientQueue, Hub};

/// Interval of the pings that tell a reading client from a stalled one.
pub const PING_INTERVAL: Duration = Duration::from_millis(500);

/// The handshake's checks: Origin allowlist (403), token if given (401), decimate (400).
fn handshake(state: &AppState, headers: &HeaderMap, query: &HashMap<String, String>) -> Result<u64, ApiError> {
    if let Some(origin) = headers.get(axum::http::header::ORIGIN) {
        let origin = origin.to_str().unwrap_or("");
        if !state.origins.iter().any(|o| o == origin) {
            return Err(ApiError::forbidden(format!(
                "Origin {origin:?} is not allowed; allowed: {}",
                state.origins.join(", ")
            )));
        }
    }
    if let Some(token) = query.get("token")
        && !crate::auth::token_matches(&state.token, token)
    {
        return Err(ApiError::unauthorized("token: wrong token (omit it, or give the gateway's token)"));
    }
    for key in query.keys() {
        if key != "token" && key != "decimate" {
            return Err(ApiError::invalid(key, "unknown parameter; allowed: decimate, token"));
        }
    }
    match query.get("decimate") {
        None => Ok(1),
        Some(text) => match text.parse::<u64>() {
            Ok(n) if (1..=1000).contains(&n) => Ok(n),
            _ => Err(ApiError::invalid("decimate", format!("{text:?} given; allowed an integer 1–1000"))),
        },
    }
}

async fn stream(
    state: AppState,
    hub: Arc<Hub>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
    headers: HeaderMap,
    query: Result<Query<HashMap<String, String>>, axum::extract::rejection::QueryRejection>,
) -> Result<Response, ApiError> {
    let Query(query) = query.map_err(|e| ApiError::bad_request(format!("query: {}", e.body_text())))?;
    let decimate = handshake(&state, &headers, &query)?;
    let ws = ws.map_err(|e| ApiError::bad_request(format!("not a WebSocket handshake: {}", e.body_text())))?;
    if state.counters.ws_clients.load(Ordering::Relaxed) >= state.config.max_clients as u64 {
        return Err(ApiError::new(
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            "overloaded",
            format!("{} WebSocket clients connected, the most allowed", state.config.max_clients),
        ));
    }
    let queue = hub.subscribe(state.config.queue, decimate);
    Ok(ws.on_upgrade(move |socket| serve_client(state, queue, socket)))
}

#[utoipa::path(get, path = "/api/v1/stream/poses", tag = "streams",
    params(("decimate" = Option<u32>, Query, minimum = 1, maximum = 1000, description = "Send every Nth pose"),
           ("token" = Option<String>, Query, description = "Optional; a wrong token is refused")),
    responses((status = 101, description = "WebSocket of pose messages (docs/src/reference/api.md)"),
              (status = 400, description = "Not a WebSocket handshake, or a bad parameter", body = crate::error::ErrorBody),
              (status = 401, description = "Wrong token", body = crate::error::ErrorBody),
              (status = 403, description = "Origin not allowed", body = crate::error::ErrorBody),
              (status = 503, description = "Too many clients", body = crate::error::ErrorBody)))]
/// The pose stream.
pub async fn poses(
    State(state): State<AppState>,
    headers: HeaderMap,
    query: Result<Query<HashMap<String, String>>, axum::extract::rejection::QueryRejection>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let hub = state.bridge.poses.clone();
    stream(state, hub, ws, headers, query).await
}

#[utoipa::path(get, path = "/api/v1/stream/samples", tag = "streams",
    params(("decimate" = Option<u32>, Query, minimum = 1, maximum = 1000, description = "Send every Nth sample"),
           ("token" = Option<String>, Query, description = "Optional; a wrong token is refused")),
    responses((status = 101, description = "WebSocket of sample messages (docs/src/reference/api.md)"),
              (status = 400, description = "Not a WebSocket handshake, or a bad parameter", body = crate::error::ErrorBody),
              (status = 401, description = "Wrong token", body = crate::error::ErrorBody),
              (status = 403, description = "Origin not allowed", body = crate::error::ErrorBody),
              (status = 503, description = "Too many clients", body = crate::error::ErrorBody)))]
/// The sample stream.
pub async fn samples(
    State(state): State<AppState>,
    headers: HeaderMap,
    query: Result<Query<HashMap<String, String>>, axum::extract::rejection::QueryRejection>,
    ws: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Result<Response, ApiError> {
    let hub = state.bridge.samples.clone();
    stream(state, hub, ws, headers, query).await
}

async fn serve_client(state: AppState, queue: Arc<ClientQueue>, socket: WebSocket) {
    let counters = &state.counters;
    counters.ws_clients.fetch_add(1, Ordering::Relaxed);
    let _guard = crate::Leave(&counters.ws_clients);
    let (mut sink, mut incoming) = socket.split();
    let stall = state.config.stall();
    let mut shutdown = state.shutdown.clone();
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    let mut ping_tick = tokio::time::interval(PING_INTERVAL);
    // Pings sent (number, when) and the highest number the client answered.
    let mut pings: VecDeque<(u64, Instant)> = VecDeque::new();
    let answered = Arc::new(AtomicU64::new(0));
    let mut next_ping = 1u64;
    // Reads what the client sends, noting its pongs; ends when it closes or goes away.
    let reader = {
        let answered = answered.clone();
        tokio::spawn(async move {
            while let Some(Ok(m)) = incoming.next().await {
                match m {
                    Message::Close(_) => break,
                    Message::Pong(payload) => {
                        if let Ok(bytes) = <[u8; 8]>::try_from(payload.as_ref()) {
                            answered.fetch_max(u64::from_le_bytes(bytes), Ordering::Relaxed);
                        }
                    }
                    _ => {}
                }
            }
        })
    };
    let mut reader = reader;
    let close = |code, reason: String| Message::Close(Some(CloseFrame { code, reason: reason.into() }));
    // The reason of a stuck client's close names the limit in effect (`--stall-ms`).
    let stuck = |why: &str| close(close_code::POLICY, format!("{why} for {} s", stall.as_secs_f64()));
    let outcome: Option<Message> = 'serve: loop {
        let mut ping_due = false;
        tokio::select! {
            biased;
            _ = shutdown.wait_for(|s| *s) => break 'serve Some(close(close_code::AWAY, "gateway shutting down".into())),
            _ = &mut reader => break 'serve None,
            _ = ping_tick.tick() => ping_due = true,
            _ = queue.notify.notified() => {}
            _ = tick.tick() => {}
        }
        let done = answered.load(Ordering::Relaxed);
        while pings.front().is_some_and(|(n, _)| *n <= done) {
            pings.pop_front();
        }
        if pings.front().is_some_and(|(_, sent)| sent.elapsed() > stall) {
            counters.ws_closed_stuck.fetch_add(1, Ordering::Relaxed);
            break 'serve Some(stuck("client not reading: a ping unanswered"));
        }
        if queue.stuck(stall) {
            counters.ws_closed_stuck.fetch_add(1, Ordering::Relaxed);
            break 'serve Some(stuck("client too slow: queue full"));
        }
        if ping_due {
            pings.push_back((next_ping, Instant::now()));
            let ping = Message::Ping(next_ping.to_le_bytes().to_vec().into());
            next_ping += 1;
            match tokio::time::timeout(stall, sink.send(ping)).await {
                Ok(Ok(())) => {}
                Ok(Err(_)) => break 'serve None,
                Err(_) => {
                    counters.ws_closed_stuck.fetch_add(1, Ordering::Relaxed);
                    break 'serve Some(stuck("client too slow: send blocked"));
                }
            }
        }
        while let Some((body, missed)) = queue.pop() {
            let mut text = String::with_capacity(body.len() + 16);
            text.push_str("{\"missed\":");
            text.push_str(&missed.to_string());
            if body.len() > 2 {
                text.push(',');
            }
            text.push_str(&body[1..]);
            match tokio::time::timeout(stall, sink.send(Message::Text(text.into()))).await {
                Ok(Ok(())) => {
                    counters.ws_sent.fetch_add(1, Ordering::Relaxed);
                }
                Ok(Err(_)) => break 'serve None,
                Err(_) => {
                    counters.ws_closed_stuck.fetch_add(1, Ordering::Relaxed);
                    break 'serve Some(stuck("client too slow: send blocked"));
                }
            }
        }
    };
    if let Some(frame) = outcome {
        // Briefly: a stalled client's buffers are full, and its socket must go now.
        let _ = tokio::time::timeout(Duration::from_millis(250), sink.send(frame)).await;
        let _ = tokio::time::timeout(Duration::from_millis(250), sink.close()).await;
    }
    reader.abort();
}
