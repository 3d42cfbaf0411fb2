//! `/api/v1/acquisition/…`: the acquisition's settings and streaming on/off, relayed to
//! `magtrack/acquisition/control`.

use axum::extract::State;
use magtrack_wire::control::{AcquisitionConfig, AcquisitionRequest, FILTERS, RANGES_UT, RATE_HZ};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;
use utoipa::openapi::Schema;

use super::openapi::{integer_of, integer_within};
use super::{ApiJson, ApiResult, Errors, acq, optional_integer_field};
use crate::AppState;

/// A change of any of rate, range, filter (absent fields are kept).
// Reading checks only "is it an integer": the limits are the contract's, checked by `acq`.
#[derive(Debug, Default, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ConfigPatch {
    /// Sa/s.
    #[schema(schema_with = rate_hz_schema)]
    #[serde(default, deserialize_with = "rate_hz")]
    pub rate_hz: Option<u32>,
    /// ±µT.
    #[schema(schema_with = range_ut_schema)]
    #[serde(default, deserialize_with = "range_ut")]
    pub range_ut: Option<u32>,
    /// On-board averaging.
    #[schema(schema_with = filter_schema)]
    #[serde(default, deserialize_with = "filter")]
    pub filter: Option<u32>,
}

fn rate_hz_schema() -> Schema {
    integer_within(&RATE_HZ, true, "Sa/s")
}
fn range_ut_schema() -> Schema {
    integer_of(&RANGES_UT, "±µT")
}
fn filter_schema() -> Schema {
    integer_of(&FILTERS, "On-board averaging")
}

fn rate_hz<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    let allowed = format!("allowed an integer {}–{} Sa/s", RATE_HZ.start(), RATE_HZ.end());
    optional_integer_field(d, "rate_hz", &allowed)
}
fn range_ut<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    optional_integer_field(d, "range_ut", "expected an integer")
}
fn filter<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<u32>, D::Error> {
    optional_integer_field(d, "filter", "expected an integer")
}

/// The acquisition settings.
#[utoipa::path(get, path = "/api/v1/acquisition/config", tag = "acquisition",
    responses((status = 200, body = AcquisitionConfig), Errors))]
pub async fn get_config(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::GetConfig).await
}

/// Change rate, range or filter (absent fields are kept); replies with the settings in effect.
#[utoipa::path(put, path = "/api/v1/acquisition/config", tag = "acquisition", request_body = ConfigPatch,
    security(("bearer" = [])), responses((status = 200, body = AcquisitionConfig), Errors))]
pub async fn put_config(State(s): State<AppState>, ApiJson(p): ApiJson<ConfigPatch>) -> ApiResult {
    acq(&s, AcquisitionRequest::SetConfig { rate_hz: p.rate_hz, range_ut: p.range_ut, filter: p.filter }).await
}

/// Start streaming.
#[utoipa::path(post, path = "/api/v1/acquisition/start", tag = "acquisition", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The acquisition's reply"), Errors))]
pub async fn start(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::Start).await
}

/// Stop streaming.
#[utoipa::path(post, path = "/api/v1/acquisition/stop", tag = "acquisition", security(("bearer" = [])),
    responses((status = 200, body = Value, description = "The acquisition's reply"), Errors))]
pub async fn stop(State(s): State<AppState>) -> ApiResult {
    acq(&s, AcquisitionRequest::Stop).await
}
