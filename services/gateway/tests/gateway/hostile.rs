//! Hostile and careless requests (issue 15): absurd structures, bodies beyond a control
//! message, symbolic links in the recordings folder, foreign Host headers, the bearer scheme.

use crate::common;

use axum::body::Body;
use axum::http::{Request, StatusCode, header};
use common::app::{TOKEN, assert_error, call, json_of, raw, setup, setup_config};
use magtrack_gateway::Config;
use serde_json::{Value, json};

fn structure(values: [f64; 6]) -> Value {
    let [r11, r12, r22, r13, r23, r33] = values;
    json!({"format": "magtrack-structure", "version": 1, "r11_mam2": r11, "r12_mm": r12, "r22_mm": r22,
           "r13_mam2": r13, "r23_mam2": r23, "r33_mam2": r33})
}

/// The shipped assembly's ⟨R⟩ (|m1| 2.666, |D| 18.85 mm, |m2| 1.332 mA·m²).
const SHIPPED: [f64; 6] = [2.666, 3.273, 18.564, 0.394, 0.228, 1.252];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_absurd_structure_is_refused_naming_the_field_and_range() {
    let s = setup(true);
    let route = "/api/v1/tracker/structure";
    let (st, v) = call(&s.app, "PUT", route, Some(structure([1e308; 6])), Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "r11_mam2");
    assert!(v["detail"].as_str().unwrap().contains("allowed"), "{v}");
    let cases = [
        // A coplanar triplet: m2 in the plane of m1 and D.
        ([2.666, 3.273, 18.564, 0.394, 0.228, 1e-9], "r33_mam2"),
        // D along m1.
        ([2.666, 18.85, 1e-9, 0.394, 0.228, 1.252], "r22_mm"),
        // A separation of a kilometre.
        ([2.666, 3.273, 1.8e6, 0.394, 0.228, 1.252], "|D|"),
        // m2 of 10 kA·m².
        ([2.666, 3.273, 18.564, 0.394, 0.228, 1e7], "|m2|"),
    ];
    for (values, field) in cases {
        let (st, v) = call(&s.app, "PUT", route, Some(structure(values)), Some(TOKEN)).await;
        assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", field);
    }
    // Nothing reached the tracker; a plausible structure, left- or right-handed, does.
    let requests = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    assert!(requests.iter().all(|r| r["op"] != "put_structure"), "{requests:?}");
    for values in [SHIPPED, [2.666, 3.273, 18.564, 0.394, 0.228, -1.252]] {
        let (st, v) = call(&s.app, "PUT", route, Some(structure(values)), Some(TOKEN)).await;
        assert_eq!(st, StatusCode::OK, "{v}");
    }
}

/// A PUT with a Content-Length, as a real client sends it.
fn put(path: &str, body: String) -> Request<Body> {
    Request::put(path)
        .header(header::CONTENT_LENGTH, body.len())
        .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
        .header(header::CONTENT_TYPE, "application/json")
        .body(Body::from(body))
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_body_beyond_a_control_message_is_413_naming_the_limit() {
    let s = setup(true);
    for (path, format) in
        [("/api/v1/calibration", "magtrack-calibration"), ("/api/v1/tracker/structure", "magtrack-structure")]
    {
        for filler in [20_000, 100_000] {
            let mut doc = if format == "magtrack-structure" {
                structure(SHIPPED)
            } else {
                common::fakes::calibration_doc(format)
            };
            doc["method"] = json!("x".repeat(filler));
            let (st, body, _) = raw(&s.app, put(path, doc.to_string())).await;
            let v = json_of(&body);
            assert_error(st, &v, StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large", "bytes");
            let detail = v["detail"].as_str().unwrap();
            assert!(detail.contains("16384") || detail.contains("65536"), "{path} {filler}: {detail}");
        }
    }
    let requests = s.fakes.as_ref().unwrap().shared.requests.lock().unwrap().clone();
    assert!(requests.is_empty(), "nothing was relayed: {requests:?}");
    // The limits are in the OpenAPI document.
    let (_, v) = call(&s.app, "GET", "/api/openapi.json", None, None).await;
    let text = v["paths"]["/api/v1/calibration"]["put"]["responses"]["413"]["description"].to_string();
    assert!(text.contains("16384") && text.contains("65536"), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn symbolic_links_in_the_recordings_folder_are_not_served() {
    let s = setup(false);
    let dir = s._dir.path();
    std::fs::write(dir.join("real.rec"), b"a recording\n").unwrap();
    std::os::unix::fs::symlink("/etc/hostname", dir.join("link.rec")).unwrap();
    std::os::unix::fs::symlink(dir.join("real.rec"), dir.join("inner.rec")).unwrap();
    for name in ["link.rec", "inner.rec"] {
        let (st, v) = call(&s.app, "GET", &format!("/api/v1/recordings/{name}"), None, None).await;
        assert_error(st, &v, StatusCode::NOT_FOUND, "not_found", name);
    }
    let (st, v) = call(&s.app, "GET", "/api/v1/recordings/real.rec", None, None).await;
    assert_eq!((st, v), (StatusCode::OK, json!("a recording\n")));
    let (_, v) = call(&s.app, "GET", "/api/v1/recordings", None, None).await;
    let names: Vec<&str> = v["recordings"].as_array().unwrap().iter().map(|r| r["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["real.rec"], "{v}");
}

fn with_host(uri: &str, host: Option<&str>) -> Request<Body> {
    let mut b = Request::get(uri);
    if let Some(h) = host {
        b = b.header(header::HOST, h);
    }
    b.body(Body::empty()).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_host_is_misdirected() {
    let config = Config { allowed_hosts: vec!["magtrack.lab".into()], ..Config::default() };
    let s = setup_config(None, config);
    for host in ["evil.example", "evil.example:8750", "localhost:9999", "127.0.0.1.evil.example:8750"] {
        let (st, body, _) = raw(&s.app, with_host("/api/v1/status", Some(host))).await;
        let v = json_of(&body);
        assert_error(st, &v, StatusCode::MISDIRECTED_REQUEST, "misdirected_request", host);
        assert!(v["detail"].as_str().unwrap().contains("localhost:8750"), "{v}");
    }
    for host in [
        None,
        Some("127.0.0.1:8750"),
        Some("localhost:8750"),
        Some("LocalHost:8750"),
        Some("[::1]:8750"),
        Some("magtrack.lab"),
        Some("magtrack.lab:443"),
    ] {
        let (st, body, _) = raw(&s.app, with_host("/api/v1/status", host)).await;
        assert_eq!(st, StatusCode::OK, "{host:?}: {}", String::from_utf8_lossy(&body));
    }
    // The WebSocket handshake too.
    let request = Request::get("/api/v1/stream/poses")
        .header(header::HOST, "evil.example:8750")
        .header(header::CONNECTION, "upgrade")
        .header(header::UPGRADE, "websocket")
        .header(header::SEC_WEBSOCKET_VERSION, "13")
        .header(header::SEC_WEBSOCKET_KEY, "dGhlIHNhbXBsZSBub25jZQ==")
        .body(Body::empty())
        .unwrap();
    let (st, body, _) = raw(&s.app, request).await;
    assert_error(st, &json_of(&body), StatusCode::MISDIRECTED_REQUEST, "misdirected_request", "evil.example");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bearer_scheme_is_case_insensitive() {
    let s = setup(true);
    let reset = |authorization: &str| {
        Request::post("/api/v1/tracker/reset").header(header::AUTHORIZATION, authorization).body(Body::empty()).unwrap()
    };
    for ok in [format!("bearer {TOKEN}"), format!("BEARER   {TOKEN}"), format!("Bearer {TOKEN}")] {
        let (st, body, _) = raw(&s.app, reset(&ok)).await;
        assert_eq!(st, StatusCode::OK, "{ok}: {}", String::from_utf8_lossy(&body));
    }
    for bad in ["bearer".to_owned(), format!("Basic {TOKEN}"), format!("Bearer{TOKEN}"), format!("bearer x{TOKEN}")] {
        let (st, body, _) = raw(&s.app, reset(&bad)).await;
        assert_error(st, &json_of(&body), StatusCode::UNAUTHORIZED, "unauthorized", "Authorization");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn errors_name_the_route_not_the_ipc_operation() {
    let s = setup(true);
    let (st, v) = call(&s.app, "POST", "/api/v1/calibration/finish", None, Some(TOKEN)).await;
    assert_error(st, &v, StatusCode::CONFLICT, "conflict", "POST /api/v1/calibration/start first");
    assert!(!v["detail"].as_str().unwrap().contains("calibration_start"), "{v}");
}

/// Issue 15 item 7: the mode is read as the pose stream spells it (the integers 15 and 9), and
/// `GET /tracker/mode`'s schema describes the `fitting` it returns.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_mode_reads_as_the_stream_spells_it_and_its_schema_has_fitting() {
    let s = setup(true);
    for mode in [json!(9), json!(15), json!("auto"), json!("9")] {
        let (st, v) = call(&s.app, "PUT", "/api/v1/tracker/mode", Some(json!({"mode": mode})), Some(TOKEN)).await;
        assert_eq!(st, StatusCode::OK, "{mode}: {v}");
        assert!(v["fitting"].is_u64(), "{v}");
    }
    for mode in [json!(12), json!("12"), json!(9.5), json!(null)] {
        let (st, v) = call(&s.app, "PUT", "/api/v1/tracker/mode", Some(json!({"mode": mode})), Some(TOKEN)).await;
        assert_error(st, &v, StatusCode::BAD_REQUEST, "invalid_value", "mode");
    }
    let (st, doc) = call(&s.app, "GET", "/api/openapi.json", None, None).await;
    assert_eq!(st, StatusCode::OK);
    let get = &doc["paths"]["/api/v1/tracker/mode"]["get"]["responses"]["200"]["content"]["application/json"]["schema"];
    assert_eq!(get["$ref"], "#/components/schemas/ModeState", "{get}");
    let props = &doc["components"]["schemas"]["ModeState"]["properties"];
    assert!(props["fitting"].is_object() && props["mode"].is_object(), "{props}");
}
