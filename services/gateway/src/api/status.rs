//! `GET /api/v1/status`: every service's liveness and last status document, and the
//! gateway's own counters.

use std::sync::atomic::Ordering;

use axum::Json;
use axum::extract::State;
use magtrack_wire::control::{AcquisitionStatus, TrackerStatus};
use magtrack_wire::outlets::OutletsStatus;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::Errors;
use super::openapi::nullable;
use crate::AppState;
use crate::bridge::{ALIVE, Stamped};

/// One service's liveness and last status document.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct ServiceState<T> {
    /// Its status is younger than 3 s.
    pub alive: bool,
    /// Age of the last status, s (null if none was seen).
    pub age_s: Option<f64>,
    /// The last status document the service published, or null.
    // utoipa drops the null of an `Option` of a generic parameter: spelled out.
    #[schema(schema_with = nullable::<T>)]
    pub status: Option<T>,
}

impl<T: Stamped> ServiceState<T> {
    fn of(status: Option<T>) -> Self {
        let age_s = status.as_ref().map(|s| s.age().as_secs_f64());
        Self { alive: age_s.is_some_and(|a| a < ALIVE.as_secs_f64()), age_s, status }
    }
}

/// The gateway's own counters.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct GatewayCounters {
    /// Package version.
    pub version: String,
    /// Since start, s.
    pub uptime_s: f64,
    /// HTTP requests served.
    pub requests: u64,
    /// WebSocket clients connected now.
    pub ws_clients: u64,
    /// WebSocket messages sent.
    pub ws_sent: u64,
    /// Messages dropped from full client queues.
    pub ws_dropped: u64,
    /// Clients closed for being stuck (1008).
    pub ws_closed_stuck: u64,
    /// Poses received from magtrack/poses.
    pub poses_received: u64,
    /// Samples received from magtrack/samples.
    pub samples_received: u64,
    /// Published samples whose pose never reached the gateway (the tracker's latency bound,
    /// a full buffer, a tracker restart), from the gaps in `sample_stream_index`.
    pub poses_lost_upstream: u64,
    /// Published samples that never reached the gateway (gaps in `stream_index`).
    pub samples_lost_upstream: u64,
}

/// Every service.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
pub struct StatusDoc {
    /// The gateway.
    pub gateway: GatewayCounters,
    /// magtrack-acquisition.
    pub acquisition: ServiceState<AcquisitionStatus>,
    /// magtrack-tracker.
    pub tracker: ServiceState<TrackerStatus>,
    /// magtrack-outlets.
    pub outlets: ServiceState<OutletsStatus>,
}

/// Every service's status and the gateway's counters.
#[utoipa::path(get, path = "/api/v1/status", tag = "status", responses((status = 200, body = StatusDoc), Errors))]
pub async fn status(State(s): State<AppState>) -> Json<StatusDoc> {
    let c = &s.counters;
    Json(StatusDoc {
        gateway: GatewayCounters {
            version: env!("CARGO_PKG_VERSION").to_owned(),
            uptime_s: c.started.elapsed().as_secs_f64(),
            requests: c.requests.load(Ordering::Relaxed),
            ws_clients: c.ws_clients.load(Ordering::Relaxed),
            ws_sent: c.ws_sent.load(Ordering::Relaxed),
            ws_dropped: s.bridge.poses.dropped.load(Ordering::Relaxed)
                + s.bridge.samples.dropped.load(Ordering::Relaxed),
            ws_closed_stuck: c.ws_closed_stuck.load(Ordering::Relaxed),
            poses_received: s.bridge.poses.received.load(Ordering::Relaxed),
            samples_received: s.bridge.samples.received.load(Ordering::Relaxed),
            poses_lost_upstream: s.bridge.poses.lost_upstream.load(Ordering::Relaxed),
            samples_lost_upstream: s.bridge.samples.lost_upstream.load(Ordering::Relaxed),
        },
        acquisition: ServiceState::of(s.bridge.acquisition_status.borrow().clone()),
        tracker: ServiceState::of(s.bridge.tracker_status.borrow().clone()),
        outlets: ServiceState::of(s.bridge.outlets_status.borrow().clone()),
    })
}
