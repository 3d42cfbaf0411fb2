//! The tracker's queue of received samples: fitted in order while the backlog is within the
//! latency bound, the oldest skipped beyond it, and for each fitted sample the count of
//! published samples before it that get no pose (from the gaps in `stream_index`).

use std::collections::VecDeque;

use magtrack_wire::Sample;
use magtrack_wire::payload::stream_gap;

/// The default latency bound, ms of samples.
pub const DEFAULT_MAX_BACKLOG_MS: u64 = 100;

/// The queue.
#[derive(Debug)]
pub struct Backlog {
    queue: VecDeque<Sample>,
    max_backlog_ms: u64,
    first_index: Option<u64>,
    last_index: Option<u64>,
    skipped_total: u64,
}

impl Backlog {
    /// A queue that keeps at most `max_backlog_ms` of samples (at least one).
    pub fn new(max_backlog_ms: u64) -> Self {
        Self { queue: VecDeque::new(), max_backlog_ms, first_index: None, last_index: None, skipped_total: 0 }
    }

    /// A received sample, at the back.
    pub fn push(&mut self, sample: Sample) {
        self.first_index.get_or_insert(sample.stream_index);
        self.queue.push_back(sample);
    }

    /// The bound in samples at the newest sample's rate (at least 1: a bound of 0 ms fits only
    /// the newest sample, the paper's lossy queue).
    pub fn max_samples(&self) -> usize {
        let rate_hz = self.queue.back().map_or(0, |s| u64::from(s.rate_hz));
        ((rate_hz * self.max_backlog_ms).div_ceil(1000) as usize).max(1)
    }

    /// The next sample to fit (the oldest within the bound) and the published samples before
    /// it that get no pose: those skipped here and those that never reached the tracker. After
    /// an acquisition restart (`stream_index` starts again at 0) that is the new index; before
    /// the first sample the tracker received there are none.
    pub fn next(&mut self) -> Option<(Sample, u64)> {
        let bound = self.max_samples();
        while self.queue.len() > bound {
            self.queue.pop_front();
        }
        let sample = self.queue.pop_front()?;
        let index = sample.stream_index;
        let skipped = match self.last_index {
            None => index.saturating_sub(self.first_index.unwrap_or(index)),
            Some(last) => stream_gap(last, index),
        };
        self.last_index = Some(index);
        self.skipped_total += skipped;
        Some((sample, skipped))
    }

    /// Samples waiting.
    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// No sample waits.
    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    /// The sum of the `skipped` counts returned so far.
    pub fn skipped_total(&self) -> u64 {
        self.skipped_total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(stream_index: u64) -> Sample {
        Sample {
            seq: stream_index + 7,
            device_time_us: 0,
            host_monotonic_ns: 0,
            host_utc_ns: 0,
            published_monotonic_ns: 0,
            stream_index,
            field_ut: [[0.0; 3]; 8],
            raw_counts: [[0; 3]; 8],
            sensor_status: [0; 8],
            config_epoch: 1,
            flags: 0,
            rate_hz: 200,
            range_ut: 500,
            averaging: 1,
            sensor_count: 8,
        }
    }

    fn drain(b: &mut Backlog) -> Vec<(u64, u64)> {
        std::iter::from_fn(|| b.next()).map(|(s, k)| (s.stream_index, k)).collect()
    }

    #[test]
    fn a_backlog_within_the_bound_is_fitted_whole_and_in_order() {
        let mut b = Backlog::new(100);
        (0..20).for_each(|i| b.push(sample(i)));
        assert_eq!(b.max_samples(), 20);
        let out = drain(&mut b);
        assert_eq!(out, (0..20).map(|i| (i, 0)).collect::<Vec<_>>());
        assert_eq!(b.skipped_total(), 0);
    }

    #[test]
    fn beyond_the_bound_the_oldest_are_skipped_and_counted() {
        let mut b = Backlog::new(100);
        (0..50).for_each(|i| b.push(sample(i)));
        let out = drain(&mut b);
        assert_eq!(out[0], (30, 30), "the 30 oldest were skipped");
        assert_eq!(out.len(), 20);
        (50..60).for_each(|i| b.push(sample(i)));
        b.push(sample(65)); // 60–64 never reached the tracker (a full subscriber buffer)
        let out = drain(&mut b);
        assert_eq!(out[0], (50, 0));
        assert_eq!(out[10], (65, 5));
        // Poses + skipped = every published sample since the first one received.
        assert_eq!(20 + 11 + b.skipped_total(), 66);
    }

    #[test]
    fn an_acquisition_restart_counts_the_new_runs_first_samples() {
        let mut b = Backlog::new(100);
        b.push(sample(500));
        b.push(sample(3));
        assert_eq!(drain(&mut b), vec![(500, 0), (3, 3)]);
    }

    #[test]
    fn a_zero_bound_fits_only_the_newest() {
        let mut b = Backlog::new(0);
        (0..5).for_each(|i| b.push(sample(i)));
        assert_eq!(drain(&mut b), vec![(4, 4)]);
        (5..9).for_each(|i| b.push(sample(i)));
        assert_eq!(drain(&mut b), vec![(8, 3)]);
    }
}
