//! `magtrack export REC --csv FILE` (a recording → the samples CSV `track` and `analyze` read)
//! and `magtrack calibrate REC` (a calibration session's recording → a calibration document).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use magtrack_acquisition::recording::{RecordedSample, recorded_samples};

use crate::samples::{SampleRow, expected_header, write_atomically};

/// Arguments of `magtrack export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// A recording (`*.rec`) of the acquisition service.
    pub recording: PathBuf,
    /// The samples CSV to write (written whole or not at all).
    #[arg(long)]
    pub csv: PathBuf,
}

/// Arguments of `magtrack calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// A recording of a calibration session (the array turned slowly in a uniform field, no magnet).
    pub recording: PathBuf,
    /// Where to write the calibration document (default: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Whether `path` is a recording (by its first bytes).
pub fn is_recording(path: &Path) -> bool {
    let mut magic = [0u8; 12];
    std::fs::File::open(path).and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic)).is_ok()
        && &magic == b"MAGTRACK-REC"
}

/// The recording's samples as rows, the samples with an invalid sensor left out; (rows, left out).
pub fn rows(path: &Path) -> anyhow::Result<(Vec<SampleRow>, usize)> {
    let (samples, ignored) = recorded_samples(path)?;
    if ignored > 0 {
        eprintln!("magtrack: {}: {ignored} bytes of a torn last record ignored", path.display());
    }
    let total = samples.len();
    let rows: Vec<SampleRow> = samples
        .into_iter()
        .filter_map(|s: RecordedSample| {
            let field: Option<Vec<_>> = s.field_ut.iter().map(|b| b.map(magtrack_physics::Vec3::from)).collect();
            Some(SampleRow { seq: s.seq, t_s: s.t_s, field_ut: field? })
        })
        .collect();
    let skipped = total - rows.len();
    Ok((rows, skipped))
}

/// Runs `magtrack export`.
pub fn export(args: &ExportArgs) -> anyhow::Result<()> {
    let (rows, skipped) = rows(&args.recording)?;
    let Some(first) = rows.first() else { bail!("{}: no valid sample in the recording", args.recording.display()) };
    let sensors = first.field_ut.len();
    write_atomically(&args.csv, |w| {
        writeln!(w, "{}", expected_header(sensors).join(","))?;
        for row in &rows {
            write!(w, "{},{}", row.seq, row.t_s)?;
            for b in &row.field_ut {
                write!(w, ",{},{},{}", b.x, b.y, b.z)?;
            }
            writeln!(w)?;
        }
        Ok(())
    })?;
    eprintln!(
        "magtrack: {} samples to {} ({skipped} with a saturated or unreadable sensor left out)",
        rows.len(),
        args.csv.display()
    );
    Ok(())
}

/// Runs `magtrack calibrate`.
pub fn calibrate(args: &CalibrateArgs) -> anyhow::Result<()> {
    let doc = magtrack_acquisition::calibrate_recording(&args.recording)?;
    let text = serde_json::to_string_pretty(&doc).context("cannot encode the calibration")?;
    match &args.out {
        Some(path) => write_atomically(path, |w| Ok(w.write_all(text.as_bytes())?))?,
        None => println!("{text}"),
    }
    Ok(())
}
