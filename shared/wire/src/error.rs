//! The one error type of magtrack-wire.

/// What can go wrong at the IPC boundary.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// A JSON message longer than the fixed payload.
    #[error("message of {len} bytes exceeds the {capacity}-byte payload")]
    TooLong {
        /// Encoded length.
        len: usize,
        /// Capacity of the payload.
        capacity: usize,
    },
    /// A payload that does not hold the expected JSON.
    #[error("malformed message: {0}")]
    Malformed(String),
    /// iceoryx2 refused to create or open something.
    #[error("iceoryx2: {0}")]
    Ipc(String),
}

impl WireError {
    pub(crate) fn ipc(e: impl std::fmt::Debug) -> Self {
        WireError::Ipc(format!("{e:?}"))
    }
}
