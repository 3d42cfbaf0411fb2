//! Ground truth as JSON lines: a first `sensors` line (imperfections, residuals, position errors,
//! noise, structure), then a `frame` line per DATA frame sent (pose and true field per sensor at
//! its true position) and `event` lines (faults).

use std::fs::File;
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::Path;

use anyhow::{Context, bail};
use magtrack_physics::{Mat3, Vec3};
use serde::{Deserialize, Serialize};

use crate::sensor::{ResidualError, SensorError};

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
    /// True in the offline CSV mode: the data carry no factory offsets or gains (matrices = I),
    /// only the residuals.
    pub calibrated: bool,
    /// Per-axis noise σ of one conversion, µT (averaging N divides it by √N).
    pub noise_ut: f64,
    /// The reading chain in words: field_ut at the true position, the residual response, the
    /// factory imperfection (live), noise; counts = round(raw / LSB) clamped.
    pub model: String,
    pub sensors: Vec<TruthSensor>,
    /// Structure R of the assembly (rows): the real magnets' triplet (m1, D, m2) in its own
    /// intrinsic frame, the frame of the poses' quaternions. Zero-moment columns absent in
    /// calibration.
    pub structure: [[f64; 3]; 3],
    /// Each magnet's cylinder axis (unit, m1's first) in the same frame, where the magnets have
    /// shapes (exact field): an axial magnet's moment is tilted from it by its imperfection.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub magnet_axes_xi: Option<[[f64; 3]; 2]>,
    pub magnets: bool,
    /// "exact": the magnets' field is that of their cylinders; "dipole": point dipoles.
    #[serde(default)]
    pub magnet_field: String,
}

/// One sensor's position and imperfections: the reading after the factory calibration is
/// `residual_matrix · B_true + residual_offset_ut`, B_true at `position_mm + position_error_mm`;
/// the raw reading is `matrix` · that + `offset_ut` (live mode).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TruthSensor {
    pub index: usize,
    /// The configured position (what the geometry says), mm.
    pub position_mm: [f64; 3],
    /// The factory offset (what the factory calibration removes), µT.
    pub offset_ut: [f64; 3],
    /// The factory matrix, row-major: `matrix[i]` is row i (output axis i).
    pub matrix: [[f64; 3]; 3],
    /// The residual offset left after the factory calibration, µT (0 in old files).
    #[serde(default)]
    pub residual_offset_ut: [f64; 3],
    /// The residual response, row-major (identity in old files, which had none).
    #[serde(default = "identity_rows")]
    pub residual_matrix: [[f64; 3]; 3],
    /// True position − configured position, mm (0 in old files).
    #[serde(default)]
    pub position_error_mm: [f64; 3],
}

fn identity_rows() -> [[f64; 3]; 3] {
    rows(&Mat3::identity())
}

impl TruthSensor {
    /// Sensor `index` at its configured position with its factory error and its residual.
    pub fn new(index: usize, position_mm: &Vec3, error: &SensorError, residual: &ResidualError) -> TruthSensor {
        TruthSensor {
            index,
            position_mm: (*position_mm).into(),
            offset_ut: error.offset_ut.into(),
            matrix: rows(&error.matrix),
            residual_offset_ut: residual.offset_ut.into(),
            residual_matrix: rows(&residual.matrix),
            position_error_mm: residual.position_error_mm.into(),
        }
    }

    /// The residual as the simulator's type.
    pub fn residual(&self) -> ResidualError {
        ResidualError {
            offset_ut: Vec3::from(self.residual_offset_ut),
            matrix: from_rows(&self.residual_matrix),
            position_error_mm: Vec3::from(self.position_error_mm),
        }
    }

    /// The true position (configured + error), mm.
    pub fn true_position_mm(&self) -> Vec3 {
        Vec3::from(self.position_mm) + Vec3::from(self.position_error_mm)
    }

    /// The imperfection as the simulator's type (to calibrate raw data with the truth).
    pub fn error(&self) -> SensorError {
        SensorError { offset_ut: Vec3::from(self.offset_ut), matrix: from_rows(&self.matrix) }
    }
}

/// Row-major array of a matrix.
pub fn rows(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]])
}

/// Inverse of [`rows`].
pub fn from_rows(m: &[[f64; 3]; 3]) -> Mat3 {
    Mat3::new(m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2])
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
    /// True field per sensor, µT (the mean over the `averaging` conversions), at the sensor's
    /// TRUE position (the header's `position_mm + position_error_mm`), before any sensor error.
    pub field_ut: Vec<[f64; 3]>,
    /// The ambient part of `field_ut` per sensor (the room's field, without the magnets), µT,
    /// array frame; absent where it is uniform (`pose.b_geo_ut` at every sensor).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ambient_ut: Vec<[f64; 3]>,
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
/// format) that inverts the factory imperfections, A⁻¹·(raw − o), as a real board's
/// precalibration would; it knows nothing of the residuals, so calibrated data are
/// `residual_matrix · B_true + residual_offset_ut`. `None` if a sensor's matrix is singular.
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn old_sensor_lines_parse_with_no_residual() {
        let old = r#"{"index":2,"position_mm":[1.0,2.0,3.0],"offset_ut":[0.5,0.0,0.0],
            "matrix":[[1.0,0.0,0.0],[0.0,1.0,0.0],[0.0,0.0,1.0]]}"#;
        let s: TruthSensor = serde_json::from_str(old).unwrap();
        assert_eq!(s.residual(), ResidualError::NONE);
        assert_eq!(s.true_position_mm(), Vec3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn residuals_round_trip() {
        let residual = ResidualError {
            offset_ut: Vec3::new(0.01, -0.02, 0.03),
            matrix: Mat3::new(1.001, 0.002, -0.003, 0.004, 0.999, 0.005, -0.006, 0.007, 1.002),
            position_error_mm: Vec3::new(0.1, -0.2, 0.3),
        };
        let s = TruthSensor::new(0, &Vec3::new(1.0, 2.0, 3.0), &SensorError::IDEAL, &residual);
        assert_eq!(s.residual_matrix[0][2], -0.003, "row-major");
        let back: TruthSensor = serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back.residual(), residual);
        assert!((back.true_position_mm() - Vec3::new(1.1, 1.8, 3.3)).norm() < 1e-12);
    }
}
