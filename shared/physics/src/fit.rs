//! The 15-parameter (r, B_geo, m1, D, m2) and 9-parameter (r, B_geo, rotation of a known ⟨R⟩)
//! least-squares problems with analytic Jacobians, solved by the levenberg-marquardt crate.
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

use crate::model::{DualDipole, Geometry, RigidPose, dipole_field_gradient, dipole_tensor};
use crate::rotation::{exp_so3, left_jacobian, skew};
use crate::{Mat3, Vec3};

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
    sensors: &'a [Vec3],
    sample: &'a [Vec3],
    rows: M,
    x: SVector<f64, 15>,
    jacobians: Cell<u32>,
}

impl<'a, M: Dim> Problem15<'a, M> {
    pub(crate) fn new(sensors: &'a [Vec3], sample: &'a [Vec3], rows: M, guess: &DualDipole) -> Self {
        Self { sensors, sample, rows, x: guess.to_vector(), jacobians: Cell::new(0) }
    }
}

/// Fills the 3×15 block of sensor `s` for state `p`: columns r, B_geo, m1, D, m2.
#[inline]
pub(crate) fn jacobian15_block(p: &DualDipole, s: &Vec3) -> [Mat3; 5] {
    let d1 = s - p.r_mm;
    let d2 = d1 - p.d_mm;
    let j1 = dipole_field_gradient(&p.m1_mam2, &d1);
    let j2 = dipole_field_gradient(&p.m2_mam2, &d2);
    [-(j1 + j2), Mat3::identity(), dipole_tensor(&d1), -j2, dipole_tensor(&d2)]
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
            let f = p.field_at(s) - b;
            out.fixed_rows_mut::<3>(3 * k).copy_from(&f);
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<OMatrix<f64, M, U15>> {
        self.jacobians.set(self.jacobians.get() + 1);
        let p = DualDipole::from_vector(&self.x);
        let mut jac = OMatrix::<f64, M, U15>::zeros_generic(self.rows, U15);
        for (k, s) in self.sensors.iter().enumerate() {
            for (c, block) in jacobian15_block(&p, s).iter().enumerate() {
                jac.fixed_view_mut::<3, 3>(3 * k, 3 * c).copy_from(block);
            }
        }
        Some(jac)
    }
}

/// The 9-parameter problem: x = (r, B_geo, φ) with U = exp([φ]×) · U_ref.
pub(crate) struct Problem9<'a, M: Dim> {
    sensors: &'a [Vec3],
    sample: &'a [Vec3],
    rows: M,
    structure: Mat3,
    u_ref: Rotation3<f64>,
    x: SVector<f64, 9>,
    jacobians: Cell<u32>,
}

impl<'a, M: Dim> Problem9<'a, M> {
    pub(crate) fn new(sensors: &'a [Vec3], sample: &'a [Vec3], rows: M, structure: &Mat3, guess: &RigidPose) -> Self {
        let mut x = SVector::<f64, 9>::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&guess.r_mm);
        x.fixed_rows_mut::<3>(3).copy_from(&guess.b_geo_ut);
        Self { sensors, sample, rows, structure: *structure, u_ref: guess.rotation, x, jacobians: Cell::new(0) }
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

/// Fills the 3×9 block of sensor `s`: columns r, B_geo, φ (before the factor J_l(φ)).
#[inline]
pub(crate) fn jacobian9_block(p: &DualDipole, s: &Vec3) -> [Mat3; 3] {
    let d1 = s - p.r_mm;
    let d2 = d1 - p.d_mm;
    let j1 = dipole_field_gradient(&p.m1_mam2, &d1);
    let j2 = dipole_field_gradient(&p.m2_mam2, &d2);
    // ∂m/∂φ = −[m]× J_l, ∂D/∂φ = −[D]× J_l and ∂B₂/∂D = −J₂.
    let rot = -(dipole_tensor(&d1) * skew(&p.m1_mam2)) - dipole_tensor(&d2) * skew(&p.m2_mam2) + j2 * skew(&p.d_mm);
    [-(j1 + j2), Mat3::identity(), rot]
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
        let p = self.pose().to_dual(&self.structure);
        let mut out = OVector::<f64, M>::zeros_generic(self.rows, U1);
        for (k, (s, b)) in self.sensors.iter().zip(self.sample).enumerate() {
            out.fixed_rows_mut::<3>(3 * k).copy_from(&(p.field_at(s) - b));
        }
        Some(out)
    }

    fn jacobian(&self) -> Option<OMatrix<f64, M, U9>> {
        self.jacobians.set(self.jacobians.get() + 1);
        let p = self.pose().to_dual(&self.structure);
        let jl = left_jacobian(&self.phi());
        let mut jac = OMatrix::<f64, M, U9>::zeros_generic(self.rows, U9);
        for (k, s) in self.sensors.iter().enumerate() {
            let [jr, jb, jphi] = jacobian9_block(&p, s);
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
        for (c, block) in jacobian15_block(pose, s).iter().enumerate() {
            jac.fixed_view_mut::<3, 3>(3 * i, 3 * c).copy_from(block);
        }
    }
    jac
}

/// The full Jacobian of the 9-parameter model at `pose` with φ = 0 (3K × 9, dynamic).
pub(crate) fn jacobian9(geometry: &Geometry, structure: &Mat3, pose: &RigidPose) -> nalgebra::DMatrix<f64> {
    let k = geometry.len();
    let p = pose.to_dual(structure);
    let mut jac = nalgebra::DMatrix::zeros(3 * k, 9);
    for (i, s) in geometry.sensors_mm().iter().enumerate() {
        for (c, block) in jacobian9_block(&p, s).iter().enumerate() {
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
    let rms = geometry.rms_residual_ut(&pose.to_dual(&problem.structure), sample);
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

/// Fits the 9-parameter model (structure ⟨R⟩ known, upper triangular) from `guess`.
pub fn fit9(geometry: &Geometry, sample: &[Vec3], structure: &Mat3, guess: &RigidPose, options: &FitOptions) -> Fit9 {
    match options.solver {
        Solver::Direct => crate::solver::fit9_direct(geometry, sample, structure, guess, options),
        Solver::Minpack => fit9_minpack(geometry, sample, structure, guess, options),
    }
}

/// [`fit15`] by the MINPACK port.
fn fit15_minpack(geometry: &Geometry, sample: &[Vec3], guess: &DualDipole, options: &FitOptions) -> Fit15 {
    let sensors = geometry.sensors_mm();
    if sensors.len() == 8 {
        run15(options, Problem15::new(sensors, sample, U24, guess), geometry)
    } else {
        run15(options, Problem15::new(sensors, sample, Dyn(3 * sensors.len()), guess), geometry)
    }
}

/// [`fit9`] by the MINPACK port.
fn fit9_minpack(
    geometry: &Geometry,
    sample: &[Vec3],
    structure: &Mat3,
    guess: &RigidPose,
    options: &FitOptions,
) -> Fit9 {
    let sensors = geometry.sensors_mm();
    if sensors.len() == 8 {
        run9(options, Problem9::new(sensors, sample, U24, structure, guess), geometry)
    } else {
        run9(options, Problem9::new(sensors, sample, Dyn(3 * sensors.len()), structure, guess), geometry)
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
        let p = Problem15::new(geometry.sensors_mm(), sample, Dyn(3 * geometry.len()), pose);
        (p.residuals().unwrap(), p.jacobian().unwrap())
    }

    /// Residual function of the 9-parameter problem at parameters x = (r, B_geo, φ) about `u_ref`.
    pub fn residuals9(
        geometry: &Geometry,
        sample: &[Vec3],
        structure: &Mat3,
        u_ref: &Rotation3<f64>,
        x: &SVector<f64, 9>,
    ) -> nalgebra::DVector<f64> {
        let guess = RigidPose { r_mm: Vec3::zeros(), b_geo_ut: Vec3::zeros(), rotation: *u_ref };
        let mut p = Problem9::new(geometry.sensors_mm(), sample, Dyn(3 * geometry.len()), structure, &guess);
        p.set_params(x);
        p.residuals().unwrap()
    }

    /// Analytic Jacobian of the 9-parameter problem at parameters x about `u_ref`.
    pub fn jacobian9_at(
        geometry: &Geometry,
        sample: &[Vec3],
        structure: &Mat3,
        u_ref: &Rotation3<f64>,
        x: &SVector<f64, 9>,
    ) -> OMatrix<f64, Dyn, U9> {
        let guess = RigidPose { r_mm: Vec3::zeros(), b_geo_ut: Vec3::zeros(), rotation: *u_ref };
        let mut p = Problem9::new(geometry.sensors_mm(), sample, Dyn(3 * geometry.len()), structure, &guess);
        p.set_params(x);
        p.jacobian().unwrap()
    }

    /// Residuals of the 15-parameter model at `pose`.
    pub fn residuals15(geometry: &Geometry, sample: &[Vec3], pose: &DualDipole) -> nalgebra::DVector<f64> {
        residuals_and_jacobian15(geometry, sample, pose).0
    }
}
