//! magtrack-wire: the IPC contract between magtrack's processes and any local consumer —
//! iceoryx2 service names and settings, the zero-copy payloads (`#[repr(C)]`, explicit type
//! names so Python and C++ can open them), the JSON control and status messages with the limits
//! of their values (the outlets' among them), and the samples and poses CSV formats.
// The ZeroCopySend derive emits `unsafe impl`s. Unsafe is also allowed, each for its FFI, in the
// outlets' liblsl binding (services/outlets/src/lsl.rs, and its bench), and the simulator's fd flag.
#![allow(unsafe_code)]

/// CLOCK_MONOTONIC and UTC timestamps comparable across processes.
pub mod clock;
/// The JSON control requests, replies and status documents, and the limits of their values.
pub mod control;
/// The samples CSV and the poses CSV (a pose's projection).
pub mod csv;
/// The crate's error.
pub mod error;
/// Opening the iceoryx2 services with the agreed settings.
pub mod ipc;
/// The services' names under a namespace.
pub mod names;
/// The outlets' settings, control requests and status.
pub mod outlets;
/// The zero-copy payloads: `Sample`, `Pose`, `JsonMessage`.
pub mod payload;
/// What a service's status says of its saved state.
pub mod saved;
/// A pose and a sample as the stream clients' JSON (WebSocket, Zenoh).
pub mod stream_json;

pub use error::WireError;
pub use names::Names;
pub use payload::{JsonMessage, MAX_SENSORS, Pose, Sample};
