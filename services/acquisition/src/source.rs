//! Sources of frames: a serial device (or pty) read on its own thread, and a recording
//! replayed on its own thread. Both feed one std channel of `Event`s that the main loop
//! drains: iceoryx2 ports are not `Send`, so they all stay on the main thread, and a blocking
//! serial read can never delay a control reply or a status by more than one loop turn.

use std::io::{Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::thread::JoinHandle;
use std::time::Duration;

use magtrack_board::{CorruptReason, Decoded, Decoder, Packet};
use magtrack_wire::clock::{monotonic_ns, utc_ns};
use serialport::TTYPort;
use tracing::debug;

use magtrack_wire::control::AcquisitionConfig;
use serde_json::Value;

use crate::Error;
use crate::calibration::Calibration;
use crate::recording::{Reader, Record};

/// How long a serial read blocks before it looks at the stop flag.
const READ_TIMEOUT: Duration = Duration::from_millis(20);

/// What a source thread tells the main loop. `link` is the connection's generation, so
/// events of a link already dropped are recognised and ignored.
#[derive(Debug, Clone)]
pub enum Event {
    /// A good packet, with the host time of the read that completed it.
    Packet { link: u64, packet: Packet, host_monotonic_ns: u64, host_utc_ns: u64 },
    /// A frame dropped by the decoder.
    Corrupt { link: u64, reason: CorruptReason },
    /// The device went away (read error, EOF, hang-up).
    Closed { link: u64, why: String },
    /// The settings in force at a replayed segment's start (its header's; sent first).
    ReplayHeader { config: AcquisitionConfig, calibration: Option<Box<Calibration>> },
    /// A configuration record of the replayed recording.
    ReplayConfig { config: AcquisitionConfig },
    /// A calibration record of the replayed recording (`None`: the calibration was cleared).
    ReplayCalibration { calibration: Option<Box<Calibration>> },
    /// Any other record of the replayed recording.
    Replay { record: Record },
    /// The replay reached the end of the recording (`ignored` bytes of torn tail).
    ReplayEnd { ignored: u64, error: Option<String> },
}

/// An open device: the writer half here, the reader thread feeding the channel.
#[derive(Debug)]
pub struct DeviceLink {
    /// Generation of this link.
    pub id: u64,
    /// The path it was opened from.
    pub path: PathBuf,
    writer: TTYPort,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl DeviceLink {
    /// Opens `path` (non-exclusive: the simulator holds its pty slave open too) and starts
    /// the reader thread.
    pub fn open(path: &Path, id: u64, events: SyncSender<Event>) -> std::io::Result<DeviceLink> {
        let port = serialport::new(path.to_string_lossy(), 115_200)
            .timeout(READ_TIMEOUT)
            .exclusive(false)
            .open_native()
            .map_err(std::io::Error::other)?;
        let reader = port.try_clone_native().map_err(std::io::Error::other)?;
        let stop = Arc::new(AtomicBool::new(false));
        let thread = std::thread::Builder::new().name("acq-serial".into()).spawn({
            let stop = stop.clone();
            move || read_loop(reader, id, &events, &stop)
        })?;
        Ok(DeviceLink { id, path: path.to_path_buf(), writer: port, stop, thread: Some(thread) })
    }

    /// Writes `bytes` in full.
    pub fn send(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        self.writer.write_all(bytes)?;
        self.writer.flush()
    }
}

impl Drop for DeviceLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn read_loop(mut port: TTYPort, link: u64, events: &SyncSender<Event>, stop: &AtomicBool) {
    let mut decoder = Decoder::new();
    let mut buf = [0u8; 4096];
    while !stop.load(Ordering::Relaxed) {
        match port.read(&mut buf) {
            Ok(0) => {
                let _ = events.send(Event::Closed { link, why: "end of file".into() });
                return;
            }
            Ok(n) => {
                let host_monotonic_ns = monotonic_ns();
                let host_utc_ns = utc_ns();
                let mut gone = false;
                decoder.push_each(&buf[..n], |item| {
                    let event = match item {
                        Decoded::Packet(packet) => Event::Packet { link, packet, host_monotonic_ns, host_utc_ns },
                        Decoded::Corrupt { reason } => Event::Corrupt { link, reason },
                    };
                    gone |= !gone && !send_or_stop(events, event, stop);
                });
                if gone {
                    return;
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::TimedOut | std::io::ErrorKind::Interrupted) => {}
            Err(e) => {
                debug!("serial read: {e}");
                let _ = events.send(Event::Closed { link, why: e.to_string() });
                return;
            }
        }
    }
}

/// Sends `event`, waiting while the channel is full unless `stop` is set; false when the
/// event could not be delivered (the receiver is gone or the link is stopping).
fn send_or_stop(events: &SyncSender<Event>, mut event: Event, stop: &AtomicBool) -> bool {
    loop {
        match events.try_send(event) {
            Ok(()) => return true,
            Err(TrySendError::Full(back)) => {
                if stop.load(Ordering::Relaxed) {
                    return false;
                }
                event = back;
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(TrySendError::Disconnected(_)) => return false,
        }
    }
}

/// A recorded configuration, checked.
fn recorded_config(value: Value) -> crate::Result<AcquisitionConfig> {
    serde_json::from_value(value).map_err(|e| Error::Config(e.to_string()))
}

/// A recorded calibration (null: none), checked by the rule every calibration passes.
fn recorded_calibration(value: Value) -> crate::Result<Option<Box<Calibration>>> {
    Calibration::from_recorded(value)
        .map(|c| c.map(Box::new))
        .map_err(|e| Error::Calibration(format!("an invalid calibration: {e}")))
}

/// Replays `path` (every segment of its recording) on a thread: every record in order, DATA records paced by their recorded
/// host monotonic times unless `fast`. Ends with `ReplayEnd`. A malformed recorded configuration
/// or calibration (the header's or a record's) ends the replay there with an error naming the
/// file and the record: going on with the previous settings would publish wrongly converted or
/// uncalibrated samples that look right, which a lab must not get unnoticed. Without
/// `recorded_calibrations` (a `--calibration` given overrides them) they are neither read nor checked.
pub fn spawn_replay(
    path: PathBuf,
    fast: bool,
    recorded_calibrations: bool,
    events: SyncSender<Event>,
    stop: Arc<AtomicBool>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new().name("acq-replay".into()).spawn(move || {
        let start = monotonic_ns();
        let mut first: Option<u64> = None;
        let mut ignored = 0;
        // Every segment in order, each announced by its header.
        for (file, _) in crate::recorder::segment_files(&path) {
            let mut reader = match Reader::open(&file) {
                Ok(r) => r,
                Err(e) => {
                    let _ = events.send(Event::ReplayEnd { ignored, error: Some(format!("{e:#}")) });
                    return;
                }
            };
            let fail = |what: String| {
                let _ = events.send(Event::ReplayEnd { ignored, error: Some(format!("{}: {what}", file.display())) });
            };
            let header = &reader.header;
            let calibration = header.calibration.clone().filter(|_| recorded_calibrations).unwrap_or(Value::Null);
            let settings = recorded_config(header.config.clone())
                .and_then(|config| recorded_calibration(calibration).map(|c| (config, c)));
            let (config, calibration) = match settings {
                Ok(s) => s,
                Err(why) => return fail(format!("the header's settings: {why}; the replay stops")),
            };
            if !send_or_stop(&events, Event::ReplayHeader { config, calibration }, &stop) {
                return;
            }
            for (index, record) in reader.by_ref().enumerate() {
                if stop.load(Ordering::Relaxed) {
                    return;
                }
                let event = match record {
                    Record::Config(v) => recorded_config(v["config"].clone())
                        .map(|config| Event::ReplayConfig { config })
                        .map_err(|why| ("configuration", why)),
                    Record::Calibration(v) if recorded_calibrations => recorded_calibration(v["calibration"].clone())
                        .map(|calibration| Event::ReplayCalibration { calibration })
                        .map_err(|why| ("calibration", why)),
                    record => Ok(Event::Replay { record }),
                };
                let event = match event {
                    Ok(e) => e,
                    // Records are numbered from 1 after the header, as a reader of the format counts them.
                    Err((kind, why)) => return fail(format!("record {} ({kind}): {why}; the replay stops", index + 1)),
                };
                if let (false, Event::Replay { record: Record::Data { host_monotonic_ns, .. } }) = (fast, &event) {
                    let t0 = *first.get_or_insert(*host_monotonic_ns);
                    let due = start + host_monotonic_ns.saturating_sub(t0);
                    loop {
                        let now = monotonic_ns();
                        if now >= due || stop.load(Ordering::Relaxed) {
                            break;
                        }
                        std::thread::sleep(Duration::from_nanos((due - now).min(50_000_000)));
                    }
                }
                if !send_or_stop(&events, event, &stop) {
                    return;
                }
            }
            ignored += reader.ignored_bytes();
        }
        let _ = events.send(Event::ReplayEnd { ignored, error: None });
    })
}

#[cfg(test)]
mod tests {
    use serde_json::json;

    use super::*;
    use crate::recording::{KIND_CALIBRATION, KIND_CONFIG, KIND_NOTE, Writer, test_header};

    /// The replay of a recording whose third record is `bad` (of `kind`): its last event.
    fn replay_end(kind: u8, bad: Value, recorded_calibrations: bool) -> (PathBuf, Option<String>) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.mtrec");
        let config = json!({"rate_hz": 100, "range_ut": 200, "filter": 1, "streaming": true});
        let mut w =
            Writer::create(&path, &crate::recording::Header { config: config.clone(), ..test_header() }).unwrap();
        w.write_json(KIND_NOTE, &json!({"text": "start"})).unwrap();
        w.write_json(KIND_CONFIG, &json!({"epoch": 1, "config": config})).unwrap();
        w.write_json(kind, &bad).unwrap();
        w.finish().unwrap();
        let (tx, rx) = std::sync::mpsc::sync_channel(64);
        spawn_replay(path.clone(), true, recorded_calibrations, tx, Arc::default()).unwrap().join().unwrap();
        let events: Vec<Event> = rx.try_iter().collect();
        match events.last() {
            Some(Event::ReplayEnd { error, .. }) => (path, error.clone()),
            other => panic!("the replay ends with ReplayEnd: {other:?}"),
        }
    }

    #[test]
    fn a_malformed_recorded_calibration_or_configuration_stops_the_replay_naming_it() {
        let bad_calibration = json!({"epoch": 2, "calibration": {"format": "magtrack-calibration", "version": 1}});
        let (path, error) = replay_end(KIND_CALIBRATION, bad_calibration.clone(), true);
        let error = error.expect("the replay fails");
        assert!(error.contains(&path.display().to_string()) && error.contains("record 3 (calibration)"), "{error}");
        let (_, error) = replay_end(KIND_CONFIG, json!({"epoch": 2, "config": {"rate_hz": "fast"}}), true);
        assert!(error.as_deref().is_some_and(|e| e.contains("record 3 (configuration)")), "{error:?}");
        // A --calibration given overrides the recorded ones: they are not read.
        assert_eq!(replay_end(KIND_CALIBRATION, bad_calibration, false).1, None);
        // A cleared calibration (null) is no error.
        assert_eq!(replay_end(KIND_CALIBRATION, json!({"epoch": 2, "calibration": null}), true).1, None);
    }
}
