//! A poses CSV written as the poses come: the columns of `magtrack track` (`magtrack_wire::csv`,
//! with the UTC column), whole rows only reaching the file (each write ends at a row's end, so
//! a kill leaves every complete row readable), written at least every `FLUSH_EVERY`.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use magtrack_wire::Pose;
use magtrack_wire::csv::{pose_record, poses_header};

/// The longest a complete row waits in memory before it is written to the file.
pub const FLUSH_EVERY: Duration = Duration::from_millis(100);
/// Rows held in memory at most before a write, bytes.
const BUFFER_BYTES: usize = 64 * 1024;

/// An open poses file.
#[derive(Debug)]
pub struct PoseFile {
    path: PathBuf,
    file: File,
    /// The rows not yet written, encoded into memory by one writer until they are.
    pending: csv::Writer<Vec<u8>>,
    pending_rows: u64,
    rows: u64,
    last_write: Instant,
}

/// A writer of rows into memory: one per write to the file, not one per row (a writer and its
/// buffers made for every row cost more than the row).
fn row_writer() -> csv::Writer<Vec<u8>> {
    csv::Writer::from_writer(Vec::with_capacity(BUFFER_BYTES))
}

/// The rows `writer` holds, whole (its buffer is flushed into them).
fn rows_of(writer: csv::Writer<Vec<u8>>) -> std::io::Result<Vec<u8>> {
    writer.into_inner().map_err(|e| std::io::Error::other(e.to_string()))
}

impl PoseFile {
    /// Creates `folder/name` (the folder too), refusing a file that exists, and writes the header.
    pub fn create(folder: &Path, name: &str, now: Instant) -> std::io::Result<Self> {
        std::fs::create_dir_all(folder)?;
        let path = folder.join(name);
        let mut file = File::options().write(true).create_new(true).open(&path)?;
        let mut header = row_writer();
        header.write_record(poses_header())?;
        file.write_all(&rows_of(header)?)?;
        Ok(Self { path, file, pending: row_writer(), pending_rows: 0, rows: 0, last_write: now })
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Rows written or pending.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Adds the row of `pose` (`field_model`: the tracker's); writes the pending rows when due.
    pub fn push(&mut self, pose: &Pose, field_model: &str, now: Instant) -> std::io::Result<()> {
        self.pending.write_record(pose_record(pose, pose.device_time_us as f64 * 1e-6, field_model).fields())?;
        self.pending_rows += 1;
        self.rows += 1;
        self.write_if_due(now)
    }

    /// Writes the pending rows if the oldest has waited `FLUSH_EVERY` or the buffer is full.
    pub fn write_if_due(&mut self, now: Instant) -> std::io::Result<()> {
        if self.pending_rows > 0
            && (now.duration_since(self.last_write) >= FLUSH_EVERY || self.pending.get_ref().len() >= BUFFER_BYTES)
        {
            self.write_pending(now)?;
        }
        Ok(())
    }

    fn write_pending(&mut self, now: Instant) -> std::io::Result<()> {
        self.last_write = now;
        self.pending_rows = 0;
        let rows = rows_of(std::mem::replace(&mut self.pending, row_writer()))?;
        self.file.write_all(&rows)
    }

    /// Writes what is pending and syncs the file to the disk.
    pub fn close(mut self, now: Instant) -> std::io::Result<u64> {
        self.write_pending(now)?;
        self.file.sync_all()?;
        Ok(self.rows)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pose without a lock, as the tracker publishes one.
    fn pose(seq: u64) -> Pose {
        Pose {
            seq,
            device_time_us: seq * 5000,
            sample_host_utc_ns: 1_765_000_000_000_000_000,
            rms_nt: 40.0,
            iterations: 3,
            status: magtrack_wire::payload::POSE_NO_LOCK,
            ..Pose::unfitted(15)
        }
    }

    #[test]
    fn rows_reach_the_file_within_the_flush_period_and_an_existing_file_is_kept() {
        let dir = tempfile::tempdir().unwrap();
        let t0 = Instant::now();
        let mut f = PoseFile::create(dir.path(), "a.csv", t0).unwrap();
        f.push(&pose(1), "finite", t0).unwrap();
        let text = std::fs::read_to_string(dir.path().join("a.csv")).unwrap();
        assert_eq!(text.lines().count(), 1, "only the header before the flush period");
        f.push(&pose(2), "finite", t0 + FLUSH_EVERY).unwrap();
        let text = std::fs::read_to_string(dir.path().join("a.csv")).unwrap();
        assert_eq!(text.lines().count(), 3);
        assert!(text.ends_with('\n'));
        let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
        assert_eq!(header, poses_header());
        // … host_utc_ns, then residual_sigma (empty without a lock), disturbed and gradient.
        assert!(text.lines().nth(1).unwrap().ends_with(",finite,1765000000000000000,,0,0"));
        assert_eq!(f.close(t0).unwrap(), 2);
        assert!(PoseFile::create(dir.path(), "a.csv", t0).is_err());
    }
}
