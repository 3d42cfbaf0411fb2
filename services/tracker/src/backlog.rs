//! The tracker's queue of received samples: fitted in order while they are within the latency
//! bound, the oldest skipped beyond it, and for each fitted sample the count of published
//! samples before it that get no pose (from the gaps in `stream_index`).

use std::collections::VecDeque;

use magtrack_wire::Sample;
use magtrack_wire::payload::stream_gap;

/// The default latency bound, ms.
pub const DEFAULT_MAX_BACKLOG_MS: u64 = 100;
/// Samples the queue holds at most, whatever their age (10 s at 200 Sa/s).
pub const MAX_QUEUED: usize = 2000;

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
    /// A queue whose samples wait at most `max_backlog_ms` after their publication (the newest
    /// is always kept).
    pub fn new(max_backlog_ms: u64) -> Self {
        Self { queue: VecDeque::new(), max_backlog_ms, first_index: None, last_index: None, skipped_total: 0 }
    }

    /// A received sample, at the back.
    pub fn push(&mut self, sample: Sample) {
        self.first_index.get_or_insert(sample.stream_index);
        self.queue.push_back(sample);
    }

    /// The next sample to fit at `now_ns` (CLOCK_MONOTONIC): the oldest that has waited at most
    /// the bound since its publication (a bound of 0 fits only the newest, the paper's lossy
    /// queue), and the published samples before it that get no pose: those skipped here and
    /// those that never reached the tracker. The age counts from publication, not from the
    /// measurement: a burst that arrives late from upstream is fitted whole when the tracker
    /// keeps up with it. After an acquisition restart (`stream_index` starts again at 0) the
    /// count is the new index; before the first sample the tracker received there are none.
    pub fn next(&mut self, now_ns: u64) -> Option<(Sample, u64)> {
        let bound_ns = self.max_backlog_ms * 1_000_000;
        while self.queue.len() > 1
            && (self.queue.len() > MAX_QUEUED
                || self.queue.front().is_some_and(|s| now_ns.saturating_sub(s.published_monotonic_ns) > bound_ns))
        {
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

    /// The sum of the `skipped` counts returned so far.
    pub fn skipped_total(&self) -> u64 {
        self.skipped_total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    /// Sample `stream_index`, published at 5 ms a sample (200 Sa/s).
    fn sample(stream_index: u64) -> Sample {
        Sample {
            seq: stream_index + 7,
            device_time_us: 0,
            host_monotonic_ns: 0,
            host_utc_ns: 0,
            published_monotonic_ns: stream_index * 5 * MS,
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

    /// Everything the tracker fits at `now_ns` (fits take no time here).
    fn drain(b: &mut Backlog, now_ns: u64) -> Vec<(u64, u64)> {
        std::iter::from_fn(|| b.next(now_ns)).map(|(s, k)| (s.stream_index, k)).collect()
    }

    #[test]
    fn a_backlog_within_the_bound_is_fitted_whole_and_in_order() {
        let mut b = Backlog::new(100);
        (0..20).for_each(|i| b.push(sample(i)));
        // The oldest waited 95 ms + 5 ms: within the bound.
        let out = drain(&mut b, 19 * 5 * MS + 5 * MS);
        assert_eq!(out, (0..20).map(|i| (i, 0)).collect::<Vec<_>>());
        assert_eq!(b.skipped_total(), 0);
    }

    #[test]
    fn a_late_burst_is_fitted_whole() {
        // 40 samples published within a millisecond (upstream was late): none is old.
        let mut b = Backlog::new(100);
        for i in 0..40 {
            b.push(Sample { published_monotonic_ns: 1000 * MS + i, ..sample(i) });
        }
        assert_eq!(drain(&mut b, 1001 * MS).len(), 40);
        assert_eq!(b.skipped_total(), 0);
    }

    #[test]
    fn beyond_the_bound_the_oldest_are_skipped_and_counted() {
        let mut b = Backlog::new(100);
        (0..50).for_each(|i| b.push(sample(i)));
        // At 245 ms, samples published before 145 ms (0–28) are too old.
        let out = drain(&mut b, 245 * MS);
        assert_eq!(out[0], (29, 29), "the 29 oldest were skipped");
        assert_eq!(out.len(), 21);
        (50..60).for_each(|i| b.push(sample(i)));
        b.push(sample(65)); // 60–64 never reached the tracker (a full subscriber buffer)
        let out = drain(&mut b, 330 * MS);
        assert_eq!(out[0], (50, 0));
        assert_eq!(out[10], (65, 5));
        // Poses + skipped = every published sample since the first one received.
        assert_eq!(21 + 11 + b.skipped_total(), 66);
    }

    #[test]
    fn an_acquisition_restart_counts_the_new_runs_first_samples() {
        let mut b = Backlog::new(100);
        b.push(sample(500));
        b.push(Sample { published_monotonic_ns: 2500 * MS, ..sample(3) });
        assert_eq!(drain(&mut b, 2500 * MS), vec![(500, 0), (3, 3)]);
    }

    #[test]
    fn a_zero_bound_fits_only_the_newest_and_the_queue_is_capped() {
        let mut b = Backlog::new(0);
        (0..5).for_each(|i| b.push(sample(i)));
        assert_eq!(drain(&mut b, 20 * MS + 1), vec![(4, 4)]);
        (5..9).for_each(|i| b.push(sample(i)));
        assert_eq!(drain(&mut b, 40 * MS + 1), vec![(8, 3)]);
        let mut b = Backlog::new(10_000);
        (0..MAX_QUEUED as u64 + 10).for_each(|i| b.push(Sample { published_monotonic_ns: 0, ..sample(i) }));
        assert_eq!(drain(&mut b, 0).len(), MAX_QUEUED);
    }
}
