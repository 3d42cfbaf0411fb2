//! Applying a calibration: the versioned calibration document, the per-sensor correction of
//! every sample, the collector of a calibration session and the offline fit of a recording.
//! The maths is `magtrack_physics::calibration`.

use std::path::Path;

use anyhow::Context;
use magtrack_board::SENSORS;
use magtrack_physics::calibration::{
    COVERAGE_BINS, CalibrationFit, CalibrationOptions, Directions, SensorCorrection, calibrate, check_correction,
};
use magtrack_physics::{Mat3, Vec3};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use magtrack_wire::Sample;
use magtrack_wire::control::CalibrationProgress;

use crate::Error;
use crate::sample::raw_field_ut;

/// `format` of a calibration document.
pub const FORMAT: &str = "magtrack-calibration";
/// Samples a session keeps at most (≈ 19 MB); later samples are not collected.
pub const MAX_SESSION_SAMPLES: usize = 100_000;

/// One sensor in the document: `corrected = matrix · (raw − offset_ut)`, matrix row-major.
/// Its schema states each value's range alone, from the constants `from_doc` checks with
/// (`magtrack_physics::calibration::{MAX_OFFSET_UT, GAIN, MAX_CONDITION}`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SensorDoc {
    /// Sensor index, 0–7, each once.
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::index))]
    pub index: usize,
    /// Offset, µT.
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::offset))]
    pub offset_ut: [f64; 3],
    /// Rows of the correction matrix.
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::matrix))]
    pub matrix: [[f64; 3]; 3],
}

/// The ranges of a sensor's values alone. An entry of the matrix is at most its largest
/// singular value in size, so within ±`GAIN.end()`; the gains (singular values) and the
/// condition number span the whole matrix: in the description.
#[cfg(feature = "openapi")]
mod schema {
    use magtrack_physics::calibration::{GAIN, MAX_CONDITION, MAX_OFFSET_UT};
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, Schema, Type};

    fn three(item: Schema, what: String) -> Schema {
        ArrayBuilder::new()
            .items(utoipa::openapi::RefOr::T(item))
            .min_items(Some(3))
            .max_items(Some(3))
            .description(Some(what))
            .into()
    }
    fn number(bound: f64) -> Schema {
        ObjectBuilder::new().schema_type(Type::Number).minimum(Some(-bound)).maximum(Some(bound)).into()
    }
    pub fn index() -> Schema {
        let last = magtrack_board::SENSORS - 1;
        ObjectBuilder::new()
            .schema_type(Type::Integer)
            .minimum(Some(0))
            .maximum(Some(last))
            .description(Some(format!("Sensor index, 0–{last}, each once")))
            .into()
    }
    pub fn offset() -> Schema {
        three(number(MAX_OFFSET_UT), format!("Offset, µT, each axis within ±{MAX_OFFSET_UT}"))
    }
    pub fn matrix() -> Schema {
        let (lo, hi) = (GAIN.start(), GAIN.end());
        let row = three(number(*hi), "A row".into());
        three(
            row,
            format!(
                "Rows of the correction matrix: its gains (singular values) {lo}–{hi}, its condition number at most {MAX_CONDITION}, so every entry within ±{hi}"
            ),
        )
    }
    pub fn sensors() -> Schema {
        let n = magtrack_board::SENSORS;
        ArrayBuilder::new()
            .items(utoipa::openapi::Ref::from_schema_name("SensorDoc"))
            .min_items(Some(n))
            .max_items(Some(n))
            .description(Some(format!("One per sensor, {n}, indices 0–{} each once", n - 1)))
            .into()
    }
}

#[cfg(feature = "openapi")]
fn schema_format() -> utoipa::openapi::schema::Schema {
    utoipa::openapi::schema::ObjectBuilder::new()
        .schema_type(utoipa::openapi::schema::Type::String)
        .enum_values(Some([FORMAT]))
        .into()
}

/// Quality figures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct Quality {
    /// RMS of |B| about its mean before, µT.
    pub rms_before_ut: f64,
    /// RMS of |B| about the scale after, µT.
    pub rms_after_ut: f64,
    /// Fraction of 50 direction bins visited.
    pub coverage: f64,
    /// 3 × smallest eigenvalue of the direction scatter (1 = isotropic).
    pub isotropy: f64,
    /// Worst RMS angle between a sensor and sensor 0 after alignment, mrad.
    pub alignment_rms_mrad: f64,
    /// The corrected |B| (mean |raw − o| over all sensors and samples), µT.
    pub scale_ut: f64,
    /// Samples fitted.
    pub samples: usize,
}

/// The calibration document (JSON), as `PUT /api/v1/calibration` takes it and `from_doc`
/// checks it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct CalibrationDoc {
    /// "magtrack-calibration".
    #[cfg_attr(feature = "openapi", schema(schema_with = schema_format))]
    pub format: String,
    /// 1.
    #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 1))]
    pub version: u32,
    /// RFC 3339 UTC.
    pub created_utc: String,
    /// The calibrated frame: "sensor 0" (uniform-field calibration cannot see the array's
    /// absolute orientation).
    #[serde(default)]
    pub frame: Option<String>,
    /// Per sensor.
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::sensors))]
    pub sensors: Vec<SensorDoc>,
    /// Quality figures (absent for hand-made documents).
    #[serde(default)]
    pub quality: Option<Quality>,
    /// The board this calibration is of: its serial number (16 hex digits, as its status'
    /// `device_info` says it), stamped when the calibration is put in effect with the board
    /// connected. Absent: of no board in particular (an older or hand-made document).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub board_serial: Option<String>,
}

fn rows(m: &Mat3) -> [[f64; 3]; 3] {
    [0, 1, 2].map(|i| [m[(i, 0)], m[(i, 1)], m[(i, 2)]])
}

impl CalibrationDoc {
    /// The document of a fit.
    pub fn from_fit(fit: &CalibrationFit) -> CalibrationDoc {
        CalibrationDoc {
            format: FORMAT.into(),
            version: 1,
            created_utc: rfc3339(magtrack_wire::clock::utc_ns()),
            frame: Some("sensor 0".into()),
            sensors: fit
                .sensors
                .iter()
                .enumerate()
                .map(|(index, c)| SensorDoc { index, offset_ut: c.offset_ut.into(), matrix: rows(&c.matrix) })
                .collect(),
            quality: Some(Quality {
                rms_before_ut: fit.rms_before_ut,
                rms_after_ut: fit.rms_after_ut,
                coverage: fit.coverage,
                isotropy: fit.isotropy,
                alignment_rms_mrad: fit.alignment_rms_mrad,
                scale_ut: fit.scale_ut,
                samples: fit.samples,
            }),
            board_serial: None,
        }
    }

    /// The summary the status carries.
    pub fn summary(&self) -> Value {
        serde_json::json!({"created_utc": self.created_utc, "quality": self.quality, "board_serial": self.board_serial,
            "frame": self.frame})
    }
}

/// A checked calibration, ready to apply.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The document.
    pub doc: CalibrationDoc,
    corrections: Vec<SensorCorrection>,
}

impl Calibration {
    /// Checks a document: format, version, one entry per sensor 0–7, and every sensor's
    /// correction within the physical limits (`magtrack_physics::calibration::check_correction`).
    pub fn from_doc(doc: CalibrationDoc) -> crate::Result<Calibration> {
        if doc.format != FORMAT {
            return Err(Error::Calibration(format!("format {:?}; expected {FORMAT:?}", doc.format)));
        }
        if doc.version != 1 {
            return Err(Error::Calibration(format!("version {}; this service reads version 1", doc.version)));
        }
        if doc.sensors.len() != SENSORS {
            return Err(Error::Calibration(format!("{} sensors; the board has {SENSORS}", doc.sensors.len())));
        }
        let mut corrections = vec![SensorCorrection::IDENTITY; SENSORS];
        let mut seen = [false; SENSORS];
        for s in &doc.sensors {
            if s.index >= SENSORS || seen[s.index] {
                return Err(Error::Calibration(format!(
                    "sensor index {} repeated or out of 0–{}",
                    s.index,
                    SENSORS - 1
                )));
            }
            seen[s.index] = true;
            let m = &s.matrix;
            let matrix = Mat3::new(m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2]);
            let correction = SensorCorrection { offset_ut: Vec3::from(s.offset_ut), matrix };
            // Finite, offsets within the sensors' range, gains and condition number physical
            // (so invertible, with a finite inverse).
            check_correction(&correction).map_err(|e| Error::Calibration(format!("sensor {}: {e}", s.index)))?;
            corrections[s.index] = correction;
        }
        Ok(Calibration { doc, corrections })
    }

    /// Parses and checks a JSON document.
    pub fn from_value(value: Value) -> crate::Result<Calibration> {
        let doc: CalibrationDoc = serde_json::from_value(value)
            .map_err(|e| Error::Calibration(format!("not a calibration document: {e}")))?;
        Calibration::from_doc(doc)
    }

    /// A calibration as a recording or a control reply carries it: null for none.
    pub fn from_recorded(value: Value) -> crate::Result<Option<Calibration>> {
        if value.is_null() { Ok(None) } else { Calibration::from_value(value).map(Some) }
    }

    /// The document as JSON.
    pub fn to_value(&self) -> Value {
        serde_json::to_value(&self.doc).unwrap_or(Value::Null)
    }

    /// Reads a document file.
    pub fn load(path: &Path) -> anyhow::Result<Calibration> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let value: Value = serde_json::from_str(&text).with_context(|| format!("{}", path.display()))?;
        Calibration::from_value(value).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
    }

    /// Sensor k's corrected field for a raw field, µT.
    pub fn apply(&self, k: usize, raw_ut: [f64; 3]) -> [f64; 3] {
        self.corrections[k].apply(&Vec3::from(raw_ut)).into()
    }
}

/// The samples of a calibration session.
#[derive(Debug, Default)]
pub struct Collector {
    samples: Vec<Vec<Vec3>>,
    /// Sensor 0's field directions so far: what the finish checks, kept up to date for the
    /// status (a refit at every status would cost O(samples)).
    directions: Directions,
    /// Samples skipped (saturated, read error, or beyond `MAX_SESSION_SAMPLES`).
    pub skipped: u64,
}

impl Collector {
    /// Adds a sample's uncalibrated field.
    pub fn push(&mut self, sample: &Sample) {
        match raw_field_ut(sample) {
            Some(s) if self.samples.len() < MAX_SESSION_SAMPLES => {
                // The fit measures sensor 0's raw directions (`calibrate`): so does the progress.
                if let Some(first) = s.first() {
                    self.directions.push(first);
                }
                self.samples.push(s)
            }
            _ => self.skipped += 1,
        }
    }

    /// How far the session is against the thresholds its finish (`fit`) checks.
    pub fn progress(&self) -> CalibrationProgress {
        let need = CalibrationOptions::default();
        CalibrationProgress {
            samples: self.samples.len() as u64,
            coverage: self.directions.coverage(),
            isotropy: self.directions.isotropy(),
            min_samples: need.samples_needed() as u64,
            min_coverage: need.min_coverage,
            min_isotropy: need.min_isotropy,
            coverage_bins: COVERAGE_BINS as u32,
        }
    }

    /// Samples collected.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// No sample yet.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Fits the session.
    pub fn fit(&self) -> Result<CalibrationDoc, magtrack_physics::calibration::CalibrationError> {
        calibrate(&self.samples, &CalibrationOptions::default()).map(|fit| CalibrationDoc::from_fit(&fit))
    }
}

/// Fits a calibration from a recording of a calibration session (every sample as it was
/// published, with the range in effect when it was recorded).
pub fn calibrate_recording(path: &Path) -> anyhow::Result<CalibrationDoc> {
    let recorded = crate::offline::recorded_samples(path)?;
    let mut collector = Collector::default();
    for sample in &recorded.samples {
        collector.push(sample);
    }
    collector.fit().map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// RFC 3339 UTC with milliseconds (the one formatting of a UTC time, in `magtrack_wire::clock`).
pub use magtrack_wire::clock::rfc3339;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documents_are_checked() {
        let doc = CalibrationDoc {
            format: FORMAT.into(),
            version: 1,
            created_utc: rfc3339(0),
            frame: None,
            sensors: (0..8)
                .map(|index| SensorDoc {
                    index,
                    offset_ut: [1.0, 0.0, 0.0],
                    matrix: [[2.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                })
                .collect(),
            quality: None,
            board_serial: None,
        };
        let cal = Calibration::from_doc(doc.clone()).unwrap();
        assert_eq!(cal.apply(3, [2.0, 1.0, 1.0]), [2.0, 1.0, 1.0]);
        let mut bad = doc.clone();
        bad.sensors.pop();
        assert!(Calibration::from_doc(bad).is_err());
        let mut bad = doc.clone();
        bad.version = 2;
        assert!(Calibration::from_doc(bad).unwrap_err().to_string().contains("version"));
        // Found by the fuzz target (fuzz/): finite entries whose determinant overflows to inf.
        let mut bad = doc;
        bad.sensors[3].matrix = [[1e200, 0.0, 0.0], [0.0, 1e200, 0.0], [0.0, 0.0, 1.0]];
        assert!(Calibration::from_doc(bad).unwrap_err().to_string().contains("sensor 3"));
    }

    /// Issue 15: invertible is not enough. An ill-conditioned matrix (det 1, so accepted by an
    /// invertibility check) or an offset beyond the sensors' range is no calibration of a
    /// magnetometer: refused, naming the sensor and the limit; the limits themselves pass.
    #[test]
    fn calibrations_are_held_to_physical_limits() {
        use magtrack_physics::calibration::{GAIN, MAX_CONDITION, MAX_OFFSET_UT};
        let doc = |matrix: [[f64; 3]; 3], offset_ut: [f64; 3]| CalibrationDoc {
            format: FORMAT.into(),
            version: 1,
            created_utc: rfc3339(0),
            frame: None,
            sensors: (0..8)
                .map(|index| {
                    if index == 5 {
                        SensorDoc { index, offset_ut, matrix }
                    } else {
                        SensorDoc {
                            index,
                            offset_ut: [0.0; 3],
                            matrix: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                        }
                    }
                })
                .collect(),
            quality: None,
            board_serial: None,
        };
        let diag = |a: f64, b: f64, c: f64| [[a, 0.0, 0.0], [0.0, b, 0.0], [0.0, 0.0, c]];
        // At the limits: accepted.
        assert_eq!(MAX_CONDITION, 3.0);
        Calibration::from_doc(doc(diag(1.5, 0.5, 1.0), [MAX_OFFSET_UT, -MAX_OFFSET_UT, 0.0])).unwrap();
        Calibration::from_doc(doc(diag(*GAIN.end(), 1.0, 1.0), [0.0; 3])).unwrap();
        // A real calibration's kind: gains 0.97–1.03, a rotation of a few degrees, 20 µT offsets.
        let (s, c) = 0.05_f64.sin_cos();
        Calibration::from_doc(doc([[1.03 * c, -s, 0.0], [s, 0.97 * c, 0.0], [0.0, 0.0, 1.01]], [20.0, -15.0, 8.0]))
            .unwrap();
        for (matrix, offset, says) in [
            (diag(1e3, 1e-3, 1.0), [0.0; 3], "gains"),
            (diag(1.9, 0.6, 1.0), [0.0; 3], "condition number"),
            (diag(0.4, 0.4, 0.4), [0.0; 3], "gains"),
            (diag(2.1, 2.1, 2.1), [0.0; 3], "gains"),
            ([[1.0, 1.0, 0.0], [1.0, 1.0 + 1e-9, 0.0], [0.0, 0.0, 1.0]], [0.0; 3], "gains"),
            (diag(1.0, 1.0, 1.0), [0.0, 501.0, 0.0], "offset_ut: 501"),
            (diag(1.0, 1.0, 1.0), [f64::NAN, 0.0, 0.0], "not finite"),
        ] {
            let e = Calibration::from_doc(doc(matrix, offset)).unwrap_err().to_string();
            assert!(e.contains("sensor 5") && e.contains(says), "{matrix:?} {offset:?}: {e}");
        }
    }

    #[test]
    fn the_progress_is_what_the_finish_checks() {
        let mut collector = Collector::default();
        let empty = collector.progress();
        assert_eq!((empty.samples, empty.coverage, empty.isotropy), (0, 0.0, 0.0));
        let need = CalibrationOptions::default();
        assert_eq!(empty.min_samples, need.samples_needed() as u64);
        assert_eq!((empty.min_coverage, empty.min_isotropy), (need.min_coverage, need.min_isotropy));
        // A field turning in one plane: directions along a great circle only.
        let mut sample = Sample {
            seq: 0,
            device_time_us: 0,
            host_monotonic_ns: 0,
            host_utc_ns: 0,
            published_monotonic_ns: 0,
            stream_index: 0,
            field_ut: [[0.0; 3]; magtrack_wire::MAX_SENSORS],
            raw_counts: [[0; 3]; magtrack_wire::MAX_SENSORS],
            sensor_status: [0; magtrack_wire::MAX_SENSORS],
            config_epoch: 0,
            flags: 0,
            rate_hz: 200,
            range_ut: 500,
            averaging: 1,
            sensor_count: SENSORS as u16,
        };
        for i in 0..400 {
            let a = f64::from(i) * 0.05;
            let counts = [(1000.0 * a.cos()) as i16, (1000.0 * a.sin()) as i16, 0];
            sample.raw_counts[..SENSORS].fill(counts);
            collector.push(&sample);
        }
        let flat = collector.progress();
        assert_eq!(flat.samples, 400);
        assert!(flat.coverage > 0.1 && flat.coverage < need.min_coverage, "{flat:?}");
        assert!(flat.isotropy < need.min_isotropy, "{flat:?}");
        // The finish refuses it for the same reason the progress shows.
        assert!(collector.fit().is_err());
    }
}
