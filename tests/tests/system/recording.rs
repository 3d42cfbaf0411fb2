//! A full disk while recording, for real: the recordings folder on a small tmpfs, filled by the
//! recording. The recording stops at its last complete frame, the status says why within 1 s,
//! the sample stream goes on at its rate, start and stop answer 507, nothing empty is listed.
//! Needs root (mount); skipped with the reason otherwise, unless CI=true, where it fails.

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use magtrack_system_tests::{binary, namespace, spawn, spawn_reading, stop, wait_for};
use magtrack_wire::{Names, ipc};
use serde_json::{Value, json};

const TOKEN: &str = "disk-token";

/// The samples received: when, and their sequence number.
type Received = Vec<(Instant, u64)>;

/// A tmpfs mounted on a folder, unmounted when dropped.
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    /// Mounts a tmpfs of `size` on `dir`, or says why it cannot.
    fn mount(dir: &Path, size: &str) -> Result<Tmpfs, String> {
        if !rustix::process::geteuid().is_root() {
            return Err("not root: mounting a tmpfs needs root".into());
        }
        std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .output()
            .map_err(|e| format!("cannot run mount: {e}"))?;
        if !out.status.success() {
            return Err(format!("mount failed: {}", String::from_utf8_lossy(&out.stderr).trim()));
        }
        Ok(Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        // Lazy: a child a failed assertion left running may still hold a file there.
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// One HTTP/1.1 request to the gateway at `addr`: (status, JSON body or null).
fn http(addr: &str, method: &str, path: &str, body: Option<Value>) -> (u16, Value) {
    let body = body.map(|b| b.to_string()).unwrap_or_default();
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nAuthorization: Bearer {TOKEN}\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    )
    .unwrap();
    let mut reply = String::new();
    s.read_to_string(&mut reply).unwrap();
    let status = reply.get(9..12).and_then(|c| c.parse().ok()).unwrap_or(0);
    let body = reply.split_once("\r\n\r\n").map(|(_, b)| b).unwrap_or("");
    (status, serde_json::from_str(body).unwrap_or(Value::Null))
}

/// Fills the filesystem of `dir` with a hidden file until `leave` bytes are free.
fn fill(dir: &Path, leave: u64) {
    let path = dir.join(".filler");
    let mut f = std::fs::File::create(&path).unwrap();
    let chunk = vec![0u8; 64 * 1024];
    while f.write_all(&chunk).and_then(|()| f.flush()).is_ok() {}
    let len = f.metadata().unwrap().len();
    f.set_len(len.saturating_sub(leave)).unwrap();
}

#[test]
fn a_full_disk_stops_the_recording_cleanly_and_the_stream_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rec = d.join("rec");
    let _tmpfs = match Tmpfs::mount(&rec, "2m") {
        Ok(t) => t,
        Err(why) if std::env::var("CI").as_deref() == Ok("true") => panic!("CI=true and {why}"),
        Err(why) => {
            eprintln!("disk full: skipped: {why}");
            return;
        }
    };
    // Room for about 10 s of recording at 200 Sa/s (94 B a frame).
    fill(&rec, 190_000);
    let ns = namespace("diskfull");
    let names = Names::new(&ns);
    let s = |p: &Path| p.display().to_string();
    let link = d.join("board");
    let mut simulator = spawn("magtrack-simulator", &["--scenario", "static", "--link", &s(&link)], &ns, d);
    assert!(wait_for(Duration::from_secs(10), || link.exists().then_some(())).is_some(), "the simulator's link");
    // The acquisition's log, to count its warnings. --min-free-mb 0: the disk really fills.
    let log_path = d.join("acquisition.log");
    let mut acquisition = Command::new(binary("magtrack-acquisition"))
        .args(["--device", &s(&link), "--recordings", &s(&rec), "--min-free-mb", "0"])
        .current_dir(d)
        .env("MAGTRACK_NAMESPACE", &ns)
        .env("RUST_LOG", "warn")
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log_path).unwrap())
        .spawn()
        .unwrap();
    let (mut gateway, url) = spawn_reading(
        "magtrack-gateway",
        &["--listen", "127.0.0.1:0", "--recordings", &s(&rec), "--token", TOKEN],
        &ns,
        d,
        "listening ",
    );
    let addr = url.trim_start_matches("http://").to_owned();

    let node = ipc::node("e2e-diskfull").unwrap();
    let samples = ipc::samples(&node, &names.samples()).unwrap().subscriber_builder().create().unwrap();
    let mut seqs: Received = Vec::new();
    let mut drain = |seqs: &mut Received| {
        while let Some(x) = samples.receive().unwrap() {
            seqs.push((Instant::now(), x.payload().seq));
        }
    };
    let until = |seqs: &mut Received, t: Duration, drain: &mut dyn FnMut(&mut Received)| {
        let end = Instant::now() + t;
        while Instant::now() < end {
            drain(seqs);
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    assert!(
        wait_for(Duration::from_secs(15), || {
            drain(&mut seqs);
            (seqs.len() > 200).then_some(())
        })
        .is_some(),
        "samples flow"
    );
    let before = seqs.len();
    until(&mut seqs, Duration::from_secs(2), &mut drain);
    let rate_before = (seqs.len() - before) as f64 / 2.0;

    let (code, reply) = http(&addr, "POST", "/api/v1/recordings/start", Some(json!({"name": "full.mtrec"})));
    assert_eq!(code, 200, "start: {reply}");
    let started = Instant::now();
    let file = rec.join("full.mtrec");
    // Until the status says the recording stopped: when did the file last grow?
    let (mut last_size, mut last_growth) = (0, Instant::now());
    let state = loop {
        drain(&mut seqs);
        let size = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        if size > last_size {
            (last_size, last_growth) = (size, Instant::now());
        }
        let (code, list) = http(&addr, "GET", "/api/v1/recordings", None);
        assert_eq!(code, 200, "{list}");
        if list["state"]["error"].is_string() {
            break list["state"].clone();
        }
        assert!(started.elapsed() < Duration::from_secs(40), "the disk never filled: {list}");
        std::thread::sleep(Duration::from_millis(10));
    };
    let shown_after = last_growth.elapsed();
    let full_at = seqs.len();
    assert_eq!(state["active"], false, "{state}");
    assert!(state["error"].as_str().unwrap().starts_with("disk full: "), "{state}");
    assert!(shown_after <= Duration::from_secs(1), "the status showed the error {shown_after:?} after the disk filled");

    until(&mut seqs, Duration::from_secs(2), &mut drain);
    let rate_after = (seqs.len() - full_at) as f64 / 2.0;
    assert!((rate_after - rate_before).abs() <= 0.03 * rate_before, "rate {rate_before} → {rate_after} Sa/s");
    let gaps = seqs.windows(2).filter(|w| w[1].1 != w[0].1 + 1).count();
    assert_eq!(gaps, 0, "the sample stream has gaps");

    let (code, reply) = http(&addr, "POST", "/api/v1/recordings/start", Some(json!({"name": "again.mtrec"})));
    assert_eq!((code, reply["error"].as_str()), (507, Some("insufficient_storage")), "start on a full disk: {reply}");
    let (code, stop_reply) = http(&addr, "POST", "/api/v1/recordings/stop", None);
    assert_eq!(code, 507, "stop after the disk filled: {stop_reply}");
    let (code, list) = http(&addr, "GET", "/api/v1/recordings", None);
    assert_eq!(code, 200);
    let files = list["recordings"].as_array().unwrap();
    assert_eq!(files.len(), 1, "only the recording is listed: {list}");
    assert!(files.iter().all(|f| f["bytes"].as_u64() > Some(0)), "an empty file is listed: {list}");
    let on_disk: Vec<String> = std::fs::read_dir(&rec)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n != ".filler")
        .collect();
    assert_eq!(on_disk, ["full.mtrec"], "nothing else in the folder");

    assert!(stop(&mut gateway), "the gateway did not stop on SIGTERM");
    magtrack_system_tests::signal(acquisition.id(), rustix::process::Signal::TERM);
    let _ = acquisition.wait();
    assert!(stop(&mut simulator), "the simulator did not stop on SIGTERM");
    let log = std::fs::read_to_string(&log_path).unwrap();
    let warnings = log.lines().filter(|l| l.contains("WARN") && l.contains("recording")).count();
    assert_eq!(warnings, 1, "one warning for the one state change:\n{log}");

    let recorded = magtrack_acquisition::recorded_samples(&file).unwrap();
    assert_eq!(recorded.ignored_bytes, 0, "the file ends at a record boundary");
    let kept: Vec<u64> = recorded.samples.iter().map(|s| s.seq).collect();
    assert!(kept.windows(2).all(|w| w[1] == w[0] + 1), "the recording is whole up to its end");
    eprintln!(
        "disk full: {} frames ({} B) recorded before the disk filled, error shown {:.0} ms after the file last grew, \
         rate {rate_before} → {rate_after} Sa/s, no gap; start and stop 507",
        kept.len(),
        state["bytes"],
        shown_after.as_secs_f64() * 1e3
    );
}
