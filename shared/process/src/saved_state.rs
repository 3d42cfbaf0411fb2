//! The saved state: every setting changed at run time, saved as it changes in one versioned
//! document (`state.json` in the state folder, a section per service) and restored at start.
//! Writes are atomic under the folder's lock; a torn or invalid document is set aside, never fatal.

use std::collections::BTreeMap;
use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use magtrack_wire::saved::{SavedStateStatus, SettingSource};
use serde_json::{Map, Value, json};

/// The document's `format`.
pub const STATE_FORMAT: &str = "magtrack-state";
/// The document's `version`; a document of another version is set aside (a newer magtrack's
/// state is not guessed at).
pub const STATE_VERSION: u64 = 1;
/// The document's name in the state folder.
pub const STATE_FILE: &str = "state.json";
/// The lock every writer holds (read, change its section, write): the services share the document.
const LOCK_FILE: &str = "state.lock";

/// A state folder and its document.
#[derive(Debug, Clone)]
pub struct StateFolder {
    dir: PathBuf,
}

impl StateFolder {
    /// The folder `dir` (created at the first write).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The state document's path.
    pub fn document(&self) -> PathBuf {
        self.dir.join(STATE_FILE)
    }

    fn lock(&self) -> io::Result<File> {
        fs::create_dir_all(&self.dir)?;
        let file = File::options().create(true).truncate(false).write(true).open(self.dir.join(LOCK_FILE))?;
        file.lock()?;
        Ok(file)
    }

    /// The document's sections; one that cannot be read as a document of this version is set
    /// aside (renamed `state.json.invalid-<UTC seconds>`) and said in the warning.
    fn sections_locked(&self) -> (Map<String, Value>, Option<String>) {
        let path = self.document();
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => return (Map::new(), None),
            Err(e) => {
                return (
                    Map::new(),
                    Some(format!("cannot read {}: {e}; the configuration's values are used", path.display())),
                );
            }
        };
        let why = match serde_json::from_slice::<Value>(&bytes) {
            Err(e) => format!("not JSON ({e}: torn or edited)"),
            Ok(doc) => match check_document(doc) {
                Ok(sections) => return (sections, None),
                Err(why) => why,
            },
        };
        let aside = self.set_aside_locked("invalid");
        let whereto = match aside {
            Ok(Some(p)) => format!("set aside as {}", p.display()),
            Ok(None) => "gone".into(),
            Err(e) => format!("could not be set aside ({e})"),
        };
        (Map::new(), Some(format!("{} was {why}; {whereto}; the configuration's values are used", path.display())))
    }

    fn set_aside_locked(&self, label: &str) -> io::Result<Option<PathBuf>> {
        let path = self.document();
        if !path.exists() {
            return Ok(None);
        }
        let stamp = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
        let mut aside = self.dir.join(format!("{STATE_FILE}.{label}-{stamp}"));
        let mut n = 1;
        while aside.exists() {
            aside = self.dir.join(format!("{STATE_FILE}.{label}-{stamp}-{n}"));
            n += 1;
        }
        fs::rename(&path, &aside)?;
        Ok(Some(aside))
    }

    /// Sets the document aside as `state.json.<label>-<UTC seconds>` (`magtrack up --fresh`: the
    /// old state is kept, not deleted); its new name, or None without a document.
    pub fn set_aside(&self, label: &str) -> io::Result<Option<PathBuf>> {
        let _lock = self.lock()?;
        self.set_aside_locked(label)
    }

    /// Section `name` (None: nothing saved), and what went wrong reading the document.
    pub fn section(&self, name: &str) -> (Option<Value>, Option<String>) {
        let _lock = match self.lock() {
            Ok(l) => l,
            Err(e) => return (None, Some(format!("cannot lock {}: {e}", self.dir.join(LOCK_FILE).display()))),
        };
        let (mut sections, warning) = self.sections_locked();
        (sections.remove(name), warning)
    }

    /// Replaces section `name` by `value`: the document is written to a temporary file, synced,
    /// renamed over the old one and the folder synced, so a kill or a power cut leaves either
    /// the old document or the new one. Returns what went wrong reading the old one, if anything.
    pub fn write_section(&self, name: &str, value: Value) -> io::Result<Option<String>> {
        let _lock = self.lock()?;
        let (mut sections, warning) = self.sections_locked();
        sections.insert(name.to_owned(), value);
        let doc = json!({"format": STATE_FORMAT, "version": STATE_VERSION, "sections": sections});
        let text = serde_json::to_vec_pretty(&doc).map_err(io::Error::other)?;
        let mut text = text;
        text.push(b'\n');
        write_atomically(&self.document(), &text).map(|_| warning)
    }
}

/// Writes `bytes` to `path` so that a kill or a power cut leaves either the old file or the new
/// one: a temporary file beside it, synced, renamed over it, and the folder synced.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!("{name}.tmp-{}", std::process::id()));
    let written = (|| {
        let mut f = File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, path)?;
        File::open(dir)?.sync_all()
    })();
    if written.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    written
}

fn check_document(doc: Value) -> Result<Map<String, Value>, String> {
    let Value::Object(mut doc) = doc else { return Err("not a JSON object".into()) };
    if doc.get("format").and_then(Value::as_str) != Some(STATE_FORMAT) {
        return Err(format!("not a {STATE_FORMAT} document (its format is {:?})", doc.get("format")));
    }
    match doc.get("version").and_then(Value::as_u64) {
        Some(STATE_VERSION) => {}
        v => return Err(format!("of version {v:?}; this magtrack reads version {STATE_VERSION}")),
    }
    match doc.remove("sections") {
        Some(Value::Object(s)) => Ok(s),
        _ => Err("without its sections object".into()),
    }
}

/// One service's settings as saved: those set at run time are kept in its section of the state
/// document (written as they change) and given back at start; the others come from the
/// configuration or the defaults.
#[derive(Debug)]
pub struct SavedSettings {
    folder: Option<StateFolder>,
    section: &'static str,
    /// The section: each saved setting's value.
    saved: Map<String, Value>,
    /// Every setting's value in effect as last observed (None before the first observation).
    seen: Option<BTreeMap<String, Value>>,
    warning: Option<String>,
    save_failures: u64,
    unsaved: bool,
}

impl SavedSettings {
    /// The saved settings of `section` in folder `dir` (None: nothing saved, nothing restored).
    /// A section that is not a JSON object is dropped, with a warning.
    pub fn open(dir: Option<&Path>, section: &'static str) -> Self {
        let folder = dir.map(StateFolder::new);
        let (value, mut warning) = match &folder {
            Some(f) => f.section(section),
            None => (None, None),
        };
        let saved = match value {
            None => Map::new(),
            Some(Value::Object(m)) => m,
            Some(other) => {
                warning = Some(format!("the saved {section} settings were not an object ({other}); dropped"));
                Map::new()
            }
        };
        if let Some(w) = &warning {
            tracing_warn(w);
        }
        Self { folder, section, saved, seen: None, warning, save_failures: 0, unsaved: false }
    }

    /// The saved settings to restore, in key order.
    pub fn restored(&self) -> Vec<(String, Value)> {
        self.saved.iter().map(|(k, v)| (k.clone(), v.clone())).collect()
    }

    /// A saved value that no longer applies (refused by the service): forgotten, with a warning;
    /// the configuration's value stands.
    pub fn reject(&mut self, key: &str, why: &str) {
        if self.saved.remove(key).is_some() {
            let w = format!("the saved {} setting {key:?} was not restored: {why}", self.section);
            tracing_warn(&w);
            self.warning = Some(w);
            self.unsaved = true;
        }
    }

    /// Takes the settings in effect now: a setting seen for the first time (at the restore, or
    /// one that appears later, as a newly connected board's calibration) is the baseline; one
    /// whose value changed since the last call is saved. True when the document was written.
    pub fn observe<K: Into<String>>(&mut self, current: impl IntoIterator<Item = (K, Value)>) -> bool {
        let current: BTreeMap<String, Value> = current.into_iter().map(|(k, v)| (k.into(), v)).collect();
        if let Some(seen) = &self.seen {
            for (k, v) in &current {
                if seen.get(k).is_some_and(|old| old != v) {
                    self.saved.insert(k.clone(), v.clone());
                    self.unsaved = true;
                }
            }
        }
        self.seen = Some(current);
        self.flush()
    }

    /// Saves `key` = `value` at once, though it was not seen changing: a setting that appears with
    /// a value set at run time (a calibration put before its board connected). True when written.
    pub fn save(&mut self, key: &str, value: Value) -> bool {
        self.saved.insert(key.to_owned(), value.clone());
        if let Some(seen) = &mut self.seen {
            seen.insert(key.to_owned(), value);
        }
        self.unsaved = true;
        self.flush()
    }

    /// The saved value of `key`, if one is saved.
    pub fn value(&self, key: &str) -> Option<&Value> {
        self.saved.get(key)
    }

    /// Writes the section if something is unsaved (a failed write is retried at the next call).
    fn flush(&mut self) -> bool {
        let Some(folder) = &self.folder else {
            self.unsaved = false;
            return false;
        };
        if !self.unsaved {
            return false;
        }
        match folder.write_section(self.section, Value::Object(self.saved.clone())) {
            Ok(read_warning) => {
                self.unsaved = false;
                if let Some(w) = read_warning {
                    tracing_warn(&w);
                    self.warning = Some(w);
                }
                true
            }
            Err(e) => {
                self.save_failures += 1;
                let w = format!("cannot save the {} settings to {}: {e}", self.section, folder.document().display());
                tracing_warn(&w);
                self.warning = Some(w);
                false
            }
        }
    }

    /// Whether `key` holds a saved value.
    pub fn is_saved(&self, key: &str) -> bool {
        self.saved.contains_key(key)
    }

    /// The status: every observed setting with its source (`otherwise` for those not saved).
    pub fn status(&self, otherwise: impl Fn(&str) -> SettingSource) -> SavedStateStatus {
        let keys = self.seen.iter().flat_map(|s| s.keys());
        SavedStateStatus {
            file: self.folder.as_ref().map(|f| f.document().display().to_string()),
            sources: keys
                .map(|k| (k.clone(), if self.is_saved(k) { SettingSource::Saved } else { otherwise(k) }))
                .collect(),
            warning: self.warning.clone(),
            save_failures: self.save_failures,
        }
    }
}

fn tracing_warn(message: &str) {
    tracing::warn!("{message}");
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sources(s: &SavedSettings) -> Vec<(String, SettingSource)> {
        s.status(|_| SettingSource::Default).sources.into_iter().collect()
    }

    #[test]
    fn a_change_is_saved_and_restored_beside_another_services_section() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = SavedSettings::open(Some(dir.path()), "tracker");
        let mut b = SavedSettings::open(Some(dir.path()), "outlets");
        assert!(!a.observe([("mode", json!("auto")), ("filter", json!({"kind": "off"}))]), "the baseline is not saved");
        assert!(!b.observe([("osc", json!({"enabled": false}))]));
        assert!(a.observe([("mode", json!("9")), ("filter", json!({"kind": "off"}))]));
        assert!(b.observe([("osc", json!({"enabled": true}))]));
        assert!(!a.observe([("mode", json!("9")), ("filter", json!({"kind": "off"}))]), "nothing new");
        assert_eq!(sources(&a), [("filter".into(), SettingSource::Default), ("mode".into(), SettingSource::Saved)]);

        let a = SavedSettings::open(Some(dir.path()), "tracker");
        assert_eq!(a.restored(), [("mode".to_owned(), json!("9"))]);
        let b = SavedSettings::open(Some(dir.path()), "outlets");
        assert_eq!(b.restored(), [("osc".to_owned(), json!({"enabled": true}))]);
        assert!(a.warning.is_none() && b.warning.is_none());
    }

    #[test]
    fn a_torn_or_foreign_document_is_set_aside_with_a_warning() {
        for bad in [
            "{\"format\": \"magtrack-state\", \"vers",
            r#"{"format": "magtrack-state", "version": 2, "sections": {}}"#,
            "[]",
        ] {
            let dir = tempfile::tempdir().unwrap();
            fs::write(dir.path().join(STATE_FILE), bad).unwrap();
            let s = SavedSettings::open(Some(dir.path()), "tracker");
            assert!(s.restored().is_empty());
            let w = s.warning.clone().unwrap();
            assert!(w.contains("set aside as") && w.contains("configuration's values"), "{w}");
            let aside: Vec<_> = fs::read_dir(dir.path())
                .unwrap()
                .flatten()
                .filter(|e| e.file_name().to_string_lossy().starts_with("state.json.invalid-"))
                .collect();
            assert_eq!(aside.len(), 1, "{bad}");
            assert_eq!(fs::read_to_string(aside[0].path()).unwrap(), bad, "kept as it was");
        }
    }

    #[test]
    fn a_rejected_value_is_forgotten_and_a_failed_save_is_counted_and_retried() {
        let dir = tempfile::tempdir().unwrap();
        let mut s = SavedSettings::open(Some(dir.path()), "tracker");
        s.observe([("mode", json!("auto"))]);
        s.observe([("mode", json!("15"))]);
        let mut s = SavedSettings::open(Some(dir.path()), "tracker");
        s.reject("mode", "not a mode");
        assert!(s.warning.as_deref().unwrap().contains("\"mode\" was not restored: not a mode"));
        s.observe([("mode", json!("auto"))]);
        assert!(SavedSettings::open(Some(dir.path()), "tracker").restored().is_empty(), "the rejection is saved");

        // A folder that cannot be written: counted, shown, retried.
        let file = dir.path().join("not-a-folder");
        fs::write(&file, "").unwrap();
        let mut s = SavedSettings::open(Some(&file), "tracker");
        s.observe([("mode", json!("auto"))]);
        s.observe([("mode", json!("9"))]);
        s.observe([("mode", json!("9"))]);
        let status = s.status(|_| SettingSource::Default);
        assert_eq!(status.save_failures, 2);
        assert!(status.warning.unwrap().contains("cannot save the tracker settings"));
    }

    #[test]
    fn setting_aside_keeps_the_old_document() {
        let dir = tempfile::tempdir().unwrap();
        let folder = StateFolder::new(dir.path());
        assert_eq!(folder.set_aside("before-fresh").unwrap(), None);
        folder.write_section("tracker", json!({"mode": "9"})).unwrap();
        let aside = folder.set_aside("before-fresh").unwrap().unwrap();
        assert!(!folder.document().exists());
        assert!(fs::read_to_string(aside).unwrap().contains("\"9\""));
    }
}
