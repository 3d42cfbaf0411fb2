//! The acquisition's one error type: a board command that failed, or a document (calibration,
//! refinement, recorded configuration) or recording that breaks its rule. Each message names
//! what was wrong and what is allowed; callers add the file or the request it came from.

use crate::board_client::BoardError;

/// Why an acquisition operation failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// A command to the board failed.
    #[error(transparent)]
    Board(#[from] BoardError),
    /// A calibration document breaks its rule (format, version, sensors, physical limits).
    #[error("{0}")]
    Calibration(String),
    /// A refinement document breaks its rule, or does not fit the array or the board
    /// calibration it is applied to.
    #[error("{0}")]
    Refinement(String),
    /// A recorded acquisition configuration that this build cannot read.
    #[error("not an acquisition configuration: {0}")]
    Config(String),
    /// A recording that does not fit what is asked of it (another array, several calibrations).
    #[error("{0}")]
    Recording(String),
}

/// The acquisition's results.
pub type Result<T, E = Error> = std::result::Result<T, E>;
