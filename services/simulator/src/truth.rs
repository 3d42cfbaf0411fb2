//! Ground truth as JSON lines: a first `sensors` line (imperfections, noise, structure), then a
//! `frame` line per DATA frame sent (pose and true field per sensor) and `event` lines (faults).

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

use anyhow::{Context, bail};
use magtrack_physics::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

use crate::sensor::SensorError;

/// Value of the header's `format` field.
pub const TRUTH_FORMAT: &str = "magtrack-simulator-truth v1";

/// One line of a truth file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum TruthLine {
    Sensors(TruthHeader),
    Frame(TruthFrame),
    Event(TruthEvent),
}

/// The first line: what the sensors do to the true field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthHeader {
    pub format: String,
    pub scenario: String,
    pub seed: u64,
    /// True in the offline CSV mode: the data carry no offsets or gains (matrices = I).
    pub calibrated: bool,
    /// Per-axis noise σ of one conversion, µT (averaging N divides it by √N).
    pub noise_ut: f64,
    /// `raw_ut = matrix · field_ut + offset_ut + noise`; counts = round(raw / LSB) clamped.
    pub model: String,
    pub sensors: Vec<TruthSensor>,
    /// Structure R of the assembly (rows), zero-moment columns absent in calibration.
    pub structure: [[f64; 3]; 3],
    pub magnets: bool,
    /// "exact": the magnets' field is that of their cylinders; "dipole": point dipoles.
    #[serde(default)]
    pub magnet_field: String,
}

/// One sensor's position and imperfections.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthSensor {
    pub index: usize,
    pub position_mm: [f64; 3],
    pub offset_ut: [f64; 3],
    /// Row-major: `matrix[i]` is row i (output axis i).
    pub matrix: [[f64; 3]; 3],
}

impl TruthSensor {
    pub fn new(index: usize, position_mm: &Vec3, error: &SensorError) -> TruthSensor {
        TruthSensor {
            index,
            position_mm: (*position_mm).into(),
            offset_ut: error.offset_ut.into(),
            matrix: rows(&error.matrix),
        }
    }

    /// The imperfection as the simulator's type (to calibrate raw data with the truth).
    pub fn error(&self) -> SensorError {
        let m = &self.matrix;
        SensorError {
            offset_ut: Vec3::from(self.offset_ut),
            matrix: Mat3::new(m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2]),
        }
    }
}

/// Row-major array of a matrix.
pub fn rows(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]])
}

/// One DATA frame sent (or one CSV row).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthFrame {
    pub seq: u64,
    pub time_us: u64,
    pub t_s: f64,
    pub rate_hz: u16,
    pub range_ut: u16,
    pub averaging: u8,
    /// Bytes of this frame were altered on the wire (corruption fault).
    pub corrupted: bool,
    /// Pose at the sample's trigger time.
    pub pose: TruthPose,
    /// True field per sensor, µT (the mean over the `averaging` conversions).
    pub field_ut: Vec<[f64; 3]>,
}

/// The 15-parameter state and the rotations, as arrays.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthPose {
    pub r_mm: [f64; 3],
    pub b_geo_ut: [f64; 3],
    pub m1_mam2: [f64; 3],
    pub d_mm: [f64; 3],
    pub m2_mam2: [f64; 3],
    /// Assembly rotation U (intrinsic → array), w ≥ 0.
    pub quaternion_wxyz: [f64; 4],
    /// Array → world (identity except in the calibration scenario), w ≥ 0.
    pub array_quaternion_wxyz: [f64; 4],
}

/// A fault or link event.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthEvent {
    pub time_us: u64,
    /// `stall_start`, `stall_end`, `disconnect`, `reconnect`.
    pub event: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
}

/// Writes a truth file line by line, flushing after each line so readers can follow it live.
#[derive(Debug)]
pub struct TruthWriter {
    out: BufWriter<File>,
}

impl TruthWriter {
    pub fn create(path: &Path) -> anyhow::Result<TruthWriter> {
        let file = File::create(path).with_context(|| format!("cannot create the truth file {}", path.display()))?;
        Ok(TruthWriter { out: BufWriter::new(file) })
    }

    pub fn write(&mut self, line: &TruthLine) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.out, line)?;
        self.out.write_all(b"\n")?;
        self.out.flush()?;
        Ok(())
    }
}

/// A whole truth file: the header and the other lines in order.
pub fn read_truth(path: &Path) -> anyhow::Result<(TruthHeader, Vec<TruthLine>)> {
    let file = File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut header = None;
    let mut lines = Vec::new();
    for (i, line) in BufReader::new(file).lines().enumerate() {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let parsed: TruthLine =
            serde_json::from_str(&line).with_context(|| format!("{} line {}", path.display(), i + 1))?;
        match parsed {
            TruthLine::Sensors(h) if header.is_none() => header = Some(h),
            TruthLine::Sensors(_) => bail!("{} line {}: a second sensors line", path.display(), i + 1),
            other => lines.push(other),
        }
    }
    let header = header.with_context(|| format!("{}: no sensors line", path.display()))?;
    Ok((header, lines))
}

/// The frame lines of a truth file, in order.
pub fn truth_frames(lines: &[TruthLine]) -> Vec<&TruthFrame> {
    lines
        .iter()
        .filter_map(|l| match l {
            TruthLine::Frame(f) => Some(f),
            _ => None,
        })
        .collect()
}

/// The board's factory calibration: the document (`magtrack-calibration` v1, the acquisition's
/// format) that inverts the true imperfections, B = A⁻¹·(raw − o), as a real board's
/// precalibration would. `None` if a sensor's matrix is singular.
pub fn factory_calibration(header: &TruthHeader) -> Option<serde_json::Value> {
    let mut sensors = Vec::new();
    for s in &header.sensors {
        let inverse = s.error().matrix.try_inverse()?;
        sensors.push(serde_json::json!({"index": s.index, "offset_ut": s.offset_ut, "matrix": rows(&inverse)}));
    }
    Some(serde_json::json!({
        "format": "magtrack-calibration",
        "version": 1,
        "created_utc": "factory",
        "frame": "array",
        "sensors": sensors,
    }))
}
