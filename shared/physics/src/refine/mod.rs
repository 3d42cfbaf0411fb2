//! Self-calibration: every sensor's residual response (offset, 3×3 linear map, position) refined
//! jointly with every sample's pose from tracking data, as a bundle adjustment refines cameras.
//!
//! Model of sensor k in sample n: `reading = A_k · B(s_k + δs_k; pose_n, ⟨R⟩) + o_k + noise`,
//! with B the configured field model (dipole or finite) and pose_n = (r, B_geo, U) the 9-parameter
//! pose. The correction is `corrected = A_k⁻¹ · (reading − o_k)` at position `s_k + δs_k`.
//! Unknowns: 15 per sensor (o 3, A − I 9, δs 3), the structure ⟨R⟩ (6), and 9 per sample.
//! Levenberg–Marquardt on the normal equations with the per-sample blocks eliminated by the Schur
//! complement: the cost of an iteration and the memory grow linearly with the samples.
//! The gauge and the excitation test are in [`gauge`]; [`ExcitationMeter`] applies that test
//! to a session while it is recorded.

mod excitation;
mod gauge;
mod linearise;

pub use excitation::{Excitation, ExcitationMeter, KindExcitation};
pub use gauge::CorrectionKind;

use nalgebra::{DMatrix, DVector, Dyn, OMatrix, SMatrix, SVector, U9};
use serde::{Deserialize, Serialize};

use crate::calibration::SensorCorrection;
use crate::error::Error;
use crate::model::{Geometry, RigidPose};
use crate::structure::Structure;
use crate::track::{FitMode, Status, Tracker, TrackerOptions};
use crate::{Mat3, Vec3};

use gauge::{Gauge, Unknowns};
use linearise::{Globals, Model, PER_SENSOR, STRUCTURE, step_pose};

mod identify;
pub use identify::{AxisReport, IDENTIFY_MAX_SAMPLES, Identification, IdentifyOptions, TILT_SIGNIFICANCE_SD, identify};

/// Settings of a refinement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RefineOptions {
    /// Refine the sensors' positions too (else they stay as configured).
    pub positions: bool,
    /// Refine each magnet's cylinder axis too (2 angles each, from the structure's axes or the
    /// field model's; default on); the refined structure holds an axis where it was determined
    /// and significant, as an identification's does (`identify`).
    pub axes: bool,
    /// Fewest tracked samples accepted.
    pub min_samples: usize,
    /// Most LM iterations.
    pub max_iterations: usize,
    /// Stop when an iteration lowers the sum of squares by less than this fraction.
    pub tolerance: f64,
    /// A correction direction counts as excited when the data determine it to this fraction of
    /// its prior size (0.05 µT, 0.2 %, 0.05 mm, 0.1 % of the structure) or better.
    pub excitation_limit: f64,
    /// Refuse the session when more than this fraction of the free directions is not excited.
    pub max_unexcited_fraction: f64,
}

impl RefineOptions {
    /// The defaults, as a constant.
    pub const DEFAULT: RefineOptions = RefineOptions {
        positions: true,
        axes: true,
        min_samples: 1000,
        max_iterations: 30,
        tolerance: 1e-7,
        excitation_limit: 0.5,
        max_unexcited_fraction: 0.25,
    };
}

impl Default for RefineOptions {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Where a refinement is, for a progress bar.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Progress {
    /// Tracking the samples for the starting poses: `done` of `total`.
    Tracking {
        /// Samples tracked.
        done: usize,
        /// Samples in all.
        total: usize,
    },
    /// LM iteration `iteration` (from 1) of at most `max`, at RMS residual `rms_ut`.
    Iteration {
        /// The iteration.
        iteration: usize,
        /// The cap.
        max: usize,
        /// RMS residual before this iteration, µT.
        rms_ut: f64,
    },
}

/// One sensor's refined correction and its standard deviations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorRefinement {
    /// `corrected = matrix · (reading − offset_ut)`.
    pub correction: SensorCorrection,
    /// Add to the configured position, mm.
    pub position_mm: Vec3,
    /// Standard deviation of the offset, µT.
    pub offset_sd_ut: Vec3,
    /// Standard deviations of the response A's entries (≈ the correction matrix's).
    pub response_sd: Mat3,
    /// Standard deviation of the position correction, mm.
    pub position_sd_mm: Vec3,
    /// RMS residual of this sensor after the refinement, µT.
    pub rms_ut: f64,
    /// The response A = matrix⁻¹ (reading = A·B + offset).
    pub response: Mat3,
}

/// The result of [`refine`].
#[derive(Clone, Debug, PartialEq)]
pub struct Refinement {
    /// Per sensor.
    pub sensors: Vec<SensorRefinement>,
    /// The structure ⟨R⟩ fitted with the corrections, with each magnet's axis where it was
    /// refined, determined and significant (the field model's rule elsewhere).
    pub structure: Structure,
    /// What was found of each magnet's axis (with [`RefineOptions::axes`]).
    pub axes: Option<[AxisReport; 2]>,
    /// How it went.
    pub quality: RefineQuality,
}

/// How a refinement went: the figures its document carries.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct RefineQuality {
    /// Samples used (tracked in lock).
    pub samples: usize,
    /// Samples left out (no lock; the caller's own exclusions are not counted here).
    pub samples_skipped: usize,
    /// RMS residual of the tracked poses before, µT.
    pub rms_before_ut: f64,
    /// RMS residual after, µT.
    pub rms_after_ut: f64,
    /// The noise σ the excitation test assumed (the geometry's), µT.
    pub noise_ut: f64,
    /// The noise σ the residual implies, µT (the standard deviations use it).
    pub fitted_noise_ut: f64,
    /// LM iterations run.
    pub iterations: usize,
    /// Ended on the tolerance (not on the iteration cap).
    pub converged: bool,
    /// Free directions after the gauge.
    pub free_directions: usize,
    /// Directions the motion did not excite (left at zero), named by what they move most.
    pub unexcited: Vec<String>,
    /// Largest standard deviation of an excited direction, in units of its prior size.
    pub worst_sd_prior_units: f64,
    /// The gauge, one line per constraint family.
    pub gauge: Vec<String>,
    /// Whether positions were refined.
    pub positions_refined: bool,
}

/// The most residual, in σ per degree of freedom (`fitted_noise_ut / noise_ut`, 1 when the model
/// explains the data to the noise), a refinement may leave and still be taken: above it the data
/// hold a field the model lacks, and corrections fitted to it would move that error into the
/// board's calibration (a chair near the array: 5 σ left, reported as a success, 0.5° after).
pub const EXPLAINED_RESIDUAL_SIGMA: f64 = 1.5;

impl RefineQuality {
    /// The residual left, σ per degree of freedom.
    pub fn residual_sigma(&self) -> f64 {
        self.fitted_noise_ut / self.noise_ut
    }

    /// Why this refinement does not explain its data (its residual above
    /// [`EXPLAINED_RESIDUAL_SIGMA`]), or `None` when it does.
    pub fn unexplained(&self) -> Option<String> {
        let sigma = self.residual_sigma();
        (sigma.is_nan() || sigma > EXPLAINED_RESIDUAL_SIGMA).then(|| {
            format!(
                "the refinement does not explain the data: {sigma:.1} σ of residual is left ({:.0} nT RMS, σ = {:.0} nT; \
                 at most {EXPLAINED_RESIDUAL_SIGMA} σ is taken). The field holds something the model lacks: iron or a \
                 magnetised object near the array, an ambient gradient the head moved through, magnets off their \
                 nominal axes, or a configuration (array, magnets) that is not this board's; record the session again \
                 away from iron and moving objects",
                self.rms_after_ut * 1e3,
                self.noise_ut * 1e3
            )
        })
    }
}

impl Refinement {
    /// The per-sensor corrections, in sensor order.
    pub fn corrections(&self) -> Vec<SensorCorrection> {
        self.sensors.iter().map(|s| s.correction).collect()
    }

    /// The position corrections, in sensor order, mm.
    pub fn position_corrections_mm(&self) -> Vec<Vec3> {
        self.sensors.iter().map(|s| s.position_mm).collect()
    }
}

/// Samples per batch of the Schur update (one matrix product per batch).
const BATCH: usize = 32;

/// Refines the corrections from `sessions` (each a sequence of samples, one field vector per
/// sensor, µT, already board-calibrated), starting from `structure` or, if `None`, the median
/// structure of a 15-parameter pass. `progress` returns `false` to cancel.
pub fn refine(
    geometry: &Geometry,
    sessions: &[&[Vec<Vec3>]],
    structure: Option<&Mat3>,
    options: &RefineOptions,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<Refinement, Error> {
    let total: usize = sessions.iter().map(|s| s.len()).sum();
    for (si, session) in sessions.iter().enumerate() {
        for (n, sample) in session.iter().enumerate() {
            geometry.check_sample(sample).map_err(|e| Error::Invalid {
                what: "samples",
                detail: format!("session {}, sample {n}: {e}", si + 1),
            })?;
        }
    }
    if total < options.min_samples {
        return Err(Error::NotEnoughData(format!(
            "{total} samples given; at least {} are needed (60 s at 200 Sa/s is 12,000)",
            options.min_samples
        )));
    }
    let start = structure.map(|r| Structure::new(*r));
    let (structure, readings, poses) = starting_poses(geometry, sessions, start.as_ref(), total, progress)?;
    if readings.len() < options.min_samples {
        return Err(Error::NotEnoughData(format!(
            "only {} of {total} samples could be tracked in lock; at least {} are needed",
            readings.len(),
            options.min_samples
        )));
    }
    solve(geometry, structure, readings, poses, total, options, progress)
}

/// Tracks every session (15 parameters for the structure if not given, then 9) and keeps the
/// locked samples with their poses.
#[allow(clippy::type_complexity)]
fn starting_poses(
    geometry: &Geometry,
    sessions: &[&[Vec<Vec3>]],
    structure: Option<&Structure>,
    total: usize,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<(Structure, Vec<Vec<Vec3>>, Vec<RigidPose>), Error> {
    let mut options = TrackerOptions::for_noise(geometry.noise_ut());
    options.uncertainties = false;
    // The refinement's model has a uniform ambient field: a gradient constant in the array's
    // frame is the same as per-sensor offsets G·s_k, which are its unknowns (taken out of the
    // starting poses, the offsets came out wrong: 22 of 24 within 3 sd fell below).
    options.ambient = crate::ambient::AmbientModel::Uniform;
    let passes = if structure.is_some() { 1 } else { 2 };
    let mut done = 0;
    let mut tick = |done: &mut usize| -> Result<(), Error> {
        *done += 1;
        if (*done).is_multiple_of(1000) && !progress(Progress::Tracking { done: *done, total: passes * total }) {
            return Err(Error::Cancelled);
        }
        Ok(())
    };
    let structure = match structure {
        Some(s) => *s,
        None => {
            let mut rs = Vec::new();
            for session in sessions {
                let mut tracker = Tracker::new(geometry, FitMode::Full15, options);
                for sample in session.iter() {
                    let e = tracker.update(sample);
                    // Labelled by strength: a track's labels may have flipped to the twin, and
                    // a median over both labellings is neither structure.
                    if e.status == Status::Locked
                        && let Some(d) = crate::structure::qr(&e.pose.labelled_by_strength().0.moment_matrix())
                    {
                        rs.push(d.r);
                    }
                    tick(&mut done)?;
                }
            }
            Structure::median(&rs).ok_or_else(|| Error::NotEnoughData("no sample could be tracked in lock".into()))?
        }
    };
    let mut readings = Vec::with_capacity(total);
    let mut poses = Vec::with_capacity(total);
    for session in sessions {
        let mut tracker = Tracker::new(geometry, FitMode::Rigid9(structure), options);
        for sample in session.iter() {
            let e = tracker.update(sample);
            if e.status == Status::Locked && e.report.rms_ut.is_finite() {
                readings.push(sample.clone());
                poses.push(RigidPose { r_mm: e.pose.r_mm, b_geo_ut: e.pose.b_geo_ut, rotation: e.rotation });
            }
            tick(&mut done)?;
        }
    }
    Ok((structure, readings, poses))
}

/// The reduced (Schur-complemented) normal equations of the global unknowns at (g, poses), with
/// Marquardt damping `lambda`, and the sum of squares.
struct Reduced {
    normal: DMatrix<f64>,
    gradient: DVector<f64>,
    cost: f64,
}

fn local_system(
    model: &Model<'_>,
    g: &Globals,
    pose: &RigidPose,
    reading: &[Vec3],
    lambda: f64,
    b: &mut OMatrix<f64, U9, Dyn>,
    mut global: Option<(&mut DMatrix<f64>, &mut DVector<f64>)>,
) -> Option<(nalgebra::Cholesky<f64, U9>, SVector<f64, 9>, f64)> {
    let blocks = model.linearise(g, pose, reading);
    let k_count = blocks.residual.len();
    let s0 = g.structure_offset();
    let sensors = g.sensors_free;
    let mut a = SMatrix::<f64, 9, 9>::zeros();
    let mut c = SVector::<f64, 9>::zeros();
    let mut cost = 0.0;
    b.fill(0.0);
    for k in 0..k_count {
        let (jp, js, jst, r) = (&blocks.by_pose[k], &blocks.by_sensor[k], &blocks.by_structure[k], &blocks.residual[k]);
        a += jp.transpose() * jp;
        c += jp.transpose() * r;
        cost += r.norm_squared();
        let mut bs = b.fixed_view_mut::<9, STRUCTURE>(0, s0);
        bs += jp.transpose() * jst;
        if let Some((u, v)) = global.as_mut() {
            let mut uss = u.fixed_view_mut::<STRUCTURE, STRUCTURE>(s0, s0);
            uss += jst.transpose() * jst;
            let mut vs = v.fixed_rows_mut::<STRUCTURE>(s0);
            vs += jst.transpose() * r;
        }
        if !sensors {
            continue;
        }
        b.fixed_view_mut::<9, PER_SENSOR>(0, PER_SENSOR * k).copy_from(&(jp.transpose() * js));
        if let Some((u, v)) = global.as_mut() {
            let o = PER_SENSOR * k;
            let mut uk = u.fixed_view_mut::<PER_SENSOR, PER_SENSOR>(o, o);
            uk += js.transpose() * js;
            let cross = js.transpose() * jst;
            let mut uks = u.fixed_view_mut::<PER_SENSOR, STRUCTURE>(o, s0);
            uks += cross;
            let mut usk = u.fixed_view_mut::<STRUCTURE, PER_SENSOR>(s0, o);
            usk += cross.transpose();
            let mut vk = v.fixed_rows_mut::<PER_SENSOR>(o);
            vk += js.transpose() * r;
        }
    }
    for i in 0..9 {
        a[(i, i)] *= 1.0 + lambda;
    }
    Some((a.cholesky()?, c, cost))
}

fn reduced(model: &Model<'_>, g: &Globals, poses: &[RigidPose], readings: &[Vec<Vec3>], lambda: f64) -> Reduced {
    let n = g.len();
    let mut u = DMatrix::zeros(n, n);
    let mut v = DVector::zeros(n);
    let mut schur = DMatrix::zeros(n, n);
    let mut schur_rhs = DVector::zeros(n);
    let mut wt = DMatrix::zeros(n, 9 * BATCH);
    let mut wr = DVector::zeros(9 * BATCH);
    let mut filled = 0;
    let mut b = OMatrix::<f64, U9, Dyn>::zeros(n);
    let mut cost = 0.0;
    let flush =
        |wt: &DMatrix<f64>, wr: &DVector<f64>, filled: usize, schur: &mut DMatrix<f64>, rhs: &mut DVector<f64>| {
            let w = wt.columns(0, 9 * filled);
            schur.gemm(-1.0, &w, &w.transpose(), 1.0);
            rhs.gemv(-1.0, &w, &wr.rows(0, 9 * filled), 1.0);
        };
    for (pose, reading) in poses.iter().zip(readings) {
        let Some((chol, c, sample_cost)) =
            local_system(model, g, pose, reading, lambda, &mut b, Some((&mut u, &mut v)))
        else {
            continue;
        };
        cost += sample_cost;
        // W = L⁻¹B, w = L⁻¹c: Bᵀ A⁻¹ B = WᵀW and Bᵀ A⁻¹ c = Wᵀw.
        let l = chol.l();
        let Some(w) = l.solve_lower_triangular(&b) else { continue };
        let Some(wc) = l.solve_lower_triangular(&c) else { continue };
        wt.columns_mut(9 * filled, 9).copy_from(&w.transpose());
        wr.rows_mut(9 * filled, 9).copy_from(&wc);
        filled += 1;
        if filled == BATCH {
            flush(&wt, &wr, filled, &mut schur, &mut schur_rhs);
            filled = 0;
        }
    }
    if filled > 0 {
        flush(&wt, &wr, filled, &mut schur, &mut schur_rhs);
    }
    let mut normal = u.clone() + schur;
    for i in 0..n {
        normal[(i, i)] += lambda * u[(i, i)];
    }
    Reduced { normal, gradient: v + schur_rhs, cost }
}

/// The poses after the global step `delta`, each moved by its back-substituted local step, and
/// the sum of squares there.
fn stepped(
    model: &Model<'_>,
    g: &Globals,
    next: &Globals,
    poses: &[RigidPose],
    readings: &[Vec<Vec3>],
    lambda: f64,
    delta: &DVector<f64>,
) -> (Vec<RigidPose>, f64) {
    let mut b = OMatrix::<f64, U9, Dyn>::zeros(g.len());
    let mut cost = 0.0;
    let moved = poses
        .iter()
        .zip(readings)
        .map(|(pose, reading)| {
            let moved = match local_system(model, g, pose, reading, lambda, &mut b, None) {
                Some((chol, c, _)) => step_pose(pose, &(-chol.solve(&(c + &b * delta)))),
                None => *pose,
            };
            cost += model.cost(next, &moved, reading);
            moved
        })
        .collect();
    (moved, cost)
}

/// The outcome of the Levenberg–Marquardt iterations of [`optimise`].
struct Optimised {
    g: Globals,
    poses: Vec<RigidPose>,
    /// The conditioned solve at the solution, undamped: covariance and excitation.
    report: gauge::Solve,
    /// The sum of squares there.
    cost: f64,
    rms_before_ut: f64,
    iterations: usize,
    converged: bool,
}

/// Levenberg–Marquardt over the global unknowns of `g` and every sample's pose, within `gauge`.
#[allow(clippy::too_many_arguments)]
fn optimise(
    model: &Model<'_>,
    gauge: &Gauge,
    mut g: Globals,
    mut poses: Vec<RigidPose>,
    readings: &[Vec<Vec3>],
    noise: f64,
    (max_iterations, tolerance, excitation_limit): (usize, f64, f64),
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<Optimised, Error> {
    let components = (3 * model.sensors_mm.len() * readings.len()) as f64;
    let mut lambda = 1e-6;
    let mut current = reduced(model, &g, &poses, readings, lambda);
    let rms_before_ut = (current.cost / components).sqrt();
    let mut iterations = 0;
    let mut converged = false;
    while iterations < max_iterations {
        iterations += 1;
        let rms_ut = (current.cost / components).sqrt();
        if !progress(Progress::Iteration { iteration: iterations, max: max_iterations, rms_ut }) {
            return Err(Error::Cancelled);
        }
        let step = gauge.solve(&current.normal, &current.gradient, noise, excitation_limit);
        let next = g.stepped(step.delta.as_slice());
        let (moved, cost) = stepped(model, &g, &next, &poses, readings, lambda, &step.delta);
        if cost.is_finite() && cost < current.cost {
            let decrease = (current.cost - cost) / current.cost;
            (g, poses) = (next, moved);
            lambda = (lambda / 10.0).max(1e-12);
            current = reduced(model, &g, &poses, readings, lambda);
            if decrease < tolerance {
                converged = true;
                break;
            }
        } else {
            lambda *= 100.0;
            if lambda > 1e6 {
                converged = true;
                break;
            }
            current = reduced(model, &g, &poses, readings, lambda);
        }
    }
    // The covariance and the excitation report at the solution, undamped.
    let at_solution = reduced(model, &g, &poses, readings, 0.0);
    let report = gauge.solve(&at_solution.normal, &at_solution.gradient, noise, excitation_limit);
    Ok(Optimised { g, poses, report, cost: at_solution.cost, rms_before_ut, iterations, converged })
}

fn solve(
    geometry: &Geometry,
    structure: Structure,
    readings: Vec<Vec<Vec3>>,
    poses: Vec<RigidPose>,
    total: usize,
    options: &RefineOptions,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<Refinement, Error> {
    let k_count = geometry.len();
    let model = Model { field: geometry.field_model(), sensors_mm: geometry.sensors_mm() };
    let unknowns = Unknowns { sensors: true, positions: options.positions, axes: options.axes };
    let gauge = Gauge::new(geometry.sensors_mm(), &structure.r, unknowns);
    let noise = geometry.noise_ut();
    let structure = if options.axes {
        Structure { axes_xi: Some(geometry.field_model().structure_axes(&structure)), ..structure }
    } else {
        structure
    };
    let g = Globals::identity(k_count, &structure, true);
    let components = (3 * k_count * readings.len()) as f64;
    let limits = (options.max_iterations, options.tolerance, options.excitation_limit);
    let fitted_noise = |report: &gauge::Solve, cost: f64| {
        let free_used = (report.free - report.unexcited.len()) as f64;
        (cost / (components - 9.0 * readings.len() as f64 - free_used).max(1.0)).sqrt()
    };
    let mut gauge = gauge;
    let mut solution = optimise(&model, &gauge, g, poses, &readings, noise, limits, progress)?;
    let mut axes = None;
    let mut refined_structure = None;
    if options.axes {
        let (structure, reports) = identify::identified_axes(
            model.field,
            &solution.g,
            &solution.report,
            fitted_noise(&solution.report, solution.cost),
        );
        if reports.iter().any(|r| r.significant) {
            refined_structure = Some(structure);
        } else {
            // No axis off its moment: the solution again without the axes' unknowns, from this
            // one (an iteration or two). Fitting axes the data barely determine cost ideal disks
            // on the shipped array 3 % of their orientation accuracy (0.0474° → 0.0488°).
            let fixed = Gauge::new(geometry.sensors_mm(), &structure.r, Unknowns { axes: false, ..unknowns });
            let start = Globals { axes_xi: None, ..solution.g.clone() };
            let again = optimise(&model, &fixed, start, solution.poses, &readings, noise, limits, progress)?;
            solution = Optimised {
                rms_before_ut: solution.rms_before_ut,
                iterations: solution.iterations + again.iterations,
                ..again
            };
            gauge = fixed;
        }
        axes = Some(reports);
    }
    let Optimised { g, poses, report, cost, rms_before_ut, iterations, converged } = solution;
    let unexcited = report.unexcited.clone();
    if unexcited.len() as f64 > options.max_unexcited_fraction * report.free as f64 {
        return Err(Error::NotExcited {
            unexcited: unexcited.len(),
            free: report.free,
            examples: unexcited.iter().take(5).cloned().collect::<Vec<_>>().join("; "),
        });
    }
    let fitted_noise_ut = fitted_noise(&report, cost);
    // Excited directions: the data's covariance; the others: their prior size, as they are left
    // at zero.
    let sd = |i: usize| {
        (report.covariance[(i, i)].max(0.0) * fitted_noise_ut.powi(2) + report.unexcited_covariance[(i, i)].max(0.0))
            .sqrt()
    };
    let per_sensor_rms = sensor_rms(&model, &g, &poses, &readings);
    let structure = refined_structure.unwrap_or_else(|| g.structure());
    let sensors = (0..k_count)
        .map(|k| {
            let o = PER_SENSOR * k;
            let response = g.responses[k];
            SensorRefinement {
                correction: SensorCorrection {
                    offset_ut: g.offsets_ut[k],
                    matrix: response.try_inverse().unwrap_or_else(Mat3::identity),
                },
                position_mm: g.shifts_mm[k],
                offset_sd_ut: Vec3::from_fn(|a, _| sd(o + a)),
                response_sd: Mat3::from_fn(|i, j| sd(o + 3 + 3 * i + j)),
                position_sd_mm: Vec3::from_fn(|a, _| sd(o + 12 + a)),
                rms_ut: per_sensor_rms[k],
                response,
            }
        })
        .collect();
    Ok(Refinement {
        sensors,
        structure,
        axes,
        quality: RefineQuality {
            samples: readings.len(),
            samples_skipped: total - readings.len(),
            rms_before_ut,
            rms_after_ut: (cost / components).sqrt(),
            noise_ut: noise,
            fitted_noise_ut,
            iterations,
            converged,
            free_directions: report.free,
            unexcited,
            worst_sd_prior_units: report.worst_excited_sd * fitted_noise_ut,
            gauge: gauge.description.iter().map(|d| d.to_string()).collect(),
            positions_refined: options.positions,
        },
    })
}

fn sensor_rms(model: &Model<'_>, g: &Globals, poses: &[RigidPose], readings: &[Vec<Vec3>]) -> Vec<f64> {
    let mut sums = vec![0.0; g.offsets_ut.len()];
    for (pose, reading) in poses.iter().zip(readings) {
        for (k, (p, b)) in model.predict(g, pose).iter().zip(reading).enumerate() {
            sums[k] += (p - b).norm_squared();
        }
    }
    sums.iter().map(|s| (s / (3 * readings.len().max(1)) as f64).sqrt()).collect()
}

#[doc(hidden)]
pub mod testing {
    //! The per-sample linearisation, exposed for the Jacobian checks.
    use super::*;

    /// (residual, ∂/∂pose, ∂/∂sensor k's correction, ∂/∂structure) stacked as 3K rows, with the
    /// globals given as (offsets, responses, shifts, structure).
    #[allow(clippy::type_complexity)]
    pub fn linearise(
        geometry: &Geometry,
        globals: (&[Vec3], &[Mat3], &[Vec3], &Mat3),
        pose: &RigidPose,
        reading: &[Vec3],
    ) -> (DVector<f64>, DMatrix<f64>, DMatrix<f64>) {
        let g = Globals {
            offsets_ut: globals.0.to_vec(),
            responses: globals.1.to_vec(),
            shifts_mm: globals.2.to_vec(),
            structure: *globals.3,
            axes_xi: None,
            sensors_free: true,
        };
        let model = Model { field: geometry.field_model(), sensors_mm: geometry.sensors_mm() };
        let blocks = model.linearise(&g, pose, reading);
        let k = reading.len();
        let mut r = DVector::zeros(3 * k);
        let mut jp = DMatrix::zeros(3 * k, 9);
        let mut jg = DMatrix::zeros(3 * k, g.len());
        for s in 0..k {
            r.fixed_rows_mut::<3>(3 * s).copy_from(&blocks.residual[s]);
            jp.fixed_view_mut::<3, 9>(3 * s, 0).copy_from(&blocks.by_pose[s]);
            jg.fixed_view_mut::<3, PER_SENSOR>(3 * s, PER_SENSOR * s).copy_from(&blocks.by_sensor[s]);
            jg.fixed_view_mut::<3, STRUCTURE>(3 * s, PER_SENSOR * k).copy_from(&blocks.by_structure[s]);
        }
        (r, jp, jg)
    }

    /// The residual at globals moved by `delta` and the pose moved by a local `step`.
    pub fn residual_at(
        geometry: &Geometry,
        globals: (&[Vec3], &[Mat3], &[Vec3], &Mat3),
        pose: &RigidPose,
        reading: &[Vec3],
        delta: &[f64],
        step: &SVector<f64, 9>,
    ) -> DVector<f64> {
        let g = Globals {
            offsets_ut: globals.0.to_vec(),
            responses: globals.1.to_vec(),
            shifts_mm: globals.2.to_vec(),
            structure: *globals.3,
            axes_xi: None,
            sensors_free: true,
        }
        .stepped(delta);
        let model = Model { field: geometry.field_model(), sensors_mm: geometry.sensors_mm() };
        let p = model.predict(&g, &step_pose(pose, step));
        DVector::from_iterator(
            3 * reading.len(),
            p.iter().zip(reading).flat_map(|(p, b)| (p - b).iter().copied().collect::<Vec<_>>()),
        )
    }
}
