//! `magtrack track`: every sample of a samples CSV tracked offline (15, 9 or auto parameters),
//! written as a poses CSV with uncertainties, e/f, gaze and torsion.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args, ValueEnum};
use magtrack_physics::rotation::{EulerZxz, quaternion};
use magtrack_physics::structure::StructureEstimator;
use magtrack_physics::{
    Config, Estimate, FitMode, GazeReference, Geometry, Mat3, Status, Structure, Tracker, TrackerOptions, Vec3,
};

use crate::samples::{SampleRow, read_samples, write_atomically};

/// Which fit `track` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModeArg {
    /// 15 parameters: r, B_geo, m1, D, m2.
    #[value(name = "15")]
    Full,
    /// 9 parameters with a known structure (--structure, else the configured assembly).
    #[value(name = "9")]
    Rigid,
    /// 15 parameters until ⟨R⟩ is stable, then the whole input refitted with 9.
    Auto,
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
    /// Fit: 15, 9 or auto.
    #[arg(long, value_enum, default_value = "auto")]
    pub mode: ModeArg,
    /// Configuration TOML (sensor array, assembly); the shipped defaults if absent.
    #[arg(long)]
    pub geometry: Option<PathBuf>,
    /// Structure JSON (magtrack-structure v1) for the 9-parameter fit and for e, f.
    #[arg(long)]
    pub structure: Option<PathBuf>,
    /// Write the structure ⟨R⟩ identified from the 15-parameter pass to this JSON file.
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
    /// Relative tolerance (Frobenius) between the two windows' median ⟨R⟩ in auto mode.
    #[arg(long, default_value_t = 0.01)]
    pub stable_tolerance: f64,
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

/// The poses CSV's leading columns, fixed by contract.
pub const POSE_COLUMNS: [&str; 23] = [
    "seq", "t_s", "rx_mm", "ry_mm", "rz_mm", "bx_uT", "by_uT", "bz_uT", "m1x_mAm2", "m1y_mAm2", "m1z_mAm2", "dx_mm",
    "dy_mm", "dz_mm", "m2x_mAm2", "m2y_mAm2", "m2z_mAm2", "qw", "qx", "qy", "qz", "rms_nT", "status",
];

/// Further columns, after the fixed ones.
pub const EXTRA_COLUMNS: [&str; 20] = [
    "mode",
    "acquired",
    "iterations",
    "theta_mrad",
    "phi_mrad",
    "psi_mrad",
    "e",
    "f",
    "sd_rx_mm",
    "sd_ry_mm",
    "sd_rz_mm",
    "sd_bx_uT",
    "sd_by_uT",
    "sd_bz_uT",
    "sd_rot_x_mrad",
    "sd_rot_y_mrad",
    "sd_rot_z_mrad",
    "gaze_x",
    "gaze_y",
    "gaze_z",
];

/// Runs `magtrack track`.
pub fn run(args: &TrackArgs) -> anyhow::Result<()> {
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
    let options = TrackerOptions::for_noise(geometry.noise_ut());
    let mut result = match args.mode {
        ModeArg::Full => {
            let estimates = track(&geometry, FitMode::Full15, options, &rows);
            let structure = given.or_else(|| median_structure(&estimates));
            let ef = precision(&estimates, structure.as_ref());
            Tracked { field_model, estimates, ef, identified: structure.filter(|_| given.is_none()) }
        }
        ModeArg::Rigid => {
            let structure = given.map_or_else(|| config.assembly.structure().map(|r| Structure { r }), Ok)?;
            Tracked {
                field_model,
                estimates: track(&geometry, FitMode::Rigid9(structure), options, &rows),
                ef: Vec::new(),
                identified: None,
            }
        }
        ModeArg::Auto => auto(&geometry, options, &rows, given, args)?,
    };
    if let (Some(path), Some(s)) = (&args.save_structure, &result.identified) {
        let text = serde_json::to_string_pretty(&s.to_file(Some("median"), None))?;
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
    pub(crate) ef: Vec<Option<(f64, f64)>>,
    /// ⟨R⟩ identified here (not given).
    pub(crate) identified: Option<Structure>,
}

fn track(geometry: &Geometry, mode: FitMode, options: TrackerOptions, rows: &[SampleRow]) -> Vec<Estimate> {
    let mut tracker = Tracker::new(geometry, mode, options);
    rows.iter().map(|row| tracker.update(&row.field_ut)).collect()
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

pub(crate) fn precision(estimates: &[Estimate], structure: Option<&Structure>) -> Vec<Option<(f64, f64)>> {
    estimates
        .iter()
        .map(|e| {
            let s = structure?;
            (e.status == Status::Locked).then(|| s.precision(&e.pose.moment_matrix()).map(|p| (p.e, p.f))).flatten()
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
        let est = tracker.update(&row.field_ut);
        match structure_of(&est) {
            Some(r) => stability.push(r),
            None => stability.clear(),
        }
        first_pass.push(est);
        if let Some(s) = stability.stable() {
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
    let mut header: Vec<&str> = POSE_COLUMNS.to_vec();
    header.extend(EXTRA_COLUMNS);
    header.push("torsion_deg");
    header.push("field_model");
    out.write_record(&header)?;
    let num = |v: f64| v.to_string();
    let blank = String::new;
    for ((row, e), ef) in rows.iter().zip(&result.estimates).zip(&result.ef) {
        let locked = e.status == Status::Locked;
        let mut rec: Vec<String> = vec![row.seq.to_string(), num(row.t_s)];
        let p = &e.pose;
        let q = quaternion(&e.rotation);
        for v in [p.r_mm, p.b_geo_ut, p.m1_mam2, p.d_mm, p.m2_mam2] {
            rec.extend(v.iter().map(|x| if locked { num(*x) } else { blank() }));
        }
        rec.extend([q.w, q.i, q.j, q.k].iter().map(|x| if locked { num(*x) } else { blank() }));
        rec.push(num(e.report.rms_ut * 1e3));
        rec.push((e.status as u8).to_string());
        rec.push(e.parameters.to_string());
        rec.push((e.acquired as u8).to_string());
        rec.push(e.report.iterations.to_string());
        let euler = EulerZxz::from_rotation(&e.rotation);
        rec.extend(
            [euler.theta_rad, euler.phi_rad, euler.psi_rad].iter().map(|a| if locked { num(a * 1e3) } else { blank() }),
        );
        match ef {
            Some((e_, f_)) => rec.extend([num(*e_), num(*f_)]),
            None => rec.extend([blank(), blank()]),
        }
        let sd: [Option<f64>; 9] = match (e.std15, e.std9) {
            (_, Some(s)) => std::array::from_fn(|i| Some(if i >= 6 { s[i] * 1e3 } else { s[i] })),
            (Some(s), None) => std::array::from_fn(|i| (i < 6).then(|| s[i])),
            _ => [None; 9],
        };
        rec.extend(sd.iter().map(|v| v.map_or_else(blank, num)));
        match gaze.filter(|_| locked).and_then(|g| g.evaluate(&p.moment_matrix())) {
            Some(g) => rec.extend([num(g.gaze.x), num(g.gaze.y), num(g.gaze.z), num(g.torsion_deg)]),
            None => rec.extend([blank(), blank(), blank(), blank()]),
        }
        rec.push(result.field_model.to_owned());
        out.write_record(&rec)?;
    }
    out.flush()?;
    Ok(())
}
