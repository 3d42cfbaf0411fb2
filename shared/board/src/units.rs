//! Raw ADC counts ↔ µT for a field range. 14-bit signed counts span -8192..=8191 and
//! 8192 counts equal the range's full scale, so ±range µT maps to ±8192 counts.

use crate::config::Range;

/// Most negative count the 14-bit ADC reports (= -full scale).
pub const COUNT_MIN: i16 = -8192;

/// Most positive count the 14-bit ADC reports (one LSB short of +full scale).
pub const COUNT_MAX: i16 = 8191;

/// Counts corresponding to the range's full-scale field (2^13).
pub const FULL_SCALE_COUNTS: f64 = 8192.0;

/// Field in µT for a raw count: `counts × range_ut / 8192`.
pub fn counts_to_ut(counts: i16, range: Range) -> f64 {
    f64::from(counts) * range.ut_per_count()
}

/// Count the ADC would report for `field_ut`: rounded to the nearest LSB and clamped to
/// `COUNT_MIN..=COUNT_MAX`, so a field beyond the range reads as a saturated count like
/// the real chip does. NaN maps to 0.
pub fn ut_to_counts(field_ut: f64, range: Range) -> i16 {
    if field_ut.is_nan() {
        return 0;
    }
    let counts = (field_ut / range.ut_per_count()).round();
    // The clamp makes the cast exact; `as` on an in-range integral f64 cannot truncate.
    counts.clamp(f64::from(COUNT_MIN), f64::from(COUNT_MAX)) as i16
}

/// True for a count pinned at either end of the ADC span, which is how the chip reports a
/// field at or beyond ±full scale (the value then only bounds the true field).
pub fn is_saturated(counts: i16) -> bool {
    counts <= COUNT_MIN || counts >= COUNT_MAX
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn full_scale_maps_to_range() {
        assert_eq!(counts_to_ut(COUNT_MIN, Range::Ut200), -200.0);
        assert_eq!(counts_to_ut(COUNT_MIN, Range::Ut500), -500.0);
        assert_eq!(counts_to_ut(4096, Range::Ut500), 250.0);
        assert_eq!(ut_to_counts(250.0, Range::Ut500), 4096);
        assert_eq!(ut_to_counts(-200.0, Range::Ut200), COUNT_MIN);
    }

    #[test]
    fn beyond_range_saturates() {
        assert_eq!(ut_to_counts(1e6, Range::Ut200), COUNT_MAX);
        assert_eq!(ut_to_counts(-1e6, Range::Ut200), COUNT_MIN);
        assert_eq!(ut_to_counts(f64::INFINITY, Range::Ut500), COUNT_MAX);
        assert_eq!(ut_to_counts(f64::NAN, Range::Ut500), 0);
        assert!(is_saturated(ut_to_counts(200.0, Range::Ut200)));
        assert!(is_saturated(ut_to_counts(-200.0, Range::Ut200)));
        assert!(!is_saturated(ut_to_counts(199.9, Range::Ut200)));
    }

    #[test]
    fn round_trip_within_half_lsb() {
        for range in Range::ALL {
            for counts in [COUNT_MIN, -1234, -1, 0, 1, 777, COUNT_MAX] {
                assert_eq!(ut_to_counts(counts_to_ut(counts, range), range), counts);
            }
        }
    }
}
