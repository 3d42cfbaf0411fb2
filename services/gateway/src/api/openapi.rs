//! The OpenAPI document (`/api/openapi.json`): every route, the bearer scheme, and the schemas
//! of the values whose limits the contract (`magtrack_wire::control`) owns.

use std::ops::RangeInclusive;

use utoipa::openapi::Ref;
use utoipa::openapi::schema::{KnownFormat, ObjectBuilder, OneOfBuilder, Schema, SchemaFormat, SchemaType, Type};
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityScheme};
use utoipa::{Modify, OpenApi, ToSchema};

use magtrack_wire::control::{AcquisitionStatus, ModeState, RefineJob, TrackMode, TrackerStatus};

use magtrack_wire::outlets::{OpenTrackSource, OutletsSettings, OutletsStatus, ZenohMode};

use super::{acquisition, calibration, outlets, profiles, recordings, status, tracker};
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

/// A link of the OpenAPI document: a response of operation `from` (status `status`) that
/// feeds operation `to`, its path parameters and request body taken from the response (or the
/// request) by runtime expressions. They are the create → read/stop/delete flows of the API,
/// stated for clients and followed by schemathesis's stateful phase.
#[derive(Debug, Clone)]
pub struct ApiLink {
    /// The source operation's id (the handler's name).
    pub from: &'static str,
    /// The response status the link belongs to.
    pub status: &'static str,
    /// The link's name, unique among the response's links.
    pub name: &'static str,
    /// The target operation's id.
    pub to: &'static str,
    /// The target's parameters: (name, runtime expression).
    pub parameters: &'static [(&'static str, &'static str)],
    /// The target's request body (a runtime expression, or an object of them), if any.
    pub body: Option<serde_json::Value>,
    /// What following it does.
    pub description: &'static str,
}

/// Every link of the document (`document` adds them to the responses; the gateway's router
/// tests check that each one is in `/api/openapi.json`).
pub fn links() -> Vec<ApiLink> {
    use serde_json::json;
    let link = |from, status, name, to, parameters, body, description| ApiLink {
        from,
        status,
        name,
        to,
        parameters,
        body,
        description,
    };
    let by_name: &'static [(&'static str, &'static str)] = &[("name", "$response.body#/name")];
    let outlet_read = "The outlets' state and settings, with this one's change";
    vec![
        // A recording: started, downloaded while written, stopped, downloaded, refined.
        link(
            "recording_start",
            "200",
            "DownloadRecording",
            "recording_download",
            by_name,
            None,
            "The recording being written (its first segment, so far), by its name",
        ),
        link(
            "recording_start",
            "200",
            "ListRecordings",
            "recordings",
            &[],
            None,
            "The folder, with the recording active",
        ),
        link("recording_start", "200", "StopRecording", "recording_stop", &[], None, "Stop the recording started"),
        link(
            "recording_stop",
            "200",
            "DownloadRecording",
            "recording_download",
            by_name,
            None,
            "The recording stopped (its first segment), by its name",
        ),
        link(
            "recording_stop",
            "200",
            "RefineRecording",
            "refine_start",
            &[],
            Some(json!({"recording": "$response.body#/name"})),
            "Refine the calibration from the recording stopped",
        ),
        link(
            "recordings",
            "200",
            "DownloadRecording",
            "recording_download",
            &[("name", "$response.body#/recordings/0/name")],
            None,
            "The first file listed",
        ),
        // A refinement job: started, watched, cancelled, installed.
        link("refine_start", "202", "RefineProgress", "refine_status", &[], None, "The job's progress"),
        link("refine_start", "202", "CancelRefinement", "refine_cancel", &[], None, "Cancel the job started"),
        link(
            "refine_status",
            "200",
            "CancelRefinement",
            "refine_cancel",
            &[],
            None,
            "Cancel the job shown (409 unless it runs)",
        ),
        link("refine_cancel", "200", "RefineStatus", "refine_status", &[], None, "The job, cancelled"),
        link(
            "refine_status",
            "200",
            "InstallRefinement",
            "refine_install",
            &[],
            None,
            "Install the finished job's refinement (409 until it is done)",
        ),
        link("refine_install", "200", "ReadCalibration", "calibration_get", &[], None, "The calibration now in effect"),
        // A calibration session: started, watched, cancelled or finished; its document re-installed.
        link(
            "calibration_start",
            "200",
            "SessionProgress",
            "status",
            &[],
            None,
            "The session's progress (`acquisition.status.calibration_session`)",
        ),
        link(
            "calibration_start",
            "200",
            "CancelSession",
            "calibration_cancel",
            &[],
            None,
            "Cancel the session started",
        ),
        link(
            "calibration_start",
            "200",
            "FinishSession",
            "calibration_finish",
            &[],
            None,
            "Finish the session started",
        ),
        link(
            "calibration_finish",
            "200",
            "ReadCalibration",
            "calibration_get",
            &[],
            None,
            "The calibration fitted, in effect",
        ),
        link(
            "calibration_finish",
            "200",
            "InstallCalibration",
            "calibration_put",
            &[],
            Some(json!("$response.body")),
            "Install the document the finish returned (as one saved from it would be)",
        ),
        link("calibration_put", "200", "ReadCalibration", "calibration_get", &[], None, "The document in effect"),
        link(
            "calibration_put",
            "200",
            "RemoveCalibration",
            "calibration_delete",
            &[],
            None,
            "Back to the nominal conversion",
        ),
        link(
            "calibration_get",
            "200",
            "RemoveCalibration",
            "calibration_delete",
            &[],
            None,
            "Back to the nominal conversion",
        ),
        link("calibration_delete", "200", "ReadCalibration", "calibration_get", &[], None, "null: no calibration"),
        // The tracker: identification, structure, gaze reference, mode, filter.
        link("identify", "200", "ReadStructure", "get_structure", &[], None, "The structure identified, in use"),
        link(
            "identify",
            "200",
            "InstallStructure",
            "put_structure",
            &[],
            Some(json!("$response.body#/structure")),
            "Install the structure identified (as one saved from it would be)",
        ),
        link(
            "identify",
            "200",
            "CancelIdentify",
            "cancel_identify",
            &[],
            None,
            "Cancel an identification (none left: `[]`)",
        ),
        link("put_structure", "200", "ReadStructure", "get_structure", &[], None, "The structure in use"),
        link("set_gaze", "200", "ClearGazeReference", "clear_gaze", &[], None, "Clear the reference set"),
        link("put_mode", "200", "ReadMode", "get_mode", &[], None, "The mode set"),
        link(
            "get_mode",
            "200",
            "SetMode",
            "put_mode",
            &[],
            Some(json!({"mode": "$response.body#/mode"})),
            "Set the mode read (a round trip)",
        ),
        link("put_filter", "200", "ReadFilter", "get_filter", &[], None, "The settings in effect"),
        link(
            "get_filter",
            "200",
            "SetFilter",
            "put_filter",
            &[],
            Some(json!("$response.body")),
            "Set the settings read (a round trip)",
        ),
        // The acquisition.
        link("put_config", "200", "ReadConfig", "get_config", &[], None, "The settings in effect"),
        link(
            "get_config",
            "200",
            "SetConfig",
            "put_config",
            &[],
            Some(json!({"rate_hz": "$response.body#/rate_hz", "range_ut": "$response.body#/range_ut",
                "filter": "$response.body#/filter"})),
            "Set the settings read (a round trip)",
        ),
        link("start", "200", "StopAcquisition", "stop", &[], None, "Stop streaming"),
        // The outlets and the poses files.
        link(
            "get_outlets",
            "200",
            "SetLsl",
            "put_lsl",
            &[],
            Some(json!({"enabled": "$response.body#/settings/lsl/enabled",
                "filtered": "$response.body#/settings/lsl/filtered", "field": "$response.body#/settings/lsl/field"})),
            "Set the LSL outlet's settings read (a round trip; its library is the configuration file's)",
        ),
        link(
            "get_outlets",
            "200",
            "SetOpentrack",
            "put_opentrack",
            &[],
            Some(json!("$response.body#/settings/opentrack")),
            "Set the OpenTrack outlet's settings read (a round trip)",
        ),
        link(
            "get_outlets",
            "200",
            "SetOsc",
            "put_osc",
            &[],
            Some(json!("$response.body#/settings/osc")),
            "Set the OSC outlet's settings read (a round trip)",
        ),
        link(
            "get_outlets",
            "200",
            "SetZenoh",
            "put_zenoh",
            &[],
            Some(json!("$response.body#/settings/zenoh")),
            "Set the Zenoh outlet's settings read (a round trip)",
        ),
        link("put_lsl", "200", "ReadOutlets", "get_outlets", &[], None, outlet_read),
        link("put_opentrack", "200", "ReadOutlets", "get_outlets", &[], None, outlet_read),
        link("put_osc", "200", "ReadOutlets", "get_outlets", &[], None, outlet_read),
        link("put_zenoh", "200", "ReadOutlets", "get_outlets", &[], None, outlet_read),
        link(
            "file_start",
            "200",
            "DownloadFile",
            "download",
            &[("name", "$request.body#/name")],
            None,
            "The poses file being written (its rows so far), by the name the start gave",
        ),
        link("file_start", "200", "ListFiles", "files", &[], None, "The poses folder, with the file"),
        link("file_start", "200", "StopFile", "file_stop", &[], None, "Stop the file started"),
        link("file_stop", "200", "ListFiles", "files", &[], None, "The poses folder, with the file closed"),
        link(
            "files",
            "200",
            "DownloadFile",
            "download",
            &[("name", "$response.body#/files/0/name")],
            None,
            "The first file listed",
        ),
    ]
}

/// The document served at `/api/openapi.json`: `ApiDoc`'s, with `links()` added to the
/// responses they start from. (Added to the JSON: utoipa 5.5's `Link` serializes its fields in
/// snake case, `operation_id`, which no OpenAPI reader knows.) A link whose source, status or
/// target is not in the document is a bug of the table: it panics (the router tests build it).
pub fn document() -> serde_json::Value {
    use serde_json::{Value, json};
    let mut doc = serde_json::to_value(ApiDoc::openapi()).expect("the OpenAPI document is JSON");
    let mut sources = std::collections::BTreeMap::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for (method, op) in item.as_object().expect("a path item") {
            if let Some(id) = op.get("operationId").and_then(Value::as_str) {
                sources.insert(id.to_owned(), (path.clone(), method.clone()));
            }
        }
    }
    for l in links() {
        assert!(sources.contains_key(l.to), "link {}.{}: no operation {}", l.from, l.name, l.to);
        let (path, method) = sources.get(l.from).unwrap_or_else(|| panic!("link {}: no operation {}", l.name, l.from));
        let response = &mut doc["paths"][path][method]["responses"][l.status];
        assert!(response.is_object(), "link {}.{}: no response {}", l.from, l.name, l.status);
        let mut link = json!({"operationId": l.to, "description": l.description});
        if !l.parameters.is_empty() {
            link["parameters"] = l.parameters.iter().map(|(k, v)| ((*k).to_owned(), json!(v))).collect();
        }
        if let Some(body) = l.body {
            link["requestBody"] = body;
        }
        let links = response.as_object_mut().expect("a response").entry("links").or_insert_with(|| json!({}));
        let previous = links.as_object_mut().expect("links").insert(l.name.to_owned(), link);
        assert!(previous.is_none(), "link {}.{} twice", l.from, l.name);
    }
    doc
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
          calibration::excitation_start, calibration::excitation_status, calibration::excitation_stop,
          recordings::recording_start,
          recordings::recording_stop, recordings::recordings, recordings::recording_download,
          tracker::get_mode, tracker::put_mode, tracker::identify, tracker::cancel_identify, tracker::get_structure, tracker::put_structure,
          tracker::set_gaze, tracker::clear_gaze, tracker::reset, tracker::get_filter, tracker::put_filter, tracker::get_ambient, tracker::put_ambient,
          outlets::get_outlets, outlets::put_lsl, outlets::put_opentrack, outlets::put_osc, outlets::put_zenoh, outlets::file_start, outlets::file_stop,
          outlets::files, outlets::download,
          profiles::list, profiles::get_profile, profiles::put_profile, profiles::delete_profile, profiles::apply_profile,
          crate::ws::poses, crate::ws::samples),
    components(schemas(ErrorBody, magtrack_acquisition::calibration::SensorDoc, AcquisitionStatus, TrackerStatus, RefineJob, ModeState, TrackMode, OutletsStatus,
        OutletsSettings, OpenTrackSource, ZenohMode)),
    modifiers(&SecurityAddon),
)]
#[derive(Debug)]
pub struct ApiDoc;
