//! Where `analyze` gets its samples from: a samples CSV or a recording of the acquisition
//! service (told apart by the recording's magic bytes).

use std::path::{Path, PathBuf};

use crate::samples::{SampleRow, read_samples};

/// An input of `magtrack analyze`.
#[derive(Debug, Clone)]
pub enum Source {
    /// A samples CSV (`seq,t_s,s0_x_uT,…`), the format `magtrack track` reads.
    SamplesCsv(PathBuf),
    /// A recording (`*.rec`), converted as the acquisition published it.
    Recording(PathBuf),
}

impl Source {
    /// The source at `path`.
    pub fn from_path(path: &Path) -> Self {
        if crate::recordings::is_recording(path) {
            Self::Recording(path.to_owned())
        } else {
            Self::SamplesCsv(path.to_owned())
        }
    }

    /// What the report calls this input.
    pub fn describe(&self) -> String {
        match self {
            Self::SamplesCsv(path) => format!("samples CSV {}", path.display()),
            Self::Recording(path) => format!("recording {}", path.display()),
        }
    }

    /// Every sample, in order, for a geometry of `sensors` sensors. Errors name the line and
    /// column (those of `samples.rs`).
    pub fn read(&self, sensors: usize) -> anyhow::Result<Vec<SampleRow>> {
        let rows = match self {
            Self::SamplesCsv(path) => read_samples(path, sensors)?,
            Self::Recording(path) => {
                let (rows, _) = crate::recordings::rows(path)?;
                if let Some(r) = rows.first().filter(|r| r.field_ut.len() != sensors) {
                    anyhow::bail!(
                        "{}: {} sensors recorded, the geometry has {sensors}",
                        path.display(),
                        r.field_ut.len()
                    );
                }
                rows
            }
        };
        if rows.is_empty() {
            anyhow::bail!("{}: no samples after the header", self.describe());
        }
        Ok(rows)
    }
}
