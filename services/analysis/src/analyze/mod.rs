//! `magtrack analyze`: every sample tracked with 15 parameters, ⟨R⟩ identified, every sample
//! tracked again with 9, and the paper's tables and figures written to an output directory.

mod chunks;
mod figures;
pub(crate) mod input;
mod output;
mod report;
mod tables;

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use magtrack_physics::structure::Precision;
use magtrack_physics::{
    AxisReport, Config, Estimate, FitMode, GazeReference, IDENTIFY_MAX_SAMPLES, IdentifyOptions, Mat3, Status,
    Structure, TrackerOptions, Vec3,
};

use crate::samples::SampleRow;
use crate::track::{Tracked, gaze_reference, median_structure, parse_vec3, precision, structure_of, write_poses};
use chunks::{Pass, Plan};

/// Arguments of `magtrack analyze`.
#[derive(Debug, Args)]
pub struct AnalyzeArgs {
    /// Samples CSV: seq,t_s,s0_x_uT,s0_y_uT,s0_z_uT,… (the input of `magtrack track`).
    pub input: PathBuf,
    /// Output directory (tables, figures, poses, index.html); built whole or not at all.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace the output directory if it exists (it is kept until the new one is complete).
    #[arg(long)]
    pub force: bool,
    /// Configuration TOML (sensor array, assembly); the shipped defaults if absent.
    #[arg(long)]
    pub geometry: Option<PathBuf>,
    /// Gaze reference: the first --gaze-samples locked samples of each pass fixate this
    /// direction "x,y,z" (array frame); torsion is plotted (without it: the Euler angles).
    #[arg(long, value_parser = parse_vec3)]
    pub gaze_direction: Option<Vec3>,
    /// Samples averaged for the gaze reference.
    #[arg(long, default_value_t = 50, value_parser = clap::value_parser!(u32).range(1..))]
    pub gaze_samples: u32,
    /// Worker threads (default: the available cores).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub threads: Option<u32>,
    /// Chunks the input is split into, one tracker each (default: 2 per thread, each at least
    /// 20000 samples). The result depends on the chunks only at rounding level (≤ 1e-7), and
    /// never on --threads.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    pub chunks: Option<u32>,
    /// Skip the per-sample standard deviations (the sd_* columns of the poses CSVs stay empty).
    #[arg(long)]
    pub no_uncertainties: bool,
    /// A refinement document (`magtrack calibrate --refine`): every sample corrected and the
    /// sensors moved as it says before both passes.
    #[arg(long)]
    pub correction: Option<PathBuf>,
}

/// The gaze reference of each pass and the torsion of every sample.
#[derive(Debug, Clone)]
pub struct Gaze {
    /// u⁽⁰⁾ as given.
    pub direction: Vec3,
    /// Samples in each reference.
    pub samples: usize,
    /// The references of the 15- and the 9-parameter pass.
    pub references: [GazeReference; 2],
    /// Torsion of each 15-parameter sample, degrees.
    pub torsion15_deg: Vec<Option<f64>>,
    /// Torsion of each 9-parameter sample, degrees.
    pub torsion9_deg: Vec<Option<f64>>,
}

/// Everything the tables and figures are made of.
#[derive(Debug)]
pub struct Analysis {
    /// The input, described.
    pub source: String,
    /// The field model of both passes ("dipole" or "finite").
    pub field_model: &'static str,
    /// The samples.
    pub rows: Vec<SampleRow>,
    /// The 15-parameter pass.
    pub pass15: Pass,
    /// The 9-parameter pass with the median ⟨R⟩.
    pub pass9: Pass,
    /// e, f of each 15-parameter sample against the median ⟨R⟩.
    pub ef: Vec<Option<Precision>>,
    /// ⟨R⟩, element-wise median of the R⁽ⁿ⁾ (used by the 9-parameter pass).
    pub median: Structure,
    /// ⟨R⟩, mean of the R⁽ⁿ⁾.
    pub mean: Structure,
    /// The configured assembly's R.
    pub configured: Mat3,
    /// What the identification said of each magnet's cylinder axis (`None`: it failed; the
    /// model's rule is used).
    pub axes: Option<[AxisReport; 2]>,
    /// Gaze and torsion, with --gaze-direction.
    pub gaze: Option<Gaze>,
}

/// The median ⟨R⟩ with each magnet's cylinder axis identified over the locked samples of the
/// 15-parameter pass (`magtrack_physics::identify`, as the live auto mode and `POST
/// /tracker/identify` run it), where the axes were significant; printed to stderr.
fn identify_axes(
    geometry: &magtrack_physics::Geometry,
    rows: &[SampleRow],
    pass15: &[magtrack_physics::Estimate],
    median: Structure,
) -> (Structure, Option<[AxisReport; 2]>) {
    let locked: Vec<&SampleRow> =
        rows.iter().zip(pass15).filter(|(_, e)| structure_of(e).is_some()).map(|(r, _)| r).collect();
    let step = locked.len().div_ceil(IDENTIFY_MAX_SAMPLES).max(1);
    let samples: Vec<Vec<Vec3>> = locked.iter().step_by(step).map(|r| r.field_ut.clone()).collect();
    match magtrack_physics::identify(geometry, &samples, &median, &IdentifyOptions::default(), &mut |_| true) {
        Ok(id) => {
            crate::track::report_axes(&id);
            let structure = match id.structure.axes_xi {
                Some(axes) => Structure::with_axes(median.r, axes),
                None => median,
            };
            (structure, Some(id.axes))
        }
        Err(e) => {
            eprintln!("magtrack: warning: the magnets' axes were not identified ({e}); the model's rule is used");
            (median, None)
        }
    }
}

pub(crate) fn load_config(path: Option<&PathBuf>) -> anyhow::Result<Config> {
    let Some(path) = path else { return Ok(Config::defaults()) };
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    Config::from_toml(&text).with_context(|| format!("in {}", path.display()))
}

/// A progress bar over both passes on stderr, hidden when stderr is not a terminal; cleared
/// when dropped, so that an error message starts on a clean line.
struct Progress(ProgressBar);

impl Progress {
    fn new(total: u64) -> Self {
        if !std::io::stderr().is_terminal() {
            return Self(ProgressBar::hidden());
        }
        let bar = ProgressBar::new(total);
        let style = ProgressStyle::with_template("{msg:20} [{bar:30}] {percent:>3}%  eta {eta}")
            .map(|s| s.progress_chars("=> "))
            .unwrap_or_else(|_| ProgressStyle::default_bar());
        bar.set_style(style);
        Self(bar)
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.0.finish_and_clear();
    }
}

fn seconds(d: Duration) -> String {
    format!("{:.2} s", d.as_secs_f64())
}

/// Runs `magtrack analyze`.
pub fn run(args: &AnalyzeArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    // Refuse an existing output before any work; the staging re-checks at the end.
    output::check_target(&args.out, args.force)?;
    let config = load_config(args.geometry.as_ref())?;
    let geometry = config.geometry()?;
    let configured = config.assembly.structure()?;
    let source = input::Source::from_path(&args.input);
    let rows = source.read(geometry.len())?;
    let (geometry, rows) = match &args.correction {
        Some(path) => crate::refine::apply_correction(path, geometry, rows)?,
        None => (geometry, rows),
    };
    let read_time = started.elapsed();

    let threads =
        args.threads.map(|t| t as usize).unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let plan = Plan::new(rows.len(), threads, args.chunks.map(|c| c as usize));
    let mut options = TrackerOptions::for_noise(geometry.noise_ut());
    options.uncertainties = !args.no_uncertainties;

    let bar = Progress::new(2 * rows.len() as u64);
    let progress = &bar.0;
    progress.set_message("15-parameter pass");
    let t = Instant::now();
    let pass15 = chunks::track(&geometry, FitMode::Full15, options, &rows, &plan, progress);
    let time15 = t.elapsed();
    let rs: Vec<Mat3> = pass15.estimates.iter().filter_map(structure_of).collect();
    let (Some(median), Some(mean)) = (median_structure(&pass15.estimates), Structure::mean(&rs)) else {
        bail!(
            "no sample of {} locked with 15 parameters: the structure ⟨R⟩ cannot be identified \
             (is --geometry the array that recorded it?)",
            args.input.display()
        );
    };
    if median.r.try_inverse().is_none() {
        bail!("the identified structure ⟨R⟩ is singular (m1, D, m2 coplanar): no 9-parameter pass is possible");
    }
    progress.set_message("the magnets' axes");
    let (median, axes) = identify_axes(&geometry, &rows, &pass15.estimates, median);
    progress.set_message("9-parameter pass");
    let t = Instant::now();
    let pass9 = chunks::track(&geometry, FitMode::Rigid9(median), options, &rows, &plan, progress);
    let time9 = t.elapsed();
    progress.set_message("writing the outputs");
    // No more samples to count: keep the line alive while the outputs are written.
    progress.enable_steady_tick(Duration::from_millis(250));

    let ef = precision(&pass15.estimates, Some(&median));
    let gaze = match args.gaze_direction {
        Some(u0) => Some(gaze_of(&pass15.estimates, &pass9.estimates, u0, args.gaze_samples as usize)?),
        None => None,
    };
    let field_model = geometry.field_model().name().as_str();
    let mut analysis = Analysis {
        source: source.describe(),
        field_model,
        rows,
        pass15,
        pass9,
        ef,
        median,
        mean,
        configured,
        axes,
        gaze,
    };

    let t = Instant::now();
    let staging = output::Staging::create(&args.out, args.force)?;
    let (tables, figures) = std::thread::scope(|scope| {
        let tables = scope.spawn(|| tables::Tables::compute(&analysis));
        let figures = figures::render(&analysis);
        (tables.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)), figures)
    });
    let figures = figures?;
    write_poses_both(&staging, &mut analysis)?;
    let mut downloads = vec![
        report::Download { file: "tables.md".into(), what: "every table, Markdown".into() },
        report::Download { file: "tables.json".into(), what: "every table, JSON (format magtrack-analysis v1)".into() },
    ];
    for g in tables.grid() {
        let file = format!("{}.csv", g.id);
        staging.write(&file, |w| g.write_csv(w))?;
        downloads.push(report::Download { file, what: format!("{}, CSV", g.title) });
    }
    staging.write("tables.md", |w| Ok(w.write_all(tables.to_markdown().as_bytes())?))?;
    staging.write("tables.json", |w| Ok(serde_json::to_writer_pretty(&mut *w, &tables)?))?;
    let structure_json = serde_json::to_string_pretty(&analysis.median.to_file(Some("median"), Some(rs.len() as u64)))?;
    staging.write("structure.json", |w| Ok(w.write_all(structure_json.as_bytes())?))?;
    downloads.extend([
        report::Download {
            file: "structure.json".into(),
            what: "the median ⟨R⟩ (magtrack-structure v1; `magtrack track --structure` reads it)".into(),
        },
        report::Download { file: "poses_15.csv".into(), what: "every sample of the 15-parameter pass".into() },
        report::Download { file: "poses_9.csv".into(), what: "every sample of the 9-parameter pass".into() },
    ]);
    for f in &figures {
        staging.write(&format!("figures/{}", f.file), |w| Ok(w.write_all(f.svg.as_bytes())?))?;
    }
    let write_time = t.elapsed();
    let info = run_info(args, &analysis, &plan, &config, [read_time, time15, time9, write_time], started.elapsed());
    staging.write("index.html", |w| {
        Ok(w.write_all(report::index_html(&info, &tables, &figures, &downloads).as_bytes())?)
    })?;
    let out = staging.commit()?;
    drop(bar);

    let locked = |p: &Pass| p.estimates.iter().filter(|e| e.status == Status::Locked).count();
    eprintln!(
        "magtrack: analysed {} samples ({} locked with 15, {} with 9 parameters; {} chunks on {} threads) in {} \
         (read {}, 15-parameter pass {}, 9-parameter pass {}, outputs {}) into {}",
        analysis.rows.len(),
        locked(&analysis.pass15),
        locked(&analysis.pass9),
        plan.ranges.len(),
        plan.threads,
        seconds(started.elapsed()),
        seconds(read_time),
        seconds(time15),
        seconds(time9),
        seconds(write_time),
        out.display()
    );
    Ok(())
}

/// Both passes' gaze references (each from its own first locked samples) and torsions.
fn gaze_of(e15: &[Estimate], e9: &[Estimate], u0: Vec3, samples: usize) -> anyhow::Result<Gaze> {
    let r15 = gaze_reference(e15, u0, samples).context("15-parameter pass")?;
    let r9 = gaze_reference(e9, u0, samples).context("9-parameter pass")?;
    let torsion = |r: &GazeReference, e: &[Estimate]| -> Vec<Option<f64>> {
        e.iter()
            .map(|e| {
                (e.status == Status::Locked)
                    .then(|| r.evaluate(&e.pose.moment_matrix()).map(|g| g.torsion_deg))
                    .flatten()
            })
            .collect()
    };
    Ok(Gaze {
        direction: u0,
        samples,
        torsion15_deg: torsion(&r15, e15),
        torsion9_deg: torsion(&r9, e9),
        references: [r15, r9],
    })
}

/// Writes both passes with the poses CSV writer of `track`, one thread each (e, f filled for
/// the 15-parameter pass only: they measure its departure from ⟨R⟩).
fn write_poses_both(staging: &output::Staging, a: &mut Analysis) -> anyhow::Result<()> {
    let gaze = a.gaze.as_ref().map(|g| g.references);
    // The writer takes a `Tracked` by reference: lend it the estimates and take them back.
    let t15 = Tracked {
        field_model: a.field_model,
        estimates: std::mem::take(&mut a.pass15.estimates),
        ef: std::mem::take(&mut a.ef),
        identified: None,
    };
    let t9 = Tracked {
        field_model: a.field_model,
        estimates: std::mem::take(&mut a.pass9.estimates),
        ef: vec![None; a.rows.len()],
        identified: None,
    };
    let rows = &a.rows;
    let (r15, r9) = std::thread::scope(|scope| {
        let nine =
            scope.spawn(|| staging.write("poses_9.csv", |w| write_poses(w, rows, &t9, gaze.as_ref().map(|g| &g[1]))));
        let r15 = staging.write("poses_15.csv", |w| write_poses(w, rows, &t15, gaze.as_ref().map(|g| &g[0])));
        (r15, nine.join().unwrap_or_else(|panic| std::panic::resume_unwind(panic)))
    });
    (a.pass15.estimates, a.ef, a.pass9.estimates) = (t15.estimates, t15.ef, t9.estimates);
    r15.and(r9)
}

/// The field model, and each magnet's cylinder and polarisation where the model is finite.
fn field_model_fact(name: &str, config: &Config) -> String {
    let notes = config.assembly.magnet_notes();
    if name == "finite" && !notes.is_empty() {
        format!("finite magnets (dipole + l = 3 + l = 5 terms): {}", notes.join("; "))
    } else {
        "point dipoles".into()
    }
}

fn run_info(
    args: &AnalyzeArgs,
    a: &Analysis,
    plan: &Plan,
    config: &Config,
    [read, pass15, pass9, write]: [Duration; 4],
    total: Duration,
) -> report::RunInfo {
    let n = a.rows.len();
    let duration = a.rows.last().map_or(0.0, |r| r.t_s) - a.rows.first().map_or(0.0, |r| r.t_s);
    let rate = if duration > 0.0 { format!("{:.1} Sa/s", (n - 1) as f64 / duration) } else { "—".into() };
    let mut facts = vec![
        ("input".into(), a.source.clone()),
        ("samples".into(), format!("{n} over {duration:.3} s ({rate})")),
        (
            "configuration".into(),
            args.geometry.as_ref().map_or("the shipped defaults".into(), |p| p.display().to_string()),
        ),
        ("sensor noise σ".into(), format!("{} nT per axis", config.array.noise_ut * 1e3)),
        ("field model".into(), field_model_fact(a.field_model, config)),
        (
            "passes".into(),
            "15 parameters on every sample → ⟨R⟩ = element-wise median of the R⁽ⁿ⁾ of the locked samples → \
             9 parameters on every sample with that ⟨R⟩"
                .into(),
        ),
        (
            "parallelism".into(),
            format!(
                "{} chunk{} on {} thread{}",
                plan.ranges.len(),
                if plan.ranges.len() == 1 { "" } else { "s" },
                plan.threads,
                if plan.threads == 1 { "" } else { "s" }
            ),
        ),
        (
            "gaze reference".into(),
            match &a.gaze {
                Some(g) => format!(
                    "direction ({}, {}, {}), first {} locked samples of each pass",
                    g.direction.x, g.direction.y, g.direction.z, g.samples
                ),
                None => "none (Euler angles are shown instead of torsion)".into(),
            },
        ),
        (
            "time".into(),
            format!(
                "read {}, 15-parameter pass {}, 9-parameter pass {}, tables and figures {}; {} in all",
                seconds(read),
                seconds(pass15),
                seconds(pass9),
                seconds(write),
                seconds(total)
            ),
        ),
    ];
    facts.push(("magtrack".into(), env!("CARGO_PKG_VERSION").into()));
    report::RunInfo { facts }
}
