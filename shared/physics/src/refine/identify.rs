//! The structure's identification: ⟨R⟩ and each magnet's cylinder axis refined over a window of
//! samples as one batch problem with every sample's pose — the self-calibration's solver (Schur
//! complement over the poses, conditioned solve within the gauge) with the sensors held as they are.
//!
//! Unknowns: 9 per sample (r, B_geo, rotation), ⟨R⟩'s 6 entries, and 2 angles per axis in its
//! tangent plane. Gauge: ⟨R⟩ upper triangular fixes the intrinsic frame (m1 along ξ, D in the ξη
//! plane), so the samples' rotations share no common rotation with the structure; the moments'
//! scale and |D| are fixed by the fields (no sensor gains are unknown here); the axes' lengths are
//! not unknowns. Nothing else is free, so no constraint is added: every direction the data do not
//! determine to half its prior size (1° for an axis angle, 0.1 % for ⟨R⟩) is left where it started
//! and named, which for an axis means its moment's direction, reported as undetermined.

use nalgebra::{DVector, Matrix2};

use super::gauge::{Gauge, PRIOR_AXIS_RAD, Unknowns};
use super::linearise::{Globals, Model, R_UNKNOWNS, STRUCTURE, tangent_basis};
use super::{Optimised, Progress, optimise, starting_poses};
use crate::error::Error;
use crate::model::Geometry;
use crate::structure::{Structure, axis_tilt_deg};
use crate::{Mat3, Vec3};

/// The most samples a caller identifies the axes over when it has more (evenly spaced in its
/// window): ≈ 0.3 s of work for 1000 (the auto mode's two windows are 400), where the 100,000 an
/// identification request may collect would take a minute.
pub const IDENTIFY_MAX_SAMPLES: usize = 1000;

/// Settings of an identification.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IdentifyOptions {
    /// Fewest samples tracked in lock.
    pub min_samples: usize,
    /// Most LM iterations.
    pub max_iterations: usize,
    /// Stop when an iteration lowers the sum of squares by less than this fraction.
    pub tolerance: f64,
    /// A direction counts as determined when its standard deviation is at most this fraction of
    /// its prior size (an axis: 0.5° at the default).
    pub excitation_limit: f64,
}

impl Default for IdentifyOptions {
    fn default() -> Self {
        Self { min_samples: 50, max_iterations: 20, tolerance: 1e-9, excitation_limit: 0.5 }
    }
}

/// What the window says about one magnet's axis.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisReport {
    /// The angle between the identified axis and the magnet's moment, degrees (0 where
    /// undetermined: the axis is then the field model's rule, an axial magnet's moment direction).
    pub tilt_deg: f64,
    /// Its standard deviation, degrees (None where undetermined).
    pub tilt_sd_deg: Option<f64>,
    /// The window's motion determined the axis.
    pub determined: bool,
    /// Determined, and tilted from its moment by more than [`TILT_SIGNIFICANCE_SD`] standard
    /// deviations: the identified structure uses this axis. Otherwise it keeps the field
    /// model's rule: an ideal disk's fitted axis is noise about its moment, and using it made
    /// the live auto mode's torsion 5 % worse (0.0291° → 0.0305° rms, helical, shipped array).
    pub significant: bool,
}

/// How many standard deviations a tilt must exceed for the identified axis to replace the
/// model's rule (the moment's direction for an axial magnet).
pub const TILT_SIGNIFICANCE_SD: f64 = 3.0;

/// The result of [`identify`].
#[derive(Clone, Debug, PartialEq)]
pub struct Identification {
    /// ⟨R⟩ and the axes (none when neither axis is significant: then the field model's rule).
    pub structure: Structure,
    /// m1's axis, then m2's.
    pub axes: [AxisReport; 2],
    /// Samples used (tracked in lock).
    pub samples: usize,
    /// Samples left out (no lock).
    pub samples_skipped: usize,
    /// RMS residual of the poses tracked with the starting structure, µT.
    pub rms_before_ut: f64,
    /// RMS residual after, µT.
    pub rms_after_ut: f64,
    /// The noise σ the residual implies, µT (the standard deviations use it).
    pub fitted_noise_ut: f64,
    /// LM iterations run.
    pub iterations: usize,
    /// Ended on the tolerance.
    pub converged: bool,
    /// Directions the motion did not determine, named by what they move most.
    pub unexcited: Vec<String>,
    /// The gauge, one line per rule.
    pub gauge: Vec<String>,
}

/// Identifies the structure — ⟨R⟩ and each magnet's cylinder axis — from `samples` (one field
/// vector per sensor, µT, corrected), starting from `start` (e.g. the median ⟨R⟩ of a
/// 15-parameter pass; its axes, or the field model's where it has none). `progress` returns
/// `false` to cancel.
pub fn identify(
    geometry: &Geometry,
    samples: &[Vec<Vec3>],
    start: &Structure,
    options: &IdentifyOptions,
    progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<Identification, Error> {
    for (n, sample) in samples.iter().enumerate() {
        geometry
            .check_sample(sample)
            .map_err(|e| Error::Invalid { what: "samples", detail: format!("sample {n}: {e}") })?;
    }
    let field = geometry.field_model();
    let start = Structure { r: start.r, axes_xi: Some(field.structure_axes(start)) };
    let (start, readings, poses) = starting_poses(geometry, &[samples], Some(&start), samples.len(), progress)?;
    if readings.len() < options.min_samples.max(1) {
        return Err(Error::NotEnoughData(format!(
            "only {} of {} samples could be tracked in lock; at least {} are needed",
            readings.len(),
            samples.len(),
            options.min_samples
        )));
    }
    let model = Model { field, sensors_mm: geometry.sensors_mm() };
    let gauge = Gauge::new(geometry.sensors_mm(), &start.r, Unknowns { sensors: false, positions: false, axes: true });
    let g = Globals::identity(geometry.len(), &start, false);
    let limits = (options.max_iterations, options.tolerance, options.excitation_limit);
    let Optimised { g, report, cost, rms_before_ut, iterations, converged, .. } =
        optimise(&model, &gauge, g, poses, &readings, geometry.noise_ut(), limits, progress)?;
    let components = (3 * geometry.len() * readings.len()) as f64;
    let free_used = (report.free - report.unexcited.len()) as f64;
    let dof = (components - 9.0 * readings.len() as f64 - free_used).max(1.0);
    let fitted_noise_ut = (cost / dof).sqrt();
    let (structure, reports) = identified_axes(field, &g, &report, fitted_noise_ut);
    Ok(Identification {
        structure,
        axes: reports,
        samples: readings.len(),
        samples_skipped: samples.len() - readings.len(),
        rms_before_ut,
        rms_after_ut: (cost / components).sqrt(),
        fitted_noise_ut,
        iterations,
        converged,
        unexcited: report.unexcited.clone(),
        gauge: gauge.description.iter().map(|d| d.to_string()).collect(),
    })
}

/// The structure a solution `g` (with axis unknowns) gives — ⟨R⟩ with each axis where it was
/// determined and significant (tilted from its moment by more than [`TILT_SIGNIFICANCE_SD`] sd),
/// the field model's rule elsewhere — and what was found of each axis.
pub(super) fn identified_axes(
    field: &crate::field_model::FieldModel,
    g: &Globals,
    report: &super::gauge::Solve,
    fitted_noise_ut: f64,
) -> (Structure, [AxisReport; 2]) {
    let fitted_axes = g.axes_xi.unwrap_or_else(|| field.axes_in_frame(&g.structure));
    let rule_axes = field.axes_in_frame(&g.structure);
    let mut axes = rule_axes;
    let reports = [0, 1].map(|m| {
        let o = g.structure_offset() + R_UNKNOWNS + 2 * m;
        // The share of each angle that lies in the undetermined directions (1: wholly).
        let undetermined =
            (o..o + 2).any(|i| report.unexcited_covariance[(i, i)] > 0.25 * PRIOR_AXIS_RAD * PRIOR_AXIS_RAD);
        if undetermined {
            return AxisReport {
                tilt_deg: axis_tilt_deg(&rule_axes[m], &g.structure.column(2 * m).into()),
                tilt_sd_deg: None,
                determined: false,
                significant: false,
            };
        }
        let (tilt, sd) = tilt_and_sd(g, m, &report.covariance, fitted_noise_ut);
        let significant = tilt > TILT_SIGNIFICANCE_SD * sd;
        if significant {
            axes[m] = fitted_axes[m];
        }
        AxisReport { tilt_deg: tilt, tilt_sd_deg: Some(sd), determined: true, significant }
    });
    let significant = reports.iter().any(|r| r.significant);
    let structure = if significant { Structure::with_axes(g.structure, axes) } else { Structure::new(g.structure) };
    (structure, reports)
}

/// Magnet `m`'s tilt from its moment, degrees, and its standard deviation: the axis's offset
/// from the moment's direction as two angles across it, linearised in the structure's unknowns,
/// taken along the offset (its size's sd; at zero offset the mean of the two).
fn tilt_and_sd(g: &Globals, m: usize, covariance: &nalgebra::DMatrix<f64>, noise_ut: f64) -> (f64, f64) {
    let offset = |g: &Globals| -> nalgebra::Vector2<f64> {
        let moment: Vec3 = g.structure.column(2 * m).into();
        let u = moment.normalize();
        let a = g.axes_xi.map_or(u, |a| a[m]);
        let a = if a.dot(&u) < 0.0 { -a } else { a };
        let (f1, f2) = tangent_basis(&u);
        nalgebra::Vector2::new(a.dot(&f1), a.dot(&f2))
    };
    let t0 = offset(g);
    let mut jacobian = nalgebra::SMatrix::<f64, 2, STRUCTURE>::zeros();
    let scale = |e: usize| if e < R_UNKNOWNS { 1e-7 * column_size(&g.structure, e) } else { 1e-7 };
    for e in 0..STRUCTURE {
        let h = scale(e);
        let step = |sign: f64| {
            let mut delta = DVector::zeros(g.len());
            delta[g.structure_offset() + e] = sign * h;
            offset(&g.stepped(delta.as_slice()))
        };
        jacobian.set_column(e, &((step(1.0) - step(-1.0)) / (2.0 * h)));
    }
    let c = covariance.fixed_view::<STRUCTURE, STRUCTURE>(g.structure_offset(), g.structure_offset()).into_owned();
    let sigma: Matrix2<f64> = jacobian * c * jacobian.transpose() * (noise_ut * noise_ut);
    let size = t0.norm();
    let variance = if size > 0.0 { (t0.transpose() * sigma * t0)[(0, 0)] / (size * size) } else { 0.5 * sigma.trace() };
    let axis = g.axes_xi.map_or_else(|| g.structure.column(2 * m).into(), |a| a[m]);
    (axis_tilt_deg(&axis, &g.structure.column(2 * m).into()), variance.max(0.0).sqrt().to_degrees())
}

/// The size of ⟨R⟩'s column holding unknown `e`, for a finite-difference step.
fn column_size(r: &Mat3, e: usize) -> f64 {
    r.column(crate::structure::R_ENTRIES[e].1).norm().max(1e-3)
}
