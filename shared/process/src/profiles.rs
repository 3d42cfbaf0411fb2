//! Profiles: named documents of what belongs to a participant or an assembly (the tracker's
//! structure, gaze reference and pose filter), kept as `<state folder>/profiles/<name>.json`.
//! The store only keeps them; the tracker checks and applies their settings.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use serde_json::{Value, json};

use crate::saved_state::write_atomically;

/// The documents' `format`.
pub const PROFILE_FORMAT: &str = "magtrack-profile";
/// The documents' `version`.
pub const PROFILE_VERSION: u64 = 1;
/// The longest profile name.
pub const PROFILE_NAME_MAX: usize = 64;
/// The settings a profile holds (the tracker's names, as its saved state spells them).
pub const PROFILE_SETTINGS: [&str; 3] = ["structure", "gaze_reference", "filter"];

/// The profiles of one state folder.
#[derive(Debug, Clone)]
pub struct ProfileStore {
    dir: PathBuf,
}

/// Why a profile cannot be read, written or named.
#[derive(Debug)]
pub enum ProfileError {
    /// The name breaks the rule (the message says it).
    Name(String),
    /// The document is not a profile (the message says why).
    Document(String),
    /// The file system refused.
    Io(io::Error),
}

impl std::fmt::Display for ProfileError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ProfileError::Name(m) | ProfileError::Document(m) => f.write_str(m),
            ProfileError::Io(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for ProfileError {}

/// A profile's name: 1–64 of A–Z a–z 0–9 . _ - (a file name, no directories), not starting with
/// a dot.
pub fn check_profile_name(name: &str) -> Result<(), ProfileError> {
    if magtrack_wire::control::is_plain_file_name(name, PROFILE_NAME_MAX) {
        Ok(())
    } else {
        Err(ProfileError::Name(format!(
            "{name:?}: a profile name is 1–{PROFILE_NAME_MAX} characters of A–Z a–z 0–9 . _ - (not starting with a dot)"
        )))
    }
}

/// The `settings` of a profile document (or of a bare settings object): only the profile's
/// settings, each present (null: none).
pub fn profile_settings(doc: &Value) -> Result<Value, ProfileError> {
    let settings = match doc.get("format") {
        Some(_) => {
            if doc["format"] != PROFILE_FORMAT || doc["version"] != PROFILE_VERSION {
                return Err(ProfileError::Document(format!(
                    "not a {PROFILE_FORMAT} version {PROFILE_VERSION} document (format {}, version {})",
                    doc["format"], doc["version"]
                )));
            }
            &doc["settings"]
        }
        None => doc,
    };
    let Value::Object(map) = settings else {
        return Err(ProfileError::Document("the settings are not an object".into()));
    };
    if let Some(other) = map.keys().find(|k| !PROFILE_SETTINGS.contains(&k.as_str())) {
        return Err(ProfileError::Document(format!(
            "{other:?} is not a profile setting; allowed: {}",
            PROFILE_SETTINGS.join(", ")
        )));
    }
    Ok(Value::Object(
        PROFILE_SETTINGS.iter().map(|k| (k.to_string(), map.get(*k).cloned().unwrap_or(Value::Null))).collect(),
    ))
}

impl ProfileStore {
    /// The profiles of state folder `state_dir`.
    pub fn new(state_dir: &Path) -> Self {
        Self { dir: state_dir.join("profiles") }
    }

    fn path(&self, name: &str) -> Result<PathBuf, ProfileError> {
        check_profile_name(name)?;
        Ok(self.dir.join(format!("{name}.json")))
    }

    /// Every profile's name, sorted.
    pub fn list(&self) -> Result<Vec<String>, ProfileError> {
        let entries = match fs::read_dir(&self.dir) {
            Ok(e) => e,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(ProfileError::Io(e)),
        };
        let mut names: Vec<String> = entries
            .flatten()
            .filter_map(|e| e.file_name().to_str()?.strip_suffix(".json").map(str::to_owned))
            .filter(|n| check_profile_name(n).is_ok())
            .collect();
        names.sort();
        Ok(names)
    }

    /// Profile `name`'s document (None: there is none).
    pub fn get(&self, name: &str) -> Result<Option<Value>, ProfileError> {
        let path = self.path(name)?;
        let text = match fs::read(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(ProfileError::Io(e)),
        };
        let doc: Value = serde_json::from_slice(&text)
            .map_err(|e| ProfileError::Document(format!("{} is not JSON: {e}", path.display())))?;
        profile_settings(&doc)?;
        Ok(Some(doc))
    }

    /// Writes profile `name` with `settings` (checked by the caller), atomically; its document.
    pub fn put(&self, name: &str, settings: Value, saved_utc: &str) -> Result<Value, ProfileError> {
        let path = self.path(name)?;
        let settings = profile_settings(&settings)?;
        let doc = json!({"format": PROFILE_FORMAT, "version": PROFILE_VERSION, "name": name, "saved_utc": saved_utc, "settings": settings});
        fs::create_dir_all(&self.dir).map_err(ProfileError::Io)?;
        let mut text = serde_json::to_vec_pretty(&doc).map_err(|e| ProfileError::Io(io::Error::other(e)))?;
        text.push(b'\n');
        write_atomically(&path, &text).map_err(ProfileError::Io)?;
        Ok(doc)
    }

    /// Deletes profile `name`; false if there was none.
    pub fn delete(&self, name: &str) -> Result<bool, ProfileError> {
        match fs::remove_file(self.path(name)?) {
            Ok(()) => Ok(true),
            Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(false),
            Err(e) => Err(ProfileError::Io(e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_profile_is_kept_listed_and_deleted_and_bad_names_and_documents_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let store = ProfileStore::new(dir.path());
        assert!(store.list().unwrap().is_empty());
        let doc = store.put("alice", json!({"filter": {"kind": "off"}}), "2026-12-24T00:00:00Z").unwrap();
        assert_eq!(doc["settings"], json!({"structure": null, "gaze_reference": null, "filter": {"kind": "off"}}));
        assert_eq!(store.get("alice").unwrap().unwrap(), doc);
        assert_eq!(profile_settings(&doc).unwrap(), doc["settings"]);
        assert_eq!(store.list().unwrap(), ["alice"]);
        assert!(store.delete("alice").unwrap());
        assert!(!store.delete("alice").unwrap());
        assert_eq!(store.get("alice").unwrap(), None);
        for bad in ["", "../x", ".hidden", "a/b", &"x".repeat(65)] {
            assert!(matches!(store.put(bad, json!({}), "t"), Err(ProfileError::Name(_))), "{bad:?}");
        }
        let e = store.put("bob", json!({"mode": "9"}), "t").unwrap_err().to_string();
        assert!(e.contains("\"mode\" is not a profile setting; allowed: structure, gaze_reference, filter"), "{e}");
    }
}
