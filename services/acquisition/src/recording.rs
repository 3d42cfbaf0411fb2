//! Recordings: an append-only file written by acquisition itself, so nothing downstream can
//! lose data, and the reader that gets every intact record back.
//!
//! Layout (all integers little-endian):
//!
//! ```text
//! header:  "MAGTRACK-REC" (12 bytes) | u16 version = 1 | u32 n | n bytes JSON | u32 CRC-32(JSON)
//! record:  u32 len | u8 kind | len bytes payload | u32 CRC-32(len bytes ‖ kind ‖ payload)
//! kinds:   1 DATA        u64 host_monotonic_ns | u64 host_utc_ns | the DATA packet as the
//!                        board sent it (type code 0xA0 and its 68 bytes; COBS and CRC removed)
//!          2 CONFIG      JSON {"epoch", "config": AcquisitionConfig, "host_monotonic_ns", "host_utc_ns"}
//!          3 CALIBRATION JSON {"epoch", "calibration": document or null, "host_monotonic_ns", "host_utc_ns"}
//!          4 NOTE        JSON {"text", "host_monotonic_ns", "host_utc_ns"}
//! ```
//!
//! The CRC is CRC-32/ISO-HDLC (the board protocol's). The header JSON holds `format`
//! ("magtrack-recording"), `version`, `created_utc`, `created_utc_ns`, `source`, `device_info`,
//! `geometry` (magtrack-physics defaults: `sensors_mm`, `noise_ut`), `config`, `calibration`,
//! `config_epoch`, `sequence` (the widening state), and for a segment of a recording that
//! outlived its acquisition process `recording` (the first segment's file name) and `segment`
//! (every segment is written by `recorder::Recorder`). The writer flushes to the OS at least
//! every `FLUSH_INTERVAL` (a killed process loses at most that much) and `sync_data`s every
//! `SYNC_INTERVAL`; after a write error it cuts the file back to its last complete record
//! (`abandon`). A reader stops at the first record that is incomplete or fails its CRC (a torn
//! tail) and reports the bytes it ignored.

use std::fs::{File, OpenOptions};
use std::io::{BufReader, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use magtrack_board::{DataFrame, Packet};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::sequence::SeqTracker;

/// `source` of a recording made while replaying another: this prefix, then the replayed file.
pub const REPLAY_SOURCE_PREFIX: &str = "replay:";
/// The header's `format`.
pub const FORMAT: &str = "magtrack-recording";
/// The file's first 12 bytes.
pub const MAGIC: &[u8; 12] = b"MAGTRACK-REC";
/// The format version.
pub const VERSION: u16 = 1;
/// Record kind: a DATA frame.
pub const KIND_DATA: u8 = 1;
/// Record kind: a configuration change.
pub const KIND_CONFIG: u8 = 2;
/// Record kind: a calibration change.
pub const KIND_CALIBRATION: u8 = 3;
/// Record kind: a note.
pub const KIND_NOTE: u8 = 4;
/// Longest payload a reader accepts (anything longer is corruption).
pub const MAX_PAYLOAD: u32 = 1 << 20;
/// Longest time written bytes stay in the process.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(50);
/// Interval of `sync_data`.
pub const SYNC_INTERVAL: Duration = Duration::from_millis(1000);

/// The header's JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// "magtrack-recording".
    pub format: String,
    /// 1.
    pub version: u32,
    /// RFC 3339 UTC.
    pub created_utc: String,
    /// ns since the epoch.
    pub created_utc_ns: u64,
    /// Device path or replayed file.
    pub source: String,
    /// INFO of the board, if known.
    #[serde(default)]
    pub device_info: Option<Value>,
    /// Sensor geometry: `{"sensors_mm": [[x,y,z]…], "noise_ut"}`.
    pub geometry: Value,
    /// `AcquisitionConfig` in effect.
    pub config: Value,
    /// Calibration document in effect, or null.
    #[serde(default)]
    pub calibration: Option<Value>,
    /// Configuration epoch at the start.
    pub config_epoch: u32,
    /// The sequence widening at the start, so a reader widens as the live stream did (absent in
    /// recordings made before it was written: the reader then starts afresh).
    #[serde(default)]
    pub sequence: Option<SeqTracker>,
    /// The recording this file is a segment of (its first segment's file name; absent in
    /// recordings made before segments).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recording: Option<String>,
    /// This file's segment number, 1-based (absent: 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segment: Option<u32>,
}

/// One record read back.
#[derive(Debug, Clone, PartialEq)]
pub enum Record {
    /// A DATA frame with the host's receive times.
    Data { host_monotonic_ns: u64, host_utc_ns: u64, frame: DataFrame },
    /// A configuration change (JSON).
    Config(Value),
    /// A calibration change (JSON).
    Calibration(Value),
    /// A note (JSON).
    Note(Value),
    /// A kind this reader does not know, kept as bytes.
    Unknown { kind: u8, payload: Vec<u8> },
}

fn crc_of(len: u32, kind: u8, payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(&len.to_le_bytes());
    h.update(&[kind]);
    h.update(payload);
    h.finalize()
}

/// The bytes of one record.
pub fn encode_record(kind: u8, payload: &[u8]) -> Vec<u8> {
    let len = payload.len() as u32;
    let mut out = Vec::with_capacity(payload.len() + 9);
    out.extend_from_slice(&len.to_le_bytes());
    out.push(kind);
    out.extend_from_slice(payload);
    out.extend_from_slice(&crc_of(len, kind, payload).to_le_bytes());
    out
}

/// The payload of a DATA record.
pub fn data_payload(host_monotonic_ns: u64, host_utc_ns: u64, frame: &DataFrame) -> Vec<u8> {
    let mut p = Vec::with_capacity(16 + 69);
    p.extend_from_slice(&host_monotonic_ns.to_le_bytes());
    p.extend_from_slice(&host_utc_ns.to_le_bytes());
    p.extend_from_slice(&Packet::Data(*frame).to_bytes());
    p
}

/// An open recording.
#[derive(Debug)]
pub struct Writer {
    path: PathBuf,
    out: BufWriter<File>,
    frames: u64,
    bytes: u64,
    /// (end offset, DATA records up to it) of the records handed to `out` since it last
    /// flushed, after the last flushed one: where the file may be cut back to a record boundary.
    boundaries: Vec<(u64, u64)>,
    last_flush: Instant,
    last_sync: Instant,
    started: Instant,
}

/// The name a segment is written under until its header is on disk: hidden from the lists
/// (it starts with a dot), removed again if the header cannot be written.
pub fn partial_path(path: &Path) -> PathBuf {
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    path.with_file_name(format!(".{name}.partial"))
}

impl Writer {
    /// Creates `path` (never overwrites) and writes the header: under [`partial_path`] first,
    /// renamed to `path` once the header is synced, so a failed creation leaves no file.
    pub fn create(path: &Path, header: &Header) -> std::io::Result<Writer> {
        let named = |e: std::io::Error| std::io::Error::new(e.kind(), format!("{}: {e}", path.display()));
        if path.exists() {
            return Err(named(std::io::ErrorKind::AlreadyExists.into()));
        }
        let partial = partial_path(path);
        let _ = std::fs::remove_file(&partial);
        let created = Self::create_at(&partial, header).and_then(|w| {
            std::fs::rename(&partial, path)?;
            sync_dir(path);
            Ok(w)
        });
        match created {
            Ok(mut w) => {
                w.path = path.to_path_buf();
                Ok(w)
            }
            Err(e) => {
                let _ = std::fs::remove_file(&partial);
                Err(named(e))
            }
        }
    }

    fn create_at(path: &Path, header: &Header) -> std::io::Result<Writer> {
        let file = OpenOptions::new().write(true).create_new(true).open(path)?;
        let json = serde_json::to_vec(header)?;
        let mut out = BufWriter::with_capacity(64 * 1024, file);
        let mut head = Vec::with_capacity(json.len() + 22);
        head.extend_from_slice(MAGIC);
        head.extend_from_slice(&VERSION.to_le_bytes());
        head.extend_from_slice(&(json.len() as u32).to_le_bytes());
        head.extend_from_slice(&json);
        head.extend_from_slice(&crc32fast::hash(&json).to_le_bytes());
        out.write_all(&head)?;
        out.flush()?;
        out.get_ref().sync_data()?;
        let now = Instant::now();
        Ok(Writer {
            path: path.to_path_buf(),
            out,
            frames: 0,
            bytes: head.len() as u64,
            boundaries: vec![(head.len() as u64, 0)],
            last_flush: now,
            last_sync: now,
            started: now,
        })
    }

    /// Appends a record.
    pub fn write(&mut self, kind: u8, payload: &[u8]) -> std::io::Result<()> {
        let rec = encode_record(kind, payload);
        self.out.write_all(&rec)?;
        self.bytes += rec.len() as u64;
        if kind == KIND_DATA {
            self.frames += 1;
        }
        self.boundaries.push((self.bytes, self.frames));
        Ok(())
    }

    /// Appends a DATA record.
    pub fn write_data(&mut self, host_monotonic_ns: u64, host_utc_ns: u64, frame: &DataFrame) -> std::io::Result<()> {
        self.write(KIND_DATA, &data_payload(host_monotonic_ns, host_utc_ns, frame))
    }

    /// Appends a JSON record.
    pub fn write_json(&mut self, kind: u8, value: &Value) -> std::io::Result<()> {
        let bytes = serde_json::to_vec(value).map_err(std::io::Error::other)?;
        self.write(kind, &bytes)
    }

    /// Flushes to the OS when `FLUSH_INTERVAL` has passed, syncs when `SYNC_INTERVAL` has.
    pub fn tick(&mut self) -> std::io::Result<()> {
        if self.last_flush.elapsed() >= FLUSH_INTERVAL {
            self.flush()?;
            self.last_flush = Instant::now();
            if self.last_sync.elapsed() >= SYNC_INTERVAL {
                self.out.get_ref().sync_data()?;
                self.last_sync = Instant::now();
            }
        }
        Ok(())
    }

    /// Flushes and syncs; the file is complete.
    pub fn finish(&mut self) -> std::io::Result<(u64, u64)> {
        self.flush()?;
        self.out.get_ref().sync_data()?;
        Ok((self.frames, self.bytes))
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()?;
        let last = self.boundaries.last().copied().unwrap_or((self.bytes, self.frames));
        self.boundaries.clear();
        self.boundaries.push(last);
        Ok(())
    }

    /// Gives the file up after a write error: what is still buffered is dropped, the file is
    /// cut back to the last record that reached it whole, and synced. Returns the (DATA
    /// records, bytes) it keeps.
    pub fn abandon(self) -> std::io::Result<(u64, u64)> {
        // `into_parts` drops the buffer without writing it (a `BufWriter` dropped would try).
        let (file, _unwritten) = self.out.into_parts();
        let on_disk = file.metadata()?.len();
        let (end, frames) =
            self.boundaries.iter().rev().find(|(end, _)| *end <= on_disk).copied().unwrap_or((on_disk, 0));
        file.set_len(end)?;
        file.sync_all()?;
        Ok((frames, end))
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }
    /// DATA records written.
    pub fn frames(&self) -> u64 {
        self.frames
    }
    /// Bytes written (header included).
    pub fn bytes(&self) -> u64 {
        self.bytes
    }
    /// Time since creation.
    pub fn elapsed(&self) -> Duration {
        self.started.elapsed()
    }
}

/// Syncs the directory of `path`, so a rename in it survives a power cut (best effort).
pub fn sync_dir(path: &Path) {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = File::open(dir)
    {
        let _ = d.sync_all();
    }
}

/// Reads a recording: the header, then every intact record in order (an iterator).
#[derive(Debug)]
pub struct Reader {
    input: BufReader<File>,
    len: u64,
    pos: u64,
    done: bool,
    ignored: u64,
    /// The header.
    pub header: Header,
}

impl Reader {
    /// Opens `path` and reads its header.
    pub fn open(path: &Path) -> anyhow::Result<Reader> {
        let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
        let len = file.metadata()?.len();
        let mut input = BufReader::with_capacity(64 * 1024, file);
        let mut magic = [0u8; 18];
        input.read_exact(&mut magic).with_context(|| format!("{}: not a magtrack recording", path.display()))?;
        if &magic[..12] != MAGIC {
            bail!("{}: not a magtrack recording (bad magic)", path.display());
        }
        let version = u16::from_le_bytes([magic[12], magic[13]]);
        if version != VERSION {
            bail!("{}: recording version {version}, this reader knows {VERSION}", path.display());
        }
        let n = u32::from_le_bytes([magic[14], magic[15], magic[16], magic[17]]);
        if n > MAX_PAYLOAD || u64::from(n) + 22 > len {
            bail!("{}: truncated or corrupt header", path.display());
        }
        let mut json = vec![0u8; n as usize + 4];
        input.read_exact(&mut json)?;
        let (json, crc) = json.split_at(n as usize);
        if crc32fast::hash(json) != u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]) {
            bail!("{}: header CRC mismatch", path.display());
        }
        let header: Header =
            serde_json::from_slice(json).with_context(|| format!("{}: unreadable header", path.display()))?;
        Ok(Reader { input, len, pos: u64::from(n) + 22, done: false, ignored: 0, header })
    }

    /// Bytes at the end that were not an intact record (0 for a cleanly closed file).
    pub fn ignored_bytes(&self) -> u64 {
        self.ignored
    }

    fn stop(&mut self) -> Option<Record> {
        self.done = true;
        self.ignored = self.len - self.pos;
        None
    }

    fn next_record(&mut self) -> Option<Record> {
        if self.done {
            return None;
        }
        if self.pos == self.len {
            self.done = true;
            return None;
        }
        if self.len - self.pos < 9 {
            return self.stop();
        }
        let mut head = [0u8; 5];
        if self.input.read_exact(&mut head).is_err() {
            return self.stop();
        }
        let len = u32::from_le_bytes([head[0], head[1], head[2], head[3]]);
        let kind = head[4];
        if len > MAX_PAYLOAD || u64::from(len) + 9 > self.len - self.pos {
            return self.stop();
        }
        let mut body = vec![0u8; len as usize + 4];
        if self.input.read_exact(&mut body).is_err() {
            return self.stop();
        }
        let crc = u32::from_le_bytes([
            body[len as usize],
            body[len as usize + 1],
            body[len as usize + 2],
            body[len as usize + 3],
        ]);
        body.truncate(len as usize);
        if crc != crc_of(len, kind, &body) {
            return self.stop();
        }
        self.pos += u64::from(len) + 9;
        Some(parse(kind, body))
    }
}

fn parse(kind: u8, payload: Vec<u8>) -> Record {
    let json = |p: &[u8]| serde_json::from_slice::<Value>(p).ok();
    match kind {
        KIND_DATA if payload.len() >= 16 => {
            let host_monotonic_ns = u64::from_le_bytes(payload[0..8].try_into().unwrap_or_default());
            let host_utc_ns = u64::from_le_bytes(payload[8..16].try_into().unwrap_or_default());
            match Packet::from_bytes(&payload[16..]) {
                Ok(Packet::Data(frame)) => Record::Data { host_monotonic_ns, host_utc_ns, frame },
                _ => Record::Unknown { kind, payload },
            }
        }
        KIND_CONFIG => json(&payload).map(Record::Config).unwrap_or(Record::Unknown { kind, payload }),
        KIND_CALIBRATION => json(&payload).map(Record::Calibration).unwrap_or(Record::Unknown { kind, payload }),
        KIND_NOTE => json(&payload).map(Record::Note).unwrap_or(Record::Unknown { kind, payload }),
        _ => Record::Unknown { kind, payload },
    }
}

impl Iterator for Reader {
    type Item = Record;
    fn next(&mut self) -> Option<Record> {
        self.next_record()
    }
}

/// A minimal header for the tests of this crate.
#[cfg(test)]
pub(crate) fn test_header() -> Header {
    Header {
        format: FORMAT.into(),
        version: 1,
        created_utc: "x".into(),
        created_utc_ns: 1,
        source: "test".into(),
        device_info: None,
        geometry: Value::Null,
        config: Value::Null,
        calibration: None,
        config_epoch: 0,
        sequence: None,
        recording: None,
        segment: None,
    }
}

#[cfg(test)]
mod tests {
    use magtrack_board::SensorStatus;

    use super::*;

    fn header() -> Header {
        test_header()
    }

    fn frame(seq: u32) -> DataFrame {
        DataFrame {
            sequence: seq,
            time_us: u64::from(seq) * 5000,
            counts: [[seq as i16, 2, 3]; 8],
            status: [SensorStatus::OK; 8],
        }
    }

    #[test]
    fn round_trip_and_torn_tail() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.mtrec");
        let mut w = Writer::create(&path, &header()).unwrap();
        w.write_json(KIND_NOTE, &serde_json::json!({"text": "hi"})).unwrap();
        for s in 0..100 {
            w.write_data(u64::from(s), 7, &frame(s)).unwrap();
        }
        w.finish().unwrap();
        let r = Reader::open(&path).unwrap();
        let recs: Vec<Record> = r.collect();
        assert_eq!(recs.len(), 101);
        assert!(matches!(&recs[0], Record::Note(v) if v["text"] == "hi"));
        assert!(matches!(&recs[100], Record::Data { frame, .. } if *frame == self::frame(99)));
        // Tear the tail at every possible byte of the last record, and flip a byte.
        let bytes = std::fs::read(&path).unwrap();
        let rec_len = 9 + 16 + 69;
        for cut in 1..rec_len {
            std::fs::write(&path, &bytes[..bytes.len() - cut]).unwrap();
            let mut r = Reader::open(&path).unwrap();
            assert_eq!(r.by_ref().count(), 100);
            assert_eq!(r.ignored_bytes(), (rec_len - cut) as u64);
        }
        let mut bad = bytes.clone();
        let at = bad.len() - 30;
        bad[at] ^= 0x40;
        std::fs::write(&path, &bad).unwrap();
        let mut r = Reader::open(&path).unwrap();
        assert_eq!(r.by_ref().count(), 100);
        assert_eq!(r.ignored_bytes(), rec_len as u64);
    }
}
