//! Opening magtrack's services with the agreed settings. Every process opens them through
//! these functions, so creators and openers never disagree on a setting (iceoryx2 refuses to
//! open a service whose settings do not satisfy the opener's).
//!
//! `magtrack/samples` and `magtrack/poses`: safe overflow on (a slow subscriber loses its
//! oldest samples, never blocks the publisher; loss shows as sequence gaps); a subscriber
//! buffer of 256 samples (1.3 s at 200 Sa/s: a consumer stalled for a second loses nothing);
//! history 0 (a consumer that joins late starts at the live edge: stale poses or samples are
//! worse than none for a tracker); up to 32 subscribers and 2 publishers (a restarted
//! publisher can appear before its dead predecessor is cleaned up).
//! Status services: history 1, so whoever opens one gets the latest status at once.
//! Each stream has a wake event (`…/wake`) its publishers notify after every send, so
//! consumers sleep in the kernel until data arrives instead of polling; a consumer must still
//! poll at a modest period for publishers that do not notify (e.g. a Python script).

use std::time::{Duration, Instant};

use iceoryx2::port::client::Client;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSub;
use iceoryx2::service::port_factory::request_response::PortFactory as ReqRes;
use serde::Serialize;

use crate::control::Reply;
use crate::error::WireError;
use crate::payload::{JsonMessage, Pose, Sample};

/// The process-local iceoryx2 service flavour used everywhere.
pub type Service = ipc::Service;
/// A node.
pub type IpcNode = Node<Service>;
/// The samples or poses service.
pub type StreamService<T> = PubSub<Service, T, ()>;
/// A JSON status service.
pub type StatusService = PubSub<Service, JsonMessage, ()>;
/// A JSON control service.
pub type ControlService = ReqRes<Service, JsonMessage, (), JsonMessage, ()>;
/// A control request received by a server, to be answered.
pub type ActiveControlRequest = iceoryx2::active_request::ActiveRequest<Service, JsonMessage, (), JsonMessage, ()>;
/// A control client.
pub type ControlClient = Client<Service, JsonMessage, (), JsonMessage, ()>;

/// Subscriber buffer of the stream services, samples.
pub const STREAM_BUFFER: usize = 256;
/// Subscribers a stream service admits.
pub const STREAM_SUBSCRIBERS: usize = 32;

/// A node named `name`; first removes what dead magtrack nodes left behind.
pub fn node(name: &str) -> Result<IpcNode, WireError> {
    // iceoryx2 warns on every start that it found no config file; its defaults are ours.
    set_log_level_from_env_or(LogLevel::Error);
    let node_name = NodeName::new(name).map_err(WireError::ipc)?;
    // The process owns SIGINT/SIGTERM (`magtrack_process::Shutdown`): iceoryx2's own handlers,
    // installed by default when a node is created, would replace ours and swallow the request.
    let node = NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Service>()
        .map_err(WireError::ipc)?;
    let _ = node.try_cleanup_dead_nodes();
    Ok(node)
}

fn service_name(name: &str) -> Result<ServiceName, WireError> {
    ServiceName::new(name).map_err(WireError::ipc)
}

fn stream<T: std::fmt::Debug + ZeroCopySend>(node: &IpcNode, name: &str) -> Result<StreamService<T>, WireError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<T>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(STREAM_BUFFER)
        .history_size(0)
        .max_subscribers(STREAM_SUBSCRIBERS)
        .max_publishers(2)
        .max_nodes(STREAM_SUBSCRIBERS + 4)
        .open_or_create()
        .map_err(WireError::ipc)
}

/// `magtrack/samples`.
pub fn samples(node: &IpcNode, name: &str) -> Result<StreamService<Sample>, WireError> {
    stream(node, name)
}

/// `magtrack/poses`.
pub fn poses(node: &IpcNode, name: &str) -> Result<StreamService<Pose>, WireError> {
    stream(node, name)
}

/// The names of every iceoryx2 service on this machine (any namespace, not only magtrack's).
pub fn service_names() -> Result<Vec<String>, WireError> {
    use iceoryx2::service::Service as _;
    let mut names = Vec::new();
    Service::list(iceoryx2::config::Config::global_config(), |details| {
        names.push(details.static_details.name().to_string());
        CallbackProgression::Continue
    })
    .map_err(WireError::ipc)?;
    Ok(names)
}

/// A JSON status service.
pub fn status(node: &IpcNode, name: &str) -> Result<StatusService, WireError> {
    node.service_builder(&service_name(name)?)
        .publish_subscribe::<JsonMessage>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(4)
        .history_size(1)
        .max_subscribers(STREAM_SUBSCRIBERS)
        .max_publishers(2)
        .max_nodes(STREAM_SUBSCRIBERS + 4)
        .open_or_create()
        .map_err(WireError::ipc)
}

/// A JSON control service.
pub fn control(node: &IpcNode, name: &str) -> Result<ControlService, WireError> {
    node.service_builder(&service_name(name)?)
        .request_response::<JsonMessage, JsonMessage>()
        .max_clients(16)
        .max_servers(2)
        .max_active_requests_per_client(4)
        .max_nodes(24)
        .open_or_create()
        .map_err(WireError::ipc)
}

/// Answers a control request; a client that went away is not an error worth more than a log.
pub fn reply(request: &ActiveControlRequest, reply: &Reply) -> Result<(), WireError> {
    request.send_copy(JsonMessage::encode(reply)?).map_err(WireError::ipc)
}

/// A stream's wake event.
pub type WakeService = iceoryx2::service::port_factory::event::PortFactory<Service>;

/// The wake event named `name`.
pub fn wake(node: &IpcNode, name: &str) -> Result<WakeService, WireError> {
    node.service_builder(&service_name(name)?)
        .event()
        .max_listeners(STREAM_SUBSCRIBERS)
        .max_notifiers(4)
        .max_nodes(STREAM_SUBSCRIBERS + 4)
        .open_or_create()
        .map_err(WireError::ipc)
}

/// A stream publisher that wakes the stream's consumers after every send.
#[derive(Debug)]
pub struct StreamPublisher<T: std::fmt::Debug + ZeroCopySend + 'static> {
    publisher: iceoryx2::port::publisher::Publisher<Service, T, ()>,
    notifier: iceoryx2::port::notifier::Notifier<Service>,
}

impl<T: std::fmt::Debug + ZeroCopySend + Copy + 'static> StreamPublisher<T> {
    /// A publisher on `stream` that notifies `wake`.
    pub fn new(stream: &StreamService<T>, wake: &WakeService) -> Result<Self, WireError> {
        Ok(Self {
            publisher: stream.publisher_builder().create().map_err(WireError::ipc)?,
            notifier: wake.notifier_builder().create().map_err(WireError::ipc)?,
        })
    }

    /// Publishes `value` and wakes the consumers.
    pub fn send(&self, value: T) -> Result<(), WireError> {
        self.publisher.send_copy(value).map_err(WireError::ipc)?;
        // A consumer that misses a wake-up still finds the data at its next poll.
        let _ = self.notifier.notify();
        Ok(())
    }
}

/// Sleeps until a stream's publisher notifies, or `timeout` passes, or a signal interrupts the
/// wait: an interrupted wait is an early return, not a failure (a process stopped and continued,
/// e.g. Ctrl-Z and `fg`, has its socket waits end in EINTR even without a signal handler).
pub fn wait_for_wake(
    listener: &iceoryx2::port::listener::Listener<Service>,
    timeout: Duration,
) -> Result<(), WireError> {
    match listener.timed_wait(|_| {}, timeout) {
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(WireError::ipc(e)),
    }
}

/// Sends `request` and waits up to `timeout` for the reply. `Err` when no server answered
/// in time (the service is not running) or the IPC failed.
pub fn call(
    node: &IpcNode,
    client: &Client<Service, JsonMessage, (), JsonMessage, ()>,
    request: &impl Serialize,
    timeout: Duration,
) -> Result<Reply, WireError> {
    let message = JsonMessage::encode(request)?;
    let pending =
        client.loan_uninit().map_err(WireError::ipc)?.write_payload(message).send().map_err(WireError::ipc)?;
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(response) = pending.receive().map_err(WireError::ipc)? {
            return response.payload().decode();
        }
        if Instant::now() >= deadline {
            return Err(WireError::Ipc(format!("no reply within {} ms", timeout.as_millis())));
        }
        if node.wait(Duration::from_millis(1)).is_err() {
            return Err(WireError::Ipc("interrupted".into()));
        }
    }
}
