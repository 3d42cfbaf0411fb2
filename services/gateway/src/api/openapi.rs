//! The OpenAPI document (`/api/openapi.json`): every route, the bearer scheme, and the schemas
//! of the values whose limits the contract (`magtrack_wire::control`) owns.

use std::ops::RangeInclusive;

use utoipa::openapi::Ref;
use utoipa::openapi::schema::{KnownFormat, ObjectBuilder, OneOfBuilder, Schema, SchemaFormat, SchemaType, Type};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi, ToSchema};

use magtrack_wire::control::{AcquisitionStatus, ModeState, RefineJob, TrackMode, TrackerStatus};

use magtrack_wire::outlets::{OpenTrackSource, OutletsSettings, OutletsStatus, ZenohMode};

use super::{acquisition, calibration, outlets, recordings, status, tracker};
use crate::error::ErrorBody;

/// An integer within `allowed` (or null, when `nullable`), described as `what`.
pub(crate) fn integer_within(allowed: &RangeInclusive<u32>, nullable: bool, what: &str) -> Schema {
    let types = if nullable { SchemaType::from_iter([Type::Integer, Type::Null]) } else { Type::Integer.into() };
    ObjectBuilder::new()
        .schema_type(types)
        .format(Some(SchemaFormat::KnownFormat(KnownFormat::Int32)))
        .description(Some(format!("{what}, {}–{}.", allowed.start(), allowed.end())))
        .minimum(Some(*allowed.start()))
        .maximum(Some(*allowed.end()))
        .into()
}

/// One of the integers `allowed`, or null, described as `what`.
pub(crate) fn integer_of(allowed: &[u32], what: &str) -> Schema {
    let listed: Vec<String> = allowed.iter().map(u32::to_string).collect();
    OneOfBuilder::new()
        .item(ObjectBuilder::new().schema_type(Type::Null))
        .item(ObjectBuilder::new().schema_type(Type::Integer).enum_values(Some(allowed.iter().copied())))
        .description(Some(format!("{what}: {}.", listed.join(", "))))
        .into()
}

/// The fit mode as a request may spell it: the names of `TrackMode` ("15", "9", "auto"), or the
/// integers 15 and 9 (the pose stream's `mode`).
pub(crate) fn mode_spelling() -> Schema {
    OneOfBuilder::new()
        .item(Ref::from_schema_name(<TrackMode as ToSchema>::name()))
        .item(ObjectBuilder::new().schema_type(Type::Integer).enum_values(Some([15u32, 9])))
        .description(Some("The mode: \"15\", \"9\" or \"auto\" (or the integers 15 and 9)."))
        .into()
}

/// `T` (by reference: `T` is in the components) or null.
pub(crate) fn nullable<T: ToSchema>() -> Schema {
    OneOfBuilder::new().item(ObjectBuilder::new().schema_type(Type::Null)).item(Ref::from_schema_name(T::name())).into()
}

struct SecurityAddon;

impl Modify for SecurityAddon {
    fn modify(&self, openapi: &mut utoipa::openapi::OpenApi) {
        let components = openapi.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            "bearer",
            SecurityScheme::Http(HttpBuilder::new().scheme(HttpAuthScheme::Bearer).build()),
        );
    }
}

/// The OpenAPI document.
#[derive(OpenApi)]
#[openapi(
    info(title = "magtrack gateway", description = "magtrack's services over HTTP and WebSocket. Units are in the field names. State-changing routes need `Authorization: Bearer <token>`."),
    paths(status::status, acquisition::get_config, acquisition::put_config, acquisition::start, acquisition::stop,
          calibration::calibration_start, calibration::calibration_finish, calibration::calibration_cancel, calibration::calibration_get,
          calibration::calibration_put, calibration::calibration_delete, calibration::refine_start,
          calibration::refine_status, calibration::refine_cancel, calibration::refine_install,
          recordings::recording_start,
          recordings::recording_stop, recordings::recordings, recordings::recording_download,
          tracker::get_mode, tracker::put_mode, tracker::identify, tracker::cancel_identify, tracker::get_structure, tracker::put_structure,
          tracker::set_gaze, tracker::clear_gaze, tracker::reset, tracker::get_filter, tracker::put_filter,
          outlets::get_outlets, outlets::put_lsl, outlets::put_opentrack, outlets::put_osc, outlets::put_zenoh, outlets::file_start, outlets::file_stop,
          outlets::files, outlets::download,
          crate::ws::poses, crate::ws::samples),
    components(schemas(ErrorBody, AcquisitionStatus, TrackerStatus, RefineJob, ModeState, TrackMode, OutletsStatus,
        OutletsSettings, OpenTrackSource, ZenohMode)),
    modifiers(&SecurityAddon),
)]
#[derive(Debug)]
pub struct ApiDoc;
