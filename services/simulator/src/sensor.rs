//! The sensor model: per-sensor residuals the factory calibration does not know (B_res = R·B_true
//! + o_res, position errors) and factory imperfections (raw = A·B_res + o) drawn from the seed,
//! Gaussian noise per conversion from a per-sample random stream, and 14-bit quantisation.

use magtrack_board::{AXES, DataFrame, Range, SENSORS, SensorStatus, ut_to_counts};
use magtrack_physics::{Mat3, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

use crate::scenario::SensorSpec;

const IMPERFECTION_STREAM: u64 = 0x696d_7065_7266_6563;
const NOISE_STREAM: u64 = 0x6e6f_6973_6500_0002;
/// The residuals' own stream, so that adding them leaves every existing seed's factory
/// imperfections (and noise) exactly as they were.
const RESIDUAL_STREAM: u64 = 0x7265_7369_6475_0003;

/// One sensor's systematic errors: raw_µT = matrix · B_true_µT + offset_µT (+ noise).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SensorError {
    pub offset_ut: Vec3,
    /// Gains on the diagonal, cross-axis coupling off it: diag(g)·(I + E).
    pub matrix: Mat3,
}

impl SensorError {
    /// A perfect sensor.
    pub const IDEAL: SensorError = SensorError {
        offset_ut: Vec3::new(0.0, 0.0, 0.0),
        matrix: Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
    };

    /// The raw reading (before noise) for a true field.
    pub fn raw_ut(&self, b_true_ut: &Vec3) -> Vec3 {
        self.matrix * b_true_ut + self.offset_ut
    }

    /// Inverts `raw_ut`: the true field for a raw reading (A⁻¹(raw − o)).
    pub fn calibrate_ut(&self, raw_ut: &Vec3) -> Vec3 {
        let inverse = self.matrix.try_inverse().unwrap_or_else(Mat3::identity);
        inverse * (raw_ut - self.offset_ut)
    }
}

/// What a sensor does wrong beyond its factory calibration (the part a self-calibration has to
/// find): B_res_µT = matrix · B_true_µT + offset_µT, with B_true taken at the true position,
/// configured position + `position_error_mm`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ResidualError {
    pub offset_ut: Vec3,
    /// diag(1 + g) plus the off-diagonal coupling (additive, not a product: the entries are small).
    pub matrix: Mat3,
    /// True position − configured position, mm.
    pub position_error_mm: Vec3,
}

impl ResidualError {
    /// No residual: the factory calibration is exact and the sensor is where it is configured.
    pub const NONE: ResidualError = ResidualError {
        offset_ut: Vec3::new(0.0, 0.0, 0.0),
        matrix: Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        position_error_mm: Vec3::new(0.0, 0.0, 0.0),
    };

    /// The field the factory calibration gives back for the true field `b_true_ut`.
    pub fn response_ut(&self, b_true_ut: &Vec3) -> Vec3 {
        self.matrix * b_true_ut + self.offset_ut
    }

    /// Draws `sensors` residuals from `seed` with the σ of `spec`. Every sensor takes the same
    /// fixed number of standard normals whatever the σ (a σ of 0 just scales them away), so
    /// sensor k's residuals depend only on (seed, k) and the σ values: not on the motion, the
    /// sensor count or whether another kind of residual is switched on.
    pub fn draw(spec: &SensorSpec, sensors: usize, seed: u64) -> Vec<ResidualError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ RESIDUAL_STREAM);
        let mut gauss = |sd: f64| {
            let z: f64 = rng.sample(StandardNormal);
            // Exact zeros (not −0.0) when off, so a zero σ reproduces the old readings bit for bit.
            if sd > 0.0 { sd * z } else { 0.0 }
        };
        let coupling_sd = spec.residual_misalignment_sd_deg.to_radians();
        (0..sensors)
            .map(|_| {
                let gains = Vec3::from_fn(|_, _| 1.0 + gauss(spec.residual_gain_sd));
                let offset_ut = Vec3::from_fn(|_, _| gauss(spec.residual_offset_sd_ut));
                let mut matrix = Mat3::from_diagonal(&gains);
                for i in 0..3 {
                    for j in 0..3 {
                        if i != j {
                            matrix[(i, j)] = gauss(coupling_sd);
                        }
                    }
                }
                let position_error_mm = Vec3::from_fn(|_, _| gauss(spec.position_sd_mm));
                ResidualError { offset_ut, matrix, position_error_mm }
            })
            .collect()
    }
}

/// The imperfections of every sensor and the noise level; noise is drawn from a random
/// stream keyed by (seed, sample number), so a sample's noise does not depend on timing.
#[derive(Clone, Debug)]
pub struct SensorModel {
    /// Factory imperfections (inverted by the factory calibration).
    pub errors: Vec<SensorError>,
    /// Residuals left after the factory calibration, position errors included.
    pub residuals: Vec<ResidualError>,
    /// Per-axis σ of one conversion, µT.
    pub noise_ut: f64,
    seed: u64,
}

impl SensorModel {
    /// Draws `sensors` factory imperfections from `seed` within the bounds of `spec`, and their
    /// residuals with the σ of `spec` (a live board).
    pub fn draw(spec: &SensorSpec, sensors: usize, noise_ut: f64, seed: u64) -> SensorModel {
        let board = spec.board_seed.unwrap_or(seed);
        let mut rng = ChaCha8Rng::seed_from_u64(board ^ IMPERFECTION_STREAM);
        let mut sym = |max: f64| if max > 0.0 { rng.random_range(-max..=max) } else { 0.0 };
        let coupling = spec.misalignment_max_deg.to_radians().sin();
        let errors = (0..sensors)
            .map(|_| {
                let offset_ut = Vec3::new(sym(spec.offset_max_ut), sym(spec.offset_max_ut), sym(spec.offset_max_ut));
                let gains = Vec3::new(1.0 + sym(spec.gain_max), 1.0 + sym(spec.gain_max), 1.0 + sym(spec.gain_max));
                let mut e = Mat3::identity();
                for i in 0..3 {
                    for j in 0..3 {
                        if i != j {
                            e[(i, j)] = sym(coupling);
                        }
                    }
                }
                SensorError { offset_ut, matrix: Mat3::from_diagonal(&gains) * e }
            })
            .collect();
        let residuals = ResidualError::draw(spec, sensors, board);
        SensorModel { errors, residuals, noise_ut, seed }
    }

    /// Factory-calibrated sensors (the offline CSV mode): no factory imperfections, only the
    /// residuals of `spec` (the same as `draw` gives for this seed).
    pub fn calibrated(spec: &SensorSpec, sensors: usize, noise_ut: f64, seed: u64) -> SensorModel {
        let residuals = ResidualError::draw(spec, sensors, spec.board_seed.unwrap_or(seed));
        SensorModel { errors: vec![SensorError::IDEAL; sensors], residuals, noise_ut, seed }
    }

    /// Perfect sensors with noise `noise_ut`.
    pub fn ideal(sensors: usize, noise_ut: f64, seed: u64) -> SensorModel {
        SensorModel {
            errors: vec![SensorError::IDEAL; sensors],
            residuals: vec![ResidualError::NONE; sensors],
            noise_ut,
            seed,
        }
    }

    /// Sensor `k`'s reading before noise for the true field at its true position:
    /// A·(R·B_true + o_res) + o.
    pub fn reading_ut(&self, k: usize, b_true_ut: &Vec3) -> Vec3 {
        self.errors[k].raw_ut(&self.residuals[k].response_ut(b_true_ut))
    }

    /// Every sensor's position error (true − configured), mm.
    pub fn position_errors_mm(&self) -> Vec<Vec3> {
        self.residuals.iter().map(|r| r.position_error_mm).collect()
    }

    /// The random stream of sample `seq`'s noise.
    pub fn noise_rng(&self, seq: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ NOISE_STREAM);
        rng.set_stream(seq);
        rng
    }

    /// One Gaussian noise vector (σ = `noise_ut` per axis).
    pub fn noise(&self, rng: &mut ChaCha8Rng) -> Vec3 {
        Vec3::from_fn(|_, _| self.noise_ut * rng.sample::<f64, _>(StandardNormal))
    }
}

/// The DATA frame a board sends for raw readings `raw_ut` (one per sensor, µT): counts rounded
/// and clamped to 14 bits for `range`, the saturated bit set when any axis is pinned.
pub fn data_frame(sequence: u32, time_us: u64, raw_ut: &[Vec3], range: Range) -> DataFrame {
    let mut counts = [[0i16; AXES]; SENSORS];
    let mut status = [SensorStatus::OK; SENSORS];
    for (k, raw) in raw_ut.iter().take(SENSORS).enumerate() {
        counts[k] = [0, 1, 2].map(|a| ut_to_counts(raw[a], range));
        status[k] = SensorStatus::from_counts(counts[k], false);
    }
    DataFrame { sequence, time_us, counts, status }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn imperfections_are_within_bounds_and_seeded() {
        let spec = SensorSpec::default();
        let a = SensorModel::draw(&spec, 8, 0.025, 1);
        let b = SensorModel::draw(&spec, 8, 0.025, 1);
        let c = SensorModel::draw(&spec, 8, 0.025, 2);
        assert_eq!(a.errors, b.errors);
        assert_ne!(a.errors, c.errors);
        for e in &a.errors {
            assert!(e.offset_ut.iter().all(|o| o.abs() <= 2.0));
            for i in 0..3 {
                assert!((e.matrix[(i, i)] - 1.0).abs() <= 0.03 + 1e-12);
                for j in 0..3 {
                    if i != j {
                        assert!(e.matrix[(i, j)].abs() <= 1.03 * 1f64.to_radians().sin());
                    }
                }
            }
            let b = Vec3::new(10.0, -20.0, 30.0);
            assert!((e.calibrate_ut(&e.raw_ut(&b)) - b).norm() < 1e-12);
        }
    }

    #[test]
    fn existing_seeds_keep_their_factory_imperfections() {
        // Sensor 0 of seed 1 with the default bounds, as drawn before the residuals existed:
        // the residuals' own stream must not move it, whatever their σ.
        let want_offset = [-1.6918947703635938, 0.19549827132237851, -0.9790845933914678];
        let want_matrix = [
            [1.007032948482402, 0.01620109118372043, 0.004924578111890313],
            [0.008120098652710355, 1.0183626246811162, 0.013510783423984615],
            [0.013247607623774232, 0.011352930291073364, 1.0186480589507536],
        ];
        let with_residuals = SensorSpec {
            residual_gain_sd: 0.002,
            residual_offset_sd_ut: 0.05,
            residual_misalignment_sd_deg: 0.2,
            position_sd_mm: 0.3,
            ..SensorSpec::default()
        };
        for spec in [SensorSpec::default(), with_residuals] {
            let e = SensorModel::draw(&spec, 8, 0.025, 1).errors[0];
            assert!((e.offset_ut - Vec3::from(want_offset)).amax() < 1e-12, "{:?}", e.offset_ut);
            assert!((e.matrix - crate::truth::from_rows(&want_matrix)).amax() < 1e-12, "{}", e.matrix);
        }
    }

    #[test]
    fn zero_sd_means_no_residual() {
        let m = SensorModel::draw(&SensorSpec::default(), 8, 0.025, 4);
        assert!(m.residuals.iter().all(|r| *r == ResidualError::NONE));
        let b = Vec3::new(10.0, -20.0, 30.0);
        assert_eq!(m.reading_ut(3, &b), m.errors[3].raw_ut(&b));
    }

    /// Sample mean and standard deviation.
    fn mean_sd(values: &[f64]) -> (f64, f64) {
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
        (mean, var.sqrt())
    }

    #[test]
    fn residuals_are_seeded_gaussian_with_the_configured_sd() {
        let spec = SensorSpec {
            residual_gain_sd: 0.002,
            residual_offset_sd_ut: 0.05,
            residual_misalignment_sd_deg: 0.2,
            position_sd_mm: 0.3,
            ..SensorSpec::default()
        };
        let sensors = 4000;
        let a = ResidualError::draw(&spec, sensors, 1);
        assert_eq!(a, ResidualError::draw(&spec, sensors, 1));
        assert_ne!(a, ResidualError::draw(&spec, sensors, 2));
        // Sensor k's residuals do not depend on how many sensors are drawn.
        assert_eq!(a[..8], ResidualError::draw(&spec, 8, 1)[..]);
        // Nor on the factory bounds: the live board and the calibrated one share them.
        let factory_free = SensorSpec { offset_max_ut: 0.0, gain_max: 0.0, misalignment_max_deg: 0.0, ..spec.clone() };
        assert_eq!(
            SensorModel::draw(&spec, 8, 0.0, 1).residuals,
            SensorModel::calibrated(&factory_free, 8, 0.0, 1).residuals
        );
        let (mut gains, mut offsets, mut couplings, mut positions) = (vec![], vec![], vec![], vec![]);
        for r in &a {
            for i in 0..3 {
                gains.push(r.matrix[(i, i)] - 1.0);
                offsets.push(r.offset_ut[i]);
                positions.push(r.position_error_mm[i]);
                for j in 0..3 {
                    if i != j {
                        couplings.push(r.matrix[(i, j)]);
                    }
                }
            }
        }
        let sd_rad = 0.2f64.to_radians();
        for (what, values, sd) in [
            ("gain", &gains, 0.002),
            ("offset", &offsets, 0.05),
            ("coupling", &couplings, sd_rad),
            ("position", &positions, 0.3),
        ] {
            // 12 000–24 000 values: the sample sd is within ≈ 1 % of σ, the mean within ≈ 1 % σ.
            let (mean, got) = mean_sd(values);
            assert!((got / sd - 1.0).abs() < 0.05, "{what}: sample sd {got}, configured {sd}");
            assert!(mean.abs() < 0.05 * sd, "{what}: mean {mean}, σ {sd}");
        }
        // One kind switched off leaves the others as they were (the draws are always taken).
        let no_position = ResidualError::draw(&SensorSpec { position_sd_mm: 0.0, ..spec.clone() }, 8, 1);
        for (x, y) in no_position.iter().zip(&a) {
            assert_eq!((x.offset_ut, x.matrix), (y.offset_ut, y.matrix));
            assert_eq!(x.position_error_mm, Vec3::zeros());
        }
    }

    #[test]
    fn saturation_is_flagged() {
        let mut raw = vec![Vec3::new(10.0, 0.0, 0.0); SENSORS];
        raw[3] = Vec3::new(0.0, 250.0, 0.0);
        let f200 = data_frame(1, 2, &raw, Range::Ut200);
        assert!(f200.status[3].saturated());
        assert!(!f200.status[0].saturated());
        assert_eq!(f200.counts[3][1], magtrack_board::COUNT_MAX);
        let f500 = data_frame(1, 2, &raw, Range::Ut500);
        assert!(!f500.status[3].saturated());
        assert_eq!(f500.counts[3][1], 4096);
    }

    #[test]
    fn noise_depends_only_on_seed_and_sample() {
        let m = SensorModel::ideal(8, 0.025, 9);
        let a = m.noise(&mut m.noise_rng(5));
        let b = m.noise(&mut m.noise_rng(5));
        let c = m.noise(&mut m.noise_rng(6));
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
