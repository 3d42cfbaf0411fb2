//! The gateway's integration tests.
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod common;
mod crowd;
mod hostile;
mod router;
mod stopped;
mod streams;
