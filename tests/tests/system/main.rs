//! The system tests: magtrack's real binaries against the simulator's ground truth.
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod kills;
mod link;
mod losses;
mod pipeline;
mod recording;
mod refine;
mod saved_state;
mod up;
mod up_preflight;
