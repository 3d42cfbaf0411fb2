//! The 15-parameter (r, B_geo, m1, D, m2) and 9-parameter (r, B_geo, rotation of a known ⟨R⟩)
//! least-squares problems with analytic Jacobians, solved by default by the direct solver of
//! [`crate::solver`] (`Solver::Direct`), or by the levenberg-marquardt crate's MINPACK port.
//!
//! Residuals are model − measurement in µT. For K = 8 sensors the problems run on static sizes
//! (24 residuals); any other K ≥ 5 runs on dynamic rows with the same code.

use std::cell::Cell;

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt, TerminationReason};
use nalgebra::allocator::{Allocator, Reallocator};
use nalgebra::storage::Owned;
use nalgebra::{
    DefaultAllocator, Dim, DimMax, DimMaximum, DimMin, Dyn, OMatrix, OVector, Rotation3, SVector, U1, U9, U15, U24,
};

use crate::Vec3;
use crate::field_model::FieldModel;
use crate::model::{DualDipole, Geometry, RigidPose};
use crate::rotation::{exp_so3, left_jacobian};
use crate::structure::Structure;

/// Which Levenberg–Marquardt implementation solves a fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Solver {
    /// The direct normal-equation solver of [`crate::solver`] (≈2.5× faster, same minima).
    #[default]
    Direct,
    /// The levenberg-marquardt crate (a MINPACK port), kept as the reference.
    Minpack,
}

/// Termination settings of the LM solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitOptions {
    /// The implementation.
    pub solver: Solver,
    /// Relative reduction of the sum of squares below which the fit stops.
    pub ftol: f64,
    /// Relative parameter step below which the fit stops.
    pub xtol: f64,
    /// Cosine between residual and Jacobian columns below which the fit stops.
    pub gtol: f64,
    /// The solver gives up after `patience · (n + 1)` residual evaluations.
    pub patience: usize,
}

impl Default for FitOptions {
    /// Tolerances chosen so a noisy warm fit stops after its statistically meaningful
    /// iterations (stopping at a relative reduction of 1e-8 leaves < 1e-3 σ on every
    /// parameter), while a noise-free fit still converges to machine precision through xtol.
    fn default() -> Self {
        Self { solver: Solver::Direct, ftol: 1e-8, xtol: 1e-10, gtol: 1e-12, patience: 50 }
    }
}

/// How a fit ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitReport {
    /// RMS of the residual over the 3K components, µT.
    pub rms_ut: f64,
    /// Jacobian evaluations (LM outer iterations).
    pub iterations: u32,
    /// Residual evaluations.
    pub evaluations: u32,
    /// The solver stopped on a convergence criterion (not on a failure or its patience).
    pub converged: bool,
}

/// The result of a 15-parameter fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fit15 {
    /// The fitted state, labelled as the guess was (no twin relabelling here).
    pub pose: DualDipole,
    /// How the fit went.
    pub report: FitReport,
}

/// The result of a 9-parameter fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fit9 {
    /// The fitted pose.
    pub pose: RigidPose,
    /// How the fit went.
    pub report: FitReport,
}

/// The 15-parameter problem for one sample.
pub(crate) struct Problem15<'a, M: Dim> {
    model: &'a FieldModel,
    sensors: &'a [Vec3],
    sample: &'a [Vec3],
    rows: M,
    x: SVector<f64, 15>,
    jacobians: Cell<u32>,
}

impl<'a, M: Dim> Problem15<'a, M> {
    pub(crate) fn new(geometry: &'a Geometry, sample: &'a [Vec3], rows: M, guess: &DualDipole) -> Self {
        Self {
            model: geometry.field_model(),
            sensors: geometry.sensors_mm(),
            sample,
            rows,
            x: guess.to_vector(),
            jacobians: Cell::new(0),
        }
    }
}

impl<M: Dim> LeastSquaresProblem<f64, M, U15> for Problem15<'_, M>
where
    DefaultAllocator: Allocator<M> + Allocator<M, U15>,
{
    type ResidualStorage = Owned<f64, M>;
    type JacobianStorage = Owned<f64, M, U15>;
    type ParameterStorage = Owned<f64, U15>;

    fn set_params(&mut self, x: &SVector<f64, 15>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> SVector<f64, 15> {
        self.x
    }

    fn residuals(&self) -> Option<OVector<f64, M>> {
        let p = DualDipole::from_vector(&self.x);
        let mut out = OVector::<f64, M>::zeros_generic(self.rows, U1);
        for (k, (s, b)) in self.sensors.iter().zip(self.sample).enumerate() {
            let f = self.model.field15(&p, s) - b;
            out.fixed_rows_mut::<3>(3 * k).copy_from(&f);
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<OMatrix<f64, M, U15>> {
        self.jacobians.set(self.jacobians.get() + 1);
        let p = DualDipole::from_vector(&self.x);
        let mut jac = OMatrix::<f64, M, U15>::zeros_generic(self.rows, U15);
        for (k, s) in self.sensors.iter().enumerate() {
            for (c, block) in self.model.block15(&p, s).1.iter().enumerate() {
                jac.fixed_view_mut::<3, 3>(3 * k, 3 * c).copy_from(block);
            }
        }
        Some(jac)
    }
}

/// The 9-parameter problem: x = (r, B_geo, φ) with U = exp([φ]×) · U_ref.
pub(crate) struct Problem9<'a, M: Dim> {
    geometry: &'a Geometry,
    sensors: &'a [Vec3],
    sample: &'a [Vec3],
    rows: M,
    structure: Structure,
    u_ref: Rotation3<f64>,
    x: SVector<f64, 9>,
    jacobians: Cell<u32>,
}

impl<'a, M: Dim> Problem9<'a, M> {
    pub(crate) fn new(
        geometry: &'a Geometry,
        sample: &'a [Vec3],
        rows: M,
        structure: &Structure,
        guess: &RigidPose,
    ) -> Self {
        let mut x = SVector::<f64, 9>::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&guess.r_mm);
        x.fixed_rows_mut::<3>(3).copy_from(&guess.b_geo_ut);
        Self {
            geometry,
            sensors: geometry.sensors_mm(),
            sample,
            rows,
            structure: *structure,
            u_ref: guess.rotation,
            x,
            jacobians: Cell::new(0),
        }
    }

    fn phi(&self) -> Vec3 {
        self.x.fixed_rows::<3>(6).into()
    }

    pub(crate) fn pose(&self) -> RigidPose {
        RigidPose {
            r_mm: self.x.fixed_rows::<3>(0).into(),
            b_geo_ut: self.x.fixed_rows::<3>(3).into(),
            rotation: exp_so3(&self.phi()) * self.u_ref,
        }
    }
}

impl<M: Dim> LeastSquaresProblem<f64, M, U9> for Problem9<'_, M>
where
    DefaultAllocator: Allocator<M> + Allocator<M, U9>,
{
    type ResidualStorage = Owned<f64, M>;
    type JacobianStorage = Owned<f64, M, U9>;
    type ParameterStorage = Owned<f64, U9>;

    fn set_params(&mut self, x: &SVector<f64, 9>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> SVector<f64, 9> {
        self.x
    }

    fn residuals(&self) -> Option<OVector<f64, M>> {
        let (p, axes) = self.geometry.rigid_sources(&self.structure, &self.pose());
        let model = self.geometry.field_model();
        let mut out = OVector::<f64, M>::zeros_generic(self.rows, U1);
        for (k, (s, b)) in self.sensors.iter().zip(self.sample).enumerate() {
            out.fixed_rows_mut::<3>(3 * k).copy_from(&(model.field9(&p, &axes, s) - b));
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<OMatrix<f64, M, U9>> {
        self.jacobians.set(self.jacobians.get() + 1);
        let (p, axes) = self.geometry.rigid_sources(&self.structure, &self.pose());
        let model = self.geometry.field_model();
        let jl = left_jacobian(&self.phi());
        let mut jac = OMatrix::<f64, M, U9>::zeros_generic(self.rows, U9);
        for (k, s) in self.sensors.iter().enumerate() {
            // ∂v/∂φ = −[v]× J_l(φ) for every rotated vector v: the block's φ column times J_l.
            let [jr, jb, jphi] = model.block9(&p, &axes, s).1;
            jac.fixed_view_mut::<3, 3>(3 * k, 0).copy_from(&jr);
            jac.fixed_view_mut::<3, 3>(3 * k, 3).copy_from(&jb);
            jac.fixed_view_mut::<3, 3>(3 * k, 6).copy_from(&(jphi * jl));
        }
        Some(jac)
    }
}

/// The full Jacobian of the 15-parameter model at `pose` (3K × 15, dynamic), for uncertainties.
pub(crate) fn jacobian15(geometry: &Geometry, pose: &DualDipole) -> nalgebra::DMatrix<f64> {
    let k = geometry.len();
    let mut jac = nalgebra::DMatrix::zeros(3 * k, 15);
    for (i, s) in geometry.sensors_mm().iter().enumerate() {
        for (c, block) in geometry.field_model().block15(pose, s).1.iter().enumerate() {
            jac.fixed_view_mut::<3, 3>(3 * i, 3 * c).copy_from(block);
        }
    }
    jac
}

/// The full Jacobian of the 9-parameter model at `pose` with φ = 0 (3K × 9, dynamic).
pub(crate) fn jacobian9(geometry: &Geometry, structure: &Structure, pose: &RigidPose) -> nalgebra::DMatrix<f64> {
    let k = geometry.len();
    let (p, axes) = geometry.rigid_sources(structure, pose);
    let mut jac = nalgebra::DMatrix::zeros(3 * k, 9);
    for (i, s) in geometry.sensors_mm().iter().enumerate() {
        for (c, block) in geometry.field_model().block9(&p, &axes, s).1.iter().enumerate() {
            jac.fixed_view_mut::<3, 3>(3 * i, 3 * c).copy_from(block);
        }
    }
    jac
}

fn solver(options: &FitOptions) -> LevenbergMarquardt<f64> {
    LevenbergMarquardt::new()
        .with_ftol(options.ftol)
        .with_xtol(options.xtol)
        .with_gtol(options.gtol)
        .with_patience(options.patience)
}

fn report(termination: &TerminationReason, evaluations: usize, iterations: u32, rms_ut: f64) -> FitReport {
    FitReport { rms_ut, iterations, evaluations: evaluations as u32, converged: termination.was_successful() }
}

fn run15<M>(options: &FitOptions, problem: Problem15<'_, M>, geometry: &Geometry) -> Fit15
where
    M: DimMin<U15> + DimMax<U15>,
    DefaultAllocator: Allocator<M> + Allocator<M, U15> + Reallocator<f64, M, U15, DimMaximum<M, U15>, U15>,
{
    let sample = problem.sample;
    let (problem, rep) = solver(options).minimize::<U15, M, _>(problem);
    let pose = DualDipole::from_vector(&problem.x);
    let rms = geometry.rms_residual_ut(&pose, sample);
    Fit15 { pose, report: report(&rep.termination, rep.number_of_evaluations, problem.jacobians.get(), rms) }
}

fn run9<M>(options: &FitOptions, problem: Problem9<'_, M>, geometry: &Geometry) -> Fit9
where
    M: DimMin<U9> + DimMax<U9>,
    DefaultAllocator: Allocator<M> + Allocator<M, U9> + Reallocator<f64, M, U9, DimMaximum<M, U9>, U9>,
{
    let sample = problem.sample;
    let (problem, rep) = solver(options).minimize::<U9, M, _>(problem);
    let pose = problem.pose();
    let rms = geometry.rms_residual_rigid_ut(&problem.structure, &pose, sample);
    Fit9 { pose, report: report(&rep.termination, rep.number_of_evaluations, problem.jacobians.get(), rms) }
}

/// Fits the 15-parameter model to `sample` (one field vector per sensor, µT) from `guess`.
/// The caller checks the sample (`Geometry::check_sample`); a non-finite result is reported
/// with `converged = false`.
pub fn fit15(geometry: &Geometry, sample: &[Vec3], guess: &DualDipole, options: &FitOptions) -> Fit15 {
    match options.solver {
        Solver::Direct => crate::solver::fit15_direct(geometry, sample, guess, options),
        Solver::Minpack => fit15_minpack(geometry, sample, guess, options),
    }
}

/// `fit` with its labels swapped (the twin), refitted from there where the field model tells the
/// magnets apart (finite magnets of different shapes); a point-dipole twin is already a minimum.
pub fn swapped_labels(geometry: &Geometry, sample: &[Vec3], fit: &Fit15, options: &FitOptions) -> Fit15 {
    let twin = fit.pose.twin();
    if geometry.field_model().labels_matter() {
        fit15(geometry, sample, &twin, options)
    } else {
        Fit15 { pose: twin, report: fit.report }
    }
}

/// Fits the 9-parameter model (structure ⟨R⟩ known, upper triangular, with the magnets' axes
/// where it holds them) from `guess`.
pub fn fit9(
    geometry: &Geometry,
    sample: &[Vec3],
    structure: &Structure,
    guess: &RigidPose,
    options: &FitOptions,
) -> Fit9 {
    match options.solver {
        Solver::Direct => crate::solver::fit9_direct(geometry, sample, structure, guess, options),
        Solver::Minpack => fit9_minpack(geometry, sample, structure, guess, options),
    }
}

/// [`fit15`] by the MINPACK port.
fn fit15_minpack(geometry: &Geometry, sample: &[Vec3], guess: &DualDipole, options: &FitOptions) -> Fit15 {
    let sensors = geometry.sensors_mm();
    if sensors.len() == 8 {
        run15(options, Problem15::new(geometry, sample, U24, guess), geometry)
    } else {
        run15(options, Problem15::new(geometry, sample, Dyn(3 * sensors.len()), guess), geometry)
    }
}

/// [`fit9`] by the MINPACK port.
fn fit9_minpack(
    geometry: &Geometry,
    sample: &[Vec3],
    structure: &Structure,
    guess: &RigidPose,
    options: &FitOptions,
) -> Fit9 {
    let sensors = geometry.sensors_mm();
    if sensors.len() == 8 {
        run9(options, Problem9::new(geometry, sample, U24, structure, guess), geometry)
    } else {
        run9(options, Problem9::new(geometry, sample, Dyn(3 * sensors.len()), structure, guess), geometry)
    }
}

/// Residuals and Jacobian of both problems, exposed for the Jacobian checks in the tests.
#[doc(hidden)]
pub mod testing {
    use super::*;

    /// (residuals, analytic Jacobian) of the 15-parameter problem at `pose`.
    pub fn residuals_and_jacobian15(
        geometry: &Geometry,
        sample: &[Vec3],
        pose: &DualDipole,
    ) -> (nalgebra::DVector<f64>, OMatrix<f64, Dyn, U15>) {
        let p = Problem15::new(geometry, sample, Dyn(3 * geometry.len()), pose);
        (p.residuals().unwrap(), p.jacobian().unwrap())
    }

    /// Residual function of the 9-parameter problem at parameters x = (r, B_geo, φ) about `u_ref`.
    pub fn residuals9(
        geometry: &Geometry,
        sample: &[Vec3],
        structure: &Structure,
        u_ref: &Rotation3<f64>,
        x: &SVector<f64, 9>,
    ) -> nalgebra::DVector<f64> {
        let guess = RigidPose { r_mm: Vec3::zeros(), b_geo_ut: Vec3::zeros(), rotation: *u_ref };
        let mut p = Problem9::new(geometry, sample, Dyn(3 * geometry.len()), structure, &guess);
        p.set_params(x);
        p.residuals().unwrap()
    }

    /// Analytic Jacobian of the 9-parameter problem at parameters x about `u_ref`.
    pub fn jacobian9_at(
        geometry: &Geometry,
        sample: &[Vec3],
        structure: &Structure,
        u_ref: &Rotation3<f64>,
        x: &SVector<f64, 9>,
    ) -> OMatrix<f64, Dyn, U9> {
        let guess = RigidPose { r_mm: Vec3::zeros(), b_geo_ut: Vec3::zeros(), rotation: *u_ref };
        let mut p = Problem9::new(geometry, sample, Dyn(3 * geometry.len()), structure, &guess);
        p.set_params(x);
        p.jacobian().unwrap()
    }

    /// Residuals of the 15-parameter model at `pose`.
    pub fn residuals15(geometry: &Geometry, sample: &[Vec3], pose: &DualDipole) -> nalgebra::DVector<f64> {
        residuals_and_jacobian15(geometry, sample, pose).0
    }
}
