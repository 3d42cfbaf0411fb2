//! `magtrack calibrate --refine INPUT… --out FILE` (self-calibration from tracking data, a
//! refinement document) and `--correction FILE` of `track` and `analyze` (one applied).

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use magtrack_acquisition::RefinementDoc;
use magtrack_acquisition::recording::Header;
use magtrack_acquisition::refinement::check_recorded_array;
use magtrack_physics::{Geometry, RefineOptions, RefineProgress, Structure, Vec3};
use serde_json::Value;

use crate::analyze::input::Source;
use crate::samples::{SampleRow, check_writable, write_atomically};

/// What `--refine` needs besides its inputs.
#[derive(Debug, Clone)]
pub struct RefineRequest {
    /// Recordings or samples CSVs of one board, each a session.
    pub inputs: Vec<PathBuf>,
    /// The refinement document to write.
    pub out: PathBuf,
    /// Configuration TOML; the shipped defaults if absent.
    pub geometry: Option<PathBuf>,
    /// Structure JSON to start from (else identified from a 15-parameter pass).
    pub structure: Option<PathBuf>,
    /// Keep the sensors at their configured positions.
    pub fixed_positions: bool,
    /// Write the document even when the refinement does not explain the data.
    pub force: bool,
}

/// A recording's header (None for a samples CSV).
fn recording_header(path: &Path) -> anyhow::Result<Option<Header>> {
    if !crate::recordings::is_recording(path) {
        return Ok(None);
    }
    Ok(Some(magtrack_acquisition::recording::Reader::open(path)?.header))
}

fn serial(info: &Option<Value>) -> Option<String> {
    info.as_ref()?.get("serial_number").map(|v| v.to_string())
}

/// Runs `magtrack calibrate --refine`.
pub fn run(request: &RefineRequest) -> anyhow::Result<()> {
    check_writable(&request.out)?;
    let started = Instant::now();
    let config = crate::analyze::load_config(request.geometry.as_ref())?;
    let geometry = config.geometry()?;
    let structure = match &request.structure {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            Some(Structure::from_json(&text).with_context(|| format!("in {}", path.display()))?.r)
        }
        None => None,
    };
    let mut sessions = Vec::new();
    let mut board: Option<(PathBuf, Option<Value>)> = None;
    let mut calibrations: Vec<Option<Value>> = Vec::new();
    for input in &request.inputs {
        if let Some(header) = recording_header(input)? {
            check_recorded_array(&header, &geometry).map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
            calibrations.push(header.calibration);
            let info = header.device_info;
            match &board {
                Some((first, first_info)) if serial(first_info) != serial(&info) => bail!(
                    "{} was recorded by board {} and {} by board {}: a refinement is for one board",
                    first.display(),
                    serial(first_info).unwrap_or_else(|| "unknown".into()),
                    input.display(),
                    serial(&info).unwrap_or_else(|| "unknown".into())
                ),
                Some(_) => {}
                None => board = Some((input.clone(), info)),
            }
        }
        let rows = Source::from_path(input).read(geometry.len())?;
        sessions.push(rows.into_iter().map(|r| r.field_ut).collect::<Vec<_>>());
    }
    let slices: Vec<&[Vec<Vec3>]> = sessions.iter().map(|s| s.as_slice()).collect();
    let total: usize = sessions.iter().map(Vec::len).sum();
    let options = RefineOptions { positions: !request.fixed_positions, ..RefineOptions::default() };
    let bar = progress_bar(total);
    let refinement = magtrack_physics::refine(&geometry, &slices, structure.as_ref(), &options, &mut |p| {
        match p {
            RefineProgress::Tracking { done, total } => {
                bar.set_message("tracking");
                bar.set_length(total as u64);
                bar.set_position(done as u64);
            }
            RefineProgress::Iteration { iteration, max, rms_ut } => {
                bar.set_message(format!("iteration {iteration}, rms {:.1} nT", rms_ut * 1e3));
                bar.set_length(max as u64);
                bar.set_position(iteration as u64);
            }
        }
        true
    });
    bar.finish_and_clear();
    let refinement = refinement.map_err(|e| anyhow::anyhow!("{e}"))?;
    let inputs = request.inputs.iter().map(|p| p.display().to_string()).collect();
    // The correction is on top of the board calibration the recordings were made with; recordings
    // made with different ones cannot share one.
    let board_calibration = calibrations.first().cloned().flatten();
    if calibrations
        .iter()
        .any(|c| c.as_ref().map(|v| &v["created_utc"]) != board_calibration.as_ref().map(|v| &v["created_utc"]))
    {
        bail!("the recordings were made with different board calibrations; refine each calibration's recordings apart");
    }
    let doc = RefinementDoc::new(&refinement, &geometry, inputs, board.and_then(|(_, info)| info), board_calibration);
    if let Some(why) = refinement.quality.unexplained() {
        eprint!("{}", summary(&doc));
        if !request.force {
            bail!("{why}. Nothing was written to {} (--force writes it anyway)", request.out.display());
        }
        eprintln!("magtrack: warning: {why}; written all the same (--force)");
    }
    let text = serde_json::to_string_pretty(&doc).context("cannot encode the refinement")?;
    write_atomically(&request.out, |w| Ok(w.write_all(text.as_bytes())?))?;
    eprint!("{}", summary(&doc));
    eprintln!("magtrack: refinement written to {} in {:.1} s", request.out.display(), started.elapsed().as_secs_f64());
    Ok(())
}

fn progress_bar(total: usize) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total as u64);
    let style = ProgressStyle::with_template("{msg:32} [{bar:30}] {pos}/{len}")
        .map(|s| s.progress_chars("=> "))
        .unwrap_or_else(|_| ProgressStyle::default_bar());
    bar.set_style(style);
    bar
}

/// The table printed at the end: per sensor the corrections with their standard deviations.
pub fn summary(doc: &RefinementDoc) -> String {
    let q = &doc.quality;
    let mut out = format!(
        "samples {} used, {} left out; RMS residual {:.1} nT → {:.1} nT (σ {:.1} nT); {} iterations{}\n",
        q.samples,
        q.samples_skipped,
        q.rms_before_ut * 1e3,
        q.rms_after_ut * 1e3,
        q.noise_ut * 1e3,
        q.iterations,
        if q.converged { "" } else { " (not converged)" }
    );
    out.push_str("sensor  offset x/y/z nT (± sd)              gain−1 x/y/z %        cross-axis max mrad  position x/y/z µm (± sd)            rms nT\n");
    for s in &doc.sensors {
        let gains = [0, 1, 2].map(|i| (1.0 / s.matrix[i][i] - 1.0) * 100.0);
        let cross = (0..3)
            .flat_map(|i| (0..3).filter(move |j| *j != i).map(move |j| (i, j)))
            .map(|(i, j)| s.matrix[i][j].abs() * 1e3)
            .fold(0.0, f64::max);
        let triple = |v: [f64; 3], sd: [f64; 3], scale: f64| {
            format!(
                "{:+6.1} {:+6.1} {:+6.1} (±{:.1})",
                v[0] * scale,
                v[1] * scale,
                v[2] * scale,
                sd.iter().fold(0.0f64, |a, b| a.max(*b)) * scale
            )
        };
        out.push_str(&format!(
            "{:>6}  {:<36} {:+6.3} {:+6.3} {:+6.3}   {:>8.2}             {:<36} {:>6.1}\n",
            s.index,
            triple(s.offset_ut, s.offset_sd_ut, 1e3),
            gains[0],
            gains[1],
            gains[2],
            cross,
            triple(s.position_mm, s.position_sd_mm, 1e3),
            s.rms_ut * 1e3
        ));
    }
    for (name, a) in ["m1", "m2"].iter().zip(&doc.axes) {
        out.push_str(&match a.tilt_sd_deg {
            Some(sd) if a.used => format!("{name}'s cylinder axis: {:.3}° ± {sd:.3}° from its moment (refined, in the structure)\n", a.tilt_deg),
            Some(sd) => format!("{name}'s cylinder axis: {:.3}° ± {sd:.3}° from its moment: not significant, its moment's direction is used\n", a.tilt_deg),
            None => format!("{name}'s cylinder axis: undetermined by this motion; its moment's direction is used\n"),
        });
    }
    if q.unexcited.is_empty() {
        out.push_str("every correction was excited by the motion\n");
    } else {
        out.push_str(&format!(
            "{} of {} correction directions were not excited by the motion and are left at zero:\n",
            q.unexcited.len(),
            q.free_directions
        ));
        for u in &q.unexcited {
            out.push_str(&format!("  {u}\n"));
        }
    }
    out
}

/// `--correction FILE` of `track` and `analyze`: the geometry with the refined positions and
/// every sample corrected, the same rule the live path applies.
pub(crate) fn apply_correction(
    path: &Path,
    geometry: Geometry,
    rows: Vec<SampleRow>,
) -> anyhow::Result<(Geometry, Vec<SampleRow>)> {
    let doc = RefinementDoc::load(path)?;
    if doc.field_model != geometry.field_model().name().as_str() {
        eprintln!(
            "magtrack: warning: {} was refined with the {} field model; this run uses {}",
            path.display(),
            doc.field_model,
            geometry.field_model().name().as_str()
        );
    }
    let moved = doc.geometry(&geometry).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let corrections = doc.corrections();
    let rows = rows.into_iter().map(|r| SampleRow { field_ut: doc.apply(&r.field_ut, &corrections), ..r }).collect();
    Ok((moved, rows))
}
