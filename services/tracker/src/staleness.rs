//! Whether the board calibration has gone stale: the fits' normalised residual stays above
//! what the model explains over a whole minute while no disturbance is flagged (a drifting
//! board, a bumped sensor), so the status and the page suggest refining the calibration again.

use std::collections::VecDeque;

/// The window the median is taken over, s of device time.
pub const STALE_WINDOW_S: f64 = 60.0;
/// The median normalised residual above which the calibration is called stale, σ.
pub const STALE_SIGMA: f64 = 1.3;
/// One residual kept per this many µs of device time (600 over the window).
const KEEP_EVERY_US: u64 = 100_000;

/// The locked, undisturbed poses' residuals over the last minute.
#[derive(Debug, Default)]
pub struct Staleness {
    kept: VecDeque<(u64, f64)>,
}

impl Staleness {
    /// A pose: `residual_sigma` counts if the pose is locked and not disturbed (a disturbance
    /// is the room's, not the calibration's); a pose not locked starts no new window.
    pub fn push(&mut self, device_time_us: u64, residual_sigma: f64, counts: bool) {
        if let Some(&(last, _)) = self.kept.back()
            && device_time_us < last
        {
            self.kept.clear(); // a new device run: its clock starts again
        }
        if !counts || !residual_sigma.is_finite() {
            return;
        }
        if self.kept.back().is_some_and(|&(last, _)| device_time_us < last + KEEP_EVERY_US) {
            return;
        }
        self.kept.push_back((device_time_us, residual_sigma));
        let window_us = (STALE_WINDOW_S * 1e6) as u64;
        while self.kept.front().is_some_and(|&(t, _)| t + window_us < device_time_us) {
            self.kept.pop_front();
        }
    }

    /// The suggestion, when the median over a whole minute (at least half of it covered by
    /// counted poses) is above [`STALE_SIGMA`] and no disturbance is flagged now.
    pub fn suggestion(&self, disturbed_now: bool) -> Option<String> {
        let (&(first, _), &(last, _)) = (self.kept.front()?, self.kept.back()?);
        let full = (last - first) as f64 >= 0.95 * STALE_WINDOW_S * 1e6;
        let covered = self.kept.len() as f64 >= 0.5 * STALE_WINDOW_S * 1e6 / KEEP_EVERY_US as f64;
        if disturbed_now || !full || !covered {
            return None;
        }
        let mut values: Vec<f64> = self.kept.iter().map(|&(_, r)| r).collect();
        values.sort_by(f64::total_cmp);
        let median = values[values.len() / 2];
        (median > STALE_SIGMA).then(|| {
            format!(
                "the fits' median normalised residual over the last minute is {median:.2} σ (above {STALE_SIGMA} σ) with \
                 no field disturbance: the board calibration may have drifted or a sensor been moved; record a slow \
                 turn and refine it again (POST /api/v1/calibration/refine, or the page's self-calibration)"
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `seconds` of 200 Sa/s poses from `start_s` with residual `r`, counted or not.
    fn feed(s: &mut Staleness, start_s: f64, seconds: f64, r: f64, counts: bool) {
        let n = (seconds * 200.0) as u64;
        for i in 0..n {
            s.push((start_s * 1e6) as u64 + i * 5_000, r, counts);
        }
    }

    #[test]
    fn a_minute_above_the_threshold_undisturbed_is_stale_and_nothing_less_is() {
        let mut s = Staleness::default();
        feed(&mut s, 0.0, 61.0, 1.0, true);
        assert_eq!(s.suggestion(false), None, "a calibration the model explains");

        let mut s = Staleness::default();
        feed(&mut s, 0.0, 30.0, 1.45, true);
        assert_eq!(s.suggestion(false), None, "half a minute is not a minute");
        feed(&mut s, 30.0, 31.0, 1.45, true);
        let m = s.suggestion(false).expect("a minute at 1.45 σ");
        assert!(m.contains("1.45 σ (above 1.3 σ)") && m.contains("refine"), "{m}");
        assert_eq!(s.suggestion(true), None, "not while a disturbance is flagged");

        // The last minute only: a good minute after a bad one clears it.
        feed(&mut s, 61.0, 61.0, 1.05, true);
        assert_eq!(s.suggestion(false), None);

        // Disturbed or unlocked poses do not count: too few left to judge.
        let mut s = Staleness::default();
        feed(&mut s, 0.0, 61.0, 1.6, false);
        assert_eq!(s.suggestion(false), None);
        // A new device run (its clock restarts) starts a new window.
        let mut s = Staleness::default();
        feed(&mut s, 100.0, 61.0, 1.6, true);
        assert!(s.suggestion(false).is_some());
        feed(&mut s, 0.0, 10.0, 1.6, true);
        assert_eq!(s.suggestion(false), None);
    }
}
