//! The wire crate's integration tests (real iceoryx2).
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod ipc;
