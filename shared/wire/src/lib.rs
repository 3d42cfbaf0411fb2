//! magtrack-wire: the IPC contract between magtrack's processes and any local consumer —
//! iceoryx2 service names and settings, the zero-copy payloads (`#[repr(C)]`, explicit type
//! names so Python and C++ can open them), and the JSON control and status messages.
// The ZeroCopySend derive emits `unsafe impl`s: the one place this workspace allows unsafe.
#![allow(unsafe_code)]

pub mod clock;
pub mod control;
pub mod csv;
pub mod error;
pub mod names;
pub mod payload;
pub mod services;

pub use error::WireError;
pub use names::Names;
pub use payload::{JsonMessage, MAX_SENSORS, Pose, Sample};
