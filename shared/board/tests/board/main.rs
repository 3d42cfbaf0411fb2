//! The board codec's integration tests.
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod common;
mod protocol_doc;
mod resync;
mod roundtrip;
mod validation;
