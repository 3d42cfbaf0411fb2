//! The service's settings, independent of how they were given (the binary fills them from
//! its command line).

use std::path::PathBuf;

use magtrack_board::{BoardConfig, RawConfig};
use magtrack_wire::Names;

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum SourceConfig {
    /// A serial device, the simulator's pty or its `--link` (re-opened on reconnect).
    Device(PathBuf),
    /// A recording, re-published at its recorded pace or as fast as possible.
    Replay {
        /// The recording.
        path: PathBuf,
        /// No pacing.
        as_fast_as_possible: bool,
    },
}

/// Everything `run` needs.
#[derive(Debug, Clone)]
pub struct Config {
    /// The source.
    pub source: SourceConfig,
    /// Service names (namespace).
    pub names: Names,
    /// Folder of the recordings.
    pub recordings: PathBuf,
    /// A calibration document applied from the start.
    pub calibration: Option<PathBuf>,
    /// Free space the recordings folder must have for a recording to start, bytes; a running
    /// recording stops below half of it.
    pub min_free_bytes: u64,
    /// Board settings applied at every (re)connection; streaming = start streaming.
    pub board: BoardConfig,
    /// The sensor array (and assembly) the board is: written into every recording's header,
    /// and the geometry a self-calibration refines on.
    pub geometry: magtrack_physics::Config,
    /// The state folder: settings changed at run time are saved there and restored at start.
    pub state: Option<PathBuf>,
}

impl Config {
    /// A device source with the default settings: 200 Sa/s, ±500 µT, averaging 1, streaming.
    pub fn device(path: impl Into<PathBuf>) -> Config {
        Config {
            source: SourceConfig::Device(path.into()),
            names: Names::from_env(),
            recordings: PathBuf::from("recordings"),
            calibration: None,
            min_free_bytes: DEFAULT_MIN_FREE_MB * crate::recorder::BYTES_PER_MB,
            board: default_board(),
            geometry: magtrack_physics::Config::defaults(),
            state: None,
        }
    }
}

/// Default of `--min-free-mb`.
pub const DEFAULT_MIN_FREE_MB: u64 = 100;

/// 200 Sa/s, ±500 µT, averaging 1, streaming.
pub fn default_board() -> BoardConfig {
    RawConfig { rate_hz: 200, range_ut: 500, averaging: 1, streaming: true }.validate().unwrap_or(BoardConfig::DEFAULT)
}
