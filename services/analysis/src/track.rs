//! `magtrack track`: every sample of a samples CSV tracked offline (15, 9 or auto parameters),
//! written as a poses CSV with uncertainties, e/f, gaze and torsion.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use magtrack_physics::structure::{Precision, StructureEstimator};
use magtrack_physics::{
    Config, Estimate, FitMode, GazeReference, Geometry, Mat3, Status, Structure, Tracker, TrackerOptions, Vec3,
};

use magtrack_tracker::pose::pose_of;
use magtrack_wire::Pose;
use magtrack_wire::control::TrackMode;
use magtrack_wire::csv::{pose_record, poses_header};

use crate::samples::{SampleRow, check_writable, read_samples, write_atomically};

/// The values of `--mode`: the contract's mode names, with what each does here.
fn mode_parser() -> impl clap::builder::TypedValueParser<Value = TrackMode> {
    use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
    let help = |m: TrackMode| match m {
        TrackMode::Full => "15 parameters: r, B_geo, m1, D, m2",
        TrackMode::Rigid => "9 parameters with a known structure (--structure, else the configured assembly)",
        TrackMode::Auto => "15 parameters until ⟨R⟩ is stable, then the whole input refitted with 9",
    };
    PossibleValuesParser::new(TrackMode::ALL.map(|m| PossibleValue::new(m.name()).help(help(m))))
        .map(|name| name.parse().unwrap_or(TrackMode::Auto))
}

/// Arguments of `magtrack track`.
#[derive(Debug, Args)]
pub struct TrackArgs {
    /// Samples CSV: seq,t_s,s0_x_uT,s0_y_uT,s0_z_uT,… (calibrated field per sensor, µT).
    #[arg(long)]
    pub input: PathBuf,
    /// Poses CSV to write (written whole or not at all).
    #[arg(long)]
    pub output: PathBuf,
    /// Fit: 15, 9 or auto (15 until ⟨R⟩ settles, then 9).
    #[arg(long, default_value = "auto", value_parser = mode_parser())]
    pub mode: TrackMode,
    /// Configuration TOML (sensor array, assembly); the shipped defaults if absent.
    #[arg(long)]
    pub geometry: Option<PathBuf>,
    /// Structure JSON (magtrack-structure v1, or v2 with the magnets' axes) for the 9-parameter
    /// fit and for e, f.
    #[arg(long)]
    pub structure: Option<PathBuf>,
    /// Write the structure identified from the 15-parameter pass to this JSON file (auto mode:
    /// ⟨R⟩ and the magnets' axes refined over the stability windows, a v2 document where the
    /// motion determined an axis).
    #[arg(long)]
    pub save_structure: Option<PathBuf>,
    /// Gaze reference: the first --gaze-samples locked samples fixate this direction "x,y,z"
    /// (array frame); gaze and torsion columns are filled from then on.
    #[arg(long, value_parser = parse_vec3)]
    pub gaze_direction: Option<Vec3>,
    /// Samples averaged for the gaze reference.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..))]
    pub gaze_samples: u32,
    /// Samples per window of the auto mode's stability test (two windows must agree).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(2..))]
    pub stable_window: u32,
    /// Relative tolerance (Frobenius; 0.01 = 1 %) between the two windows' median ⟨R⟩ in auto mode.
    #[arg(long, default_value_t = 0.01)]
    pub stable_tolerance: f64,
    /// A refinement document (`magtrack calibrate --refine`): every sample corrected and the
    /// sensors moved as it says.
    #[arg(long)]
    pub correction: Option<PathBuf>,
}

pub(crate) fn parse_vec3(text: &str) -> Result<Vec3, String> {
    let parts: Vec<f64> = text
        .split(',')
        .map(|p| p.trim().parse::<f64>().map_err(|_| format!("{p:?} is not a number; expected x,y,z")))
        .collect::<Result<_, _>>()?;
    match parts.as_slice() {
        [x, y, z] if parts.iter().all(|v| v.is_finite()) && (x * x + y * y + z * z) > 0.0 => Ok(Vec3::new(*x, *y, *z)),
        _ => Err(format!("{text:?}: expected three finite numbers x,y,z, not all zero")),
    }
}

/// Runs `magtrack track`.
pub fn run(args: &TrackArgs) -> anyhow::Result<()> {
    check_writable(&args.output)?;
    if let Some(path) = &args.save_structure {
        check_writable(path)?;
    }
    let config = match &args.geometry {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            Config::from_toml(&text).with_context(|| format!("in {}", path.display()))?
        }
        None => Config::defaults(),
    };
    let geometry = config.geometry()?;
    let field_model = geometry.field_model().name().as_str();
    eprintln!("magtrack: field model {field_model}");
    for note in config.assembly.magnet_notes() {
        eprintln!("magtrack: {note}");
    }
    let given = match &args.structure {
        Some(path) => {
            let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
            Some(Structure::from_json(&text).with_context(|| format!("in {}", path.display()))?)
        }
        None => None,
    };
    if !(args.stable_tolerance.is_finite() && args.stable_tolerance > 0.0) {
        bail!("--stable-tolerance {} given; must be a positive number", args.stable_tolerance);
    }
    let rows = read_samples(&args.input, geometry.len())?;
    if rows.is_empty() {
        bail!("{}: no samples after the header", args.input.display());
    }
    let (geometry, rows) = match &args.correction {
        Some(path) => crate::refine::apply_correction(path, geometry, rows)?,
        None => (geometry, rows),
    };
    let options = TrackerOptions::for_noise(geometry.noise_ut());
    let mut result = match args.mode {
        TrackMode::Full => {
            let estimates = track(&geometry, FitMode::Full15, options, &rows);
            let structure = given.or_else(|| median_structure(&estimates));
            let ef = precision(&estimates, structure.as_ref());
            Tracked { field_model, estimates, ef, identified: structure.filter(|_| given.is_none()) }
        }
        TrackMode::Rigid => {
            let structure = given.map_or_else(|| config.assembly.structure().map(Structure::new), Ok)?;
            Tracked {
                field_model,
                estimates: track(&geometry, FitMode::Rigid9(structure), options, &rows),
                ef: Vec::new(),
                identified: None,
            }
        }
        TrackMode::Auto => auto(&geometry, options, &rows, given, args)?,
    };
    if let (Some(path), Some(s)) = (&args.save_structure, &result.identified) {
        let method = if s.axes_xi.is_some() { "identified" } else { "median" };
        let text = serde_json::to_string_pretty(&s.to_file(Some(method), None))?;
        write_atomically(path, |w| Ok(w.write_all(text.as_bytes())?))?;
    }
    let gaze = match args.gaze_direction {
        Some(u0) => Some(gaze_reference(&result.estimates, u0, args.gaze_samples as usize)?),
        None => None,
    };
    result.ef.resize(result.estimates.len(), None);
    write_atomically(&args.output, |w| write_poses(w, &rows, &result, gaze.as_ref()))?;
    let locked = result.estimates.iter().filter(|e| e.status == Status::Locked).count();
    eprintln!("magtrack: tracked {} samples, {locked} locked, to {}", rows.len(), args.output.display());
    Ok(())
}

pub(crate) struct Tracked {
    /// The field model of the fits ("dipole" or "finite"), written in every row.
    pub(crate) field_model: &'static str,
    pub(crate) estimates: Vec<Estimate>,
    /// e, f of each sample's 15-parameter fit against ⟨R⟩, where there is one.
    pub(crate) ef: Vec<Option<Precision>>,
    /// ⟨R⟩ identified here (not given).
    pub(crate) identified: Option<Structure>,
}

fn track(geometry: &Geometry, mode: FitMode, options: TrackerOptions, rows: &[SampleRow]) -> Vec<Estimate> {
    let mut tracker = Tracker::new(geometry, mode, options);
    rows.iter().map(|row| tracker.update_at(&row.field_ut, row.time())).collect()
}

pub(crate) fn structure_of(e: &Estimate) -> Option<Mat3> {
    (e.status == Status::Locked)
        .then(|| magtrack_physics::structure::qr(&e.pose.moment_matrix()).map(|d| d.r))
        .flatten()
}

pub(crate) fn median_structure(estimates: &[Estimate]) -> Option<Structure> {
    let rs: Vec<Mat3> = estimates.iter().filter_map(structure_of).collect();
    Structure::median(&rs)
}

pub(crate) fn precision(estimates: &[Estimate], structure: Option<&Structure>) -> Vec<Option<Precision>> {
    estimates
        .iter()
        .map(|e| {
            let s = structure?;
            (e.status == Status::Locked).then(|| s.precision(&e.pose.moment_matrix())).flatten()
        })
        .collect()
}

fn auto(
    geometry: &Geometry,
    options: TrackerOptions,
    rows: &[SampleRow],
    given: Option<Structure>,
    args: &TrackArgs,
) -> anyhow::Result<Tracked> {
    let field_model = geometry.field_model().name().as_str();
    if let Some(s) = given {
        return Ok(Tracked {
            field_model,
            estimates: track(geometry, FitMode::Rigid9(s), options, rows),
            ef: Vec::new(),
            identified: None,
        });
    }
    let mut tracker = Tracker::new(geometry, FitMode::Full15, options);
    let mut stability = StructureEstimator::new(args.stable_window as usize, args.stable_tolerance);
    let mut first_pass = Vec::new();
    let mut stable = None;
    for row in rows {
        let est = tracker.update_at(&row.field_ut, row.time());
        match structure_of(&est) {
            Some(r) => stability.push_with_sample(r, &row.field_ut),
            None => stability.clear(),
        }
        first_pass.push(est);
        // Stable: ⟨R⟩ and the magnets' axes refined over both windows' samples.
        if let Some((s, id)) = stability.stable_identified(geometry) {
            if let Some(id) = id {
                report_axes(&id);
            }
            stable = Some(s);
            break;
        }
    }
    let Some(structure) = stable else {
        eprintln!(
            "magtrack: warning: the structure did not settle within --stable-tolerance {} over two windows of {} samples; \
             the output is the 15-parameter track",
            args.stable_tolerance, args.stable_window
        );
        let structure = median_structure(&first_pass);
        let ef = precision(&first_pass, structure.as_ref());
        return Ok(Tracked { field_model, estimates: first_pass, ef, identified: structure });
    };
    eprintln!("magtrack: structure stable after {} samples; refitting all with 9 parameters", first_pass.len());
    let ef = precision(&first_pass, Some(&structure));
    Ok(Tracked {
        field_model,
        estimates: track(geometry, FitMode::Rigid9(structure), options, rows),
        ef,
        identified: Some(structure),
    })
}

/// One line per magnet: its identified axis's tilt from its moment ± sd, or undetermined.
pub(crate) fn report_axes(id: &magtrack_physics::Identification) {
    for (name, axis) in ["m1", "m2"].iter().zip(&id.axes) {
        match axis.tilt_sd_deg {
            Some(sd) if axis.significant => {
                eprintln!("magtrack: {name}'s cylinder axis is {:.3}° ± {sd:.3}° from its moment", axis.tilt_deg)
            }
            Some(sd) if axis.determined => eprintln!(
                "magtrack: {name}'s cylinder axis is {:.3}° ± {sd:.3}° from its moment: not significant, its moment's \
                 direction is used",
                axis.tilt_deg
            ),
            _ => eprintln!(
                "magtrack: {name}'s cylinder axis is undetermined by this motion; its moment's direction is used"
            ),
        }
    }
}

pub(crate) fn gaze_reference(estimates: &[Estimate], u0: Vec3, samples: usize) -> anyhow::Result<GazeReference> {
    let ms: Vec<Mat3> =
        estimates.iter().filter(|e| e.status == Status::Locked).take(samples).map(|e| e.pose.moment_matrix()).collect();
    if ms.len() < samples {
        bail!("--gaze-samples {samples}: only {} locked samples in the input", ms.len());
    }
    GazeReference::from_fixation(&ms, u0).context("the fixation's mean (m1, D, m2) is singular")
}

pub(crate) fn write_poses(
    w: &mut dyn std::io::Write,
    rows: &[SampleRow],
    result: &Tracked,
    gaze: Option<&GazeReference>,
) -> anyhow::Result<()> {
    let mut out = csv::Writer::from_writer(w);
    out.write_record(poses_header())?;
    for ((row, e), ef) in rows.iter().zip(&result.estimates).zip(&result.ef) {
        let pose = Pose { seq: row.seq, ..pose_of(e, ef.as_ref(), gaze) };
        out.write_record(pose_record(&pose, row.t_s, result.field_model).fields())?;
    }
    out.flush()?;
    Ok(())
}
