//! iceoryx2 ↔ tokio. iceoryx2 ports are not `Send`, so every port lives on a dedicated std
//! thread: one per stream (poses, samples) that sleeps on the stream's wake event and fans
//! each message out to the WebSocket clients' queues (`Hub`); one for the two status
//! services feeding latest-value `watch` channels; one per control service owning its client,
//! fed by an mpsc of calls each with a oneshot for the reply and a deadline.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Mutex, Weak};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use magtrack_wire::clock::monotonic_ns;
use magtrack_wire::control::Reply;
use magtrack_wire::{JsonMessage, Names, services};
use serde_json::Value;
use tokio::sync::{Notify, oneshot, watch};

use crate::error::ApiError;
use crate::ws::{pose_json, sample_json};

/// A status is "alive" when younger than this.
pub const ALIVE: Duration = Duration::from_secs(3);
/// Longest sleep of a stream thread between polls.
const POLL: Duration = Duration::from_millis(5);

/// One WebSocket client's bounded latest-wins queue.
#[derive(Debug)]
pub struct ClientQueue {
    state: Mutex<QueueState>,
    /// Woken after every push.
    pub notify: Notify,
    capacity: usize,
    decimate: u64,
}

#[derive(Debug)]
struct QueueState {
    items: VecDeque<Arc<str>>,
    missed: u64,
    full_since: Option<Instant>,
    seen: u64,
}

impl ClientQueue {
    fn push(&self, item: &Arc<str>, dropped: &AtomicU64) {
        {
            let mut s = self.state.lock().unwrap();
            s.seen += 1;
            if !(s.seen - 1).is_multiple_of(self.decimate) {
                return;
            }
            if s.items.len() >= self.capacity {
                s.items.pop_front();
                s.missed += 1;
                dropped.fetch_add(1, Ordering::Relaxed);
                if s.full_since.is_none() {
                    s.full_since = Some(Instant::now());
                }
            }
            s.items.push_back(Arc::clone(item));
        }
        self.notify.notify_one();
    }

    /// The oldest message and the messages dropped before it since the last one.
    pub fn pop(&self) -> Option<(Arc<str>, u64)> {
        let mut s = self.state.lock().unwrap();
        let item = s.items.pop_front()?;
        let missed = std::mem::take(&mut s.missed);
        s.full_since = None;
        Some((item, missed))
    }

    /// The queue has been full, dropping messages, for longer than `limit`.
    pub fn stuck(&self, limit: Duration) -> bool {
        self.state.lock().unwrap().full_since.is_some_and(|t| t.elapsed() > limit)
    }
}

/// Fans a stream out to the clients' queues.
#[derive(Debug, Default)]
pub struct Hub {
    clients: Mutex<Vec<Weak<ClientQueue>>>,
    /// Messages received from iceoryx2.
    pub received: AtomicU64,
    /// Messages dropped from client queues (all clients).
    pub dropped: AtomicU64,
}

impl Hub {
    /// A new client queue; it leaves the hub when dropped.
    pub fn subscribe(&self, capacity: usize, decimate: u64) -> Arc<ClientQueue> {
        let q = Arc::new(ClientQueue {
            state: Mutex::new(QueueState { items: VecDeque::new(), missed: 0, full_since: None, seen: 0 }),
            notify: Notify::new(),
            capacity: capacity.max(1),
            decimate: decimate.max(1),
        });
        self.clients.lock().unwrap().push(Arc::downgrade(&q));
        q
    }

    /// Sends `item` to every client.
    pub fn publish(&self, item: Arc<str>) {
        self.received.fetch_add(1, Ordering::Relaxed);
        let mut clients = self.clients.lock().unwrap();
        clients.retain(|w| match w.upgrade() {
            Some(q) => {
                q.push(&item, &self.dropped);
                true
            }
            None => false,
        });
    }
}

/// The latest status document of a service and when the gateway received it.
pub type Latest = Option<Value>;

/// Which control service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// magtrack-acquisition.
    Acquisition,
    /// magtrack-tracker.
    Tracker,
}

impl Target {
    /// The service's binary name.
    pub fn service(self) -> &'static str {
        match self {
            Target::Acquisition => "magtrack-acquisition",
            Target::Tracker => "magtrack-tracker",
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
    request: Value,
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
    pub acquisition_status: watch::Receiver<Latest>,
    /// Latest tracker status.
    pub tracker_status: watch::Receiver<Latest>,
    acquisition: SyncSender<Call>,
    tracker: SyncSender<Call>,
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
        let mut threads = Vec::new();
        // Each thread reports whether its ports opened before `start` returns.
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<anyhow::Result<()>>();

        {
            let (names, stop, hub, ready) = (names.clone(), stop.clone(), poses.clone(), ready_tx.clone());
            threads.push(spawn("gateway-poses", move || {
                stream_thread(&names.poses(), &names.poses_wake(), true, &hub, &stop, ready)
            })?);
        }
        {
            let (names, stop, hub, ready) = (names.clone(), stop.clone(), samples.clone(), ready_tx.clone());
            threads.push(spawn("gateway-samples", move || {
                stream_thread(&names.samples(), &names.samples_wake(), false, &hub, &stop, ready)
            })?);
        }
        {
            let (names, stop, ready) = (names.clone(), stop.clone(), ready_tx.clone());
            threads.push(spawn("gateway-status", move || status_thread(&names, acq_tx, trk_tx, &stop, ready))?);
        }
        let (acquisition, rx) = std::sync::mpsc::sync_channel(64);
        {
            let (name, stop, ready) = (names.acquisition_control(), stop.clone(), ready_tx.clone());
            threads.push(spawn("gateway-acq-control", move || control_thread(&name, rx, &stop, ready))?);
        }
        let (tracker, rx) = std::sync::mpsc::sync_channel(64);
        {
            let (name, stop, ready) = (names.tracker_control(), stop.clone(), ready_tx);
            threads.push(spawn("gateway-trk-control", move || control_thread(&name, rx, &stop, ready))?);
        }
        for _ in 0..5 {
            ready_rx.recv_timeout(Duration::from_secs(10)).map_err(|_| anyhow::anyhow!("bridge did not start"))??;
        }
        Ok(Bridge {
            poses,
            samples,
            acquisition_status,
            tracker_status,
            acquisition,
            tracker,
            stop,
            threads: Mutex::new(threads),
            timeout,
        })
    }

    /// The latest status of `target` if it is alive.
    pub fn alive(&self, target: Target) -> Option<Value> {
        let rx = match target {
            Target::Acquisition => &self.acquisition_status,
            Target::Tracker => &self.tracker_status,
        };
        let doc = rx.borrow().clone()?;
        let t = doc.get("time_monotonic_ns")?.as_u64()?;
        (monotonic_ns().saturating_sub(t) < ALIVE.as_nanos() as u64).then_some(doc)
    }

    /// Sends `request` to `target`, waits up to `timeout` (None: the default), and returns the
    /// reply's value, or the mapped error.
    pub async fn call(
        &self,
        target: Target,
        request: &impl serde::Serialize,
        timeout: Option<Duration>,
    ) -> Result<Value, ApiError> {
        let request = serde_json::to_value(request).map_err(|e| ApiError::internal(e.to_string()))?;
        let timeout = timeout.unwrap_or(self.timeout);
        let (tx, rx) = oneshot::channel();
        let sender = match target {
            Target::Acquisition => &self.acquisition,
            Target::Tracker => &self.tracker,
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
                if self.alive(target).is_some() {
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

fn stream_thread(
    stream: &str,
    wake: &str,
    poses: bool,
    hub: &Hub,
    stop: &AtomicBool,
    ready: std::sync::mpsc::Sender<anyhow::Result<()>>,
) -> anyhow::Result<()> {
    let opened = (|| -> anyhow::Result<_> {
        let node = services::node("magtrack-gateway")?;
        let listener = services::wake(&node, wake)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{wake} listener: {e:?}"))?;
        Ok((node, listener))
    })();
    let (node, listener) = match opened {
        Ok(x) => x,
        Err(e) => {
            let _ = ready.send(Err(anyhow::anyhow!("{e:#}")));
            return Err(e);
        }
    };
    macro_rules! pump {
        ($service:expr, $encode:expr) => {{
            let subscriber = match $service.and_then(|s| {
                s.subscriber_builder()
                    .buffer_size(services::STREAM_BUFFER)
                    .create()
                    .map_err(|e| magtrack_wire::WireError::Ipc(format!("{e:?}")))
            }) {
                Ok(s) => {
                    let _ = ready.send(Ok(()));
                    s
                }
                Err(e) => {
                    let _ = ready.send(Err(anyhow::anyhow!("{stream}: {e}")));
                    return Err(e.into());
                }
            };
            while !stop.load(Ordering::Relaxed) {
                let mut any = false;
                while let Some(m) = subscriber.receive().map_err(|e| anyhow::anyhow!("{stream}: {e:?}"))? {
                    any = true;
                    hub.publish(Arc::from($encode(m.payload())));
                }
                if !any {
                    services::wait_for_wake(&listener, POLL)?;
                }
            }
        }};
    }
    if poses {
        pump!(services::poses(&node, stream), pose_json);
    } else {
        pump!(services::samples(&node, stream), sample_json);
    }
    Ok(())
}

fn status_thread(
    names: &Names,
    acquisition: watch::Sender<Latest>,
    tracker: watch::Sender<Latest>,
    stop: &AtomicBool,
    ready: std::sync::mpsc::Sender<anyhow::Result<()>>,
) -> anyhow::Result<()> {
    let opened = (|| -> anyhow::Result<_> {
        let node = services::node("magtrack-gateway")?;
        let sub = |name: &str| -> anyhow::Result<_> {
            services::status(&node, name)?
                .subscriber_builder()
                .create()
                .map_err(|e| anyhow::anyhow!("{name} subscriber: {e:?}"))
        };
        let a = sub(&names.acquisition_status())?;
        let t = sub(&names.tracker_status())?;
        Ok((node, a, t))
    })();
    let (node, a, t) = match opened {
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(anyhow::anyhow!("{e:#}")));
            return Err(e);
        }
    };
    while !stop.load(Ordering::Relaxed) {
        for (sub, tx) in [(&a, &acquisition), (&t, &tracker)] {
            let mut latest = None;
            while let Some(m) = sub.receive().map_err(|e| anyhow::anyhow!("status: {e:?}"))? {
                latest = m.payload().decode::<Value>().ok();
            }
            if let Some(doc) = latest {
                tx.send_replace(Some(doc));
            }
        }
        if node.wait(Duration::from_millis(20)).is_err() {
            break;
        }
    }
    Ok(())
}

fn control_thread(
    name: &str,
    calls: Receiver<Call>,
    stop: &AtomicBool,
    ready: std::sync::mpsc::Sender<anyhow::Result<()>>,
) -> anyhow::Result<()> {
    let opened = (|| -> anyhow::Result<_> {
        let node = services::node("magtrack-gateway")?;
        let client: services::ControlClient = services::control(&node, name)?
            .client_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("{name} client: {e:?}"))?;
        Ok((node, client))
    })();
    let (node, client) = match opened {
        Ok(x) => {
            let _ = ready.send(Ok(()));
            x
        }
        Err(e) => {
            let _ = ready.send(Err(anyhow::anyhow!("{e:#}")));
            return Err(e);
        }
    };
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
            let sent = JsonMessage::encode(&call.request).map_err(|e| CallError::Ipc(e.to_string())).and_then(|m| {
                client
                    .loan_uninit()
                    .map_err(|e| CallError::Ipc(format!("{e:?}")))?
                    .write_payload(m)
                    .send()
                    .map_err(|e| CallError::Ipc(format!("{e:?}")))
            });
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
