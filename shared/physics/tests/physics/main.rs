//! The physics crate's integration tests.
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

mod common;
mod continuity;
mod disturbance;
mod filter;
mod finite_magnets;
mod jacobians;
mod lock;
mod precision;
mod refine;
mod solvers;
mod structure;
