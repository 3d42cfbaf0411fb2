//! The board's u32 sequence widened across wraps and restarts into the published u64 one.
//! Its state goes into a recording's header, so a recording widens as the live stream did.

use serde::{Deserialize, Serialize};
use tracing::warn;

/// Widens the board's u32 sequence across wraps.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SeqTracker {
    /// The last board sequence seen.
    last: Option<u32>,
    /// The widened sequence published for it.
    wide: u64,
}

impl SeqTracker {
    /// The widened sequence and the samples lost before it; `None` for a duplicate.
    pub fn next(&mut self, seq: u32) -> Option<(u64, u64)> {
        let Some(last) = self.last else {
            self.last = Some(seq);
            self.wide = u64::from(seq);
            return Some((self.wide, 0));
        };
        let d = seq.wrapping_sub(last);
        self.last = Some(seq);
        if d == 0 {
            return None;
        }
        if d < 1 << 31 {
            self.wide += u64::from(d);
            Some((self.wide, u64::from(d - 1)))
        } else {
            // Backwards: the board restarted. Keep the published sequence increasing.
            warn!(from = last, to = seq, "the board's sequence went backwards (board restarted?)");
            self.wide += 1;
            Some((self.wide, 0))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequences_widen_across_wraps_and_count_gaps() {
        let mut t = SeqTracker::default();
        assert_eq!(t.next(u32::MAX - 1), Some((u64::from(u32::MAX) - 1, 0)));
        assert_eq!(t.next(u32::MAX), Some((u64::from(u32::MAX), 0)));
        assert_eq!(t.next(2), Some((u64::from(u32::MAX) + 3, 2)));
        assert_eq!(t.next(2), None);
        assert_eq!(t.next(3), Some((u64::from(u32::MAX) + 4, 0)));
    }

    #[test]
    fn the_state_survives_a_round_trip_through_json() {
        let mut t = SeqTracker::default();
        t.next(7);
        t.next(3); // a restart: wide 8
        let mut back: SeqTracker = serde_json::from_value(serde_json::to_value(t).unwrap()).unwrap();
        assert_eq!(back.next(4), t.clone().next(4));
        assert_eq!(back.next(5), Some((10, 0)));
    }
}
