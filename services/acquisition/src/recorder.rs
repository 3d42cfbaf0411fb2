//! The recording in progress, a property of the system rather than of one process: its
//! segments (one per acquisition process that wrote it), the marker in the recordings folder
//! that lets the next process continue it, the free-space rule and the stop on a write error.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use magtrack_wire::control::{ControlError, ErrorKind, RecordingState, segment_name, segment_of};
use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use tracing::{info, warn};

use crate::recording::{Header, Writer, sync_dir};

/// The marker of the active recording, in the recordings folder (hidden: it starts with a dot).
pub const MARKER: &str = ".active-recording.json";
/// The marker's `format`.
pub const MARKER_FORMAT: &str = "magtrack-active-recording";
/// How often a running recording checks the free space.
pub const SPACE_CHECK_INTERVAL: Duration = Duration::from_secs(1);
/// Bytes in a MB (the unit of `--min-free-mb`).
pub const BYTES_PER_MB: u64 = 1_000_000;
/// Free space a recording needs to start whatever `--min-free-mb` says (a few seconds of
/// frames): a disk that just filled refuses a start rather than failing it at once.
pub const MIN_START_FREE_BYTES: u64 = 64 * 1024;

/// The marker's content: which recording is active and its last segment.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    /// [`MARKER_FORMAT`].
    pub format: String,
    /// The recording's name (its first segment's file name).
    pub name: String,
    /// The segment opened last.
    pub segment: u32,
}

/// The active recording's marker in `folder`, if there is one (an unreadable one is reported
/// and ignored).
pub fn read_marker(folder: &Path) -> Option<Marker> {
    let path = folder.join(MARKER);
    let text = std::fs::read(&path).ok()?;
    match serde_json::from_slice::<Marker>(&text) {
        Ok(m) if m.format == MARKER_FORMAT => Some(m),
        Ok(m) => {
            warn!(file = %path.display(), format = m.format, "not an active-recording marker; ignored");
            None
        }
        Err(e) => {
            warn!(file = %path.display(), "unreadable active-recording marker ignored: {e}");
            None
        }
    }
}

/// Writes the marker atomically: a temporary file, synced, renamed over the marker.
pub fn write_marker(folder: &Path, marker: &Marker) -> std::io::Result<()> {
    let path = folder.join(MARKER);
    let temp = folder.join(format!("{MARKER}.tmp"));
    let written = (|| {
        let mut f = std::fs::File::create(&temp)?;
        f.write_all(&serde_json::to_vec(marker)?)?;
        f.sync_all()?;
        std::fs::rename(&temp, &path)
    })();
    if written.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    sync_dir(&path);
    written
}

/// Removes the marker: the recording has ended.
pub fn remove_marker(folder: &Path) {
    let path = folder.join(MARKER);
    match std::fs::remove_file(&path) {
        Ok(()) => sync_dir(&path),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => warn!(file = %path.display(), "cannot remove the active-recording marker: {e}"),
    }
}

/// Free space for an unprivileged writer in the filesystem of `folder`, bytes.
pub fn free_bytes(folder: &Path) -> std::io::Result<u64> {
    let st = rustix::fs::statvfs(folder)?;
    Ok(st.f_bavail.saturating_mul(st.f_frsize))
}

/// Whether `e` says the disk (or the quota) is full.
pub fn is_storage_full(e: &std::io::Error) -> bool {
    matches!(e.kind(), std::io::ErrorKind::StorageFull | std::io::ErrorKind::QuotaExceeded)
}

/// The segments of the recording `name` in `folder`, (file, segment number) by number.
pub fn segments_in(folder: &Path, name: &str) -> Vec<(PathBuf, u32)> {
    let mut found = Vec::new();
    if let Ok(entries) = std::fs::read_dir(folder) {
        for e in entries.flatten() {
            if let Some(file) = e.file_name().to_str()
                && let (of, segment) = segment_of(file)
                && of == name
                && e.metadata().is_ok_and(|m| m.is_file())
            {
                found.push((e.path(), segment));
            }
        }
    }
    found.sort_by_key(|(_, k)| *k);
    found
}

/// The segments of the recording `path` is a segment of, in order (`path` may be any of them).
pub fn segment_files(path: &Path) -> Vec<(PathBuf, u32)> {
    let file = path.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    let folder = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let found = segments_in(folder, &segment_of(file).0);
    if found.is_empty() { vec![(path.to_path_buf(), segment_of(file).1)] } else { found }
}

/// The free space a recording may start with (`min_free_bytes`, at least
/// [`MIN_START_FREE_BYTES`]), checked in `folder`.
fn check_space(folder: &Path, min_free_bytes: u64) -> Result<(), ControlError> {
    let min_free_bytes = min_free_bytes.max(MIN_START_FREE_BYTES);
    let free = free_bytes(folder).map_err(|e| {
        ControlError::new(ErrorKind::Internal, format!("{}: cannot read the free space: {e}", folder.display()))
    })?;
    if free < min_free_bytes {
        return Err(ControlError::new(
            ErrorKind::InsufficientStorage,
            format!(
                "{}: {:.3} MB free; a recording needs at least {:.3} MB (--min-free-mb)",
                folder.display(),
                free as f64 / BYTES_PER_MB as f64,
                min_free_bytes as f64 / BYTES_PER_MB as f64
            ),
        ));
    }
    Ok(())
}

/// An error of writing `file` as the control reply says it.
fn write_error(e: &std::io::Error) -> ControlError {
    if is_storage_full(e) {
        ControlError::new(ErrorKind::InsufficientStorage, format!("disk full: {e}"))
    } else {
        ControlError::new(ErrorKind::Internal, format!("write failed: {e}"))
    }
}

/// The recording being written: segment `segment` of `name` in `folder`.
#[derive(Debug)]
pub struct Recorder {
    folder: PathBuf,
    name: String,
    segment: u32,
    min_free_bytes: u64,
    last_space_check: Instant,
    /// The segment's file.
    pub writer: Writer,
}

/// How a recording ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Ended {
    /// Stopped on request: the summary.
    Stopped(Value),
    /// Stopped on a write error: the state to show and the error to answer with.
    Failed(RecordingState, ControlError),
}

impl Recorder {
    /// Opens segment `segment` of the recording `name` in `folder` with `header` (its
    /// `recording` and `segment` filled in here) and marks the recording active. Refused with
    /// `InsufficientStorage` when `folder` has less than `min_free_bytes` free or is full; a
    /// refusal leaves no file behind.
    pub fn start(
        folder: &Path,
        name: &str,
        segment: u32,
        mut header: Header,
        min_free_bytes: u64,
    ) -> Result<Recorder, ControlError> {
        std::fs::create_dir_all(folder)
            .map_err(|e| ControlError::new(ErrorKind::Internal, format!("{}: {e}", folder.display())))?;
        check_space(folder, min_free_bytes)?;
        let file = folder.join(segment_name(name, segment));
        if file.exists() {
            return Err(ControlError::new(
                ErrorKind::Conflict,
                format!("{} exists; choose another name", file.display()),
            ));
        }
        header.recording = Some(name.to_owned());
        header.segment = Some(segment);
        let writer = Writer::create(&file, &header).map_err(|e| write_error(&e))?;
        let marker = Marker { format: MARKER_FORMAT.into(), name: name.to_owned(), segment };
        if let Err(e) = write_marker(folder, &marker) {
            drop(writer);
            let _ = std::fs::remove_file(&file);
            return Err(write_error(&e));
        }
        info!(file = %file.display(), segment, "recording");
        let now = Instant::now();
        Ok(Recorder {
            folder: folder.to_path_buf(),
            name: name.to_owned(),
            segment,
            min_free_bytes,
            last_space_check: now,
            writer,
        })
    }

    /// The state while it records.
    pub fn state(&self) -> RecordingState {
        RecordingState {
            active: true,
            file: Some(self.writer.path().display().to_string()),
            frames: self.writer.frames(),
            bytes: self.writer.bytes(),
            name: Some(self.name.clone()),
            segments: self.segment,
            error: None,
        }
    }

    /// Flushes and syncs on schedule; once a second checks that the free space is at least
    /// half the `--min-free-mb` a start needs (below it the recording stops as on a full disk).
    pub fn tick(&mut self) -> std::io::Result<()> {
        self.writer.tick()?;
        if self.last_space_check.elapsed() >= SPACE_CHECK_INTERVAL {
            self.last_space_check = Instant::now();
            let floor = self.min_free_bytes / 2;
            if let Ok(free) = free_bytes(&self.folder)
                && free < floor
            {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::StorageFull,
                    format!(
                        "{:.1} MB free in {}, below half the --min-free-mb ({:.1} MB)",
                        free as f64 / BYTES_PER_MB as f64,
                        self.folder.display(),
                        floor as f64 / BYTES_PER_MB as f64
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Ends the recording on request: the file finished, the marker removed. A write error
    /// on the way ends it as [`Recorder::fail`] does.
    pub fn stop(mut self) -> Ended {
        let file = self.writer.path().display().to_string();
        let duration_s = self.writer.elapsed().as_secs_f64();
        match self.writer.finish() {
            Ok((frames, bytes)) => {
                remove_marker(&self.folder);
                info!(file, frames, segments = self.segment, "recording stopped");
                Ended::Stopped(json!({
                    "file": file, "frames": frames, "bytes": bytes, "duration_s": duration_s,
                    "name": self.name, "segments": self.segment,
                }))
            }
            Err(e) => self.fail(&e),
        }
    }

    /// Ends the recording on write error `e`: the file cut back to its last complete record,
    /// the marker removed (a restart does not continue it), one warning in the log.
    pub fn fail(self, e: &std::io::Error) -> Ended {
        let file = self.writer.path().display().to_string();
        let (frames, bytes) = match self.writer.abandon() {
            Ok(kept) => kept,
            Err(cut) => {
                warn!(file, "cannot cut the recording back to its last complete record ({cut}); readers stop there");
                (0, 0)
            }
        };
        remove_marker(&self.folder);
        let error = write_error(e);
        warn!(file, frames, segments = self.segment, "recording stopped: {}", error.detail);
        let state = RecordingState {
            active: false,
            file: Some(file),
            frames,
            bytes,
            name: Some(self.name),
            segments: self.segment,
            error: Some(error.detail.clone()),
        };
        Ended::Failed(state, error)
    }
}

#[cfg(test)]
mod tests {
    use std::io::Write;

    use super::*;
    use crate::recording::Reader;

    fn header() -> Header {
        crate::recording::test_header()
    }

    fn files(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> =
            std::fs::read_dir(dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
        names.sort();
        names
    }

    #[test]
    fn dev_full_is_a_full_disk() {
        let Ok(mut full) = std::fs::OpenOptions::new().write(true).open("/dev/full") else {
            eprintln!("skipped: no /dev/full here");
            return;
        };
        let e = full.write_all(b"x").and_then(|()| full.flush()).unwrap_err();
        assert!(is_storage_full(&e), "{e:?}");
        let reply = write_error(&e);
        assert_eq!(reply.kind, ErrorKind::InsufficientStorage);
        assert!(reply.detail.starts_with("disk full: "), "{}", reply.detail);
        let other = write_error(&std::io::Error::from(std::io::ErrorKind::PermissionDenied));
        assert_eq!(other.kind, ErrorKind::Internal);
    }

    #[test]
    fn a_refused_start_leaves_no_file_and_a_start_marks_the_recording() {
        let dir = tempfile::tempdir().unwrap();
        let e = Recorder::start(dir.path(), "a.mtrec", 1, header(), u64::MAX).unwrap_err();
        assert_eq!(e.kind, ErrorKind::InsufficientStorage);
        assert!(e.detail.contains("MB free; a recording needs at least"), "{}", e.detail);
        assert!(files(dir.path()).is_empty(), "{:?}", files(dir.path()));

        let r = Recorder::start(dir.path(), "a.mtrec", 1, header(), 0).unwrap();
        assert_eq!(read_marker(dir.path()).unwrap().name, "a.mtrec");
        assert_eq!(files(dir.path()), [MARKER, "a.mtrec"]);
        drop(r); // as a kill leaves it: the marker stays
        let r = Recorder::start(dir.path(), "a.mtrec", 2, header(), 0).unwrap();
        assert_eq!((r.state().segments, read_marker(dir.path()).unwrap().segment), (2, 2));
        assert!(matches!(r.stop(), Ended::Stopped(v) if v["segments"] == 2));
        assert_eq!(files(dir.path()), ["a.mtrec", "a.seg002.mtrec"]);
        let segments: Vec<u32> = segment_files(&dir.path().join("a.seg002.mtrec")).iter().map(|s| s.1).collect();
        assert_eq!(segments, [1, 2]);
        let h = Reader::open(&dir.path().join("a.seg002.mtrec")).unwrap().header;
        assert_eq!((h.recording.as_deref(), h.segment), (Some("a.mtrec"), Some(2)));
    }

    #[test]
    fn a_failed_recording_is_cut_back_to_its_last_complete_record() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Recorder::start(dir.path(), "a.mtrec", 1, header(), 0).unwrap();
        for i in 0..10 {
            r.writer.write_json(crate::recording::KIND_NOTE, &json!({"text": i})).unwrap();
        }
        r.writer.finish().unwrap();
        let path = r.writer.path().to_path_buf();
        let whole = std::fs::metadata(&path).unwrap().len();
        // Half a record reached the file before the disk filled.
        std::fs::OpenOptions::new().append(true).open(&path).unwrap().write_all(&[7u8; 11]).unwrap();
        let Ended::Failed(state, error) = r.fail(&std::io::Error::from(std::io::ErrorKind::StorageFull)) else {
            panic!("a failure")
        };
        assert_eq!(std::fs::metadata(&path).unwrap().len(), whole);
        assert_eq!((state.active, state.bytes, state.segments), (false, whole, 1));
        assert_eq!(error.kind, ErrorKind::InsufficientStorage);
        assert!(state.error.unwrap().starts_with("disk full: "));
        assert!(read_marker(dir.path()).is_none(), "a failed recording does not continue at a restart");
        let mut reader = Reader::open(&path).unwrap();
        assert_eq!(reader.by_ref().count(), 10);
        assert_eq!(reader.ignored_bytes(), 0);
    }
}
