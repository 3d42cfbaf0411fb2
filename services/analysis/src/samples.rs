//! The samples CSV (`seq,t_s,s0_x_uT,…`) read with every error naming its line and column, and
//! files written whole or not at all (a temporary file renamed into place).

use std::io::Write;
use std::path::Path;

use anyhow::{Context, bail};
use magtrack_physics::Vec3;
use magtrack_wire::csv::samples_header;

/// One row of a samples CSV.
#[derive(Debug, Clone)]
pub struct SampleRow {
    pub seq: u64,
    pub t_s: f64,
    pub field_ut: Vec<Vec3>,
}

impl SampleRow {
    /// When it was measured, as the tracker's gap rule reads it (the live path's `seq` and
    /// device time): offline tracking continues a track exactly where the live one would.
    pub fn time(&self) -> magtrack_physics::track::SampleTime {
        magtrack_physics::track::SampleTime { seq: self.seq, device_time_us: (self.t_s.max(0.0) * 1e6).round() as u64 }
    }
}

/// Reads a samples CSV for a geometry of `sensors` sensors.
pub fn read_samples(path: &Path, sensors: usize) -> anyhow::Result<Vec<SampleRow>> {
    let file = std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    parse_samples(file, sensors).with_context(|| format!("in {}", path.display()))
}

/// Parses samples CSV text.
pub fn parse_samples(input: impl std::io::Read, sensors: usize) -> anyhow::Result<Vec<SampleRow>> {
    let mut reader =
        csv::ReaderBuilder::new().has_headers(false).flexible(true).trim(csv::Trim::All).from_reader(input);
    let mut records = reader.records();
    let expected = samples_header(sensors);
    let header = match records.next() {
        Some(r) => r.context("line 1: unreadable header")?,
        None => bail!("the file is empty; expected the header {}", expected.join(",")),
    };
    let got: Vec<&str> = header.iter().collect();
    if got.len() != expected.len() && got.len() > 2 && (got.len() - 2).is_multiple_of(3) {
        bail!(
            "line 1: the header has {} sensors ({} field columns); the geometry has {sensors} (expected {} columns)",
            (got.len() - 2) / 3,
            got.len() - 2,
            expected.len()
        );
    }
    for (i, want) in expected.iter().enumerate() {
        match got.get(i) {
            Some(name) if name == want => {}
            Some(name) => bail!("line 1, column {}: header {name:?} where {want:?} is expected", i + 1),
            None => bail!("line 1: the header ends after {} columns; column {} must be {want:?}", got.len(), i + 1),
        }
    }
    if got.len() > expected.len() {
        bail!("line 1, column {}: unexpected extra column {:?}", expected.len() + 1, got[expected.len()]);
    }
    let mut rows = Vec::new();
    for record in records {
        let record = record.context("unreadable CSV record")?;
        let line = record.position().map(|p| p.line()).unwrap_or(0);
        if record.len() == 1 && record[0].is_empty() {
            continue;
        }
        if record.len() != expected.len() {
            bail!("line {line}: {} values where the header has {} columns", record.len(), expected.len());
        }
        let number = |c: usize| -> anyhow::Result<f64> {
            let text = &record[c];
            let v: f64 = text.parse().map_err(|_| {
                anyhow::anyhow!("line {line}, column {} ({}): {text:?} is not a number", c + 1, expected[c])
            })?;
            if !v.is_finite() {
                bail!("line {line}, column {} ({}): {text} is not a finite number", c + 1, expected[c]);
            }
            Ok(v)
        };
        let seq: u64 = record[0].parse().map_err(|_| {
            anyhow::anyhow!("line {line}, column 1 (seq): {:?} is not a non-negative integer", &record[0])
        })?;
        let t_s = number(1)?;
        let mut field_ut = Vec::with_capacity(sensors);
        for k in 0..sensors {
            field_ut.push(Vec3::new(number(2 + 3 * k)?, number(3 + 3 * k)?, number(4 + 3 * k)?));
        }
        rows.push(SampleRow { seq, t_s, field_ut });
    }
    Ok(rows)
}

/// Checks before any work that `path` can be written: its folder exists and takes a new file.
/// Every command calls it on its outputs first, so a long run never fails at its end on a
/// path it could have refused at its start.
pub fn check_writable(path: &Path) -> anyhow::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    path.file_name().with_context(|| format!("cannot write {}: the path has no file name", path.display()))?;
    if !dir.is_dir() {
        anyhow::bail!("cannot write {}: the folder {} does not exist", path.display(), dir.display());
    }
    let probe = dir.join(format!(".magtrack-probe-{}", std::process::id()));
    std::fs::File::create(&probe)
        .with_context(|| format!("cannot write {}: the folder {} refuses a new file", path.display(), dir.display()))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

/// Writes `content` to `path` through a temporary file in the same folder renamed into place,
/// so that a failure never leaves a half-written file.
pub fn write_atomically(path: &Path, write: impl FnOnce(&mut dyn Write) -> anyhow::Result<()>) -> anyhow::Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().context("the output path has no file name")?.to_string_lossy().into_owned();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let result = (|| {
        let file = std::fs::File::create(&tmp)
            .with_context(|| format!("cannot write {} (through {})", path.display(), tmp.display()))?;
        let mut out = std::io::BufWriter::new(file);
        write(&mut out)?;
        let file = out.into_inner().map_err(|e| e.into_error())?;
        file.sync_all()?;
        std::fs::rename(&tmp, path).with_context(|| format!("cannot move the output into {}", path.display()))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}
