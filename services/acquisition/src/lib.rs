//! magtrack-acquisition: reads the magnetometer board (a serial device or the simulator's
//! pty) or replays a recording, publishes every DATA frame as a calibrated `Sample`, publishes
//! its status at 2 Hz, answers control requests, records and calibrates.
//!
//! Threads: the main loop (`service`) owns every iceoryx2 port (they are not `Send`), the board
//! protocol, the recording and the calibration; a reader thread per open device (or the replay
//! thread) decodes bytes into `source::Event`s on a bounded std channel. The main loop blocks on
//! that channel for at most `LOOP_WAIT`, so control requests are answered within milliseconds
//! while frames are handled as they arrive.

/// The board's command client: requests, replies by request id, timeouts, retries.
pub mod board_client;
/// The calibration document, its application and calibration sessions.
pub mod calibration;
/// The command line and the process set-up.
pub mod cli;
/// Settings.
pub mod config;
/// Control requests.
pub mod control;
/// The crate's error type.
pub mod error;
/// The board link's health: ok, degraded or down, and why.
pub mod link_health;
/// A recording read back as the samples the live stream published.
pub mod offline;
/// Every frame's path: counters, recording, calibration session, conversion, publication.
pub mod pipeline;
/// The iceoryx2 ports.
pub mod publish;
/// The recording in progress: segments, the active-recording marker, free space, write errors.
pub mod recorder;
/// The recording file format: writer and reader.
pub mod recording;
/// The self-calibration job of a recording, on its own thread.
pub mod refine_job;
/// The refinement document of a self-calibration: reading, checking, applying, composing.
pub mod refinement;
/// The one frame → `Sample` conversion.
pub mod sample;
/// The widening of the board's sequence.
pub mod sequence;
/// The service's state and main loop.
pub mod service;
/// The serial / pty / replay reader threads.
pub mod source;

pub use calibration::{Calibration, CalibrationDoc, calibrate_recording};
pub use config::{Config, SourceConfig};
pub use error::{Error, Result};
pub use offline::{RecordedSamples, recorded_samples};
pub use refinement::RefinementDoc;
pub use service::{LOOP_WAIT, run};
