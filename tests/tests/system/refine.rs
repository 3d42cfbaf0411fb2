//! The self-calibration's live path through the real binaries — simulator (the `refine` board,
//! residual imperfections its factory calibration does not know) → acquisition → tracker →
//! gateway — driven over REST as a client would: record, `POST /api/v1/calibration/refine`,
//! poll, `PUT` to install (the acquisition's corrections, the tracker's positions and
//! structure); the tracker's live poses fit the board much better afterwards.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use magtrack_system_tests::{namespace, spawn, spawn_reading, stop, wait_for};
use magtrack_wire::payload::POSE_LOCKED;
use magtrack_wire::{Names, ipc};
use serde_json::{Value, json};

const TOKEN: &str = "e2e-token";

/// One HTTP/1.1 request to the gateway at `url` (`http://host:port`): status and JSON body.
fn http(url: &str, method: &str, path: &str, body: Option<&Value>) -> (u16, Value) {
    let address = url.trim_start_matches("http://");
    let mut stream = std::net::TcpStream::connect(address).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let body = body.map(Value::to_string).unwrap_or_default();
    let request = format!(
        "{method} {path} HTTP/1.1\r\nHost: {address}\r\nAuthorization: Bearer {TOKEN}\r\n\
         Content-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(request.as_bytes()).unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).unwrap();
    let (head, body) = response.split_once("\r\n\r\n").unwrap_or_else(|| panic!("no body: {response}"));
    let status: u16 = head.split_whitespace().nth(1).and_then(|s| s.parse().ok()).unwrap();
    assert!(!head.to_ascii_lowercase().contains("transfer-encoding: chunked"), "{head}");
    (status, serde_json::from_str(body).unwrap_or(Value::Null))
}

/// The services of the test, killed if it fails before it stops them (their inherited stderr
/// would keep the test's output open).
struct Services(Vec<std::process::Child>);

impl Drop for Services {
    fn drop(&mut self) {
        for child in &mut self.0 {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn a_recording_refined_over_rest_and_installed_improves_the_live_fits() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ns = namespace("refine");
    let names = Names::new(&ns);
    let (link, calibration, rec) = (d.join("board"), d.join("factory.json"), d.join("rec"));
    let s = |p: &std::path::Path| p.display().to_string();
    let simulator = spawn(
        "magtrack-simulator",
        &[
            "--scenario",
            "refine",
            "--seed",
            "5",
            "--board-seed",
            "21",
            "--speed",
            "10",
            "--link",
            &s(&link),
            "--factory-calibration",
            &s(&calibration),
        ],
        &ns,
        d,
    );
    assert!(wait_for(Duration::from_secs(10), || link.exists().then_some(())).is_some(), "the pty link appears");
    let acquisition = spawn(
        "magtrack-acquisition",
        &["--device", &s(&link), "--calibration", &s(&calibration), "--recordings", &s(&rec)],
        &ns,
        d,
    );
    let tracker = spawn("magtrack-tracker", &[], &ns, d);
    let (gateway, url) = spawn_reading(
        "magtrack-gateway",
        &["--listen", "127.0.0.1:0", "--recordings", &s(&rec), "--token", TOKEN],
        &ns,
        d,
        "listening ",
    );
    let mut services = Services(vec![gateway, tracker, acquisition, simulator]);
    let node = ipc::node("e2e-refine").unwrap();
    let poses = ipc::poses(&node, &names.poses())
        .unwrap()
        .subscriber_builder()
        .buffer_size(ipc::STREAM_BUFFER)
        .create()
        .unwrap();
    // The median RMS residual of the locked 9-parameter poses over `seconds` from the first one
    // (waited for up to 20 s: a relock takes longer on a loaded machine), nT.
    let residual_nt = |seconds: f64| {
        let mut rms = Vec::new();
        let first_by = Instant::now() + Duration::from_secs(20);
        while rms.is_empty() && Instant::now() < first_by {
            while let Some(p) = poses.receive().unwrap() {
                if p.payload().status == POSE_LOCKED && p.payload().mode == 9 {
                    rms.push(p.payload().rms_nt);
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        let end = Instant::now() + Duration::from_secs_f64(seconds);
        while Instant::now() < end {
            while let Some(p) = poses.receive().unwrap() {
                if p.payload().status == POSE_LOCKED && p.payload().mode == 9 {
                    rms.push(p.payload().rms_nt);
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        assert!(rms.len() > 500, "{} locked 9-parameter poses", rms.len());
        median(rms)
    };
    let alive = wait_for(Duration::from_secs(20), || {
        let (_, v) = http(&url, "GET", "/api/v1/status", None);
        (v["acquisition"]["status"]["connected"] == true && v["tracker"]["status"]["state"] == "tracking").then_some(())
    });
    assert!(alive.is_some(), "the services run and the tracker is in lock");

    // ≈ 40 s of device time at ×10.
    let (st, v) = http(&url, "POST", "/api/v1/recordings/start", Some(&json!({"name": "session.mtrec"})));
    assert_eq!(st, 200, "{v}");
    let before_nt = residual_nt(4.0);
    let (st, v) = http(&url, "POST", "/api/v1/recordings/stop", None);
    assert_eq!(st, 200, "{v}");

    let (st, v) = http(&url, "POST", "/api/v1/calibration/refine", Some(&json!({"recording": "session.mtrec"})));
    assert_eq!((st, &v["state"]), (202, &json!("running")), "{v}");
    let job = wait_for(Duration::from_secs(120), || {
        let (_, v) = http(&url, "GET", "/api/v1/calibration/refine", None);
        (v["state"] != "running").then_some(v)
    })
    .expect("the job ends within 120 s");
    assert_eq!(job["state"], "done", "{job}");
    let refinement = &job["refinement"];
    eprintln!("refine over REST: {:.1} s, quality {}", job["elapsed_s"], refinement["quality"]);
    assert!(rec.join("session.mtrec.refinement.json").exists());

    let (st, installed) = http(&url, "PUT", "/api/v1/calibration/refine", None);
    assert_eq!(st, 200, "{installed}");
    assert_eq!(installed["tracker_error"], Value::Null, "{installed}");
    assert_eq!(installed["tracker"]["sensor_offsets_mm"], installed["position_offsets_mm"]);
    // The structure refined with the corrections is the tracker's now.
    let r = &refinement["structure"];
    assert_eq!(installed["structure"]["r12_mm"], r[0][1]);
    let (_, structure) = http(&url, "GET", "/api/v1/tracker/structure", None);
    assert_eq!(structure["r11_mam2"], r[0][0], "{structure}");
    let (_, current) = http(&url, "GET", "/api/v1/calibration", None);
    assert_eq!(current, installed["calibration"]);
    let shown = wait_for(Duration::from_secs(5), || {
        let (_, v) = http(&url, "GET", "/api/v1/status", None);
        let acquisition = v["acquisition"]["status"]["calibration"]["created_utc"] == refinement["created_utc"];
        let tracker = v["tracker"]["status"]["sensor_offsets_mm"] == installed["position_offsets_mm"];
        (acquisition && tracker).then_some(())
    });
    assert!(shown.is_some(), "both statuses show what was installed");

    // The tracker relocks on the corrected stream and array; let the old samples drain first.
    std::thread::sleep(Duration::from_secs(1));
    while poses.receive().unwrap().is_some() {}
    let after_nt = residual_nt(3.0);
    eprintln!("refine over REST: live median RMS residual {before_nt:.1} nT → {after_nt:.1} nT");
    assert!(after_nt < 0.5 * before_nt, "{before_nt} → {after_nt} nT");

    for child in &mut services.0 {
        assert!(stop(child), "a service did not stop on SIGTERM");
    }
}
