//! magtrack-process: what every service process shares, so each `cli.rs` only parses its
//! arguments — the one shutdown handle every `run(config, shutdown)` takes (`shutdown`), and
//! the process entry: logging, SIGINT/SIGTERM, the error line and the exit code (`entry`), the
//! configuration error no restart heals (`config_error`), the saved state (`saved_state`) and the
//! profiles kept beside it (`profiles`).

/// Configuration errors and their exit code.
pub mod config_error;
/// The process entry: logging, signals, the error line, the exit code.
pub mod entry;
/// Profiles: named documents of a participant's or an assembly's tracker settings.
pub mod profiles;
/// The saved state: settings changed at run time, saved as they change, restored at start.
pub mod saved_state;
/// The shutdown handle.
pub mod shutdown;

pub use config_error::{ConfigError, EXIT_CONFIG, is_config_error};
pub use entry::service_main;
pub use saved_state::{SavedSettings, StateFolder};
pub use shutdown::Shutdown;
