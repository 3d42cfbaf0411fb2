//! The sensor model: per-sensor offset and gain/misalignment matrix drawn from the seed
//! (raw = A·B_true + o), Gaussian noise per conversion from a per-sample random stream, and
//! 14-bit quantisation over the selected range with the saturation flag.

use magtrack_board::{AXES, DataFrame, Range, SENSORS, SensorStatus, ut_to_counts};
use magtrack_physics::{Mat3, Vec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::Serialize;

use crate::scenario::SensorSpec;

const IMPERFECTION_STREAM: u64 = 0x696d_7065_7266_6563;
const NOISE_STREAM: u64 = 0x6e6f_6973_6500_0002;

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

/// The imperfections of every sensor and the noise level; noise is drawn from a random
/// stream keyed by (seed, sample number), so a sample's noise does not depend on timing.
#[derive(Clone, Debug)]
pub struct SensorModel {
    pub errors: Vec<SensorError>,
    /// Per-axis σ of one conversion, µT.
    pub noise_ut: f64,
    seed: u64,
}

impl SensorModel {
    /// Draws `sensors` imperfections from `seed` within the bounds of `spec`.
    pub fn draw(spec: &SensorSpec, sensors: usize, noise_ut: f64, seed: u64) -> SensorModel {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ IMPERFECTION_STREAM);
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
        SensorModel { errors, noise_ut, seed }
    }

    /// Perfect sensors with noise `noise_ut`.
    pub fn ideal(sensors: usize, noise_ut: f64, seed: u64) -> SensorModel {
        SensorModel { errors: vec![SensorError::IDEAL; sensors], noise_ut, seed }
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
