//! A configuration error: one that no restart can heal (a bad option, a missing file, an
//! address in use at start). A service that fails with one exits with `EXIT_CONFIG`, and
//! `magtrack up` stops the whole system with its message instead of restarting the service.

/// The exit code of a service that failed on its configuration (sysexits' EX_CONFIG).
pub const EXIT_CONFIG: u8 = 78;

/// A configuration error; wrap an error in it (`ConfigError::new`) where it is made, and the
/// process entry turns it into `EXIT_CONFIG`.
#[derive(Debug)]
pub struct ConfigError(pub String);

impl ConfigError {
    /// A configuration error saying `message`.
    pub fn new(message: impl std::fmt::Display) -> Self {
        Self(message.to_string())
    }
}

impl std::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ConfigError {}

/// `error` or one of its causes is a `ConfigError`.
pub fn is_config_error(error: &anyhow::Error) -> bool {
    error.chain().any(|cause| cause.is::<ConfigError>())
}
