//! The refinement document (`magtrack-calibration-refinement` v1): a self-calibration's
//! per-sensor corrections, applied on top of the board calibration, with their standard
//! deviations and quality figures. The one place that reads, checks and applies one.

use std::path::Path;

use anyhow::Context;
use magtrack_physics::calibration::SensorCorrection;
use magtrack_physics::{Geometry, Mat3, RefineQuality, Refinement, Vec3};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::Error;
use crate::calibration::{CalibrationDoc, FORMAT as CALIBRATION_FORMAT, SensorDoc, rfc3339};
use crate::recording::Header;

/// `format` of a refinement document.
pub const REFINEMENT_FORMAT: &str = "magtrack-calibration-refinement";
/// The version this build writes and reads.
pub const REFINEMENT_VERSION: u32 = 1;
/// Largest difference between the configured positions a refinement was made for and the
/// geometry it is applied to, mm.
const SAME_POSITION_MM: f64 = 1e-6;

fn same_position(recorded_mm: &[f64; 3], configured_mm: &Vec3) -> bool {
    (configured_mm - Vec3::from(*recorded_mm)).amax() <= SAME_POSITION_MM
}

/// Checks that a recording's header holds `geometry`'s sensor positions (a header without any
/// is taken as made with them): a refinement is for the array that recorded its data.
pub fn check_recorded_array(header: &Header, geometry: &Geometry) -> crate::Result<()> {
    let Some(positions) =
        header.geometry.get("sensors_mm").and_then(|v| serde_json::from_value::<Vec<[f64; 3]>>(v.clone()).ok())
    else {
        return Ok(());
    };
    let configured = geometry.sensors_mm();
    if positions.len() == configured.len() && positions.iter().zip(configured).all(|(r, c)| same_position(r, c)) {
        Ok(())
    } else {
        Err(Error::Recording(format!(
            "the recording was made with {} sensors at other positions than the configured array's; \
             use the --geometry of the array that recorded it",
            positions.len()
        )))
    }
}

fn rows(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]])
}

fn matrix(r: &[[f64; 3]; 3]) -> Mat3 {
    Mat3::from_fn(|i, j| r[i][j])
}

/// One sensor: `corrected = matrix · (reading − offset_ut)`, at `configured + position_mm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RefinedSensor {
    /// Sensor index.
    pub index: usize,
    /// Offset, µT.
    pub offset_ut: [f64; 3],
    /// Rows of the correction matrix.
    pub matrix: [[f64; 3]; 3],
    /// Correction of the configured position, mm.
    pub position_mm: [f64; 3],
    /// Standard deviation of the offset, µT.
    pub offset_sd_ut: [f64; 3],
    /// Standard deviations of the response's entries (rows).
    pub matrix_sd: [[f64; 3]; 3],
    /// Standard deviation of the position correction, mm.
    pub position_sd_mm: [f64; 3],
    /// RMS residual of this sensor after the refinement, µT.
    pub rms_ut: f64,
}

/// What the refinement found of one magnet's cylinder axis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RefinedAxis {
    /// The axis's angle from the magnet's moment, degrees (0 where undetermined).
    pub tilt_deg: f64,
    /// Its standard deviation, degrees (null where undetermined).
    pub tilt_sd_deg: Option<f64>,
    /// The session's motion determined it.
    pub determined: bool,
    /// Significant (over 3 sd): `structure_axes_xi` holds it; else the moment's direction.
    pub used: bool,
}

/// The document (JSON), e.g. one `magtrack calibrate --refine` wrote. Its schema is the
/// gateway's for `PUT /api/v1/calibration/refine`; `from_value` holds the rest of its rule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RefinementDoc {
    /// "magtrack-calibration-refinement".
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::format))]
    pub format: String,
    /// 1.
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::version))]
    pub version: u32,
    /// RFC 3339 UTC.
    pub created_utc: String,
    /// The field model of the fits ("dipole" or "finite").
    pub field_model: String,
    /// The configured sensor positions it was refined for, mm.
    pub sensors_mm: Vec<[f64; 3]>,
    /// The board's INFO, when the input was a recording.
    #[serde(default)]
    pub device_info: Option<Value>,
    /// The inputs, in order.
    pub inputs: Vec<String>,
    /// The board calibration the inputs were recorded with (the refinement corrects what it
    /// left), when the inputs were recordings; null for samples CSVs.
    #[serde(default)]
    pub board_calibration: Option<Value>,
    /// The structure ⟨R⟩ refined with the corrections (rows).
    pub structure: [[f64; 3]; 3],
    /// Each magnet's cylinder axis (unit, the assembly's ξηζ frame) where one was significant:
    /// the structure's axes (a magtrack-structure v2's); absent: the field model's rule.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub structure_axes_xi: Option<[[f64; 3]; 2]>,
    /// What the refinement found of m1's and m2's axes (absent: not refined).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub axes: Vec<RefinedAxis>,
    /// Per sensor.
    pub sensors: Vec<RefinedSensor>,
    /// Quality figures.
    pub quality: RefineQuality,
}

/// The format and version, from the constants `from_value` checks.
#[cfg(feature = "openapi")]
mod schema {
    use utoipa::openapi::schema::{ObjectBuilder, Schema, Type};

    pub fn format() -> Schema {
        ObjectBuilder::new().schema_type(Type::String).enum_values(Some([super::REFINEMENT_FORMAT])).into()
    }
    pub fn version() -> Schema {
        let v = super::REFINEMENT_VERSION;
        ObjectBuilder::new().schema_type(Type::Integer).minimum(Some(v)).maximum(Some(v)).into()
    }
}

impl RefinementDoc {
    /// The document of a refinement on `geometry`.
    pub fn new(
        refinement: &Refinement,
        geometry: &Geometry,
        inputs: Vec<String>,
        device_info: Option<Value>,
        board_calibration: Option<Value>,
    ) -> Self {
        let v = |x: &Vec3| [x.x, x.y, x.z];
        RefinementDoc {
            format: REFINEMENT_FORMAT.into(),
            version: REFINEMENT_VERSION,
            created_utc: rfc3339(magtrack_wire::clock::utc_ns()),
            field_model: geometry.field_model().name().as_str().into(),
            sensors_mm: geometry.sensors_mm().iter().map(v).collect(),
            device_info,
            inputs,
            board_calibration,
            structure: rows(&refinement.structure.r),
            structure_axes_xi: refinement.structure.axes_xi.map(|a| a.map(|x| v(&x))),
            axes: refinement
                .axes
                .iter()
                .flatten()
                .map(|a| RefinedAxis {
                    tilt_deg: a.tilt_deg,
                    tilt_sd_deg: a.tilt_sd_deg,
                    determined: a.determined,
                    used: a.significant,
                })
                .collect(),
            sensors: refinement
                .sensors
                .iter()
                .enumerate()
                .map(|(index, s)| RefinedSensor {
                    index,
                    offset_ut: v(&s.correction.offset_ut),
                    matrix: rows(&s.correction.matrix),
                    position_mm: v(&s.position_mm),
                    offset_sd_ut: v(&s.offset_sd_ut),
                    matrix_sd: rows(&s.response_sd),
                    position_sd_mm: v(&s.position_sd_mm),
                    rms_ut: s.rms_ut,
                })
                .collect(),
            quality: refinement.quality.clone(),
        }
    }

    /// Parses and checks a document: format, version, one finite invertible correction per sensor.
    pub fn from_value(value: Value) -> crate::Result<Self> {
        let format = value.get("format").and_then(Value::as_str).unwrap_or_default().to_owned();
        if format != REFINEMENT_FORMAT {
            return Err(Error::Refinement(format!("format {format:?}; expected {REFINEMENT_FORMAT:?}")));
        }
        let doc: RefinementDoc =
            serde_json::from_value(value).map_err(|e| Error::Refinement(format!("not a refinement document: {e}")))?;
        if doc.version != REFINEMENT_VERSION {
            return Err(Error::Refinement(format!(
                "version {}; this build reads version {REFINEMENT_VERSION}",
                doc.version
            )));
        }
        if doc.sensors.len() != doc.sensors_mm.len() {
            return Err(Error::Refinement(format!(
                "{} sensors corrected for {} positions",
                doc.sensors.len(),
                doc.sensors_mm.len()
            )));
        }
        for (i, s) in doc.sensors.iter().enumerate() {
            if s.index != i {
                return Err(Error::Refinement(format!(
                    "sensor entry {i} has index {}; entries must be in sensor order",
                    s.index
                )));
            }
            let m = matrix(&s.matrix);
            let finite = m.iter().chain(&s.offset_ut).chain(&s.position_mm).all(|v| v.is_finite());
            if !finite || m.determinant().abs() < 1e-6 {
                return Err(Error::Refinement(format!(
                    "sensor {i}: matrix, offset or position not finite, or the matrix not invertible"
                )));
            }
        }
        Ok(doc)
    }

    /// Reads a document file.
    pub fn load(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let value: Value = serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
        Self::from_value(value).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// The refined structure: ⟨R⟩ with the axes where it holds them.
    pub fn refined_structure(&self) -> magtrack_physics::Structure {
        let r = Mat3::from_fn(|i, j| self.structure[i][j]);
        match self.structure_axes_xi {
            Some(axes) => magtrack_physics::Structure::with_axes(r, axes.map(Vec3::from)),
            None => magtrack_physics::Structure::new(r),
        }
    }

    /// The per-sensor corrections.
    pub fn corrections(&self) -> Vec<SensorCorrection> {
        self.sensors
            .iter()
            .map(|s| SensorCorrection { offset_ut: Vec3::from(s.offset_ut), matrix: matrix(&s.matrix) })
            .collect()
    }

    /// `geometry` with the sensors where the refinement found them; an error when the geometry
    /// is not the one the refinement was made for.
    pub fn geometry(&self, geometry: &Geometry) -> crate::Result<Geometry> {
        if geometry.len() != self.sensors.len() {
            return Err(Error::Refinement(format!(
                "the refinement corrects {} sensors; the geometry has {}",
                self.sensors.len(),
                geometry.len()
            )));
        }
        for (k, (s, r)) in geometry.sensors_mm().iter().zip(&self.sensors_mm).enumerate() {
            if !same_position(r, s) {
                return Err(Error::Refinement(format!(
                    "sensor {k} is configured at {:?} mm; the refinement was made for {r:?} mm (another array)",
                    [s.x, s.y, s.z]
                )));
            }
        }
        let moved: Vec<Vec3> = self.sensors.iter().map(|s| Vec3::from(s.position_mm)).collect();
        geometry.with_sensors_moved(&moved).map_err(|e| Error::Refinement(e.to_string()))
    }

    /// One sample corrected (one field vector per sensor, µT).
    pub fn apply(&self, sample: &[Vec3], corrections: &[SensorCorrection]) -> Vec<Vec3> {
        sample.iter().zip(corrections).map(|(b, c)| c.apply(b)).collect()
    }

    /// The calibration document that installs this refinement in the acquisition: composed with
    /// the board calibration the inputs were recorded with, else with `current` (the one in
    /// effect), else with the nominal conversion.
    pub fn installable(&self, current: Option<&CalibrationDoc>) -> crate::Result<CalibrationDoc> {
        let recorded = match &self.board_calibration {
            Some(v) if !v.is_null() => Some(
                serde_json::from_value::<CalibrationDoc>(v.clone())
                    .map_err(|e| Error::Refinement(format!("board_calibration is not a calibration document: {e}")))?,
            ),
            _ => None,
        };
        self.composed_with(recorded.as_ref().or(current))
    }

    /// The board calibration `board` with this refinement composed on top:
    /// `M_r·(M_b·(raw − o_b) − o_r) = (M_r·M_b)·(raw − (o_b + M_b⁻¹·o_r))`, as one calibration
    /// document the acquisition applies (positions are the tracker's, not in it).
    pub fn composed_with(&self, board: Option<&CalibrationDoc>) -> crate::Result<CalibrationDoc> {
        let mut sensors = Vec::with_capacity(self.sensors.len());
        for (k, r) in self.sensors.iter().enumerate() {
            let (mb, ob) = match board.and_then(|b| b.sensors.iter().find(|s| s.index == k)) {
                Some(s) => (matrix(&s.matrix), Vec3::from(s.offset_ut)),
                None => (Mat3::identity(), Vec3::zeros()),
            };
            let inverse = mb
                .try_inverse()
                .ok_or_else(|| Error::Refinement(format!("sensor {k}: the board calibration is singular")))?;
            let mr = matrix(&r.matrix);
            let offset = ob + inverse * Vec3::from(r.offset_ut);
            sensors.push(SensorDoc { index: k, offset_ut: [offset.x, offset.y, offset.z], matrix: rows(&(mr * mb)) });
        }
        Ok(CalibrationDoc {
            format: CALIBRATION_FORMAT.into(),
            version: 1,
            created_utc: self.created_utc.clone(),
            frame: Some(format!(
                "{} refined by {REFINEMENT_FORMAT} of {}",
                board.and_then(|b| b.frame.clone()).unwrap_or_else(|| "nominal".into()),
                self.created_utc
            )),
            sensors,
            quality: board.and_then(|b| b.quality.clone()),
            board_serial: board.and_then(|b| b.board_serial.clone()),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc() -> RefinementDoc {
        let geometry = magtrack_physics::Config::defaults().geometry().unwrap();
        RefinementDoc {
            format: REFINEMENT_FORMAT.into(),
            version: 1,
            created_utc: rfc3339(0),
            field_model: "finite".into(),
            sensors_mm: geometry.sensors_mm().iter().map(|s| [s.x, s.y, s.z]).collect(),
            device_info: None,
            inputs: vec![],
            board_calibration: None,
            structure: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            structure_axes_xi: None,
            axes: Vec::new(),
            sensors: (0..8)
                .map(|index| RefinedSensor {
                    index,
                    offset_ut: [0.1, -0.2, 0.05],
                    matrix: [[1.002, 0.001, 0.0], [0.0, 0.999, 0.003], [0.0, 0.0, 1.0]],
                    position_mm: [0.01, 0.0, -0.02],
                    offset_sd_ut: [0.0; 3],
                    matrix_sd: [[0.0; 3]; 3],
                    position_sd_mm: [0.0; 3],
                    rms_ut: 0.02,
                })
                .collect(),
            quality: RefineQuality {
                samples: 0,
                samples_skipped: 0,
                rms_before_ut: 0.0,
                rms_after_ut: 0.0,
                noise_ut: 0.025,
                fitted_noise_ut: 0.025,
                iterations: 0,
                converged: true,
                free_directions: 0,
                unexcited: vec![],
                worst_sd_prior_units: 0.0,
                gauge: vec![],
                positions_refined: true,
            },
        }
    }

    #[test]
    fn composing_equals_applying_both_in_turn() {
        let r = doc();
        let board = CalibrationDoc {
            format: CALIBRATION_FORMAT.into(),
            version: 1,
            created_utc: rfc3339(0),
            frame: Some("sensor 0".into()),
            sensors: (0..8)
                .map(|index| SensorDoc {
                    index,
                    offset_ut: [3.0, -1.0, 0.5],
                    matrix: [[1.03, 0.01, 0.0], [-0.02, 0.97, 0.0], [0.0, 0.01, 1.01]],
                })
                .collect(),
            quality: None,
            board_serial: None,
        };
        let composed = crate::Calibration::from_doc(r.composed_with(Some(&board)).unwrap()).unwrap();
        let board_cal = crate::Calibration::from_doc(board).unwrap();
        let corrections = r.corrections();
        let raw = [12.0, -30.0, 44.0];
        for (k, correction) in corrections.iter().enumerate() {
            let two_steps = correction.apply(&Vec3::from(board_cal.apply(k, raw)));
            let one = Vec3::from(composed.apply(k, raw));
            assert!((one - two_steps).norm() < 1e-12, "sensor {k}: {one} vs {two_steps}");
        }
    }

    #[test]
    fn documents_are_checked() {
        let good = serde_json::to_value(doc()).unwrap();
        assert!(RefinementDoc::from_value(good.clone()).is_ok());
        let mut bad = good.clone();
        bad["version"] = 2.into();
        assert!(RefinementDoc::from_value(bad).unwrap_err().to_string().contains("version 2"));
        let mut bad = good.clone();
        bad["format"] = "magtrack-calibration".into();
        assert!(RefinementDoc::from_value(bad).unwrap_err().to_string().contains("format"));
        let mut bad = good.clone();
        bad["sensors"][3]["matrix"] = serde_json::json!([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!(RefinementDoc::from_value(bad).unwrap_err().to_string().contains("sensor 3"));
        let mut other = magtrack_physics::Config::defaults();
        other.array.sensors_mm[2][0] += 1.0;
        let err = doc().geometry(&other.geometry().unwrap()).unwrap_err().to_string();
        assert!(err.contains("sensor 2") && err.contains("another array"), "{err}");
    }
}
