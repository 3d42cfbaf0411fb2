//! The one error type of magtrack-physics: invalid configurations and inputs.
//! Expected outcomes of fitting (no lock, a lost lock) are values, not errors.

/// What can go wrong when building the model or reading its configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Error {
    /// The configuration text is not valid TOML or misses a key.
    #[error("configuration: {0}")]
    Config(String),
    /// A value that is out of its allowed domain.
    #[error("{what}: {detail}")]
    Invalid {
        /// The name of the offending field.
        what: &'static str,
        /// What was found and what is allowed.
        detail: String,
    },
    /// A sample whose sensor count does not match the geometry.
    #[error("sample has {got} sensors, the geometry has {expected}")]
    SensorCount {
        /// Sensors in the geometry.
        expected: usize,
        /// Sensors in the sample.
        got: usize,
    },
    /// Too few samples, or too few tracked, for a refinement.
    #[error("not enough data: {0}")]
    NotEnoughData(String),
    /// The motion did not excite enough of the corrections a refinement estimates.
    #[error(
        "the motion did not excite {unexcited} of the {free} correction directions (e.g. {examples}); \
         record a session with rotations about several axes and translations over the array (helical plus eye-like motion, ≥ 60 s)"
    )]
    NotExcited {
        /// Directions not excited.
        unexcited: usize,
        /// Free directions after the gauge.
        free: usize,
        /// What the first few move most.
        examples: String,
    },
    /// A long computation was cancelled by its caller.
    #[error("cancelled")]
    Cancelled,
}

pub(crate) fn invalid(what: &'static str, detail: impl Into<String>) -> Error {
    Error::Invalid { what, detail: detail.into() }
}
