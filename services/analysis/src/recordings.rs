//! `magtrack export REC --csv FILE` (a recording → the samples CSV `track` and `analyze` read)
//! and `magtrack calibrate REC` (a calibration session's recording → a calibration document).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use magtrack_acquisition::recorded_samples;

use magtrack_wire::csv::{samples_header, write_samples_row};

use crate::samples::{SampleRow, check_writable, write_atomically};

/// Arguments of `magtrack export`.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// A recording (`*.mtrec`) of the acquisition service; any segment of a segmented recording
    /// (all are read, in order).
    pub recording: PathBuf,
    /// The samples CSV to write (written whole or not at all).
    #[arg(long)]
    pub csv: PathBuf,
}

/// Arguments of `magtrack calibrate`.
#[derive(Debug, clap::Args)]
pub struct CalibrateArgs {
    /// A recording of a calibration session (the array turned slowly in a uniform field, no magnet).
    #[arg(required_unless_present = "refine")]
    pub recording: Option<PathBuf>,
    /// Self-calibration instead: refine every sensor's offset, response and position from
    /// recordings or samples CSVs of the tracked assembly moving (each a session of one board;
    /// ≥ 60 s of helical and eye-like motion). Needs --out.
    #[arg(long, num_args = 1.., conflicts_with = "recording", requires = "out")]
    pub refine: Vec<PathBuf>,
    /// Where to write the document (default for a calibration: standard output).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Configuration TOML (sensor array, assembly) of --refine; the shipped defaults if absent.
    #[arg(long, requires = "refine")]
    pub geometry: Option<PathBuf>,
    /// Structure JSON (magtrack-structure v1) --refine starts from (else identified from the data).
    #[arg(long, requires = "refine")]
    pub structure: Option<PathBuf>,
    /// --refine keeps the sensors at their configured positions.
    #[arg(long, requires = "refine")]
    pub fixed_positions: bool,
    /// --refine writes its document even when the model does not explain the data (residual
    /// above 1.5 σ after the refinement: iron or a gradient the model lacks, see the message).
    #[arg(long, requires = "refine")]
    pub force: bool,
}

/// Whether `path` is a recording (by its first bytes).
pub fn is_recording(path: &Path) -> bool {
    let mut magic = [0u8; 12];
    std::fs::File::open(path).and_then(|mut f| std::io::Read::read_exact(&mut f, &mut magic)).is_ok()
        && &magic == magtrack_acquisition::recording::MAGIC
}

/// The recording's samples as rows, the samples with an invalid sensor left out; (rows, left out).
pub fn rows(path: &Path) -> anyhow::Result<(Vec<SampleRow>, usize)> {
    let recorded = recorded_samples(path)?;
    if recorded.segments.len() > 1 {
        eprintln!("magtrack: {}: a recording of {} segments, read in order", path.display(), recorded.segments.len());
    }
    if recorded.ignored_bytes > 0 {
        eprintln!("magtrack: {}: {} bytes of a torn last record ignored", path.display(), recorded.ignored_bytes);
    }
    let total = recorded.samples.len();
    let rows: Vec<SampleRow> = recorded
        .samples
        .iter()
        .filter(|s| s.all_sensors_valid())
        .map(|s| SampleRow {
            seq: s.seq,
            t_s: s.device_time_s(),
            field_ut: s.fields_ut().iter().map(|b| magtrack_physics::Vec3::from(*b)).collect(),
        })
        .collect();
    let skipped = total - rows.len();
    Ok((rows, skipped))
}

/// Runs `magtrack export`.
pub fn export(args: &ExportArgs) -> anyhow::Result<()> {
    check_writable(&args.csv)?;
    let (rows, skipped) = rows(&args.recording)?;
    let Some(first) = rows.first() else { bail!("{}: no valid sample in the recording", args.recording.display()) };
    let sensors = first.field_ut.len();
    write_atomically(&args.csv, |w| {
        writeln!(w, "{}", samples_header(sensors).join(","))?;
        for row in &rows {
            write_samples_row(w, row.seq, row.t_s, row.field_ut.iter().map(|b| [b.x, b.y, b.z]))?;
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
    if !args.refine.is_empty() {
        let out = args.out.clone().context("--refine needs --out FILE")?;
        return crate::refine::run(&crate::refine::RefineRequest {
            inputs: args.refine.clone(),
            out,
            geometry: args.geometry.clone(),
            structure: args.structure.clone(),
            fixed_positions: args.fixed_positions,
            force: args.force,
        });
    }
    let recording = args.recording.as_ref().context("give a recording, or --refine INPUT…")?;
    if let Some(path) = &args.out {
        check_writable(path)?;
    }
    let doc = magtrack_acquisition::calibrate_recording(recording)?;
    let text = serde_json::to_string_pretty(&doc).context("cannot encode the calibration")?;
    match &args.out {
        Some(path) => write_atomically(path, |w| Ok(w.write_all(text.as_bytes())?))?,
        None => println!("{text}"),
    }
    Ok(())
}
