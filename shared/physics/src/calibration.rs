//! Precalibration of the sensor array (the paper's): the array is turned in a uniform field
//! with no magnet, so every sensor's reading sweeps an ellipsoid `raw = A·B + o`, |B| constant.
//!
//! 1. Per sensor, an ellipsoid fit gives the offset `o` and the symmetric positive-definite
//!    `C₀` with `|C₀(raw − o)| = 1` on the fitted ellipsoid.
//! 2. Scale: `C = s·C₀` with **s = the mean of |raw − o| over all samples of all sensors**
//!    (the offset-corrected measured magnitude), so the corrected |B| equals the mean
//!    measured |B| of the whole array. The true |B| is not observable without a reference.
//! 3. Alignment: every sensor's corrected vectors are rotated onto sensor 0's by orthogonal
//!    Procrustes (all sensors see the same uniform field at each instant); the final matrix is
//!    `R_k·C_k` (R₀ = I). With only a uniform field, the array's absolute orientation is
//!    unobservable: the calibrated frame is sensor 0's (its symmetric `C₀` fixes it).
//!
//! The corrected field of sensor k is `matrix_k · (raw_k − offset_k)`.

use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::error::invalid;
use crate::{Error, Mat3, Vec3};

/// One sensor's correction: `corrected = matrix · (raw − offset_ut)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SensorCorrection {
    /// Offset, µT.
    pub offset_ut: Vec3,
    /// Correction matrix (scale, shear, alignment to sensor 0).
    pub matrix: Mat3,
}

impl SensorCorrection {
    /// No correction.
    pub const IDENTITY: SensorCorrection = SensorCorrection {
        offset_ut: Vec3::new(0.0, 0.0, 0.0),
        matrix: Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
    };

    /// The corrected field for a raw reading, µT.
    pub fn apply(&self, raw_ut: &Vec3) -> Vec3 {
        self.matrix * (raw_ut - self.offset_ut)
    }
}

/// The largest hard-iron offset a calibration may have, per axis, µT: the sensors' widest
/// full-scale range (±500 µT, `magtrack_wire::control::RANGES_UT`). A uniform field read with a
/// larger offset saturates the axis (|B| ≈ 50 µT on Earth), so no measurement yields one.
pub const MAX_OFFSET_UT: f64 = 500.0;
/// The gains a correction matrix may apply, its singular values: the nominal conversion is in
/// µT already, and a calibration corrects what a magnetometer and the board do to it — axis
/// gain errors of a few %, soft iron of some 10 % (the simulator's worst board: 1 ± 0.5) — not
/// a factor of 2.
pub const GAIN: std::ops::RangeInclusive<f64> = 0.5..=2.0;
/// The largest condition number (σmax / σmin) of a correction matrix: its axes' gains differ
/// at most 3× (the simulator's worst board, gains 0.5 and 1.5, needs 3). An invertible but
/// ill-conditioned matrix (diag(1e6, 1e-6, 1)) makes noise on one axis a huge error on another.
pub const MAX_CONDITION: f64 = 3.0;

/// Checks one sensor's correction against the physical limits: finite, every offset
/// component within ±`MAX_OFFSET_UT`, the matrix's singular values within `GAIN` and its
/// condition number at most `MAX_CONDITION` (so invertible). The acquisition applies it to
/// every calibration document (`PUT /api/v1/calibration`, its `--calibration` file, a
/// refinement composed with the board's).
pub fn check_correction(c: &SensorCorrection) -> Result<(), Error> {
    if c.matrix.iter().chain(c.offset_ut.iter()).any(|v| !v.is_finite()) {
        return Err(invalid("matrix or offset_ut", "not finite"));
    }
    if let Some(o) = c.offset_ut.iter().find(|o| o.abs() > MAX_OFFSET_UT) {
        return Err(invalid("offset_ut", format!("{o} µT given; allowed within ±{MAX_OFFSET_UT} µT per axis")));
    }
    let sv = c.matrix.singular_values();
    let (lo, hi) = (sv.min(), sv.max());
    if !(GAIN.contains(&lo) && GAIN.contains(&hi)) {
        return Err(invalid(
            "matrix",
            format!("gains (singular values) {lo:.4}–{hi:.4} given; allowed {}–{}", GAIN.start(), GAIN.end()),
        ));
    }
    let condition = hi / lo;
    if !(condition <= MAX_CONDITION) {
        return Err(invalid(
            "matrix",
            format!("condition number {condition:.3} given; allowed at most {MAX_CONDITION}"),
        ));
    }
    Ok(())
}

/// Thresholds of a calibration.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalibrationOptions {
    /// Fewest samples accepted.
    pub min_samples: usize,
    /// Smallest fraction of the direction bins (see `coverage`) sensor 0's field must visit.
    pub min_coverage: f64,
    /// Smallest `isotropy` of sensor 0's field directions.
    pub min_isotropy: f64,
}

impl Default for CalibrationOptions {
    fn default() -> Self {
        CalibrationOptions { min_samples: 200, min_coverage: 0.4, min_isotropy: 0.2 }
    }
}

impl CalibrationOptions {
    /// The samples `calibrate` needs: `min_samples`, and never fewer than the 9 unknowns of an
    /// ellipsoid.
    pub fn samples_needed(&self) -> usize {
        self.min_samples.max(9)
    }
}

/// Why a calibration was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    /// Not enough samples.
    #[error("{got} samples collected; at least {need} are needed")]
    TooFewSamples {
        /// Samples given.
        got: usize,
        /// Samples needed.
        need: usize,
    },
    /// The field did not visit enough directions.
    #[error(
        "orientation coverage {coverage:.2} (fraction of {bins} direction bins visited); at least {need:.2} is needed: turn the array through more orientations"
    )]
    PoorCoverage {
        /// Coverage reached.
        coverage: f64,
        /// Coverage needed.
        need: f64,
        /// Number of direction bins.
        bins: usize,
    },
    /// The field directions are (nearly) in one plane.
    #[error(
        "the field directions are too flat (isotropy {isotropy:.2}, at least {need:.2} needed): turn the array about more than one axis"
    )]
    Flat {
        /// Isotropy reached.
        isotropy: f64,
        /// Isotropy needed.
        need: f64,
    },
    /// The data of a sensor do not lie on an ellipsoid (degenerate or inconsistent).
    #[error("sensor {sensor}: {detail}")]
    Degenerate {
        /// The sensor.
        sensor: usize,
        /// What went wrong.
        detail: String,
    },
    /// Samples with different sensor counts, or fewer than one sensor.
    #[error("bad input: {0}")]
    BadInput(String),
}

/// The fitted calibration of the whole array and its quality.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationFit {
    /// Per sensor.
    pub sensors: Vec<SensorCorrection>,
    /// The scale s: mean |raw − o| over all samples and sensors, µT.
    pub scale_ut: f64,
    /// RMS deviation of |raw| from its mean over all samples and sensors, before, µT.
    pub rms_before_ut: f64,
    /// RMS deviation of |corrected| from `scale_ut`, after, µT.
    pub rms_after_ut: f64,
    /// Worst per-sensor RMS angle between a sensor's corrected field and sensor 0's, mrad.
    pub alignment_rms_mrad: f64,
    /// Fraction of the direction bins visited by sensor 0's field.
    pub coverage: f64,
    /// `isotropy` of sensor 0's field directions.
    pub isotropy: f64,
    /// Samples used.
    pub samples: usize,
}

/// Number of direction bins of `coverage` (a Fibonacci sphere).
pub const COVERAGE_BINS: usize = 50;

fn fibonacci_bins() -> Vec<Vec3> {
    let n = COVERAGE_BINS as f64;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..COVERAGE_BINS)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * i as f64;
            Vec3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

/// Angular radius of a direction bin: a bin is visited by a direction within this angle.
pub const COVERAGE_BIN_RADIUS_DEG: f64 = 15.0;

/// Fraction of `COVERAGE_BINS` evenly spread directions that have at least one of `vectors`
/// within `COVERAGE_BIN_RADIUS_DEG` (zero vectors ignored). A full tumble reaches 1, one
/// great circle ≈ 0.26, a hemisphere ≈ 0.5.
pub fn coverage(vectors: &[Vec3]) -> f64 {
    Directions::of(vectors).coverage()
}

/// 3 × the smallest eigenvalue of the mean of uuᵀ over the unit directions of `vectors`:
/// 1 for directions spread evenly over the sphere (or a hemisphere), 0 for a single plane.
pub fn isotropy(vectors: &[Vec3]) -> f64 {
    Directions::of(vectors).isotropy()
}

/// The directions seen so far, one vector at a time: what `coverage` and `isotropy` measure,
/// kept up to date as a calibration session collects (its progress without refitting).
#[derive(Clone, Debug)]
pub struct Directions {
    bins: Vec<Vec3>,
    cos_radius: f64,
    hit: Vec<bool>,
    /// Σ uuᵀ over the unit directions.
    scatter: Mat3,
    count: usize,
}

impl Default for Directions {
    fn default() -> Self {
        let bins = fibonacci_bins();
        Directions {
            hit: vec![false; bins.len()],
            bins,
            cos_radius: COVERAGE_BIN_RADIUS_DEG.to_radians().cos(),
            scatter: Mat3::zeros(),
            count: 0,
        }
    }
}

impl Directions {
    /// The directions of `vectors`.
    pub fn of(vectors: &[Vec3]) -> Self {
        let mut d = Directions::default();
        for v in vectors {
            d.push(v);
        }
        d
    }

    /// Adds a vector's direction (a zero or non-finite vector is ignored).
    pub fn push(&mut self, v: &Vec3) {
        let n = v.norm();
        if !(n > 0.0 && n.is_finite()) {
            return;
        }
        let u = v / n;
        for (h, b) in self.hit.iter_mut().zip(&self.bins) {
            if b.dot(&u) >= self.cos_radius {
                *h = true;
            }
        }
        self.scatter += u * u.transpose();
        self.count += 1;
    }

    /// Fraction of the `COVERAGE_BINS` bins visited (see `coverage`).
    pub fn coverage(&self) -> f64 {
        self.hit.iter().filter(|h| **h).count() as f64 / self.bins.len() as f64
    }

    /// `isotropy` of the directions so far (0 without any).
    pub fn isotropy(&self) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let eig = (self.scatter / self.count as f64).symmetric_eigen();
        3.0 * eig.eigenvalues.min()
    }
}

/// `fit_ellipsoid`'s failure for too little orientation coverage.
fn not_ellipsoid(why: &str) -> Error {
    invalid("readings", format!("{why}: no ellipsoid (too little orientation coverage)"))
}

/// The ellipsoid through `points`: offset `o` and symmetric positive-definite `C₀` with
/// `|C₀(p − o)| ≈ 1`. Algebraic least squares of `pᵀMp + bᵀp = 1` (9 unknowns) on centred and
/// scaled points, for conditioning.
pub fn fit_ellipsoid(points: &[Vec3]) -> Result<(Vec3, Mat3), Error> {
    if points.len() < 9 {
        return Err(Error::NotEnoughData(format!("{} points; an ellipsoid needs at least 9", points.len())));
    }
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vec3>() / n;
    let spread = (points.iter().map(|p| (p - mean).norm_squared()).sum::<f64>() / n).sqrt();
    if !(spread > 0.0) || !spread.is_finite() {
        return Err(invalid("readings", "they do not vary"));
    }
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    let mut atb = SVector::<f64, 9>::zeros();
    for p in points {
        let q = (p - mean) / spread;
        let (x, y, z) = (q.x, q.y, q.z);
        let row = SVector::<f64, 9>::from_column_slice(&[
            x * x,
            y * y,
            z * z,
            2.0 * x * y,
            2.0 * x * z,
            2.0 * y * z,
            2.0 * x,
            2.0 * y,
            2.0 * z,
        ]);
        ata += row * row.transpose();
        atb += row;
    }
    let sol = ata.cholesky().ok_or_else(|| not_ellipsoid("the readings do not span one"))?.solve(&atb);
    let m = Mat3::new(sol[0], sol[3], sol[4], sol[3], sol[1], sol[5], sol[4], sol[5], sol[2]);
    let g = Vec3::new(sol[6], sol[7], sol[8]);
    let m_inv = m.try_inverse().ok_or_else(|| invalid("readings", "the fitted quadric is singular"))?;
    let centre = -(m_inv * g);
    // (q − c)ᵀ M (q − c) = 1 + cᵀ M c
    let k = 1.0 + centre.dot(&(m * centre));
    if !(k > 0.0) {
        return Err(invalid("readings", "the fitted quadric is not an ellipsoid"));
    }
    let eig = (m / k).symmetric_eigen();
    if eig.eigenvalues.iter().any(|l| !(*l > 0.0)) {
        return Err(not_ellipsoid("the fitted quadric is not one"));
    }
    let sqrt = eig.eigenvectors * Mat3::from_diagonal(&eig.eigenvalues.map(f64::sqrt)) * eig.eigenvectors.transpose();
    let offset = mean + centre * spread;
    Ok((offset, sqrt / spread))
}

/// The rotation R minimising Σ |R·fromᵢ − toᵢ|² (orthogonal Procrustes / Kabsch, det R = +1).
pub fn procrustes(from: &[Vec3], to: &[Vec3]) -> Mat3 {
    let mut h = Mat3::zeros();
    for (a, b) in from.iter().zip(to) {
        h += b * a.transpose();
    }
    let svd = h.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Mat3::identity();
    };
    let d = (u * v_t).determinant().signum();
    u * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, if d == 0.0 { 1.0 } else { d })) * v_t
}

/// Fits the array's calibration from `samples[t][k]`, sensor k's raw reading (µT) at time t.
pub fn calibrate(samples: &[Vec<Vec3>], options: &CalibrationOptions) -> Result<CalibrationFit, CalibrationError> {
    let need = options.samples_needed();
    if samples.len() < need {
        return Err(CalibrationError::TooFewSamples { got: samples.len(), need });
    }
    let sensors = samples[0].len();
    if sensors == 0 {
        return Err(CalibrationError::BadInput("samples with no sensor".into()));
    }
    if samples.iter().any(|s| s.len() != sensors) {
        return Err(CalibrationError::BadInput("samples with different sensor counts".into()));
    }
    let column = |k: usize| samples.iter().map(|s| s[k]).collect::<Vec<_>>();
    let s0 = column(0);
    // Directions of the raw readings: offsets (a few µT) are small against |B|.
    let cov = coverage(&s0);
    if cov < options.min_coverage {
        return Err(CalibrationError::PoorCoverage { coverage: cov, need: options.min_coverage, bins: COVERAGE_BINS });
    }
    let iso = isotropy(&s0);
    if iso < options.min_isotropy {
        return Err(CalibrationError::Flat { isotropy: iso, need: options.min_isotropy });
    }
    let mut fits = Vec::with_capacity(sensors);
    for k in 0..sensors {
        let (o, c0) =
            fit_ellipsoid(&column(k)).map_err(|e| CalibrationError::Degenerate { sensor: k, detail: e.to_string() })?;
        fits.push((o, c0));
    }
    let count = (samples.len() * sensors) as f64;
    let scale =
        samples.iter().map(|s| s.iter().zip(&fits).map(|(r, (o, _))| (r - o).norm()).sum::<f64>()).sum::<f64>() / count;
    let corrected: Vec<Vec<Vec3>> =
        (0..sensors).map(|k| column(k).iter().map(|r| scale * (fits[k].1 * (r - fits[k].0))).collect()).collect();
    let mut out = Vec::with_capacity(sensors);
    let mut alignment_rms_mrad: f64 = 0.0;
    for k in 0..sensors {
        let rot = if k == 0 { Mat3::identity() } else { procrustes(&corrected[k], &corrected[0]) };
        let angle_sq = corrected[k]
            .iter()
            .zip(&corrected[0])
            .map(|(a, b)| {
                let ra = rot * a;
                let c = (ra.dot(b) / (ra.norm() * b.norm())).clamp(-1.0, 1.0);
                c.acos().powi(2)
            })
            .sum::<f64>()
            / samples.len() as f64;
        alignment_rms_mrad = alignment_rms_mrad.max(angle_sq.sqrt() * 1e3);
        out.push(SensorCorrection { offset_ut: fits[k].0, matrix: rot * (scale * fits[k].1) });
    }
    let mean_raw = samples.iter().flat_map(|s| s.iter().map(|r| r.norm())).sum::<f64>() / count;
    let rms_before =
        (samples.iter().flat_map(|s| s.iter().map(|r| (r.norm() - mean_raw).powi(2))).sum::<f64>() / count).sqrt();
    let rms_after = (samples
        .iter()
        .flat_map(|s| s.iter().zip(&out).map(|(r, c)| (c.apply(r).norm() - scale).powi(2)))
        .sum::<f64>()
        / count)
        .sqrt();
    Ok(CalibrationFit {
        sensors: out,
        scale_ut: scale,
        rms_before_ut: rms_before,
        rms_after_ut: rms_after,
        alignment_rms_mrad,
        coverage: cov,
        isotropy: iso,
        samples: samples.len(),
    })
}

#[cfg(test)]
mod tests {
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    use super::*;

    /// Raw readings `[t][k]`, true fields, and per-sensor (A, o).
    type Session = (Vec<Vec<Vec3>>, Vec<Vec3>, Vec<(Mat3, Vec3)>);

    fn random_rotation(rng: &mut ChaCha8Rng) -> Mat3 {
        let axis = Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal)).normalize();
        let angle = rng.random_range(-0.5..0.5);
        *nalgebra::Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), angle).matrix()
    }

    /// A tumbling array in a 48 µT field seen by `sensors` imperfect sensors with noise σ.
    fn session(n: usize, sensors: usize, sigma: f64, seed: u64, full: bool) -> Session {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let truth: Vec<(Mat3, Vec3)> = (0..sensors)
            .map(|_| {
                let gains = Vec3::from_fn(|_, _| 1.0 + rng.random_range(-0.03..0.03));
                let mut e = Mat3::identity();
                for i in 0..3 {
                    for j in 0..3 {
                        if i != j {
                            e[(i, j)] = rng.random_range(-0.017..0.017);
                        }
                    }
                }
                let o = Vec3::from_fn(|_, _| rng.random_range(-2.0..2.0));
                (Mat3::from_diagonal(&gains) * e, o)
            })
            .collect();
        let mut fields = Vec::new();
        let samples = (0..n)
            .map(|_| {
                let mut b = Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
                if !full {
                    b.z *= 0.02; // a single plane of directions
                }
                let b = 48.0 * b.normalize();
                fields.push(b);
                truth
                    .iter()
                    .map(|(a, o)| a * b + o + Vec3::from_fn(|_, _| sigma * rng.sample::<f64, _>(StandardNormal)))
                    .collect()
            })
            .collect();
        (samples, fields, truth)
    }

    #[test]
    fn ellipsoid_fit_recovers_offset_and_shape() {
        let (samples, _, truth) = session(2000, 1, 0.0, 3, true);
        let pts: Vec<Vec3> = samples.iter().map(|s| s[0]).collect();
        let (o, c0) = fit_ellipsoid(&pts).unwrap();
        assert!((o - truth[0].1).norm() < 1e-9, "offset {o} vs {}", truth[0].1);
        for p in &pts {
            assert!(((c0 * (p - o)).norm() - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn procrustes_finds_a_rotation() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let r = random_rotation(&mut rng);
        let from: Vec<Vec3> = (0..50).map(|_| Vec3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal))).collect();
        let to: Vec<Vec3> = from.iter().map(|v| r * v).collect();
        assert!((procrustes(&from, &to) - r).norm() < 1e-12);
    }

    #[test]
    fn calibration_makes_sensors_agree_with_the_truth_up_to_one_similarity() {
        let sigma = 0.025;
        let (samples, fields, _) = session(5000, 8, sigma, 7, true);
        let fit = calibrate(&samples, &CalibrationOptions::default()).unwrap();
        assert!(fit.coverage > 0.95);
        assert!(fit.rms_before_ut > 0.3, "{}", fit.rms_before_ut);
        assert!(fit.rms_after_ut < 1.5 * sigma, "{}", fit.rms_after_ut);
        // Sensor 0's frame: one global rotation (and the scale) maps the truth onto it.
        let cal0: Vec<Vec3> = samples.iter().map(|s| fit.sensors[0].apply(&s[0])).collect();
        let scaled: Vec<Vec3> = fields.iter().map(|b| b * (fit.scale_ut / 48.0)).collect();
        let q = procrustes(&scaled, &cal0);
        for k in 0..8 {
            let err = (samples
                .iter()
                .zip(&scaled)
                .map(|(s, b)| (fit.sensors[k].apply(&s[k]) - q * b).norm_squared() / 3.0)
                .sum::<f64>()
                / samples.len() as f64)
                .sqrt();
            assert!(err < 2.0 * sigma, "sensor {k}: per-axis rms error {err}");
        }
    }

    #[test]
    fn refuses_too_few_samples_and_poor_coverage() {
        let (samples, _, _) = session(50, 8, 0.025, 1, true);
        assert!(matches!(
            calibrate(&samples, &CalibrationOptions::default()),
            Err(CalibrationError::TooFewSamples { got: 50, .. })
        ));
        let (samples, _, _) = session(2000, 8, 0.025, 1, false);
        let err = calibrate(&samples, &CalibrationOptions::default()).unwrap_err();
        assert!(matches!(err, CalibrationError::PoorCoverage { .. } | CalibrationError::Flat { .. }), "{err}");
        assert!(isotropy(&samples.iter().map(|s| s[0]).collect::<Vec<_>>()) < 0.1);
    }

    #[test]
    fn directions_pushed_one_by_one_measure_what_the_finish_check_measures() {
        let (samples, _, _) = session(300, 1, 0.025, 4, true);
        let s0: Vec<Vec3> = samples.iter().map(|s| s[0]).collect();
        let mut d = Directions::default();
        assert_eq!((d.coverage(), d.isotropy()), (0.0, 0.0));
        for v in &s0[..30] {
            d.push(v);
        }
        let partial = d.coverage();
        assert!(partial > 0.0 && partial < 1.0, "{partial}");
        for v in &s0[30..] {
            d.push(v);
        }
        d.push(&Vec3::zeros());
        assert_eq!(d.coverage(), coverage(&s0));
        assert!(d.coverage() > partial);
        assert!((d.isotropy() - isotropy(&s0)).abs() < 1e-12);
    }
}
