//! The magtrack command's integration tests (track, analyze, calibrate --refine).
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod analyze_cli;
mod refine_cli;
mod track_cli;
