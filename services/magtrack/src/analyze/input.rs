//! Where `analyze` gets its samples from. Today a samples CSV; the acquisition service's
//! recordings join as a second `Source` variant without touching the analysis.

use std::path::{Path, PathBuf};

use crate::samples::{SampleRow, read_samples};

/// An input of `magtrack analyze`.
#[derive(Debug, Clone)]
pub enum Source {
    /// A samples CSV (`seq,t_s,s0_x_uT,…`), the format `magtrack track` reads.
    SamplesCsv(PathBuf),
}

impl Source {
    /// The source at `path`. Every input is a samples CSV for now; a recording will be told
    /// apart here (by its extension or its first bytes) when the acquisition service defines it.
    pub fn from_path(path: &Path) -> Self {
        Self::SamplesCsv(path.to_owned())
    }

    /// What the report calls this input.
    pub fn describe(&self) -> String {
        match self {
            Self::SamplesCsv(path) => format!("samples CSV {}", path.display()),
        }
    }

    /// Every sample, in order, for a geometry of `sensors` sensors. Errors name the line and
    /// column (those of `samples.rs`).
    pub fn read(&self, sensors: usize) -> anyhow::Result<Vec<SampleRow>> {
        let rows = match self {
            Self::SamplesCsv(path) => read_samples(path, sensors)?,
        };
        if rows.is_empty() {
            anyhow::bail!("{}: no samples after the header", self.describe());
        }
        Ok(rows)
    }
}
