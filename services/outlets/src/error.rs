//! The outlets' one error type: which outlet failed, and why in words a user can act on (the
//! address, the stream, the library tried). An outlet's failure is shown in its status and
//! counted; it never stops the other outlets.

/// Why an outlet could not open or send.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// liblsl could not be loaded or bound, or refused a stream or a push.
    #[error("{0}")]
    Lsl(String),
    /// A UDP destination (OpenTrack, OSC) could not be resolved, opened or sent to.
    #[error("{0}")]
    Udp(String),
    /// A Zenoh session, declaration or put failed.
    #[error("{0}")]
    Zenoh(String),
}

/// The outlets' results.
pub type Result<T, E = Error> = std::result::Result<T, E>;
