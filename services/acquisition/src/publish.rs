//! The iceoryx2 side: the samples and status publishers and the control server, all opened
//! through `magtrack_wire::ipc`. iceoryx2 ports are not `Send`: this struct lives on the
//! main loop's thread and nowhere else.

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::server::Server;
use magtrack_wire::control::{AcquisitionRequest, AcquisitionStatus, ControlError, ErrorKind, Reply};
use magtrack_wire::ipc::{self, IpcNode, Service};
use magtrack_wire::{JsonMessage, Names, Sample, WireError};
use tracing::warn;

/// Every port of the service.
pub struct Ports {
    _node: IpcNode,
    samples: ipc::StreamPublisher<Sample>,
    /// Samples published so far: the next `stream_index`.
    published: std::cell::Cell<u64>,
    status: Publisher<Service, JsonMessage, ()>,
    control: Server<Service, JsonMessage, (), JsonMessage, ()>,
}

impl std::fmt::Debug for Ports {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ports").finish_non_exhaustive()
    }
}

impl Ports {
    /// Opens (or creates) the services of `names`.
    pub fn open(names: &Names) -> Result<Ports, WireError> {
        let node = ipc::node("magtrack-acquisition")?;
        let samples = ipc::StreamPublisher::new(
            &ipc::samples(&node, &names.samples())?,
            &ipc::wake(&node, &names.samples_wake())?,
        )?;
        let status = ipc::status(&node, &names.acquisition_status())?.publisher_builder().create().map_err(ipc)?;
        let control = ipc::control(&node, &names.acquisition_control())?.server_builder().create().map_err(ipc)?;
        Ok(Ports { _node: node, samples, published: std::cell::Cell::new(0), status, control })
    }

    /// Publishes a sample, stamping its `stream_index` and, just before the send,
    /// `published_monotonic_ns`.
    pub fn publish_sample(&self, mut sample: Sample) {
        sample.stream_index = self.published.get();
        sample.published_monotonic_ns = magtrack_wire::clock::monotonic_ns();
        match self.samples.send(sample) {
            Ok(()) => self.published.set(sample.stream_index + 1),
            Err(e) => warn!("sample not published: {e}"),
        }
    }

    /// Samples published since the process started.
    pub fn samples_published(&self) -> u64 {
        self.published.get()
    }

    /// Publishes a status document.
    pub fn publish_status(&self, status: &AcquisitionStatus) {
        match JsonMessage::encode(status) {
            Ok(m) => {
                if let Err(e) = self.status.send_copy(m) {
                    warn!("status not published: {e:?}");
                }
            }
            Err(e) => warn!("status not encoded: {e}"),
        }
    }

    /// Answers every pending control request with `handle`; undecodable requests get an
    /// `invalid_value` reply naming the request. Returns the number handled.
    pub fn serve(&self, handle: &mut dyn FnMut(AcquisitionRequest) -> Reply) -> usize {
        let mut n = 0;
        loop {
            let request = match self.control.receive() {
                Ok(Some(r)) => r,
                Ok(None) => return n,
                Err(e) => {
                    warn!("control receive: {e:?}");
                    return n;
                }
            };
            n += 1;
            let reply = match request.payload().decode::<AcquisitionRequest>() {
                Ok(req) => handle(req),
                Err(e) => Reply::Error(ControlError::invalid(
                    "op",
                    format!(
                        "not an acquisition request ({e}); allowed ops: get_config, set_config, start, stop, calibration_start, calibration_finish, calibration_get, calibration_load, calibration_clear, recording_start, recording_stop, recording_status, recording_list, refine_start, refine_status, refine_cancel, refine_install"
                    ),
                )),
            };
            let message = JsonMessage::encode(&reply).unwrap_or_else(|e| {
                JsonMessage::encode(&Reply::Error(ControlError::new(
                    ErrorKind::Internal,
                    format!("reply not encodable: {e}"),
                )))
                .expect("a short error encodes")
            });
            if let Err(e) = request.send_copy(message) {
                warn!("control reply not sent: {e:?}");
            }
        }
    }
}

fn ipc(e: impl std::fmt::Debug) -> WireError {
    WireError::Ipc(format!("{e:?}"))
}
