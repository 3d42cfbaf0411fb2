//! The LSL streams' pushes, on a thread of their own: a synchronous outlet writes each sample to
//! its inlets' sockets in the push, which blocks while an inlet that stopped reading has a full
//! socket; that must hold up neither the other outlets nor the poses.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::Error;
use crate::lsl::LslOutlet;

/// How often the pusher looks for inlets (connected or gone) while it pushes, and while idle.
const CONSUMERS_CHECK: Duration = Duration::from_millis(50);

/// What the pusher pushes to: an LSL outlet (a stand-in in the tests).
pub trait StreamOut: Send + 'static {
    /// Pushes one sample stamped `t_s`; may block (a synchronous outlet with a full socket).
    fn push(&self, values: &[f64], t_s: f64) -> crate::Result<()>;
    /// Whether an inlet is connected.
    fn has_consumers(&self) -> bool;
}

impl StreamOut for LslOutlet {
    fn push(&self, values: &[f64], t_s: f64) -> crate::Result<()> {
        LslOutlet::push(self, values, t_s)
    }
    fn has_consumers(&self) -> bool {
        LslOutlet::has_consumers(self)
    }
}

/// What the pusher is given to do.
enum Job<O> {
    /// A pose's two samples, stamped `t_s` (LSL's clock).
    Pose { pose: [f64; 7], gaze: [f64; 7], t_s: f64 },
    /// The field stream, opened for a sensor count (replacing the one before).
    FieldOutlet(O),
    /// A sample of the field stream.
    Field { values: Vec<f64>, t_s: f64 },
}

/// What a job offered to the pusher became.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offered {
    /// Queued: the pusher counts it sent or failed.
    Queued,
    /// No inlet is connected to any stream: nothing to write (liblsl would drop it), so not
    /// queued; the caller counts it sent.
    NoConsumer,
    /// The queue is full (an inlet that stopped reading has held the pushes up that long):
    /// the caller counts it dropped.
    Full,
}

/// The pusher's counts, for the outlet's status.
#[derive(Debug, Default)]
struct Tally {
    consumers: AtomicBool,
    /// The thread has pushed its last job.
    finished: AtomicBool,
    sent: AtomicU64,
    failed: AtomicU64,
    samples_sent: AtomicU64,
    samples_failed: AtomicU64,
    last_error: Mutex<Option<(String, Instant)>>,
}

/// A copy of the pusher's counts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PushCounts {
    /// Poses whose two samples liblsl took.
    pub sent: u64,
    /// Poses liblsl refused.
    pub failed: u64,
    /// Field samples liblsl took.
    pub samples_sent: u64,
    /// Field samples liblsl refused (or with no field stream open).
    pub samples_failed: u64,
    /// The last refusal, and when.
    pub last_error: Option<(String, Instant)>,
}

/// The handle to the pusher's thread; dropping it ends the thread, which then destroys the
/// outlets (seconds when an inlet is connected) off the caller's thread.
#[derive(Debug)]
pub struct LslPusher<O: StreamOut = LslOutlet> {
    jobs: SyncSender<Job<O>>,
    tally: Arc<Tally>,
}

impl<O: StreamOut> LslPusher<O> {
    /// Starts the thread that pushes to `pose` and `gaze` (and the field stream it is given),
    /// with room for `capacity` jobs queued.
    pub fn spawn(pose: O, gaze: O, capacity: usize) -> crate::Result<Self> {
        let (jobs, queue) = std::sync::mpsc::sync_channel(capacity.max(1));
        let tally = Arc::new(Tally::default());
        let shared = tally.clone();
        std::thread::Builder::new()
            .name("lsl-push".into())
            .spawn(move || {
                push_until_closed(&queue, pose, gaze, &shared);
                shared.finished.store(true, Ordering::Release);
            })
            .map_err(|e| Error::Lsl(format!("cannot start the LSL pusher: {e}")))?;
        Ok(Self { jobs, tally })
    }

    /// Whether an inlet is connected to any of the streams (as last seen, at most
    /// CONSUMERS_CHECK ago).
    pub fn consumers(&self) -> bool {
        self.tally.consumers.load(Ordering::Relaxed)
    }

    /// Offers a pose's samples (`make`: the pose's and the gaze's values and their stamp, made
    /// only if an inlet is connected).
    pub fn pose(&self, make: impl FnOnce() -> ([f64; 7], [f64; 7], f64)) -> Offered {
        self.offer(|| {
            let (pose, gaze, t_s) = make();
            Job::Pose { pose, gaze, t_s }
        })
    }

    /// Offers a field sample (`make`: its values and stamp, made only if an inlet is connected).
    pub fn field(&self, make: impl FnOnce() -> (Vec<f64>, f64)) -> Offered {
        self.offer(|| {
            let (values, t_s) = make();
            Job::Field { values, t_s }
        })
    }

    /// Hands the field stream over (queued behind what is queued; false if the queue is full,
    /// and the outlet is dropped).
    pub fn field_outlet(&self, outlet: O) -> bool {
        self.jobs.try_send(Job::FieldOutlet(outlet)).is_ok()
    }

    fn offer(&self, job: impl FnOnce() -> Job<O>) -> Offered {
        if !self.consumers() {
            return Offered::NoConsumer;
        }
        match self.jobs.try_send(job()) {
            Ok(()) => Offered::Queued,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => Offered::Full,
        }
    }

    /// The counts so far.
    pub fn counts(&self) -> PushCounts {
        self.tally.counts()
    }

    /// Takes no more jobs: the thread pushes those queued, then destroys the outlets and ends;
    /// the handle returned goes on counting them.
    pub fn close(self) -> ClosedPusher {
        let Self { jobs, tally } = self;
        drop(jobs);
        ClosedPusher { tally }
    }
}

/// A pusher that takes no more jobs and may still be pushing those it had.
#[derive(Debug)]
pub struct ClosedPusher {
    tally: Arc<Tally>,
}

impl ClosedPusher {
    /// The counts so far.
    pub fn counts(&self) -> PushCounts {
        self.tally.counts()
    }

    /// Whether every job it had is pushed (or failed) and counted: its counts are final.
    pub fn finished(&self) -> bool {
        self.tally.finished.load(Ordering::Acquire)
    }
}

impl Tally {
    fn counts(&self) -> PushCounts {
        PushCounts {
            sent: self.sent.load(Ordering::Relaxed),
            failed: self.failed.load(Ordering::Relaxed),
            samples_sent: self.samples_sent.load(Ordering::Relaxed),
            samples_failed: self.samples_failed.load(Ordering::Relaxed),
            last_error: self.last_error.lock().ok().and_then(|e| e.clone()),
        }
    }
}

/// The pusher's thread: pushes the jobs in order until the handle is dropped.
fn push_until_closed<O: StreamOut>(queue: &Receiver<Job<O>>, pose: O, gaze: O, tally: &Tally) {
    let mut field: Option<O> = None;
    let mut checked = Instant::now();
    let fail = |count: &AtomicU64, e: Error| {
        count.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut last) = tally.last_error.lock() {
            *last = Some((e.to_string(), Instant::now()));
        }
    };
    let check = |field: &Option<O>| {
        let any = pose.has_consumers() || gaze.has_consumers() || field.as_ref().is_some_and(O::has_consumers);
        tally.consumers.store(any, Ordering::Relaxed);
    };
    check(&field);
    loop {
        match queue.recv_timeout(CONSUMERS_CHECK) {
            Ok(Job::Pose { pose: p, gaze: g, t_s }) => match pose.push(&p, t_s).and_then(|()| gaze.push(&g, t_s)) {
                Ok(()) => _ = tally.sent.fetch_add(1, Ordering::Relaxed),
                Err(e) => fail(&tally.failed, e),
            },
            Ok(Job::FieldOutlet(outlet)) => field = Some(outlet),
            Ok(Job::Field { values, t_s }) => match field.as_ref().map(|f| f.push(&values, t_s)) {
                Some(Ok(())) => _ = tally.samples_sent.fetch_add(1, Ordering::Relaxed),
                Some(Err(e)) => fail(&tally.samples_failed, e),
                None => fail(&tally.samples_failed, Error::Lsl("no field stream open".into())),
            },
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => return,
        }
        if checked.elapsed() >= CONSUMERS_CHECK {
            checked = Instant::now();
            check(&field);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicUsize;

    /// A stream whose pushes wait while `held` is set, as a synchronous outlet's do while an
    /// inlet that stopped reading has a full socket.
    #[derive(Clone, Default)]
    struct Stalling {
        held: Arc<AtomicBool>,
        consumers: Arc<AtomicBool>,
        pushed: Arc<AtomicUsize>,
    }

    impl StreamOut for Stalling {
        fn push(&self, _: &[f64], _: f64) -> crate::Result<()> {
            while self.held.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(1));
            }
            self.pushed.fetch_add(1, Ordering::Relaxed);
            Ok(())
        }
        fn has_consumers(&self) -> bool {
            self.consumers.load(Ordering::Relaxed)
        }
    }

    fn wait_for(what: impl Fn() -> bool) {
        let deadline = Instant::now() + Duration::from_secs(5);
        while !what() {
            assert!(Instant::now() < deadline, "timed out");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    #[test]
    fn a_stalled_push_holds_up_no_offer_and_every_pose_is_counted() {
        let stream = Stalling::default();
        let pusher = LslPusher::spawn(stream.clone(), stream.clone(), 10).unwrap();
        // No inlet: nothing queued, nothing pushed.
        assert_eq!(pusher.pose(|| ([0.0; 7], [0.0; 7], 1.0)), Offered::NoConsumer);
        stream.consumers.store(true, Ordering::Relaxed);
        wait_for(|| pusher.consumers());
        // The pushes stall: the offers return at once, queued up to the capacity, then dropped.
        // They run on another thread so that an offer held by the stalled push fails the test
        // rather than hanging it.
        stream.held.store(true, Ordering::Relaxed);
        let (done, offers) = std::sync::mpsc::channel();
        let got = std::thread::scope(|scope| {
            scope.spawn(|| {
                let t0 = Instant::now();
                let offered: Vec<Offered> =
                    (0..15).map(|i| pusher.pose(|| ([0.0; 7], [0.0; 7], f64::from(i)))).collect();
                done.send((offered, t0.elapsed())).unwrap();
            });
            let got = offers.recv_timeout(Duration::from_secs(2));
            if got.is_err() {
                // Let the held offer through so that the scope can end, then fail.
                stream.held.store(false, Ordering::Relaxed);
            }
            got
        });
        let (offered, took) = got.expect("an offer waited for a stalled push");
        assert!(took < Duration::from_millis(100), "an offer waited {took:?} for a stalled push");
        let queued = offered.iter().filter(|o| **o == Offered::Queued).count();
        // The queue's 10, and the one the pusher took before it stalled.
        assert!((10..=11).contains(&queued), "{offered:?}");
        assert!(offered[queued..].iter().all(|o| *o == Offered::Full), "{offered:?}");
        // Released: every queued pose is pushed (both its samples) and counted.
        stream.held.store(false, Ordering::Relaxed);
        wait_for(|| pusher.counts().sent == queued as u64);
        assert_eq!(stream.pushed.load(Ordering::Relaxed), 2 * queued);
        assert_eq!(pusher.counts().failed, 0);
    }

    #[test]
    fn a_closed_pusher_pushes_and_counts_what_it_had_queued() {
        let stream = Stalling::default();
        stream.consumers.store(true, Ordering::Relaxed);
        let pusher = LslPusher::spawn(stream.clone(), stream.clone(), 10).unwrap();
        wait_for(|| pusher.consumers());
        stream.held.store(true, Ordering::Relaxed);
        let queued = (0..5).filter(|&i| pusher.pose(|| ([0.0; 7], [0.0; 7], f64::from(i))) == Offered::Queued).count();
        assert_eq!(queued, 5);
        let closed = pusher.close();
        std::thread::sleep(Duration::from_millis(20));
        assert!(!closed.finished(), "finished while its pushes were held");
        stream.held.store(false, Ordering::Relaxed);
        wait_for(|| closed.finished());
        assert_eq!(closed.counts().sent, 5);
        assert_eq!(stream.pushed.load(Ordering::Relaxed), 10);
    }
}
