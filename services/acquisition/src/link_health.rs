//! The board link's health (`LinkHealth`: ok, degraded or down, and why), judged from
//! snapshots of the frame counters over the last `LINK_WINDOW_S`, against the contract's limits.

use std::collections::VecDeque;

use magtrack_wire::control::{
    FrameCounters, LINK_MAX_CORRUPT_FRACTION, LINK_MIN_RATE_FRACTION, LINK_SILENT_S, LINK_WINDOW_S, LinkHealth,
    LinkState,
};

/// The shortest window a rate is judged over, s (a fresh link is not "degraded" yet).
const MIN_JUDGED_S: f64 = 1.0;

/// What the link looks like now, as `LinkMonitor::judge` needs it.
#[derive(Debug, Clone, Copy)]
pub struct LinkView {
    /// CLOCK_MONOTONIC ns.
    pub now_ns: u64,
    /// A device answers (or a replay runs).
    pub connected: bool,
    /// Streaming is on.
    pub streaming: bool,
    /// The configured rate, Sa/s.
    pub rate_hz: u32,
    /// The configuration epoch (a change starts a new window).
    pub epoch: u32,
    /// The last frame's receive time, if any.
    pub last_frame_ns: Option<u64>,
}

#[derive(Debug, Clone, Copy)]
struct Snapshot {
    at_ns: u64,
    frames: u64,
    corrupt: u64,
}

/// Keeps the window's snapshots and the last state (to log changes once).
#[derive(Debug, Default)]
pub struct LinkMonitor {
    snapshots: VecDeque<Snapshot>,
    key: Option<(u32, bool, bool)>,
    since_ns: u64,
    last: LinkState,
}

impl LinkMonitor {
    /// The link's health now; `changed` is true when the state differs from the last call's.
    pub fn judge(&mut self, view: LinkView, counters: &FrameCounters) -> (LinkHealth, bool) {
        let key = (view.epoch, view.connected, view.streaming);
        if self.key != Some(key) {
            // A new configuration or connection: judge it on its own frames only.
            self.key = Some(key);
            self.snapshots.clear();
            self.since_ns = view.now_ns;
        }
        let now = Snapshot {
            at_ns: view.now_ns,
            frames: counters.frames,
            corrupt: counters.crc_errors + counters.corrupt_frames,
        };
        self.snapshots.push_back(now);
        let window_ns = (LINK_WINDOW_S * 1e9) as u64;
        while self.snapshots.len() > 2 && self.snapshots[1].at_ns + window_ns <= view.now_ns {
            self.snapshots.pop_front();
        }
        let first = self.snapshots[0];
        let span_s = (now.at_ns - first.at_ns) as f64 * 1e-9;
        let frames = now.frames - first.frames;
        let corrupt = now.corrupt - first.corrupt;
        let rate_hz = if span_s > 0.0 { frames as f64 / span_s } else { 0.0 };
        let corrupt_fraction = if frames + corrupt > 0 { corrupt as f64 / (frames + corrupt) as f64 } else { 0.0 };
        let silent_s = view
            .last_frame_ns
            .map_or((view.now_ns - self.since_ns) as f64, |t| view.now_ns.saturating_sub(t.max(self.since_ns)) as f64)
            * 1e-9;
        let wanted = f64::from(view.rate_hz) * LINK_MIN_RATE_FRACTION;
        let (state, reason) = if !view.connected {
            (LinkState::Down, "not connected".to_owned())
        } else if !view.streaming {
            (LinkState::Ok, "connected, not streaming".to_owned())
        } else if silent_s >= LINK_SILENT_S {
            (LinkState::Down, format!("connected, but no frame for {silent_s:.1} s"))
        } else if span_s >= MIN_JUDGED_S && rate_hz < wanted {
            (
                LinkState::Degraded,
                format!(
                    "{rate_hz:.1} Sa/s over the last {span_s:.1} s, below {:.0} % of the configured {} Sa/s",
                    LINK_MIN_RATE_FRACTION * 100.0,
                    view.rate_hz
                ),
            )
        } else if span_s >= MIN_JUDGED_S && corrupt_fraction > LINK_MAX_CORRUPT_FRACTION {
            (
                LinkState::Degraded,
                format!(
                    "{:.1} % of the frames corrupt over the last {span_s:.1} s (limit {:.0} %)",
                    corrupt_fraction * 100.0,
                    LINK_MAX_CORRUPT_FRACTION * 100.0
                ),
            )
        } else {
            (LinkState::Ok, String::new())
        };
        let changed = state != self.last;
        self.last = state;
        (LinkHealth { state, reason, rate_hz, corrupt_fraction }, changed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn view(now_ns: u64, last_frame_ns: Option<u64>) -> LinkView {
        LinkView { now_ns, connected: true, streaming: true, rate_hz: 200, epoch: 1, last_frame_ns }
    }

    /// Feeds `seconds` of status ticks (2 Hz) at `rate` good and `bad` corrupt frames a second.
    fn run(m: &mut LinkMonitor, c: &mut FrameCounters, t: &mut u64, seconds: u64, rate: u64, bad: u64) -> LinkHealth {
        let mut last = None;
        for _ in 0..seconds * 2 {
            *t += S / 2;
            c.frames += rate / 2;
            c.crc_errors += bad / 2;
            last = Some(m.judge(view(*t, Some(*t - 1_000_000)), c).0);
        }
        last.unwrap()
    }

    #[test]
    fn rate_and_corruption_are_judged_over_the_window() {
        let (mut m, mut c, mut t) = (LinkMonitor::default(), FrameCounters::default(), 10 * S);
        assert_eq!(run(&mut m, &mut c, &mut t, 4, 200, 0).state, LinkState::Ok);
        // 2.5 Sa/s out of 200 (the corrupted board): degraded within the window.
        let h = run(&mut m, &mut c, &mut t, 4, 2, 0);
        assert_eq!(h.state, LinkState::Degraded, "{h:?}");
        assert!(h.reason.contains("below 90 %"), "{}", h.reason);
        assert_eq!(run(&mut m, &mut c, &mut t, 4, 200, 0).state, LinkState::Ok);
        // 2 % corrupt at the full rate.
        let h = run(&mut m, &mut c, &mut t, 4, 196, 4);
        assert_eq!(h.state, LinkState::Degraded, "{h:?}");
        assert!(h.reason.contains("corrupt"), "{}", h.reason);
        // 0.5 % corrupt is within the limit.
        assert_eq!(run(&mut m, &mut c, &mut t, 4, 398, 2).state, LinkState::Ok);
    }

    #[test]
    fn silence_and_no_device_are_down_and_changes_are_reported_once() {
        let (mut m, c) = (LinkMonitor::default(), FrameCounters::default());
        let (h, changed) = m.judge(view(10 * S, Some(10 * S - 5_000_000)), &c);
        assert_eq!(h.state, LinkState::Ok, "{h:?}");
        assert!(!changed);
        let (h, changed) = m.judge(view(12 * S, Some(10 * S - 5_000_000)), &c);
        assert_eq!(h.state, LinkState::Down, "{h:?}");
        assert!(changed);
        assert!(h.reason.contains("no frame for 2.0 s"), "{}", h.reason);
        let (_, changed) = m.judge(view(12 * S + S / 2, Some(10 * S)), &c);
        assert!(!changed);
        let (h, _) = m.judge(LinkView { connected: false, ..view(12 * S, None) }, &c);
        assert_eq!((h.state, h.reason.as_str()), (LinkState::Down, "not connected"));
        // A fresh link is not judged on its first half second.
        let (h, _) = m.judge(view(13 * S, None), &c);
        assert_eq!(h.state, LinkState::Ok, "{h:?}");
    }
}
