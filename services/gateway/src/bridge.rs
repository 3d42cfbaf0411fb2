//! iceoryx2 ↔ tokio: the IPC threads. iceoryx2 ports are not `Send`, so every port lives on
//! a dedicated std thread: one per stream (poses, samples) that sleeps on the stream's wake
//! event and hands each message to the stream's `Hub` (`fanout`); one for the status services
//! (acquisition, tracker, outlets) feeding latest-value `watch` channels; one per control service
//! owning its client, fed by an mpsc of calls each with a oneshot for the reply and a deadline.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::ZeroCopySend;
use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::control::{AcquisitionStatus, Reply, TrackerStatus};
use magtrack_wire::ipc::{IpcNode, StreamService};
use magtrack_wire::outlets::OutletsStatus;
use magtrack_wire::payload::stream_gap;
use magtrack_wire::{JsonMessage, Names, Pose, Sample, WireError, ipc};
use serde::de::DeserializeOwned;
use serde_json::Value;
use tokio::sync::{oneshot, watch};

use crate::error::ApiError;
use crate::fanout::Hub;
use magtrack_wire::stream_json::{pose_json, sample_json};

/// A status is "alive" when younger than this.
pub const ALIVE: Duration = Duration::from_secs(3);
/// Longest sleep of a stream thread between polls.
const POLL: Duration = Duration::from_millis(5);

/// A status document that says when it was made (the alive check).
pub trait Stamped {
    /// When it was made, CLOCK_MONOTONIC ns.
    fn made_monotonic_ns(&self) -> u64;

    /// How long ago it was made.
    fn age(&self) -> Duration {
        Duration::from_nanos(monotonic_ns().saturating_sub(self.made_monotonic_ns()))
    }
}

impl Stamped for AcquisitionStatus {
    fn made_monotonic_ns(&self) -> u64 {
        self.time_monotonic_ns
    }
}

impl Stamped for TrackerStatus {
    fn made_monotonic_ns(&self) -> u64 {
        self.time_monotonic_ns
    }
}

impl Stamped for OutletsStatus {
    fn made_monotonic_ns(&self) -> u64 {
        self.time_monotonic_ns
    }
}

/// The latest status document of a service, if one was seen.
pub type Latest<T> = Option<T>;

/// Which control service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// magtrack-acquisition.
    Acquisition,
    /// magtrack-tracker.
    Tracker,
    /// magtrack-outlets.
    Outlets,
}

impl Target {
    /// The service's binary name.
    pub fn service(self) -> &'static str {
        match self {
            Target::Acquisition => "magtrack-acquisition",
            Target::Tracker => "magtrack-tracker",
            Target::Outlets => "magtrack-outlets",
        }
    }
}

#[derive(Debug)]
enum CallError {
    NotRunning,
    Timeout(Duration),
    Ipc(String),
}

#[derive(Debug)]
struct Call {
    /// Encoded on the caller's side, where a request too long for the payload is a 413.
    request: Box<JsonMessage>,
    timeout: Duration,
    reply: oneshot::Sender<Result<Reply, CallError>>,
}

/// The running bridge.
#[derive(Debug)]
pub struct Bridge {
    /// Poses as JSON.
    pub poses: Arc<Hub>,
    /// Samples as JSON.
    pub samples: Arc<Hub>,
    /// Latest acquisition status.
    pub acquisition_status: watch::Receiver<Latest<AcquisitionStatus>>,
    /// Latest tracker status.
    pub tracker_status: watch::Receiver<Latest<TrackerStatus>>,
    /// Latest outlets status.
    pub outlets_status: watch::Receiver<Latest<OutletsStatus>>,
    acquisition: SyncSender<Call>,
    tracker: SyncSender<Call>,
    outlets: SyncSender<Call>,
    stop: Arc<AtomicBool>,
    threads: Mutex<Vec<JoinHandle<()>>>,
    /// The default control deadline.
    pub timeout: Duration,
}

fn spawn(name: &str, f: impl FnOnce() -> anyhow::Result<()> + Send + 'static) -> std::io::Result<JoinHandle<()>> {
    let label = name.to_owned();
    std::thread::Builder::new().name(name.to_owned()).spawn(move || {
        if let Err(e) = f() {
            tracing::error!(thread = %label, "bridge thread failed: {e:#}");
        }
    })
}

impl Bridge {
    /// Opens every service of `names` and starts the threads.
    pub fn start(names: &Names, timeout: Duration) -> anyhow::Result<Bridge> {
        let stop = Arc::new(AtomicBool::new(false));
        let poses = Arc::new(Hub::default());
        let samples = Arc::new(Hub::default());
        let (acq_tx, acquisition_status) = watch::channel(None);
        let (trk_tx, tracker_status) = watch::channel(None);
        let (out_tx, outlets_status) = watch::channel(None);
        let mut threads = Vec::new();
        // Each thread reports whether its ports opened before `start` returns.
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<anyhow::Result<()>>();

        {
            let (names, stop, hub, ready) = (names.clone(), stop.clone(), poses.clone(), ready_tx.clone());
            threads.push(spawn("gateway-poses", move || {
                let stream = Stream { open: ipc::poses, encode: pose_json, index: |p: &Pose| p.sample_stream_index };
                stream_thread(stream, &names.poses(), &names.poses_wake(), &hub, &stop, ready)
            })?);
        }
        {
            let (names, stop, hub, ready) = (names.clone(), stop.clone(), samples.clone(), ready_tx.clone());
            threads.push(spawn("gateway-samples", move || {
                let stream = Stream { open: ipc::samples, encode: sample_json, index: |s: &Sample| s.stream_index };
                stream_thread(stream, &names.samples(), &names.samples_wake(), &hub, &stop, ready)
            })?);
        }
        {
            let (names, stop, ready) = (names.clone(), stop.clone(), ready_tx.clone());
            let senders = StatusSenders { acquisition: acq_tx, tracker: trk_tx, outlets: out_tx };
            threads.push(spawn("gateway-status", move || status_thread(&names, senders, &stop, ready))?);
        }
        let (acquisition, rx) = std::sync::mpsc::sync_channel(64);
        {
            let (name, stop, ready) = (names.acquisition_control(), stop.clone(), ready_tx.clone());
            threads.push(spawn("gateway-acq-control", move || control_thread(&name, rx, &stop, ready))?);
        }
        let (tracker, rx) = std::sync::mpsc::sync_channel(64);
        {
            let (name, stop, ready) = (names.tracker_control(), stop.clone(), ready_tx.clone());
            threads.push(spawn("gateway-trk-control", move || control_thread(&name, rx, &stop, ready))?);
        }
        let (outlets, rx) = std::sync::mpsc::sync_channel(64);
        {
            let (name, stop, ready) = (names.outlets_control(), stop.clone(), ready_tx);
            threads.push(spawn("gateway-out-control", move || control_thread(&name, rx, &stop, ready))?);
        }
        for _ in 0..6 {
            ready_rx.recv_timeout(Duration::from_secs(10)).map_err(|_| anyhow::anyhow!("bridge did not start"))??;
        }
        Ok(Bridge {
            poses,
            samples,
            acquisition_status,
            tracker_status,
            outlets_status,
            acquisition,
            tracker,
            outlets,
            stop,
            threads: Mutex::new(threads),
            timeout,
        })
    }

    /// The latest acquisition status if it is alive.
    pub fn acquisition(&self) -> Option<AcquisitionStatus> {
        self.acquisition_status.borrow().clone().filter(|s| s.age() < ALIVE)
    }

    /// The latest tracker status if it is alive.
    pub fn tracker(&self) -> Option<TrackerStatus> {
        self.tracker_status.borrow().clone().filter(|s| s.age() < ALIVE)
    }

    /// The latest outlets status if it is alive.
    pub fn outlets(&self) -> Option<OutletsStatus> {
        self.outlets_status.borrow().clone().filter(|s| s.age() < ALIVE)
    }

    /// `target` published a status younger than `ALIVE`.
    pub fn is_alive(&self, target: Target) -> bool {
        match target {
            Target::Acquisition => self.acquisition().is_some(),
            Target::Tracker => self.tracker().is_some(),
            Target::Outlets => self.outlets().is_some(),
        }
    }

    /// Sends `request` to `target`, waits up to `timeout` (None: the default), and returns the
    /// reply's value, or the mapped error.
    pub async fn call(
        &self,
        target: Target,
        request: &impl serde::Serialize,
        timeout: Option<Duration>,
    ) -> Result<Value, ApiError> {
        let request = Box::new(JsonMessage::encode(request).map_err(|e| match e {
            WireError::TooLong { len, capacity } => ApiError::payload_too_large(format!(
                "the request to {} is {len} bytes as compact JSON; a control message holds at most {capacity}",
                target.service()
            )),
            e => ApiError::internal(e.to_string()),
        })?);
        let timeout = timeout.unwrap_or(self.timeout);
        let (tx, rx) = oneshot::channel();
        let sender = match target {
            Target::Acquisition => &self.acquisition,
            Target::Tracker => &self.tracker,
            Target::Outlets => &self.outlets,
        };
        match sender.try_send(Call { request, timeout, reply: tx }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => {
                return Err(ApiError::new(
                    axum::http::StatusCode::SERVICE_UNAVAILABLE,
                    "overloaded",
                    format!("too many requests waiting for {}; retry later", target.service()),
                ));
            }
            Err(TrySendError::Disconnected(_)) => return Err(ApiError::unavailable("the gateway is shutting down")),
        }
        let not_running = || ApiError::unavailable(format!("{} is not running", target.service()));
        match rx.await {
            Ok(Ok(Reply::Done { value })) => Ok(value),
            Ok(Ok(Reply::Error(e))) => Err(e.into()),
            Ok(Err(CallError::NotRunning)) => Err(not_running()),
            Ok(Err(CallError::Timeout(t))) => {
                if self.is_alive(target) {
                    Err(ApiError::new(
                        axum::http::StatusCode::GATEWAY_TIMEOUT,
                        "timeout",
                        format!("{} did not reply within {} ms", target.service(), t.as_millis()),
                    ))
                } else {
                    Err(not_running())
                }
            }
            Ok(Err(CallError::Ipc(e))) => Err(ApiError::internal(format!("{}: {e}", target.service()))),
            Err(_) => Err(ApiError::unavailable("the gateway is shutting down")),
        }
    }

    /// Stops and joins the threads.
    pub fn stop(&self) {
        self.stop.store(true, Ordering::Relaxed);
        let threads = std::mem::take(&mut *self.threads.lock().unwrap());
        for t in threads {
            let _ = t.join();
        }
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Tells `Bridge::start` whether a thread's ports opened, and passes the outcome on.
fn announce<T>(opened: anyhow::Result<T>, ready: &Ready) -> anyhow::Result<T> {
    let _ = ready.send(opened.as_ref().map(|_| ()).map_err(|e| anyhow::anyhow!("{e:#}")));
    opened
}

/// Where a thread reports whether its ports opened.
type Ready = std::sync::mpsc::Sender<anyhow::Result<()>>;

/// How a stream of `T` is opened, written as JSON, and placed in the published sample stream.
struct Stream<T: std::fmt::Debug + ZeroCopySend + 'static> {
    open: fn(&IpcNode, &str) -> Result<StreamService<T>, WireError>,
    encode: fn(&T) -> String,
    /// The `stream_index` of the sample a message stands for.
    index: fn(&T) -> u64,
}

/// The stream of `T` named `stream`: every message goes to `hub` as `encode` writes it, with
/// the published samples lost before it (`stream_gap` of the indices).
fn stream_thread<T: std::fmt::Debug + ZeroCopySend + 'static>(
    Stream { open, encode, index }: Stream<T>,
    stream: &str,
    wake: &str,
    hub: &Hub,
    stop: &AtomicBool,
    ready: Ready,
) -> anyhow::Result<()> {
    let opened = (|| -> anyhow::Result<_> {
        let node = ipc::node("magtrack-gateway")?;
        let listener = ipc::wake(&node, wake)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{wake} listener: {e:?}"))?;
        let subscriber = open(&node, stream)
            .map_err(|e| anyhow::anyhow!("{stream}: {e}"))?
            .subscriber_builder()
            .buffer_size(ipc::STREAM_BUFFER)
            .create()
            .map_err(|e| anyhow::anyhow!("{stream}: iceoryx2: {e:?}"))?;
        Ok((node, listener, subscriber))
    })();
    let (_node, listener, subscriber) = announce(opened, &ready)?;
    let mut last_index = None;
    while !stop.load(Ordering::Relaxed) {
        let mut any = false;
        while let Some(m) = subscriber.receive().map_err(|e| anyhow::anyhow!("{stream}: {e:?}"))? {
            any = true;
            let i = index(m.payload());
            let lost_before = last_index.map_or(0, |last| stream_gap(last, i));
            last_index = Some(i);
            hub.publish(Arc::from(encode(m.payload())), lost_before);
        }
        if !any {
            ipc::wait_for_wake(&listener, POLL)?;
        }
    }
    Ok(())
}

/// Where the status thread puts each service's latest status.
struct StatusSenders {
    acquisition: watch::Sender<Latest<AcquisitionStatus>>,
    tracker: watch::Sender<Latest<TrackerStatus>>,
    outlets: watch::Sender<Latest<OutletsStatus>>,
}

fn status_thread(names: &Names, senders: StatusSenders, stop: &AtomicBool, ready: Ready) -> anyhow::Result<()> {
    let opened = (|| -> anyhow::Result<_> {
        let node = ipc::node("magtrack-gateway")?;
        let sub = |name: &str| -> anyhow::Result<_> {
            ipc::status(&node, name)?
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("{name} subscriber: {e:?}"))
        };
        let a = sub(&names.acquisition_status())?;
        let t = sub(&names.tracker_status())?;
        let o = sub(&names.outlets_status())?;
        Ok((node, a, t, o))
    })();
    let (node, a, t, o) = announce(opened, &ready)?;
    while !stop.load(Ordering::Relaxed) {
        take_latest(&a, &senders.acquisition)?;
        take_latest(&t, &senders.tracker)?;
        take_latest(&o, &senders.outlets)?;
        if node.wait(Duration::from_millis(20)).is_err() {
            break;
        }
    }
    Ok(())
}

/// Drains `sub` and keeps its newest document that reads as a `T` (one that does not is
/// not that service's status, and is skipped).
fn take_latest<T: DeserializeOwned>(
    sub: &iceoryx2::port::subscriber::Subscriber<ipc::Service, JsonMessage, ()>,
    tx: &watch::Sender<Latest<T>>,
) -> anyhow::Result<()> {
    let mut latest = None;
    while let Some(m) = sub.receive().map_err(|e| anyhow::anyhow!("status: {e:?}"))? {
        latest = m.payload().decode::<T>().ok().or(latest);
    }
    if let Some(doc) = latest {
        tx.send_replace(Some(doc));
    }
    Ok(())
}

fn control_thread(name: &str, calls: Receiver<Call>, stop: &AtomicBool, ready: Ready) -> anyhow::Result<()> {
    let opened = (|| -> anyhow::Result<_> {
        let node = ipc::node("magtrack-gateway")?;
        let client: ipc::ControlClient = ipc::control(&node, name)?
            .client_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{name} client: {e:?}"))?;
        Ok((node, client))
    })();
    let (node, client) = announce(opened, &ready)?;
    let max_in_flight = client.max_active_requests().max(1);
    let mut queue: VecDeque<Call> = VecDeque::new();
    let mut in_flight = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        if queue.is_empty() && in_flight.is_empty() {
            match calls.recv_timeout(Duration::from_millis(50)) {
                Ok(c) => queue.push_back(c),
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => continue,
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
        loop {
            match calls.try_recv() {
                Ok(c) => queue.push_back(c),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => break,
            }
        }
        while in_flight.len() < max_in_flight {
            let Some(call) = queue.pop_front() else { break };
            let sent = client
                .loan_uninit()
                .map_err(|e| CallError::Ipc(format!("{e:?}")))
                .and_then(|p| p.write_payload(*call.request).send().map_err(|e| CallError::Ipc(format!("{e:?}"))));
            match sent {
                Ok(pending) if pending.number_of_server_connections() == 0 => {
                    let _ = call.reply.send(Err(CallError::NotRunning));
                }
                Ok(pending) => in_flight.push((pending, Instant::now() + call.timeout, call)),
                Err(e) => {
                    let _ = call.reply.send(Err(e));
                }
            }
        }
        let now = Instant::now();
        let mut i = 0;
        while i < in_flight.len() {
            let (pending, deadline, call) = &in_flight[i];
            let outcome = match pending.receive() {
                Ok(Some(response)) => {
                    Some(response.payload().decode::<Reply>().map_err(|e| CallError::Ipc(e.to_string())))
                }
                Ok(None) if now >= *deadline => Some(Err(CallError::Timeout(call.timeout))),
                Ok(None) if call.reply.is_closed() => Some(Err(CallError::Timeout(call.timeout))),
                Ok(None) => None,
                Err(e) => Some(Err(CallError::Ipc(format!("{e:?}")))),
            };
            if let Some(outcome) = outcome {
                let (_, _, call) = in_flight.swap_remove(i);
                let _ = call.reply.send(outcome);
            } else {
                i += 1;
            }
        }
        if !in_flight.is_empty() && node.wait(Duration::from_millis(1)).is_err() {
            break;
        }
    }
    Ok(())
}
