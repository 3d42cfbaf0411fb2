//! The tracker service's integration tests.
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod engine;
mod service;
