//! The router against in-test fakes, with `tower::ServiceExt::oneshot`.

use crate::common;

use std::sync::atomic::Ordering;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use common::app::{TOKEN, assert_error, call, raw, setup, setup_with};
use common::fakes;
use serde_json::{Value, json};

/// Every state-changing route (method, path, a valid body).
fn state_changing() -> Vec<(&'static str, &'static str, Option<Value>)> {
    vec![
        ("PUT", "/api/v1/acquisition/config", Some(json!({"rate_hz": 100}))),
        ("POST", "/api/v1/acquisition/start", None),
        ("POST", "/api/v1/acquisition/stop", None),
        ("POST", "/api/v1/calibration/start", None),
        ("POST", "/api/v1/calibration/finish", None),
        ("PUT", "/api/v1/calibration", Some(fakes::calibration_doc("put"))),
        ("DELETE", "/api/v1/calibration", None),
        ("POST", "/api/v1/recordings/start", Some(json!({"name": "a.mtrec"}))),
        ("POST", "/api/v1/recordings/stop", None),
        ("POST", "/api/v1/calibration/refine", Some(json!({"recording": "a.mtrec"}))),
        ("DELETE", "/api/v1/calibration/refine", None),
        ("PUT", "/api/v1/calibration/refine", Some(fakes::refinement_doc())),
        ("POST", "/api/v1/calibration/excitation", None),
        ("DELETE", "/api/v1/calibration/excitation", None),
        ("PUT", "/api/v1/tracker/mode", Some(json!({"mode": "9"}))),
        ("POST", "/api/v1/tracker/identify", Some(json!({"samples": 10}))),
        ("DELETE", "/api/v1/tracker/identify", None),
        ("PUT", "/api/v1/tracker/filter", Some(json!({"kind": "one_euro", "beta": 5.0}))),
        ("PUT", "/api/v1/tracker/ambient", Some(json!({"model": "gradient"}))),
        ("POST", "/api/v1/calibration/cancel", None),
        (
            "PUT",
            "/api/v1/tracker/structure",
            Some(json!({"format": "magtrack-structure", "version": 1, "r11_mam2": 2.666, "r12_mm": 3.273,
                        "r22_mm": 18.564, "r13_mam2": 0.394, "r23_mam2": 0.228, "r33_mam2": 1.252})),
        ),
        ("POST", "/api/v1/tracker/gaze-reference", Some(json!({"samples": 5, "direction": [0, 0, 1]}))),
        ("DELETE", "/api/v1/tracker/gaze-reference", None),
        ("POST", "/api/v1/tracker/reset", None),
        ("PUT", "/api/v1/outlets/lsl", Some(json!({"enabled": false}))),
        ("PUT", "/api/v1/outlets/opentrack", Some(json!({"enabled": true, "address": "127.0.0.1:4242"}))),
        ("PUT", "/api/v1/outlets/zenoh", Some(json!({"enabled": false, "connect": ["tcp/127.0.0.1:7447"]}))),
        (
            "PUT",
            "/api/v1/outlets/osc",
            Some(json!({"enabled": false, "pitch_yaw_address": "/tracking/eye/CenterPitchYaw"})),
        ),
        ("POST", "/api/v1/outlets/file/start", Some(json!({"name": "poses.csv"}))),
        ("POST", "/api/v1/outlets/file/stop", None),
    ]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_route_works_against_the_fakes() {
    let s = setup(true);
    let app = &s.app;
    let fakes = s.fakes.as_ref().unwrap();

    let (st, v) = call(app, "GET", "/api/v1/status", None, None).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["acquisition"]["alive"], true, "{v}");
    assert_eq!(v["tracker"]["alive"], true, "{v}");
    assert_eq!(v["tracker"]["status"]["state"], "tracking");
    assert!(v["gateway"]["requests"].as_u64().unwrap() >= 1);
    // What the page's 3-D view and residual readout take from the tracker's status.
    assert_eq!(v["tracker"]["status"]["sensors_mm"].as_array().map(Vec::len), Some(8), "{v}");
    assert!(v["tracker"]["status"]["noise_ut"].as_f64().is_some_and(|n| n > 0.0), "{v}");
    assert_eq!(v["acquisition"]["status"]["calibration_session"], Value::Null, "no session: {v}");

    let (st, v) = call(app, "GET", "/api/v1/acquisition/config", None, None).await;
    assert_eq!((st, v["rate_hz"].as_u64()), (StatusCode::OK, Some(200)), "{v}");
    // The states the fakes start in make the state-changing list valid in order.
    for (method, path, body) in state_changing() {
        let (st, v) = call(app, method, path, body, Some(TOKEN)).await;
        // A refinement runs in the background: accepted, not done.
        let expected =
            if path.ends_with("/refine") && method == "POST" { StatusCode::ACCEPTED } else { StatusCode::OK };
        assert_eq!(st, expected, "{method} {path}: {v}");
    }
    assert_eq!(fakes.config().rate_hz, 100);
    assert!(!fakes.config().streaming);
    let (st, v) =
        call(app, "PUT", "/api/v1/acquisition/config", Some(json!({"range_ut": 200, "filter": 4})), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!((v["rate_hz"].as_u64(), v["range_ut"].as_u64(), v["filter"].as_u64()), (Some(100), Some(200), Some(4)));

    // The refinement installed after the calibration was cleared is in effect.
    let (st, v) = call(app, "GET", "/api/v1/calibration", None, None).await;
    assert_eq!((st, &v["id"]), (StatusCode::OK, &json!("refined")), "{v}");
    let (st, v) = call(app, "GET", "/api/v1/tracker/mode", None, None).await;
    assert_eq!((st, v), (StatusCode::OK, json!({"mode": "9", "fitting": 15})));
    let (st, v) = call(app, "GET", "/api/v1/tracker/structure", None, None).await;
    assert_eq!((st, v["format"].as_str()), (StatusCode::OK, Some("magtrack-structure")));

    // Recording with no body (name generated), listing and download.
    let (st, v) = call(app, "POST", "/api/v1/recordings/start", None, Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = call(app, "GET", "/api/v1/recordings", None, None).await;
    assert_eq!(st, StatusCode::OK);
    let names: Vec<&str> = v["recordings"].as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert!(names.contains(&"a.mtrec") && names.len() == 2, "{v}");
    let request = Request::get("/api/v1/recordings/a.mtrec").body(Body::empty()).unwrap();
    let (st, body, headers) = raw(app, request).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!(body, b"magtrack-recording fake\n");
    assert_eq!(headers[header::CONTENT_TYPE], "application/octet-stream");

    // The page, the OpenAPI document, Swagger UI.
    let (st, body, headers) = raw(app, Request::get("/").body(Body::empty()).unwrap()).await;
    assert_eq!(st, StatusCode::OK);
    assert!(headers[header::CONTENT_TYPE].to_str().unwrap().starts_with("text/html"));
    assert!(String::from_utf8_lossy(&body).contains("magtrack"));
    let (st, body, _) = raw(app, Request::get("/api/docs/").body(Body::empty()).unwrap()).await;
    assert_eq!(st, StatusCode::OK);
    assert!(String::from_utf8_lossy(&body).contains("swagger"), "swagger ui page");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_lists_every_route() {
    let s = setup(false);
    let (st, v) = call(&s.app, "GET", "/api/openapi.json", None, None).await;
    assert_eq!(st, StatusCode::OK);
    assert!(v["openapi"].as_str().unwrap().starts_with("3.1"), "{}", v["openapi"]);
    let paths = v["paths"].as_object().unwrap();
    let mut expected: Vec<(&str, &str)> = state_changing().into_iter().map(|(m, p, _)| (m, p)).collect();
    expected.extend([
        ("GET", "/api/v1/status"),
        ("GET", "/api/v1/acquisition/config"),
        ("GET", "/api/v1/calibration"),
        ("GET", "/api/v1/calibration/refine"),
        ("GET", "/api/v1/calibration/excitation"),
        ("GET", "/api/v1/recordings"),
        ("GET", "/api/v1/recordings/{name}"),
        ("GET", "/api/v1/tracker/mode"),
        ("GET", "/api/v1/tracker/structure"),
        ("GET", "/api/v1/tracker/filter"),
        ("GET", "/api/v1/tracker/ambient"),
        ("GET", "/api/v1/stream/poses"),
        ("GET", "/api/v1/stream/samples"),
        ("GET", "/api/v1/outlets"),
        ("GET", "/api/v1/outlets/file/files"),
        ("GET", "/api/v1/outlets/file/files/{name}"),
        ("GET", "/api/v1/profiles"),
        ("GET", "/api/v1/profiles/{name}"),
        ("PUT", "/api/v1/profiles/{name}"),
        ("DELETE", "/api/v1/profiles/{name}"),
        ("POST", "/api/v1/profiles/{name}/apply"),
    ]);
    for (method, path) in &expected {
        let op = &paths.get(*path).unwrap_or_else(|| panic!("{path} missing"))[method.to_lowercase()];
        assert!(op.is_object(), "{method} {path} missing");
        if *method != "GET" {
            assert_eq!(op["security"], json!([{"bearer": []}]), "{method} {path} security");
        }
    }
    let documented: usize = paths.values().map(|p| p.as_object().unwrap().len()).sum();
    assert_eq!(documented, expected.len(), "no undocumented extras");
    // The refinement job: accepted with its state, which the components describe.
    let refine = &paths["/api/v1/calibration/refine"];
    assert!(refine["post"]["responses"]["202"].is_object(), "{refine}");
    assert!(refine["put"]["requestBody"].is_object(), "{refine}");
    let schemas = &v["components"]["schemas"];
    for name in ["RefineJob", "RefineJobState", "RefineProgress", "RefineBody", "RefineInstalled"] {
        assert!(schemas[name].is_object(), "{name} missing");
    }
    assert_eq!(schemas["RefineJobState"]["enum"], json!(["idle", "running", "done", "failed", "cancelled"]));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn state_changing_routes_need_the_token() {
    let s = setup(true);
    for (method, path, body) in state_changing() {
        for token in [None, Some("wrong"), Some("")] {
            let (st, v) = call(&s.app, method, path, body.clone(), token).await;
            assert_error(st, &v, StatusCode::UNAUTHORIZED, "unauthorized", "Authorization");
        }
    }
    // Nothing reached the fakes.
    assert!(s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().is_empty());
    // GETs are open.
    let (st, _) = call(&s.app, "GET", "/api/v1/tracker/mode", None, None).await;
    assert_eq!(st, StatusCode::OK);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_a_400_naming_the_field() {
    let s = setup(true);
    let app = &s.app;
    let t = Some(TOKEN);
    let cases = [
        ("PUT", "/api/v1/acquisition/config", json!({"rate_hz": 500}), "rate_hz"),
        ("PUT", "/api/v1/acquisition/config", json!({"rate_hz": 0}), "rate_hz"),
        ("PUT", "/api/v1/acquisition/config", json!({"range_ut": 300}), "range_ut"),
        ("PUT", "/api/v1/acquisition/config", json!({"filter": 3}), "filter"),
        ("PUT", "/api/v1/acquisition/config", json!({"rate": 100}), "rate"),
        ("PUT", "/api/v1/acquisition/config", json!({"rate_hz": "fast"}), "rate_hz"),
        ("PUT", "/api/v1/acquisition/config", json!([1, 2]), "body"),
        ("PUT", "/api/v1/tracker/mode", json!({"mode": "12"}), "mode"),
        ("POST", "/api/v1/tracker/identify", json!({"samples": 5}), "samples"),
        ("POST", "/api/v1/tracker/identify", json!({}), "samples"),
        ("POST", "/api/v1/tracker/gaze-reference", json!({"samples": 5, "direction": [0, 0, 0]}), "direction"),
        ("POST", "/api/v1/tracker/gaze-reference", json!({"samples": 0, "direction": [0, 0, 1]}), "samples"),
        ("POST", "/api/v1/tracker/gaze-reference", json!({"samples": 5, "direction": [0, 1]}), "direction"),
        ("POST", "/api/v1/recordings/start", json!({"name": "../etc/passwd"}), "name"),
        ("POST", "/api/v1/recordings/start", json!({"name": ".hidden"}), "name"),
        ("PUT", "/api/v1/calibration", json!([]), "body"),
        ("PUT", "/api/v1/calibration", json!({"format": "other"}), "format"),
        ("PUT", "/api/v1/calibration", json!({"format": "magtrack-calibration"}), "version"),
        (
            "PUT",
            "/api/v1/calibration",
            json!({"format": "magtrack-calibration", "version": 1, "bad": true}),
            "calibration",
        ),
        ("PUT", "/api/v1/tracker/structure", json!({"format": "other", "version": 1}), "format"),
        ("POST", "/api/v1/calibration/refine", json!({"recording": "../etc/passwd"}), "recording"),
        ("POST", "/api/v1/calibration/refine", json!({"recording": "a/b.mtrec"}), "no directories"),
        ("POST", "/api/v1/calibration/refine", json!({}), "recording"),
        ("POST", "/api/v1/calibration/refine", json!({"recording": 5}), "recording"),
        (
            "POST",
            "/api/v1/calibration/refine",
            json!({"recording": "a.mtrec", "fixed_positions": "yes"}),
            "fixed_positions",
        ),
        ("POST", "/api/v1/calibration/refine", json!({"recording": "a.mtrec", "speed": 2}), "speed"),
        ("POST", "/api/v1/calibration/refine", json!([]), "body"),
        ("PUT", "/api/v1/calibration/refine", json!({"format": "magtrack-calibration", "version": 1}), "format"),
        ("PUT", "/api/v1/calibration/refine", json!({"format": "magtrack-calibration-refinement"}), "version"),
        (
            "PUT",
            "/api/v1/calibration/refine",
            json!({"format": "magtrack-calibration-refinement", "version": 1, "bad": true}),
            "refinement",
        ),
        ("PUT", "/api/v1/calibration/refine", json!([1]), "body"),
        // The acquisition's rule, at the gateway: a header alone, a sensor missing.
        (
            "PUT",
            "/api/v1/calibration/refine",
            json!({"format": "magtrack-calibration-refinement", "version": 1}),
            "refinement",
        ),
        (
            "PUT",
            "/api/v1/calibration/refine",
            {
                let mut doc = fakes::refinement_doc();
                doc["sensors"].as_array_mut().unwrap().pop();
                doc
            },
            "7 sensors corrected for 8 positions",
        ),
        ("POST", "/api/v1/recordings/start", json!([1]), "body"),
        ("PUT", "/api/v1/acquisition/config", json!([null, null]), "body"),
        ("PUT", "/api/v1/tracker/filter", json!({"kind": "one_euro", "beta": 101}), "beta"),
        ("PUT", "/api/v1/tracker/filter", json!({"kind": "one_euro", "min_cutoff_hz": 0}), "min_cutoff_hz"),
        ("PUT", "/api/v1/tracker/filter", json!({"kind": "kalman"}), "filter"),
        ("PUT", "/api/v1/tracker/ambient", json!({"model": "quadratic"}), "\"uniform\", \"gradient\", \"auto\""),
        ("PUT", "/api/v1/tracker/ambient", json!({"model": "auto", "order": 2}), "order"),
    ];
    for (method, path, body, field) in cases {
        let (st, v) = call(app, method, path, Some(body.clone()), t).await;
        assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", field);
    }
    // Malformed JSON, a wrong content type, an oversized body.
    let request = |body: &str, ct: &str| {
        Request::put("/api/v1/acquisition/config")
            .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
            .header(header::CONTENT_TYPE, ct)
            .body(Body::from(body.to_owned()))
            .unwrap()
    };
    let (st, body, _) = raw(app, request("{\"rate_hz\": ", "application/json")).await;
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "body");
    let (st, body, _) = raw(app, request("{}", "text/plain")).await;
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_error(st, &v, StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type", "Content-Type");
    let big = format!("{{\"x\": \"{}\"}}", "a".repeat(2 << 20));
    let (st, body, _) = raw(app, request(&big, "application/json")).await;
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(st, StatusCode::PAYLOAD_TOO_LARGE, "{v}");
    assert_eq!(v["error"], "payload_too_large");
    // Traversal in a download.
    for path in ["/api/v1/recordings/..%2F..%2Fetc%2Fpasswd", "/api/v1/recordings/.hidden", "/api/v1/recordings/a%20b"]
    {
        let (st, v) = call(app, "GET", path, None, None).await;
        assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "name");
    }
    // Nothing reached the fake acquisition for the refused config changes.
    let requests = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    assert!(requests.iter().all(|r| r["op"] != "set_config" || r["rate_hz"] != 500), "{requests:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn not_found_conflict_and_method_errors() {
    let s = setup(true);
    let app = &s.app;
    let t = Some(TOKEN);
    let (st, v) = call(app, "GET", "/api/v1/nothing", None, None).await;
    assert_error(st, &v, StatusCode::NOT_FOUND, "not_found", "route");
    let (st, v) = call(app, "GET", "/api/v1/recordings/missing.mtrec", None, None).await;
    assert_error(st, &v, StatusCode::NOT_FOUND, "not_found", "missing.mtrec");
    let (st, v) = call(app, "DELETE", "/api/v1/tracker/gaze-reference", None, t).await;
    assert_error(st, &v, StatusCode::NOT_FOUND, "not_found", "gaze");
    let (st, v) = call(app, "POST", "/api/v1/recordings/stop", None, t).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "not recording");
    let (st, v) = call(app, "POST", "/api/v1/calibration/finish", None, t).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "calibration");
    let (st, v) = call(app, "POST", "/api/v1/recordings/start", Some(json!({"name": "x.mtrec"})), t).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = call(app, "POST", "/api/v1/recordings/start", Some(json!({"name": "y.mtrec"})), t).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "already recording");
    // The list's state is the acquisition's now, not its last status (2 Hz).
    let (_, v) = call(app, "GET", "/api/v1/recordings", None, None).await;
    assert_eq!(v["state"]["active"], true, "{v}");
    let (st, v) = call(app, "POST", "/api/v1/recordings/stop", None, t).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (_, v) = call(app, "GET", "/api/v1/recordings", None, None).await;
    assert_eq!(v["state"]["active"], false, "right after the stop: {v}");
    let (st, v) = call(app, "PATCH", "/api/v1/tracker/mode", None, t).await;
    assert_error(st, &v, StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", "method");
    // The device unplugged: not_connected → 503.
    s.fakes.as_ref().unwrap().shared.connected.store(false, Ordering::Relaxed);
    let (st, v) = call(app, "GET", "/api/v1/acquisition/config", None, None).await;
    assert_error(st, &v, StatusCode::SERVICE_UNAVAILABLE, "not_connected", "not connected");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refinement_jobs_start_run_cancel_and_install() {
    let s = setup(true);
    let app = &s.app;
    let t = Some(TOKEN);
    let route = "/api/v1/calibration/refine";
    let (st, v) = call(app, "GET", route, None, None).await;
    assert_eq!((st, &v["state"]), (StatusCode::OK, &json!("idle")), "{v}");
    let (st, v) = call(app, "POST", route, Some(json!({"recording": "missing.mtrec"})), t).await;
    assert_error(st, &v, StatusCode::NOT_FOUND, "not_found", "missing.mtrec");
    for name in ["slow.mtrec", "quick.mtrec"] {
        std::fs::write(s._dir.path().join(name), b"magtrack-recording fake\n").unwrap();
    }
    let (st, v) = call(app, "POST", route, Some(json!({"recording": "slow.mtrec", "fixed_positions": true})), t).await;
    assert_eq!(st, StatusCode::ACCEPTED, "{v}");
    assert_eq!(
        (&v["state"], &v["recording"], &v["fixed_positions"]),
        (&json!("running"), &json!("slow.mtrec"), &json!(true))
    );
    let (st, v) = call(app, "POST", route, Some(json!({"recording": "quick.mtrec"})), t).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "running");
    let (st, v) = call(app, "PUT", route, None, t).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "no finished refinement");
    let (st, v) = call(app, "DELETE", route, None, t).await;
    assert_eq!((st, &v["state"]), (StatusCode::OK, &json!("cancelled")), "{v}");
    let (st, v) = call(app, "DELETE", route, None, t).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "no refinement is running");

    // A job that finishes, installed without a body: the acquisition's part, then the tracker's.
    let (st, _) = call(app, "POST", route, Some(json!({"recording": "quick.mtrec"})), t).await;
    assert_eq!(st, StatusCode::ACCEPTED);
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    loop {
        let (_, v) = call(app, "GET", route, None, None).await;
        if v["state"] == "done" {
            assert_eq!(v["refinement"]["format"], "magtrack-calibration-refinement", "{v}");
            break;
        }
        assert!(std::time::Instant::now() < deadline, "not done: {v}");
        tokio::time::sleep(std::time::Duration::from_millis(50)).await;
    }
    let (st, v) = call(app, "PUT", route, None, t).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["calibration"]["id"], "refined", "{v}");
    let offsets = json!(vec![[0.01, -0.02, 0.0]; 8]);
    assert_eq!(v["position_offsets_mm"], offsets);
    assert_eq!(v["tracker"]["sensor_offsets_mm"], offsets, "{v}");
    assert_eq!(v["structure"]["method"], "refined", "{v}");
    assert_eq!(v["tracker"]["structure"]["structure"], v["structure"], "the fake tracker's reply: {v}");
    assert_eq!(v["tracker_error"], Value::Null);
    let requests = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    let sent: Vec<&Value> = requests.iter().filter(|r| r["op"] == "put_sensor_offsets").collect();
    assert_eq!(sent, [&json!({"op": "put_sensor_offsets", "offsets_mm": offsets})]);
    let (_, structure) = call(app, "GET", "/api/v1/tracker/structure", None, None).await;
    assert_eq!(structure["method"], "refined", "the tracker took the refined structure");
    // Both installs (the refused one and this) without a body: the job's document.
    let installs: Vec<&Value> = requests.iter().filter(|r| r["op"] == "refine_install").collect();
    assert_eq!(installs, [&json!({"op": "refine_install", "refinement": null}); 2]);
    // The tracker's status shows the offsets in effect.
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    let (_, v) = call(app, "GET", "/api/v1/status", None, None).await;
    assert_eq!(v["tracker"]["status"]["sensor_offsets_mm"], offsets, "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refinement_installs_without_the_tracker_and_says_so() {
    let s = setup_with(Some(fakes::Options { tracker: false, ..Default::default() }));
    let doc = fakes::refinement_doc();
    let (st, v) = call(&s.app, "PUT", "/api/v1/calibration/refine", Some(doc.clone()), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["calibration"]["id"], "refined", "the acquisition's part is done: {v}");
    assert_eq!(v["tracker"], Value::Null);
    let error = v["tracker_error"].as_str().unwrap_or_else(|| panic!("no tracker_error: {v}"));
    assert!(
        error.contains("magtrack-tracker is not running")
            && error.contains("neither the sensor positions nor the structure"),
        "{error}"
    );
    let requests = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    assert_eq!(requests, [json!({"op": "refine_install", "refinement": doc})]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_service_is_a_503() {
    let s = setup(false);
    let started = std::time::Instant::now();
    let (st, v) = call(&s.app, "GET", "/api/v1/acquisition/config", None, None).await;
    assert_eq!(v, json!({"error": "service_unavailable", "detail": "magtrack-acquisition is not running"}));
    assert_eq!(st, StatusCode::SERVICE_UNAVAILABLE);
    let (st, v) = call(&s.app, "POST", "/api/v1/tracker/reset", None, Some(TOKEN)).await;
    assert_eq!(st, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(v["detail"], "magtrack-tracker is not running");
    assert!(started.elapsed() < std::time::Duration::from_secs(3), "{:?}", started.elapsed());
    let (st, v) = call(&s.app, "GET", "/api/v1/status", None, None).await;
    assert_eq!(st, StatusCode::OK);
    assert_eq!((v["acquisition"]["alive"].as_bool(), v["tracker"]["alive"].as_bool()), (Some(false), Some(false)));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_handshake_checks() {
    let s = setup(false);
    let ws = |uri: &str, origin: Option<&str>| {
        let mut b = Request::get(uri)
            .header(header::CONNECTION, "upgrade")
            .header(header::UPGRADE, "websocket")
            .header(header::SEC_WEBSOCKET_VERSION, "13")
            .header(header::SEC_WEBSOCKET_KEY, "dGhlIHNhbXBsZSBub25jZQ==");
        if let Some(o) = origin {
            b = b.header(header::ORIGIN, o);
        }
        b.body(Body::empty()).unwrap()
    };
    for path in ["/api/v1/stream/poses", "/api/v1/stream/samples"] {
        let (st, body, _) = raw(&s.app, ws(path, Some("http://evil.example"))).await;
        let v: Value = serde_json::from_slice(&body).unwrap();
        assert_error(st, &v, StatusCode::FORBIDDEN, "forbidden", "evil.example");
        let (st, body, _) = raw(&s.app, ws(&format!("{path}?token=nope"), None)).await;
        let v: Value = serde_json::from_slice(&body).unwrap();
        assert_error(st, &v, StatusCode::UNAUTHORIZED, "unauthorized", "token");
        let (st, body, _) = raw(&s.app, ws(&format!("{path}?decimate=0"), Some("http://127.0.0.1:8750"))).await;
        let v: Value = serde_json::from_slice(&body).unwrap();
        assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "decimate");
        // A plain GET is not a handshake.
        let (st, v) = call(&s.app, "GET", path, None, None).await;
        assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "WebSocket");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn outlets_are_set_checked_and_their_files_download() {
    let s = setup(true);
    let app = &s.app;
    let (st, v) = call(app, "GET", "/api/v1/outlets", None, None).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let names: Vec<&str> = v["outlets"].as_array().unwrap().iter().map(|o| o["name"].as_str().unwrap()).collect();
    assert_eq!(names, magtrack_wire::outlets::OUTLET_NAMES);
    // A bad address names the field and what is allowed, and changes nothing.
    let (st, v) = call(app, "PUT", "/api/v1/outlets/osc", Some(json!({"address": "nowhere"})), Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "HOST:PORT");
    let (st, v) = call(app, "PUT", "/api/v1/outlets/osc", Some(json!({"port": 9000})), Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "unknown field `port`");
    let (st, v) =
        call(app, "PUT", "/api/v1/outlets/osc", Some(json!({"enabled": true, "address": "[::1]:9001"})), Some(TOKEN))
            .await;
    assert_eq!((st, &v["enabled"], &v["target"]), (StatusCode::OK, &json!(true), &json!("[::1]:9001")), "{v}");
    // A partial PUT changes only the keys it names: the address and a Zenoh `listen` stay.
    let (st, v) = call(app, "PUT", "/api/v1/outlets/osc", Some(json!({"enabled": false})), Some(TOKEN)).await;
    assert_eq!((st, &v["enabled"], &v["target"]), (StatusCode::OK, &json!(false), &json!("[::1]:9001")), "{v}");
    let listen = json!(["tcp/127.0.0.1:0"]);
    let (st, v) = call(app, "PUT", "/api/v1/outlets/zenoh", Some(json!({"listen": listen})), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = call(app, "PUT", "/api/v1/outlets/zenoh", Some(json!({"samples": false})), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (_, v) = call(app, "GET", "/api/v1/outlets", None, None).await;
    let zenoh = &v["settings"]["zenoh"];
    assert_eq!((&zenoh["listen"], &zenoh["samples"]), (&listen, &json!(false)), "{zenoh}");
    let (st, v) = call(app, "PUT", "/api/v1/outlets/lsl", Some(json!({"field": true})), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = call(app, "PUT", "/api/v1/outlets/lsl", Some(json!({"filtered": false})), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (_, v) = call(app, "GET", "/api/v1/outlets", None, None).await;
    assert_eq!(
        (&v["settings"]["lsl"]["field"], &v["settings"]["lsl"]["filtered"]),
        (&json!(true), &json!(false)),
        "{v}"
    );
    // The pose filter likewise; a change of kind starts from that kind's defaults.
    let filter = |body: Value| call(app, "PUT", "/api/v1/tracker/filter", Some(body), Some(TOKEN));
    let (st, v) = filter(json!({"kind": "one_euro", "beta": 5.0})).await;
    assert_eq!((st, &v["beta"], &v["min_cutoff_hz"]), (StatusCode::OK, &json!(5.0), &json!(2.0)), "{v}");
    let (st, v) = filter(json!({"kind": "one_euro", "min_cutoff_hz": 3.0})).await;
    assert_eq!((st, &v["beta"], &v["min_cutoff_hz"]), (StatusCode::OK, &json!(5.0), &json!(3.0)), "{v}");
    let (st, v) = filter(json!({"kind": "off"})).await;
    assert_eq!((st, &v["kind"]), (StatusCode::OK, &json!("off")), "{v}");
    let (st, v) = filter(json!({"kind": "one_euro", "d_cutoff_hz": 30.0})).await;
    assert_eq!((st, &v["beta"], &v["d_cutoff_hz"]), (StatusCode::OK, &json!(17.0), &json!(30.0)), "{v}");
    let (st, v) = filter(json!({"beta": 1.0})).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "kind");
    // liblsl is chosen by the configuration file only.
    let (st, v) =
        call(app, "PUT", "/api/v1/outlets/lsl", Some(json!({"enabled": true, "library": "/tmp/x.so"})), Some(TOKEN))
            .await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "unknown field `library`");
    // A poses file: started, stopped, listed, downloaded; a second start of the same name conflicts.
    let (st, v) = call(app, "POST", "/api/v1/outlets/file/start", Some(json!({"name": "p.csv"})), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = call(app, "POST", "/api/v1/outlets/file/start", None, Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "stop it first");
    let (st, v) = call(app, "POST", "/api/v1/outlets/file/stop", None, Some(TOKEN)).await;
    assert_eq!((st, &v["rows"]), (StatusCode::OK, &json!(0)), "{v}");
    let (st, v) = call(app, "POST", "/api/v1/outlets/file/start", Some(json!({"name": "p.csv"})), Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "exists");
    let (st, v) = call(app, "GET", "/api/v1/outlets/file/files", None, None).await;
    assert_eq!((st, &v["files"][0]["name"]), (StatusCode::OK, &json!("p.csv")), "{v}");
    let (st, body, _) = raw(app, Request::get("/api/v1/outlets/file/files/p.csv").body(Body::empty()).unwrap()).await;
    assert_eq!(st, StatusCode::OK);
    assert!(String::from_utf8(body).unwrap().starts_with("seq,t_s,rx_mm"));
    let (st, v) = call(app, "GET", "/api/v1/outlets/file/files/..%2Fx", None, None).await;
    assert_eq!(st, StatusCode::BAD_REQUEST, "{v}");
    // The OpenAPI patterns are the contract's.
    let (_, doc) = call(app, "GET", "/api/openapi.json", None, None).await;
    let schemas = &doc["components"]["schemas"];
    // The status documents list what the page reads (a flattened part makes the schema an allOf).
    for (schema, field) in
        [("AcquisitionStatus", "calibration_session"), ("TrackerStatus", "sensors_mm"), ("TrackerStatus", "noise_ut")]
    {
        let s = &schemas[schema];
        let parts = s["allOf"].as_array().cloned().unwrap_or_else(|| vec![s.clone()]);
        assert!(parts.iter().any(|p| p["properties"][field].is_object()), "{schema}.{field}: {s}");
    }
    assert!(schemas["CalibrationProgress"]["properties"]["coverage"].is_object(), "{}", schemas["CalibrationProgress"]);
    assert_eq!(
        schemas["OpenTrackSettings"]["properties"]["address"]["pattern"],
        magtrack_wire::outlets::ADDRESS_PATTERN
    );
    assert_eq!(schemas["OscSettings"]["properties"]["address"]["pattern"], magtrack_wire::outlets::ADDRESS_PATTERN);
    // The filter's bounds are physics' (its one-euro variant: the object with min_cutoff_hz).
    let text = doc["components"]["schemas"]["FilterKind"].to_string();
    let kind: serde_json::Value = serde_json::from_str(&text).unwrap();
    let one_euro = kind["oneOf"]
        .as_array()
        .unwrap_or_else(|| panic!("FilterKind: {kind}"))
        .iter()
        .find(|v| v["properties"]["min_cutoff_hz"].is_object())
        .unwrap_or_else(|| panic!("no one_euro variant: {kind}"));
    use magtrack_physics::filter::{BETA, D_CUTOFF_HZ, MIN_CUTOFF_HZ};
    for (name, (lo, hi)) in [("min_cutoff_hz", MIN_CUTOFF_HZ), ("beta", BETA), ("d_cutoff_hz", D_CUTOFF_HZ)] {
        let p = &one_euro["properties"][name];
        assert_eq!((p["minimum"].as_f64(), p["maximum"].as_f64()), (Some(lo), Some(hi)), "{name}: {p}");
    }
    // A new recording's or poses file's name: the contract's pattern.
    for (schema, field) in [("RecordingStart", "name"), ("FileStart", "name")] {
        let p = &schemas[schema]["properties"][field];
        let pattern = p["pattern"].as_str().or_else(|| p["oneOf"][0]["pattern"].as_str());
        let pattern =
            pattern.or_else(|| p["anyOf"].as_array().and_then(|a| a.iter().find_map(|x| x["pattern"].as_str())));
        assert_eq!(pattern, Some(magtrack_wire::control::NEW_RECORDING_NAME_PATTERN), "{schema}.{field}: {p}");
    }
    // A list's pattern is its items'.
    let connect = &schemas["ZenohSettings"]["properties"]["connect"];
    assert_eq!(connect["items"]["pattern"], magtrack_wire::outlets::ENDPOINT_PATTERN, "{connect}");
    assert_eq!(connect["maxItems"], magtrack_wire::outlets::MAX_ENDPOINTS, "{connect}");
    assert_eq!(
        schemas["OscSettings"]["properties"]["pitch_yaw_address"]["pattern"],
        magtrack_wire::outlets::OSC_ADDRESS_PATTERN
    );
}

/// The value of a link's runtime expression (`$response.body`, `$response.body#/pointer`,
/// `$request.body#/pointer`), or of an object of them, after a request `request` answered
/// `response`; a literal is itself.
fn link_value(expression: &Value, request: &Value, response: &Value) -> Value {
    match expression {
        Value::String(s) if s.starts_with('$') => {
            let (source, pointer) = s.split_once('#').unwrap_or((s, ""));
            let body = match source {
                "$response.body" => response,
                "$request.body" => request,
                other => panic!("expression {other} not handled here"),
            };
            body.pointer(pointer).cloned().unwrap_or_else(|| panic!("{s}: nothing at {pointer} in {body}"))
        }
        Value::Object(m) => m.iter().map(|(k, v)| (k.clone(), link_value(v, request, response))).collect(),
        other => other.clone(),
    }
}

/// Issue 15 (stateful phase): the create → read/stop/delete flows are OpenAPI links of the
/// document — each link's target exists and takes the parameters the link gives — and they
/// work: a link followed against the fakes, with the values its expressions take from the
/// real replies, reaches its target (200, or 202 for a refinement). Fails if the links go.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn openapi_links_state_the_flows_and_they_work() {
    let s = setup(true);
    let app = &s.app;
    let (_, doc) = call(app, "GET", "/api/openapi.json", None, None).await;
    // operationId → (method, path, operation).
    let mut operations = std::collections::BTreeMap::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            if let Some(id) = op["operationId"].as_str() {
                operations.insert(id.to_owned(), (method.to_uppercase(), path.clone(), op.clone()));
            }
        }
    }
    let link_of = |from: &str, status: &str, name: &str| -> Value {
        let (_, _, op) = &operations[from];
        op["responses"][status]["links"][name].clone()
    };
    // Every link of the table is in the document; its target exists and has its parameters.
    let table = magtrack_gateway::api::openapi::links();
    assert!(table.len() >= 30, "{} links", table.len());
    for l in &table {
        let link = link_of(l.from, l.status, l.name);
        assert_eq!(link["operationId"], l.to, "{}.{}: {link}", l.from, l.name);
        let (_, path, target) = &operations[l.to];
        for (name, _) in l.parameters {
            assert!(path.contains(&format!("{{{name}}}")), "{}.{}: {path} has no {name}", l.from, l.name);
            let declared = target["parameters"].as_array().is_some_and(|ps| ps.iter().any(|p| p["name"] == *name));
            assert!(declared, "{}.{}: {} declares no {name}", l.from, l.name, l.to);
        }
        assert!(
            l.body.is_none() || target.get("requestBody").is_some(),
            "{}.{}: {} takes no body",
            l.from,
            l.name,
            l.to
        );
    }
    // The flows the API offers, named here so that dropping one from the table fails.
    for (from, status, name, to) in [
        ("recording_start", "200", "DownloadRecording", "recording_download"),
        ("recording_start", "200", "StopRecording", "recording_stop"),
        ("recording_stop", "200", "DownloadRecording", "recording_download"),
        ("recording_stop", "200", "RefineRecording", "refine_start"),
        ("recordings", "200", "DownloadRecording", "recording_download"),
        ("refine_start", "202", "RefineProgress", "refine_status"),
        ("refine_start", "202", "CancelRefinement", "refine_cancel"),
        ("calibration_start", "200", "SessionProgress", "status"),
        ("calibration_start", "200", "CancelSession", "calibration_cancel"),
        ("calibration_start", "200", "FinishSession", "calibration_finish"),
        ("calibration_finish", "200", "InstallCalibration", "calibration_put"),
        ("calibration_put", "200", "RemoveCalibration", "calibration_delete"),
        ("identify", "200", "CancelIdentify", "cancel_identify"),
        ("identify", "200", "InstallStructure", "put_structure"),
        ("set_gaze", "200", "ClearGazeReference", "clear_gaze"),
        ("file_start", "200", "DownloadFile", "download"),
        ("file_start", "200", "StopFile", "file_stop"),
        ("files", "200", "DownloadFile", "download"),
        ("get_filter", "200", "SetFilter", "put_filter"),
        ("get_mode", "200", "SetMode", "put_mode"),
        ("get_config", "200", "SetConfig", "put_config"),
        ("get_outlets", "200", "SetOpentrack", "put_opentrack"),
    ] {
        assert_eq!(link_of(from, status, name)["operationId"], to, "{from} {status} {name}");
    }

    // Followed, in this order: (source operation, its body, link, the status its target answers).
    let flows: Vec<(&str, Option<Value>, &str, StatusCode)> = vec![
        ("recording_start", Some(json!({"name": "l.mtrec"})), "DownloadRecording", StatusCode::OK),
        ("recording_stop", None, "DownloadRecording", StatusCode::OK),
        ("recording_start", None, "StopRecording", StatusCode::OK),
        ("recording_start", Some(json!({"name": "m.mtrec"})), "ListRecordings", StatusCode::OK),
        ("recording_stop", None, "RefineRecording", StatusCode::ACCEPTED),
        ("refine_status", None, "InstallRefinement", StatusCode::CONFLICT),
        ("recordings", None, "DownloadRecording", StatusCode::OK),
        ("calibration_start", None, "CancelSession", StatusCode::OK),
        ("calibration_start", None, "SessionProgress", StatusCode::OK),
        ("calibration_finish", None, "InstallCalibration", StatusCode::OK),
        ("calibration_put", Some(fakes::calibration_doc("put")), "RemoveCalibration", StatusCode::OK),
        ("identify", Some(json!({"samples": 10})), "InstallStructure", StatusCode::OK),
        ("file_start", Some(json!({"name": "f.csv"})), "DownloadFile", StatusCode::OK),
        ("file_stop", None, "ListFiles", StatusCode::OK),
        ("files", None, "DownloadFile", StatusCode::OK),
        ("get_filter", None, "SetFilter", StatusCode::OK),
        ("get_mode", None, "SetMode", StatusCode::OK),
        ("get_config", None, "SetConfig", StatusCode::OK),
        ("get_outlets", None, "SetLsl", StatusCode::OK),
        ("get_outlets", None, "SetOpentrack", StatusCode::OK),
        ("get_outlets", None, "SetOsc", StatusCode::OK),
        ("get_outlets", None, "SetZenoh", StatusCode::OK),
    ];
    for (from, body, name, expected) in flows {
        let (method, path, op) = &operations[from];
        let (st, response) = call(app, method, path, body.clone(), Some(TOKEN)).await;
        assert!(st.is_success(), "{method} {path}: {st} {response}");
        let link = link_of(from, st.as_str(), name);
        assert!(link.is_object(), "{from} {st}: no link {name}: {}", op["responses"][st.as_str()]);
        let request = body.unwrap_or(Value::Null);
        let (target_method, target_path, _) = &operations[link["operationId"].as_str().unwrap()];
        let mut uri = target_path.clone();
        for (param, expression) in link["parameters"].as_object().into_iter().flatten() {
            let value = link_value(expression, &request, &response);
            uri = uri.replace(&format!("{{{param}}}"), value.as_str().unwrap());
        }
        let target_body = link.get("requestBody").map(|b| link_value(b, &request, &response));
        let (st, v) = call(app, target_method, &uri, target_body, Some(TOKEN)).await;
        assert_eq!(st, expected, "{from} → {name}: {target_method} {uri}: {v}");
    }
    // What the links carried arrived: the calibration the finish returned is installed, then removed.
    let (_, v) = call(app, "GET", "/api/v1/calibration", None, None).await;
    assert_eq!(v, Value::Null, "removed by RemoveCalibration: {v}");
}

/// Issue 15 (schemathesis: "mostly rejected generated data"): each structure entry's and each
/// calibration value's range alone is in the schema, from the constants the rules use
/// (`magtrack_physics::structure::check_plausible`, `calibration::check_correction`); and an
/// ill-conditioned calibration (invertible: det 1) is refused here, naming the sensor and the
/// limit, without being relayed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_document_ranges_are_the_rules_constants() {
    use magtrack_physics::calibration::{GAIN, MAX_CONDITION, MAX_OFFSET_UT};
    use magtrack_physics::structure::{MIN_NON_COPLANARITY, STRUCTURE_MOMENT_MAM2 as M, STRUCTURE_SEPARATION_MM as D};
    let s = setup(true);
    let (_, doc) = call(&s.app, "GET", "/api/openapi.json", None, None).await;
    let schemas = &doc["components"]["schemas"];
    let body =
        &doc["paths"]["/api/v1/tracker/structure"]["put"]["requestBody"]["content"]["application/json"]["schema"];
    assert_eq!(body["$ref"], "#/components/schemas/StructureFile", "{body}");
    let props = &schemas["StructureFile"]["properties"];
    let range = |p: &Value| (p["minimum"].as_f64(), p["maximum"].as_f64());
    for (field, lo, hi) in [
        ("r11_mam2", *M.start(), *M.end()),
        ("r12_mm", -D.end(), *D.end()),
        ("r22_mm", MIN_NON_COPLANARITY * D.start(), *D.end()),
        ("r13_mam2", -M.end(), *M.end()),
        ("r23_mam2", -M.end(), *M.end()),
        ("r33_mam2", -M.end(), *M.end()),
    ] {
        assert_eq!(range(&props[field]), (Some(lo), Some(hi)), "{field}: {}", props[field]);
    }
    let required: Vec<&str> =
        schemas["StructureFile"]["required"].as_array().unwrap().iter().filter_map(Value::as_str).collect();
    assert!(required.contains(&"r33_mam2") && required.contains(&"format"), "{required:?}");

    let body = &doc["paths"]["/api/v1/calibration"]["put"]["requestBody"]["content"]["application/json"]["schema"];
    assert_eq!(body["$ref"], "#/components/schemas/CalibrationDoc", "{body}");
    let sensors = &schemas["CalibrationDoc"]["properties"]["sensors"];
    assert_eq!((sensors["minItems"].as_u64(), sensors["maxItems"].as_u64()), (Some(8), Some(8)), "{sensors}");
    let sensor = &schemas["SensorDoc"]["properties"];
    assert_eq!(range(&sensor["offset_ut"]["items"]), (Some(-MAX_OFFSET_UT), Some(MAX_OFFSET_UT)), "{sensor}");
    assert_eq!(range(&sensor["matrix"]["items"]["items"]), (Some(-GAIN.end()), Some(*GAIN.end())), "{sensor}");
    assert_eq!(range(&sensor["index"]), (Some(0.0), Some(7.0)), "{sensor}");
    let text = sensor["matrix"]["description"].as_str().unwrap();
    assert!(text.contains(&format!("at most {MAX_CONDITION}")), "{text}");

    let mut cal = fakes::calibration_doc("ill");
    cal["sensors"][2]["matrix"] = json!([[1000.0, 0.0, 0.0], [0.0, 0.001, 0.0], [0.0, 0.0, 1.0]]);
    let (st, v) = call(&s.app, "PUT", "/api/v1/calibration", Some(cal), Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "sensor 2: matrix: gains");
    let mut cal = fakes::calibration_doc("offset");
    cal["sensors"][6]["offset_ut"] = json!([0.0, 0.0, 600.0]);
    let (st, v) = call(&s.app, "PUT", "/api/v1/calibration", Some(cal), Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "sensor 6: offset_ut: 600");
    let relayed = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    assert!(!relayed.iter().any(|r| r["op"] == "calibration_load"), "{relayed:?}");
    let (st, v) = call(&s.app, "PUT", "/api/v1/calibration", Some(fakes::calibration_doc("ok")), Some(TOKEN)).await;
    assert_eq!((st, &v["id"]), (StatusCode::OK, &json!("ok")), "{v}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn profiles_are_kept_applied_and_deleted_with_the_token() {
    let s = setup(true);
    let app = &s.app;
    for (method, path) in
        [("PUT", "/api/v1/profiles/p1"), ("POST", "/api/v1/profiles/p1/apply"), ("DELETE", "/api/v1/profiles/p1")]
    {
        let (st, v) = call(app, method, path, None, None).await;
        assert_error(st, &v, StatusCode::UNAUTHORIZED, "unauthorized", "Authorization");
    }
    // Kept from what the tracker has in effect, then one given; a bad name is named.
    let (st, v) = call(app, "PUT", "/api/v1/profiles/p1", None, Some(TOKEN)).await;
    assert_eq!(
        (st, v["format"].as_str(), v["name"].as_str()),
        (StatusCode::OK, Some("magtrack-profile"), Some("p1")),
        "{v}"
    );
    let given = json!({"filter": {"kind": "off"}});
    let (st, v) = call(app, "PUT", "/api/v1/profiles/p2", Some(given), Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["settings"], json!({"structure": null, "gaze_reference": null, "filter": {"kind": "off"}}));
    let (st, v) = call(app, "PUT", "/api/v1/profiles/.hidden", None, Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "a profile name is 1–64 characters");
    let (st, v) = call(app, "PUT", "/api/v1/profiles/p3", Some(json!({"mode": "9"})), Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "allowed: structure, gaze_reference, filter");
    let (st, v) = call(app, "GET", "/api/v1/profiles", None, None).await;
    assert_eq!((st, v["profiles"].clone()), (StatusCode::OK, json!(["p1", "p2"])), "{v}");
    // Applied through the tracker; deleted; then not found, naming those there are.
    let (st, v) = call(app, "POST", "/api/v1/profiles/p2/apply", None, Some(TOKEN)).await;
    assert_eq!((st, v["filter"].clone()), (StatusCode::OK, json!({"kind": "off"})), "{v}");
    let (st, _) = call(app, "DELETE", "/api/v1/profiles/p2", None, Some(TOKEN)).await;
    assert_eq!(st, StatusCode::OK);
    let (st, v) = call(app, "POST", "/api/v1/profiles/p2/apply", None, Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::NOT_FOUND, "not_found", "there are: p1");
}

/// The self-calibration wizard's measure is relayed to the tracker: started and stopped with
/// the token, read without it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_excitation_measure_is_relayed_to_the_tracker() {
    let s = setup(true);
    let app = &s.app;
    for method in ["POST", "DELETE"] {
        let (st, v) = call(app, method, "/api/v1/calibration/excitation", None, None).await;
        assert_error(st, &v, StatusCode::UNAUTHORIZED, "unauthorized", "Authorization");
    }
    let (st, v) = call(app, "POST", "/api/v1/calibration/excitation", None, Some(TOKEN)).await;
    assert_eq!((st, v["running"].as_bool()), (StatusCode::OK, Some(true)), "{v}");
    let (st, v) = call(app, "GET", "/api/v1/calibration/excitation", None, None).await;
    assert_eq!((st, v["kinds"].is_array(), v["enough"].as_bool()), (StatusCode::OK, true, Some(false)), "{v}");
    let (st, v) = call(app, "DELETE", "/api/v1/calibration/excitation", None, Some(TOKEN)).await;
    assert_eq!((st, v["running"].as_bool()), (StatusCode::OK, Some(false)), "{v}");
    let relayed = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    let ops: Vec<&str> = relayed.iter().filter_map(|r| r["op"].as_str()).collect();
    assert_eq!(ops, ["excitation_start", "excitation_status", "excitation_stop"], "{relayed:?}");
}

/// The ambient model is read and chosen through the tracker; the status carries it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_ambient_model_is_read_and_chosen() {
    let s = setup(true);
    let app = &s.app;
    let (st, v) = call(app, "GET", "/api/v1/tracker/ambient", None, None).await;
    assert_eq!((st, v["model"].as_str()), (StatusCode::OK, Some("auto")), "{v}");
    let (st, v) = call(app, "PUT", "/api/v1/tracker/ambient", Some(json!({"model": "uniform"})), Some(TOKEN)).await;
    assert_eq!(
        (st, v["model"].as_str(), v["gradient_in_use"].as_bool()),
        (StatusCode::OK, Some("uniform"), Some(false))
    );
    let relayed = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    assert!(relayed.contains(&json!({"op": "set_ambient", "model": "uniform"})), "{relayed:?}");
}
