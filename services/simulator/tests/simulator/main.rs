//! The simulator's integration tests.
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod common;
mod dropout;
mod live;
mod offline;
mod residuals;
mod room;
