//! What each service's status says of its saved state (`magtrack up --state DIR`): the state
//! document, where each setting's value came from, and the last failure to restore or save.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Where a setting's value came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(rename_all = "snake_case")]
pub enum SettingSource {
    /// The built-in default (a value the configuration gave equal to it reads the same).
    Default,
    /// The configuration: the file `magtrack up` read, or the service's command line.
    File,
    /// The saved state: set at run time (through the API or the page, or found by the tracker
    /// itself, as the auto mode's structure), saved as it changed, restored at start.
    Saved,
}

/// One service's saved state, in its status.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct SavedStateStatus {
    /// The state document (null: this service saves nothing; it was started without `--state`).
    pub file: Option<String>,
    /// Each setting the service saves, and where its value in effect came from.
    pub sources: BTreeMap<String, SettingSource>,
    /// What went wrong restoring or saving (a torn or invalid document set aside, a saved
    /// value that no longer applies, a full disk), or null.
    pub warning: Option<String>,
    /// Saves that failed since start (each change is retried at the next one).
    pub save_failures: u64,
}
