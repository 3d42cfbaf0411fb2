//! A lab's day under `magtrack up` (issue 36): every setting changed through the API is back
//! after a SIGINT and a new start, and after a kill -9 of each service in turn; `--fresh` starts
//! from the configuration; a torn state document gives a warning and the defaults.

use std::path::Path;
use std::process::Child;
use std::time::Duration;

use magtrack_system_tests::{child_pid, free_port, http, namespace, signal, spawn_reading, wait_for};
use rustix::process::Signal;
use serde_json::{Value, json};

/// A running `magtrack up`: its process, gateway address and token.
struct Up {
    child: Child,
    addr: String,
    token: String,
}

impl Up {
    fn start(ns: &str, dir: &Path, extra: &[&str]) -> Up {
        let addr = format!("127.0.0.1:{}", free_port());
        let mut args = vec!["up", "--namespace", ns, "--listen", &addr];
        args.extend(extra);
        let (child, page) = spawn_reading("magtrack", &args, ns, dir, "magtrack: page ");
        let token = page.split("#token=").nth(1).expect("the page URL has the token").to_owned();
        let up = Up { child, addr, token };
        // Every service up and the tracker locked (a gaze reference needs poses).
        up.status_until("the whole system tracking", |s| {
            ["acquisition", "tracker", "outlets"].iter().all(|k| s[k]["alive"] == true)
                && s["tracker"]["status"]["state"] == "tracking"
        });
        up
    }

    fn call(&self, method: &str, path: &str, body: Value) -> Value {
        let body = if body.is_null() { String::new() } else { body.to_string() };
        let (code, reply) =
            http(&self.addr, method, path, &self.token, &body).unwrap_or_else(|| panic!("{method} {path}: no answer"));
        assert_eq!(code, 200, "{method} {path} {body}: {reply}");
        serde_json::from_str(&reply).unwrap_or(Value::Null)
    }

    /// Waits up to 30 s for a status that `ok` accepts; returns it.
    fn status_until(&self, what: &str, ok: impl Fn(&Value) -> bool) -> Value {
        let mut last = Value::Null;
        wait_for(Duration::from_secs(30), || {
            let (code, body) = http(&self.addr, "GET", "/api/v1/status", &self.token, "")?;
            last = serde_json::from_str(&body).ok()?;
            (code == 200 && ok(&last)).then(|| last.clone())
        })
        .unwrap_or_else(|| panic!("{what}: the last status was {last:#}"))
    }

    fn stop(mut self) {
        signal(self.child.id(), Signal::INT);
        let stopped = wait_for(Duration::from_secs(10), || self.child.try_wait().unwrap()).expect("up stops on SIGINT");
        assert!(stopped.success(), "up exits 0: {stopped}");
    }
}

/// What the test sets, as the status and the API show it.
fn settings_of(up: &Up) -> Value {
    let s = up.call("GET", "/api/v1/status", Value::Null);
    json!({
        "rate_hz": s["acquisition"]["status"]["config"]["rate_hz"],
        "calibration": up.call("GET", "/api/v1/calibration", Value::Null),
        "mode": up.call("GET", "/api/v1/tracker/mode", Value::Null)["mode"],
        "filter": up.call("GET", "/api/v1/tracker/filter", Value::Null),
        "structure": up.call("GET", "/api/v1/tracker/structure", Value::Null),
        "gaze_reference": s["tracker"]["status"]["gaze_reference"],
        "opentrack": s["outlets"]["status"]["settings"]["opentrack"],
        "osc": s["outlets"]["status"]["settings"]["osc"],
    })
}

/// The settings once they stay the same for a second (the auto mode may still adopt the
/// magnets' axes into its structure: the structure in effect at the stop is what comes back).
fn settled(up: &Up) -> Value {
    wait_for(Duration::from_secs(20), || {
        let before = settings_of(up);
        std::thread::sleep(Duration::from_secs(1));
        (settings_of(up) == before).then_some(before)
    })
    .expect("the settings settle")
}

/// Where each service says its settings came from.
fn sources_of(status: &Value, service: &str) -> Value {
    status[service]["status"]["saved_state"]["sources"].clone()
}

#[test]
fn every_setting_changed_at_run_time_survives_a_restart_and_kills_and_fresh_starts_anew() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("saved");
    let up = Up::start(&ns, dir.path(), &[]);
    let defaults = settings_of(&up);
    let status = up.call("GET", "/api/v1/status", Value::Null);
    assert_eq!(sources_of(&status, "tracker")["filter"], "default");
    assert_eq!(sources_of(&status, "acquisition")["calibration"], "file", "the simulated board's factory calibration");

    // Set each setting as the page does.
    up.call("PUT", "/api/v1/acquisition/config", json!({"rate_hz": 100}));
    let mut calibration = up.call("GET", "/api/v1/calibration", Value::Null);
    calibration["sensors"][0]["offset_ut"][0] =
        json!(calibration["sensors"][0]["offset_ut"][0].as_f64().unwrap() + 0.25);
    up.call("PUT", "/api/v1/calibration", calibration);
    up.call(
        "PUT",
        "/api/v1/tracker/filter",
        json!({"kind": "one_euro", "min_cutoff_hz": 1.5, "beta": 0.7, "d_cutoff_hz": 3.0}),
    );
    up.status_until("a structure", |s| s["tracker"]["status"]["structure_known"] == true);
    up.call("PUT", "/api/v1/tracker/mode", json!({"mode": "9"}));
    up.call("POST", "/api/v1/tracker/gaze-reference", json!({"samples": 20, "direction": [0.0, 0.0, -1.0]}));
    up.call("PUT", "/api/v1/outlets/opentrack", json!({"enabled": true, "address": "127.0.0.1:4299"}));
    up.call("PUT", "/api/v1/outlets/osc", json!({"enabled": true, "address": "127.0.0.1:9001"}));
    let set = settled(&up);
    for key in ["rate_hz", "calibration", "mode", "filter", "gaze_reference", "opentrack", "osc"] {
        assert_ne!(set[key], defaults[key], "{key} was changed");
    }
    let status = up.call("GET", "/api/v1/status", Value::Null);
    for (service, keys) in [
        ("acquisition", &["board", "calibration"][..]),
        ("tracker", &["mode", "structure", "gaze_reference", "filter"][..]),
        ("outlets", &["opentrack", "osc"][..]),
    ] {
        for key in keys {
            assert_eq!(sources_of(&status, service)[key], "saved", "{service} {key}: {status:#}");
        }
    }
    assert_eq!(sources_of(&status, "outlets")["lsl"], "default");

    // SIGINT, a new start: every setting is back.
    up.stop();
    let up = Up::start(&ns, dir.path(), &[]);
    let rate_back = |s: &Value| s["acquisition"]["status"]["config"]["rate_hz"] == 100;
    up.status_until("the saved rate in effect", rate_back);
    assert_eq!(settings_of(&up), set, "after a restart");

    // kill -9 of each service in turn: each comes back with its settings.
    let pid = up.child.id();
    for name in ["acquisition", "tracker", "outlets", "gateway"] {
        let old = child_pid(pid, &["__service", name]).unwrap_or_else(|| panic!("{name} runs"));
        signal(old, Signal::KILL);
        wait_for(Duration::from_secs(10), || child_pid(pid, &["__service", name]).filter(|p| *p != old))
            .unwrap_or_else(|| panic!("{name} restarted"));
        let key = if name == "gateway" { "acquisition" } else { name };
        up.status_until(&format!("{name} back"), |s| {
            s[key]["alive"] == true && s[key]["status"]["pid"] != old && rate_back(s)
        });
        assert_eq!(settings_of(&up), set, "after kill -9 of {name}");
    }
    up.stop();

    // --fresh: the configuration alone; the old state is kept beside.
    let up = Up::start(&ns, dir.path(), &["--fresh"]);
    let fresh = settings_of(&up);
    for key in ["rate_hz", "mode", "filter", "gaze_reference", "opentrack", "osc"] {
        assert_eq!(fresh[key], defaults[key], "--fresh gives the default {key}");
    }
    // The simulated board's factory calibration again (written anew at each start: its date differs).
    assert_eq!(fresh["calibration"]["sensors"], defaults["calibration"]["sensors"]);
    let state = dir.path().join("state/magtrack").join(&ns);
    let kept = std::fs::read_dir(&state)
        .unwrap()
        .flatten()
        .any(|e| e.file_name().to_string_lossy().starts_with("state.json.before-fresh-"));
    assert!(kept, "the saved state was set aside, not deleted");
    up.call("PUT", "/api/v1/tracker/mode", json!({"mode": "15"}));
    up.stop();

    // A torn document: a warning and the defaults, never a failed start.
    std::fs::write(state.join("state.json"), r#"{"format": "magtrack-state", "version": 1, "sect"#).unwrap();
    let up = Up::start(&ns, dir.path(), &[]);
    assert_eq!(settings_of(&up)["mode"], defaults["mode"]);
    let status = up.call("GET", "/api/v1/status", Value::Null);
    let warning = status["tracker"]["status"]["saved_state"]["warning"].as_str().unwrap_or_default().to_owned()
        + status["acquisition"]["status"]["saved_state"]["warning"].as_str().unwrap_or_default()
        + status["outlets"]["status"]["saved_state"]["warning"].as_str().unwrap_or_default();
    assert!(warning.contains("not JSON") && warning.contains("set aside as"), "{status:#}");
    up.stop();
}

#[test]
fn each_board_gets_its_own_calibration_and_another_boards_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("boards");
    // Two simulated boards: their serial numbers (and their sensors' errors) follow the seed.
    let config = |seed: u64| {
        let path = dir.path().join(format!("board-{seed}.toml"));
        std::fs::write(&path, format!("[board]\nseed = {seed}\n")).unwrap();
        path.display().to_string()
    };
    let (one, two) = (config(1), config(2));
    let serial = |up: &Up| {
        let s = up.call("GET", "/api/v1/status", Value::Null);
        s["acquisition"]["status"]["device_info"]["serial_number"].as_str().unwrap().to_owned()
    };

    // Board 1: its factory calibration says whose it is; a changed one is saved as board 1's.
    let up = Up::start(&ns, dir.path(), &["--config", &one]);
    let s1 = serial(&up);
    let mut mine = up.call("GET", "/api/v1/calibration", Value::Null);
    assert_eq!(mine["board_serial"], s1.as_str());
    mine["sensors"][0]["offset_ut"][0] = json!(mine["sensors"][0]["offset_ut"][0].as_f64().unwrap() + 0.25);
    let applied = up.call("PUT", "/api/v1/calibration", mine.clone());
    assert_eq!(applied["board_serial"], s1.as_str(), "the reply says whose it is");
    up.stop();

    // Board 2 in its place: its own calibration, not board 1's; board 1's is refused.
    let up = Up::start(&ns, dir.path(), &["--config", &two]);
    let s2 = serial(&up);
    assert_ne!(s1, s2);
    let theirs = up.call("GET", "/api/v1/calibration", Value::Null);
    assert_eq!(theirs["board_serial"], s2.as_str());
    assert_ne!(theirs["sensors"], applied["sensors"]);
    let (code, body) = http(&up.addr, "PUT", "/api/v1/calibration", &up.token, &mine.to_string()).unwrap();
    assert_eq!(code, 409, "{body}");
    assert!(body.contains(&s1) && body.contains(&s2) && body.contains("force=true"), "{body}");
    assert_eq!(up.call("GET", "/api/v1/calibration", Value::Null), theirs, "nothing changed");
    up.stop();

    // Board 2 (nothing saved for it) configured with board 1's calibration file: not applied;
    // the nominal conversion, and the status says why.
    let file = dir.path().join("board-1-calibration.json");
    std::fs::write(&file, mine.to_string()).unwrap();
    let two_with_ones = dir.path().join("board-2-with-1s.toml");
    std::fs::write(
        &two_with_ones,
        format!("[board]\nseed = 2\n[acquisition]\ncalibration = {:?}\n", file.display().to_string()),
    )
    .unwrap();
    let up = Up::start(&ns, dir.path(), &["--config", &two_with_ones.display().to_string()]);
    assert_eq!(up.call("GET", "/api/v1/calibration", Value::Null), Value::Null);
    let status = up.call("GET", "/api/v1/status", Value::Null);
    let warning = status["acquisition"]["status"]["calibration_warning"].as_str().unwrap_or_default().to_owned();
    assert!(warning.contains(&format!("board {s1}'s, not this board's ({s2})")), "{status:#}");
    up.stop();
    // Board 1 back: its saved calibration.
    let up = Up::start(&ns, dir.path(), &["--config", &one]);
    assert_eq!(up.call("GET", "/api/v1/calibration", Value::Null), applied);
    let status = up.call("GET", "/api/v1/status", Value::Null);
    assert_eq!(sources_of(&status, "acquisition")["calibration"], "saved");
    assert_eq!(status["acquisition"]["status"]["calibration_warning"], Value::Null);
    up.stop();
}

#[test]
fn a_profile_puts_structure_gaze_reference_and_filter_in_effect_together() {
    let dir = tempfile::tempdir().unwrap();
    let ns = namespace("profiles");
    let up = Up::start(&ns, dir.path(), &[]);
    up.status_until("a structure", |s| s["tracker"]["status"]["structure_known"] == true);
    // Alice's: a filter and a gaze reference, kept as they are in effect.
    let one_euro = json!({"kind": "one_euro", "min_cutoff_hz": 1.5, "beta": 0.7, "d_cutoff_hz": 3.0});
    up.call("PUT", "/api/v1/tracker/filter", one_euro.clone());
    up.call("POST", "/api/v1/tracker/gaze-reference", json!({"samples": 20, "direction": [0.0, 0.0, -1.0]}));
    let alice = up.call("PUT", "/api/v1/profiles/alice", Value::Null);
    assert_eq!(alice["settings"]["filter"], one_euro);
    assert!(
        alice["settings"]["gaze_reference"]["m0"].is_array() && alice["settings"]["structure"].is_object(),
        "{alice:#}"
    );
    // Bob's, given: alice's structure, no gaze reference yet, no filter.
    let bob = json!({"structure": alice["settings"]["structure"], "filter": {"kind": "off"}});
    up.call("PUT", "/api/v1/profiles/bob", bob);
    assert_eq!(up.call("GET", "/api/v1/profiles", Value::Null)["profiles"], json!(["alice", "bob"]));
    // A bad one is refused, naming what is wrong, and nothing is kept.
    let (code, body) =
        http(&up.addr, "PUT", "/api/v1/profiles/carol", &up.token, r#"{"filter": {"kind": "median"}}"#).unwrap();
    assert_eq!(code, 400, "{body}");
    assert!(body.contains("filter"), "{body}");
    let (code, body) = http(&up.addr, "GET", "/api/v1/profiles/carol", &up.token, "").unwrap();
    assert_eq!(code, 404, "{body}");
    assert!(body.contains("alice, bob"), "{body}");

    // Each applied in one step: the first status with the profile's filter has its gaze reference.
    up.call("POST", "/api/v1/profiles/bob/apply", Value::Null);
    let s = up.status_until("bob's filter", |s| s["tracker"]["status"]["filter"]["kind"] == "off");
    assert_eq!(s["tracker"]["status"]["gaze_reference"], false);
    up.call("POST", "/api/v1/profiles/alice/apply", Value::Null);
    let s = up.status_until("alice's filter", |s| s["tracker"]["status"]["filter"]["kind"] == "one_euro");
    assert_eq!(s["tracker"]["status"]["gaze_reference"], true);
    assert_eq!(up.call("GET", "/api/v1/tracker/structure", Value::Null), alice["settings"]["structure"]);
    up.stop();

    // The next start with --profile bob: bob's settings over the saved (alice's).
    let up = Up::start(&ns, dir.path(), &["--profile", "bob"]);
    let s = up.call("GET", "/api/v1/status", Value::Null);
    assert_eq!(
        (s["tracker"]["status"]["filter"]["kind"].clone(), s["tracker"]["status"]["gaze_reference"].clone()),
        (json!("off"), json!(false))
    );
    up.call("DELETE", "/api/v1/profiles/alice", Value::Null);
    assert_eq!(up.call("GET", "/api/v1/profiles", Value::Null)["profiles"], json!(["bob"]));
    up.stop();

    // A profile that is not there stops `up` at once, naming those that are.
    let out = std::process::Command::new(magtrack_system_tests::binary("magtrack"))
        .args(["up", "--namespace", &ns, "--listen", "127.0.0.1:0", "--profile", "nobody"])
        .current_dir(dir.path())
        .env("XDG_STATE_HOME", dir.path().join("state"))
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && err.contains("--profile nobody: no such profile") && err.contains("there are: bob"),
        "{err}"
    );
}
