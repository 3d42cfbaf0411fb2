//! Summary statistics as the paper tabulates them: mean, variance, RSD = σ/|μ|, median.

use serde::{Deserialize, Serialize};

/// Mean, variance (unbiased) and relative standard deviation of a series.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Number of values.
    pub count: usize,
    /// Arithmetic mean μ.
    pub mean: f64,
    /// Unbiased variance σ².
    pub variance: f64,
    /// σ/|μ| (infinite for μ = 0).
    pub rsd: f64,
}

impl Summary {
    /// The summary of `values`; `None` when there are fewer than two.
    pub fn of(values: &[f64]) -> Option<Self> {
        let n = values.len();
        if n < 2 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        Some(Self { count: n, mean, variance, rsd: variance.sqrt() / mean.abs() })
    }

    /// The standard deviation σ.
    pub fn std_dev(&self) -> f64 {
        self.variance.sqrt()
    }
}

/// The median of `values` (reordered in place); `None` when empty or when a value is NaN.
pub fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() || values.iter().any(|v| v.is_nan()) {
        return None;
    }
    let n = values.len();
    values.sort_by(f64::total_cmp);
    Some(if n % 2 == 1 { values[n / 2] } else { 0.5 * (values[n / 2 - 1] + values[n / 2]) })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_a_known_series() {
        let s = Summary::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(s.mean, 2.5);
        assert!((s.variance - 5.0 / 3.0).abs() < 1e-15);
        assert!((s.rsd - (5.0f64 / 3.0).sqrt() / 2.5).abs() < 1e-15);
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), Some(2.5));
        assert_eq!(median(&mut [f64::NAN]), None);
    }
}
