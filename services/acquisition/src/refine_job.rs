//! The self-calibration job (`refine_start`): a recording refined on its own thread while the
//! main loop streams on; its state, progress and document shared with the main loop, and the
//! document written next to the recording. One job at a time.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use magtrack_physics::{Error as PhysicsError, Geometry, RefineOptions, RefineProgress, Vec3};
use magtrack_wire::control::{
    ControlError, ErrorKind, RefineJob, RefineJobState, RefineProgress as JobProgress, check_recording_name,
};
use serde_json::Value;
use tracing::{info, warn};

use crate::Error;
use crate::calibration::rfc3339;
use crate::offline::recorded_samples;
use crate::recording::{Reader, Record};
use crate::refinement::{RefinementDoc, check_recorded_array};

/// What a job writes next to its recording `NAME`: `NAME.refinement.json`.
pub const REFINEMENT_SUFFIX: &str = ".refinement.json";

/// The job as both threads see it.
#[derive(Debug, Default)]
struct Shared {
    job: RefineJob,
    started: Option<Instant>,
    ended: Option<Instant>,
    /// The finished job's document (state done).
    doc: Option<RefinementDoc>,
}

/// How a job ended other than done.
#[derive(Debug)]
enum Stopped {
    Cancelled,
    Failed(String),
}

/// The job, owned by the main loop.
#[derive(Debug, Default)]
pub struct Refiner {
    shared: Arc<Mutex<Shared>>,
    cancel: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

// A panic on the job thread must not take the main loop's status with it: the state is plain
// data, consistent at every unlock.
fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Refiner {
    /// The job's state now.
    pub fn status(&self) -> RefineJob {
        let shared = lock(&self.shared);
        let mut job = shared.job.clone();
        if let Some(started) = shared.started {
            job.elapsed_s = shared.ended.unwrap_or_else(Instant::now).duration_since(started).as_secs_f64();
        }
        job
    }

    /// The finished job's document, if the last job is done.
    pub fn finished(&self) -> Option<RefinementDoc> {
        lock(&self.shared).doc.clone()
    }

    /// Starts refining `recording` (a file name in `folder`) on `geometry`; `recording_now` is
    /// the recording being written, which cannot be refined before it is stopped.
    pub fn start(
        &mut self,
        folder: &Path,
        recording: &str,
        fixed_positions: bool,
        geometry: &Geometry,
        recording_now: Option<&str>,
    ) -> Result<RefineJob, ControlError> {
        let running = self.status();
        if running.state == RefineJobState::Running {
            return Err(ControlError::new(
                ErrorKind::Conflict,
                format!(
                    "a refinement of {} is running; wait for it or cancel it (refine_cancel) first",
                    running.recording.unwrap_or_default()
                ),
            ));
        }
        check_recording_name(recording).map_err(|e| ControlError { field: Some("recording".into()), ..e })?;
        if recording_now == Some(recording) {
            return Err(ControlError::new(
                ErrorKind::Conflict,
                format!("{recording} is being recorded; stop the recording first"),
            ));
        }
        let path = folder.join(recording);
        // A regular file of the folder only: a symbolic link could point anywhere (and the
        // job writes its document next to what it reads), as the gateway serves no link either.
        if !std::fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_file()) {
            return Err(ControlError::new(
                ErrorKind::NotFound,
                format!(
                    "no recording {recording} in the recordings folder {} (symbolic links are not recordings)",
                    folder.display()
                ),
            ));
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join(); // ended: its state says so
        }
        self.cancel.store(false, Ordering::Relaxed);
        *lock(&self.shared) = Shared {
            job: RefineJob {
                state: RefineJobState::Running,
                recording: Some(recording.to_owned()),
                fixed_positions,
                started_utc: Some(rfc3339(magtrack_wire::clock::utc_ns())),
                progress: Some(JobProgress { stage: "reading".into(), done: 0, total: 0, rms_ut: None }),
                ..RefineJob::default()
            },
            started: Some(Instant::now()),
            ended: None,
            doc: None,
        };
        let (shared, cancel, geometry, name) =
            (self.shared.clone(), self.cancel.clone(), geometry.clone(), recording.to_owned());
        let spawned = std::thread::Builder::new().name("refine".into()).spawn(move || {
            let started = Instant::now();
            let outcome = refine_recording(&path, &name, &geometry, fixed_positions, &cancel, &shared);
            let mut s = lock(&shared);
            s.ended = Some(Instant::now());
            s.job.progress = None;
            match outcome {
                Ok((doc, file)) => {
                    info!(recording = name, file = %file.display(), seconds = started.elapsed().as_secs_f64(), "refinement done");
                    s.job.state = RefineJobState::Done;
                    s.job.refinement = serde_json::to_value(&doc).ok();
                    s.job.file = Some(file.display().to_string());
                    s.doc = Some(doc);
                }
                Err(Stopped::Cancelled) => {
                    info!(recording = name, "refinement cancelled");
                    s.job.state = RefineJobState::Cancelled;
                }
                Err(Stopped::Failed(e)) => {
                    warn!(recording = name, "refinement failed: {e}");
                    s.job.state = RefineJobState::Failed;
                    s.job.error = Some(e);
                }
            }
        });
        match spawned {
            Ok(t) => self.thread = Some(t),
            Err(e) => {
                let mut s = lock(&self.shared);
                s.ended = Some(Instant::now());
                s.job.state = RefineJobState::Failed;
                s.job.error = Some(format!("cannot start the refinement thread: {e}"));
            }
        }
        Ok(self.status())
    }

    /// Asks the running job to stop; it ends cancelled at its next progress report.
    pub fn cancel(&self) -> Result<RefineJob, ControlError> {
        if self.status().state != RefineJobState::Running {
            return Err(ControlError::new(ErrorKind::Conflict, "no refinement is running"));
        }
        self.cancel.store(true, Ordering::Relaxed);
        Ok(self.status())
    }

    /// Cancels a running job and waits for its thread (the service is stopping).
    pub fn stop(&mut self) {
        self.cancel.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The refinement corrects what one board calibration left and is composed with it: samples
/// converted with another (loaded, cleared or fitted during the recording, or a later segment
/// started with another) would be corrected for the wrong one.
fn check_one_calibration(segments: &[PathBuf], first: &Option<Value>) -> crate::Result<()> {
    let first = first.clone().unwrap_or(Value::Null);
    for segment in segments {
        let reader =
            Reader::open(segment).map_err(|e| Error::Recording(format!("cannot read {}: {e:#}", segment.display())))?;
        let name = segment.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if reader.header.calibration.clone().unwrap_or(Value::Null) != first {
            return Err(Error::Recording(format!(
                "segment {name} was recorded with another calibration than the first; {ONE_CALIBRATION}"
            )));
        }
        for record in reader {
            if let Record::Calibration(v) = record
                && v["calibration"] != first
            {
                return Err(Error::Recording(format!("the calibration changed during {name}; {ONE_CALIBRATION}")));
            }
        }
    }
    Ok(())
}

const ONE_CALIBRATION: &str = "refine a recording made with one board calibration throughout";

/// Reads, checks and refines the recording at `path`; writes the document next to it.
fn refine_recording(
    path: &Path,
    name: &str,
    geometry: &Geometry,
    fixed_positions: bool,
    cancel: &AtomicBool,
    shared: &Mutex<Shared>,
) -> Result<(RefinementDoc, PathBuf), Stopped> {
    let recorded = recorded_samples(path).map_err(|e| Stopped::Failed(format!("cannot read {name}: {e:#}")))?;
    if cancel.load(Ordering::Relaxed) {
        return Err(Stopped::Cancelled);
    }
    check_recorded_array(&recorded.header, geometry).map_err(|e| Stopped::Failed(e.to_string()))?;
    check_one_calibration(&recorded.segments, &recorded.header.calibration)
        .map_err(|e| Stopped::Failed(e.to_string()))?;
    let k = geometry.len();
    // Saturated or unreadable sensors carry no field to refine on: such samples are left out,
    // as the tracker leaves them unfitted.
    let samples: Vec<Vec<Vec3>> = recorded
        .samples
        .iter()
        .filter(|s| s.all_sensors_valid() && usize::from(s.sensor_count) == k)
        .map(|s| s.fields_ut().iter().map(|b| Vec3::from(*b)).collect())
        .collect();
    let options = RefineOptions { positions: !fixed_positions, ..RefineOptions::default() };
    let mut report = |p: RefineProgress| {
        let progress = match p {
            RefineProgress::Tracking { done, total } => {
                JobProgress { stage: "tracking".into(), done: done as u64, total: total as u64, rms_ut: None }
            }
            RefineProgress::Iteration { iteration, max, rms_ut } => JobProgress {
                stage: "iteration".into(),
                done: iteration as u64,
                total: max as u64,
                rms_ut: Some(rms_ut),
            },
        };
        lock(shared).job.progress = Some(progress);
        !cancel.load(Ordering::Relaxed)
    };
    let refinement =
        magtrack_physics::refine(geometry, &[&samples], None, &options, &mut report).map_err(|e| match e {
            PhysicsError::Cancelled => Stopped::Cancelled,
            e => Stopped::Failed(e.to_string()),
        })?;
    if let Some(why) = refinement.quality.unexplained() {
        return Err(Stopped::Failed(format!(
            "{why}. Nothing was written (`magtrack calibrate --refine {name} --force` writes it anyway)"
        )));
    }
    let header = recorded.header;
    let doc = RefinementDoc::new(&refinement, geometry, vec![name.to_owned()], header.device_info, header.calibration);
    let file = path.with_file_name(format!("{name}{REFINEMENT_SUFFIX}"));
    let value = serde_json::to_value(&doc).unwrap_or(Value::Null);
    write_atomically(&file, &value).map_err(|e| Stopped::Failed(format!("cannot write {}: {e}", file.display())))?;
    Ok((doc, file))
}

/// Writes `value` to `file` through a hidden temporary file in the same folder and a rename:
/// a reader sees the whole document or none.
fn write_atomically(file: &Path, value: &Value) -> std::io::Result<()> {
    // What the acquisition removes at start if a kill left it.
    let temporary = crate::recording::partial_path(file);
    let text = serde_json::to_string_pretty(value).map_err(std::io::Error::other)?;
    let written = (|| {
        let mut f = std::fs::File::create(&temporary)?;
        f.write_all(text.as_bytes())?;
        f.write_all(b"\n")?;
        f.sync_all()?;
        std::fs::rename(&temporary, file)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    written
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_symbolic_link_is_no_recording_of_the_folder() {
        let dir = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink("/etc/hostname", dir.path().join("link.mtrec")).unwrap();
        let geometry = magtrack_physics::Config::defaults().geometry().unwrap();
        let e = Refiner::default().start(dir.path(), "link.mtrec", false, &geometry, None).unwrap_err();
        assert_eq!(e.kind, ErrorKind::NotFound, "{e:?}");
        assert!(e.detail.contains("link.mtrec"), "{}", e.detail);
    }
}
