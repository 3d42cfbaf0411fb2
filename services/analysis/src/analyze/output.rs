//! The output directory, built whole or not at all: everything is written into `DIR.tmp-<pid>`
//! beside DIR and renamed into place at the end; on error (or a panic) the staging is removed.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};

/// A staging directory that becomes the output directory on [`Staging::commit`].
#[derive(Debug)]
pub struct Staging {
    target: PathBuf,
    tmp: PathBuf,
    committed: bool,
}

/// Refuses an existing `target` unless `force` (and anything there that is not a directory).
/// Called before any work so that a refusal costs nothing.
pub fn check_target(target: &Path, force: bool) -> anyhow::Result<()> {
    if target.as_os_str().is_empty() || target.file_name().is_none() {
        bail!("--out {}: not a usable directory name", target.display());
    }
    match std::fs::symlink_metadata(target) {
        Ok(meta) if !meta.is_dir() => bail!("--out {}: exists and is not a directory", target.display()),
        Ok(_) if !force => {
            bail!("--out {}: the directory exists; pass --force to replace it", target.display())
        }
        _ => Ok(()),
    }
}

/// `path` with `suffix` appended to its file name.
fn sibling(path: &Path, suffix: &str) -> PathBuf {
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(suffix);
    path.with_file_name(name)
}

impl Staging {
    /// Creates `target.tmp-<pid>` (and `target`'s missing parents).
    pub fn create(target: &Path, force: bool) -> anyhow::Result<Self> {
        check_target(target, force)?;
        if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
        }
        let tmp = sibling(target, &format!(".tmp-{}", std::process::id()));
        if tmp.exists() {
            // Left by a killed run that had our pid: nobody else writes there.
            std::fs::remove_dir_all(&tmp).with_context(|| format!("cannot remove the stale {}", tmp.display()))?;
        }
        std::fs::create_dir(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        Ok(Self { target: target.to_owned(), tmp, committed: false })
    }

    /// The path of `relative` inside the staging directory, creating its folders.
    pub fn path(&self, relative: &str) -> anyhow::Result<PathBuf> {
        let path = self.tmp.join(relative);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
        }
        Ok(path)
    }

    /// Writes the file `relative` through `write`.
    pub fn write(
        &self,
        relative: &str,
        write: impl FnOnce(&mut dyn Write) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let path = self.path(relative)?;
        let file = File::create(&path).with_context(|| format!("cannot create {}", path.display()))?;
        let mut out = BufWriter::with_capacity(1 << 20, file);
        write(&mut out).with_context(|| format!("writing {relative}"))?;
        out.flush().with_context(|| format!("writing {relative}"))?;
        Ok(())
    }

    /// Moves the staging into place. An existing target (allowed by `--force`) is moved aside
    /// first and removed only once the new directory is in place, and put back if that fails.
    pub fn commit(mut self) -> anyhow::Result<PathBuf> {
        let old = sibling(&self.target, &format!(".old-{}", std::process::id()));
        let replacing = self.target.exists();
        if replacing {
            std::fs::rename(&self.target, &old)
                .with_context(|| format!("cannot move the old {} aside", self.target.display()))?;
        }
        if let Err(e) = std::fs::rename(&self.tmp, &self.target) {
            if replacing {
                let _ = std::fs::rename(&old, &self.target);
            }
            return Err(e).with_context(|| format!("cannot move the output into {}", self.target.display()));
        }
        self.committed = true;
        if replacing {
            std::fs::remove_dir_all(&old).with_context(|| format!("cannot remove the old output {}", old.display()))?;
        }
        Ok(self.target.clone())
    }
}

impl Drop for Staging {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.tmp);
        }
    }
}
