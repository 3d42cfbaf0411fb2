//! The acquisition service's integration tests.
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod calibration;
mod common;
mod control;
mod disconnect;
mod live_offline;
mod refine;
mod replay;
mod sigkill;
mod stream;
