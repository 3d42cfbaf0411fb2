//! The ambient field beyond uniform: a first-order gradient about the array's centre (5 numbers:
//! symmetric and traceless, as a current-free field's must be), estimated as a slowly varying
//! state shared by the recent samples and taken out of each sample before its fit.
//!
//! The room's field changes only as the head moves through it, far slower than the sample rate,
//! so the gradient is not fitted afresh per sample (5 more unknowns in 24 numbers: a cost in
//! every pose's precision) but by recursive least squares over the stream with a forgetting time
//! `window_s`. Each locked fit's residual r (the sample less the gradient estimate, less the
//! fitted model) is r ≈ (I − P)·A·δg + noise, with A the gradient's design (3K × 5), P the
//! projection onto the fit's Jacobian J (the pose absorbs what of δg looks like a pose change)
//! and δg what is left of the gradient. With Q = (I − P)·A, the information Λ ← λΛ + QᵀQ/σ²
//! (λ = exp(−Δt/window_s)) and the step g ← g + (Λ + Λ₀)⁻¹ Qᵀr/σ² are the pose blocks
//! eliminated from the batch problem (the Schur complement), one sample at a time. Λ₀ is a weak
//! prior (sd [`PRIOR_GRADIENT_UT_PER_M`]) that keeps the first steps, and directions the motion
//! has not yet seen, from jumping.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::{Mat3, Vec3};

/// The ambient field the fits assume.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AmbientModel {
    /// A uniform field per sample (B_geo), as the paper.
    #[default]
    Uniform,
    /// B_geo per sample plus a first-order gradient shared by the recent samples.
    Gradient,
    /// The gradient where the data need it: estimated always, taken out of the samples only
    /// while it is significant ([`ACTIVE_CHI2`], off again below [`INACTIVE_CHI2`]).
    Auto,
}

impl AmbientModel {
    /// Its name in configurations and on the wire.
    pub fn as_str(&self) -> &'static str {
        match self {
            AmbientModel::Uniform => "uniform",
            AmbientModel::Gradient => "gradient",
            AmbientModel::Auto => "auto",
        }
    }
}

impl std::str::FromStr for AmbientModel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "uniform" => Ok(AmbientModel::Uniform),
            "gradient" => Ok(AmbientModel::Gradient),
            "auto" => Ok(AmbientModel::Auto),
            _ => Err(format!("ambient {s:?}: expected \"uniform\", \"gradient\" or \"auto\"")),
        }
    }
}

/// The prior standard deviation of each gradient component, µT/m: far above a lab's 1–10 µT/m,
/// so it only damps the first samples' steps.
pub const PRIOR_GRADIENT_UT_PER_M: f64 = 100.0;

/// Default forgetting time of the gradient estimate, s. The array's 8 sensors determine the
/// gradient well from a few samples (an ideal room's poses: 0.0439° against the uniform model's
/// 0.0441° median), so the window is short against the array-frame gradient's changes as the
/// head turns: on the simulator's `eye-room` with 10 µT/m the median orientation error was
/// 0.078° with 0.5 s, 0.057° with 0.25 s, 0.047° with 0.1 s, 0.045° with 0.05 s (uniform model
/// 0.297°); 0.1 s keeps the ideal room's mean ρ² at 1.01.
pub const DEFAULT_WINDOW_S: f64 = 0.1;

/// `Auto` takes the gradient out once gᵀΛg (its estimate against its information, χ² with 5
/// degrees of freedom where there is none) exceeds this: χ²₅'s 10⁻⁶ upper quantile is 35.9, so
/// an ideal room switches it on by chance about once in 1.4 hours at 200 Sa/s (for a moment,
/// at a noise-sized gradient); 1 µT/m is ≈ 100 with the default window.
pub const ACTIVE_CHI2: f64 = 36.0;
/// ... and leaves it in again below this (hysteresis: a gradient near the limit does not chatter).
pub const INACTIVE_CHI2: f64 = 18.0;

/// The gradient's five numbers → its matrix, µT/m: (gxx, gyy, gxy, gxz, gyz), gzz = −gxx − gyy.
pub fn gradient_matrix(g: &SVector<f64, 5>) -> Mat3 {
    Mat3::new(g[0], g[2], g[3], g[2], g[1], g[4], g[3], g[4], -g[0] - g[1])
}

/// The recursive estimate of the ambient gradient over a stream (see the module's header).
#[derive(Clone, Debug)]
pub struct GradientEstimator {
    centre_mm: Vec3,
    /// ∂(G·x_k)/∂g per sensor, x_k = s_k − centre in m: the design A, 3K × 5.
    design: DMatrix<f64>,
    window_s: f64,
    noise_ut: f64,
    information: SMatrix<f64, 5, 5>,
    g_ut_per_m: SVector<f64, 5>,
    last_time_us: Option<u64>,
    /// `Auto`: taking it out only while significant; else always.
    auto: bool,
    /// Taken out of the samples now.
    active: bool,
    /// Time observed since the start or the last reset, s.
    observed_s: f64,
}

impl GradientEstimator {
    /// An estimator for the sensors at `sensors_mm` with per-axis noise `noise_ut`, forgetting
    /// over `window_s`; `auto`: the gradient is taken out only while significant.
    pub fn new(sensors_mm: &[Vec3], noise_ut: f64, window_s: f64, auto: bool) -> Self {
        let centre_mm = sensors_mm.iter().sum::<Vec3>() / sensors_mm.len().max(1) as f64;
        let mut design = DMatrix::zeros(3 * sensors_mm.len(), 5);
        for (k, s) in sensors_mm.iter().enumerate() {
            let x = (s - centre_mm) * 1e-3;
            let columns = [
                Vec3::new(x.x, 0.0, -x.z),
                Vec3::new(0.0, x.y, -x.z),
                Vec3::new(x.y, x.x, 0.0),
                Vec3::new(x.z, 0.0, x.x),
                Vec3::new(0.0, x.z, x.y),
            ];
            for (j, c) in columns.iter().enumerate() {
                design.fixed_view_mut::<3, 1>(3 * k, j).copy_from(c);
            }
        }
        Self {
            centre_mm,
            design,
            window_s: window_s.max(1e-3),
            noise_ut,
            information: SMatrix::zeros(),
            g_ut_per_m: SVector::zeros(),
            last_time_us: None,
            auto,
            active: !auto,
            observed_s: 0.0,
        }
    }

    /// The gradient taken out of the samples now, µT/m, array frame (`None`: none, `Auto` while
    /// the data do not need it).
    pub fn applied_ut_per_m(&self) -> Option<Mat3> {
        self.active.then(|| self.gradient_ut_per_m())
    }

    /// Forgets the estimate: after a sample the tracker could not lock, whose field the
    /// estimate may have made worse (a wrong gradient taken out keeps every later lock away).
    pub fn reset(&mut self) {
        self.information = SMatrix::zeros();
        self.g_ut_per_m = SVector::zeros();
        self.last_time_us = None;
        self.active = !self.auto;
        self.observed_s = 0.0;
    }

    /// gᵀΛg: the estimate's size against its information (χ²₅ in a room without a gradient).
    pub fn significance(&self) -> f64 {
        (self.g_ut_per_m.transpose() * self.information * self.g_ut_per_m)[(0, 0)]
    }

    /// The estimated gradient, µT/m, array frame.
    pub fn gradient_ut_per_m(&self) -> Mat3 {
        gradient_matrix(&self.g_ut_per_m)
    }

    /// The sample with the applied gradient's field about the array's centre taken out.
    pub fn correct(&self, sample: &[Vec3], sensors_mm: &[Vec3]) -> Vec<Vec3> {
        if !self.active {
            return sample.to_vec();
        }
        let g = self.gradient_ut_per_m();
        sample.iter().zip(sensors_mm).map(|(b, s)| b - g * ((s - self.centre_mm) * 1e-3)).collect()
    }

    /// Takes one locked fit's residual (corrected sample − model, 3K, µT) and Jacobian (3K × p)
    /// into the estimate; `time_us`: the sample's device time, if known (else 5 ms a sample).
    pub fn observe(&mut self, residual_ut: &DVector<f64>, jacobian: &DMatrix<f64>, time_us: Option<u64>) {
        let dt_s = match (time_us, self.last_time_us) {
            (Some(now), Some(then)) => now.abs_diff(then) as f64 * 1e-6,
            _ => 0.005,
        };
        self.last_time_us = time_us;
        let Some(normal) = (jacobian.transpose() * jacobian).cholesky() else { return };
        let q = &self.design - jacobian * normal.solve(&(jacobian.transpose() * &self.design));
        let w = 1.0 / (self.noise_ut * self.noise_ut);
        let qtq: SMatrix<f64, 5, 5> = (q.transpose() * &q * w).fixed_view::<5, 5>(0, 0).into_owned();
        let qtr: SVector<f64, 5> = (q.transpose() * residual_ut * w).fixed_view::<5, 1>(0, 0).into_owned();
        // The residual holds what the applied gradient left: the estimate's innovation is what
        // it holds beyond the estimate (the same as the residual itself while it is applied).
        let qtr = if self.active { qtr } else { qtr - qtq * self.g_ut_per_m };
        let forget = (-dt_s / self.window_s).exp();
        self.information = self.information * forget + qtq;
        let prior = SMatrix::<f64, 5, 5>::identity() / (PRIOR_GRADIENT_UT_PER_M * PRIOR_GRADIENT_UT_PER_M);
        if let Some(c) = (self.information + prior).cholesky() {
            let step = c.solve(&qtr);
            if step.iter().all(|v| v.is_finite()) {
                self.g_ut_per_m += step;
            }
        }
        self.observed_s += dt_s;
        // Auto waits for two windows of data: the first samples' estimate, taken out at once,
        // moved a biased board's 15-parameter track enough to be judged a lost lock.
        if self.auto && self.observed_s >= 2.0 * self.window_s {
            let chi2 = self.significance();
            self.active = if self.active { chi2 > INACTIVE_CHI2 } else { chi2 > ACTIVE_CHI2 };
        }
    }
}
