//! Field disturbance: every fit's normalised residual and a flag while it stays above what the
//! sensors' noise explains (the bad-fit flag of electromagnetic trackers). Iron near the array,
//! a room's gradient, a miscalibrated board or a magnet the model does not describe raise it.
//!
//! The rule, for a fit of p parameters to N field components with per-axis noise σ:
//! the normalised residual is `ρ = √(RSS / (N − p)) / σ`, so E[ρ²] = 1 where the model explains
//! the data (RSS/σ² ~ χ²(N − p)). The flag rises when the mean of ρ² over the last W fits
//! exceeds the upper α quantile of χ²(W·(N − p)) / (W·(N − p)) — α = 10⁻⁹ by default, so an
//! ideal room raises no flag in days at 200 Sa/s — or a threshold the user set; it clears
//! when that mean falls below 0.9² of the threshold. The quantile is Wilson and Hilferty's
//! cube-root approximation (1931), accurate to < 0.1 % for the tens of degrees of freedom here,
//! with Acklam's rational approximation of the normal quantile.

use std::collections::VecDeque;

/// Settings of the disturbance flag.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DisturbanceOptions {
    /// Fits the mean is taken over (W): at 200 Sa/s, 10 is 50 ms.
    pub window: usize,
    /// The flag's threshold on the window's RMS normalised residual, σ; `None`: from the χ²
    /// distribution at `false_alarm`.
    pub threshold_sigma: Option<f64>,
    /// The probability that one window of an ideal room exceeds the default threshold.
    pub false_alarm: f64,
}

impl Default for DisturbanceOptions {
    fn default() -> Self {
        Self { window: 10, threshold_sigma: None, false_alarm: 1e-9 }
    }
}

impl DisturbanceOptions {
    /// The threshold in σ for fits with `dof` = N − p degrees of freedom.
    pub fn threshold_for(&self, dof: usize) -> f64 {
        self.threshold_sigma.unwrap_or_else(|| {
            let k = (self.window.max(1) * dof.max(1)) as f64;
            (chi2_upper_quantile(k, self.false_alarm) / k).sqrt()
        })
    }
}

/// The normalised residual ρ of a fit of `parameters` to `components` field values whose RMS
/// residual is `rms_ut`, for per-axis noise `noise_ut`.
pub fn normalised_residual(rms_ut: f64, components: usize, parameters: usize, noise_ut: f64) -> f64 {
    let dof = components.saturating_sub(parameters).max(1) as f64;
    (rms_ut * rms_ut * components as f64 / dof).sqrt() / noise_ut
}

/// The flag over a stream of fits.
#[derive(Clone, Debug)]
pub struct DisturbanceDetector {
    options: DisturbanceOptions,
    recent: VecDeque<f64>,
    sum: f64,
    disturbed: bool,
}

impl DisturbanceDetector {
    /// A detector with `options`; not disturbed.
    pub fn new(options: DisturbanceOptions) -> Self {
        Self { options, recent: VecDeque::with_capacity(options.window.max(1)), sum: 0.0, disturbed: false }
    }

    /// Adds a fit's normalised residual `rho` (with `dof` degrees of freedom); whether the
    /// stream is disturbed now. A non-finite residual leaves the state as it is.
    pub fn update(&mut self, rho: f64, dof: usize) -> bool {
        if !rho.is_finite() {
            return self.disturbed;
        }
        let window = self.options.window.max(1);
        while self.recent.len() >= window {
            self.sum -= self.recent.pop_front().unwrap_or(0.0);
        }
        self.recent.push_back(rho * rho);
        // A running sum drifts by rounding; the window is short, so recompute it.
        self.sum = self.recent.iter().sum();
        let mean = self.sum / self.recent.len() as f64;
        let on = self.options.threshold_for(dof).powi(2);
        if mean > on {
            self.disturbed = true;
        } else if mean < 0.81 * on {
            self.disturbed = false;
        }
        self.disturbed
    }

    /// Whether the stream is disturbed (as of the last fit).
    pub fn disturbed(&self) -> bool {
        self.disturbed
    }
}

/// The upper `alpha` quantile of χ²(k): Wilson–Hilferty, `k·(1 − 2/(9k) + z·√(2/(9k)))³`.
pub fn chi2_upper_quantile(k: f64, alpha: f64) -> f64 {
    let z = normal_quantile(1.0 - alpha);
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// The standard normal quantile at `p` ∈ (0, 1): Acklam's rational approximation (relative
/// error < 1.2·10⁻⁹), with the tail branch for p outside [0.02425, 0.97575].
pub fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] =
        [-5.447609879822406e1, 1.615858368580409e2, -1.556989798598866e2, 6.680131188771972e1, -1.328068155288572e1];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [7.784695709041462e-3, 3.224671290700398e-1, 2.445134137142996, 3.754408661907416];
    let p = p.clamp(1e-300, 1.0 - 1e-16);
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quantiles_match_tabulated_values() {
        // Normal: Φ⁻¹(0.975) = 1.959964, Φ⁻¹(1 − 10⁻⁹) = 5.997807.
        assert!((normal_quantile(0.975) - 1.959_964).abs() < 1e-5);
        assert!((normal_quantile(1.0 - 1e-9) - 5.997_807).abs() < 1e-4);
        assert!((normal_quantile(0.01) + 2.326_348).abs() < 1e-5);
        // χ²: the 0.95 quantile of χ²(15) is 24.996, of χ²(100) 124.342.
        assert!((chi2_upper_quantile(15.0, 0.05) - 24.996).abs() < 0.05);
        assert!((chi2_upper_quantile(100.0, 0.05) - 124.342).abs() < 0.05);
    }

    #[test]
    fn the_flag_rises_within_a_window_and_clears_after_one() {
        let mut d = DisturbanceDetector::new(DisturbanceOptions::default());
        let dof = 15;
        // 9-parameter fits of 24 components: the default threshold is ≈ 1.36 σ.
        let t = DisturbanceOptions::default().threshold_for(dof);
        assert!((1.3..1.45).contains(&t), "{t}");
        for _ in 0..100 {
            assert!(!d.update(1.0, dof));
        }
        // A residual of 4 σ: flagged on the first or second fit.
        let first = (0..10).position(|_| d.update(4.0, dof)).unwrap();
        assert!(first <= 1, "{first}");
        for _ in 0..50 {
            assert!(d.update(4.0, dof));
        }
        let cleared = (0..20).position(|_| !d.update(1.0, dof)).unwrap();
        assert!(cleared < 10, "{cleared}");
        assert!(!d.update(f64::NAN, dof));
    }

    #[test]
    fn a_set_threshold_is_used_with_ten_percent_hysteresis() {
        let options = DisturbanceOptions { window: 1, threshold_sigma: Some(3.0), false_alarm: 1e-9 };
        let mut d = DisturbanceDetector::new(options);
        assert!(!d.update(2.9, 15));
        assert!(d.update(3.1, 15));
        assert!(d.update(2.8, 15));
        assert!(!d.update(2.6, 15));
    }

    #[test]
    fn the_normalised_residual_of_pure_noise_is_one() {
        // RSS = (N − p) σ² on average: RMS = σ √((N − p)/N).
        let rms = 0.025 * (15.0f64 / 24.0).sqrt();
        assert!((normalised_residual(rms, 24, 9, 0.025) - 1.0).abs() < 1e-12);
    }
}
