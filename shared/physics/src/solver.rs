//! A direct Levenberg–Marquardt solver for the two fits: residuals and the normal equations
//! JᵀJ, Jᵀr accumulated sensor by sensor in one pass, a Cholesky solve of the Jacobi-scaled
//! damped system, Nielsen's damping update. Kept because the benchmark shows it well over 2×
//! faster than the MINPACK port on these small problems, with the same minima (tests compare).
//!
//! The 9-parameter fit re-centres its rotation after every accepted step (U ← exp([δ]×)·U), so
//! each Jacobian is taken at δ = 0: rotation-vector increments on SO(3), singularity-free.

use nalgebra::{Rotation3, SMatrix, SVector};

use crate::Vec3;
use crate::fit::{Fit9, Fit15, FitOptions, FitReport};
use crate::model::{DualDipole, Geometry, RigidPose};
use crate::rotation::exp_so3;
use crate::structure::Structure;

/// A least-squares model whose normal equations we accumulate directly.
trait Normal<const N: usize> {
    type State: Copy;
    /// ‖r‖², JᵀJ and Jᵀr at `state`, or `None` where non-finite.
    fn normal(&self, state: &Self::State) -> Option<(f64, SMatrix<f64, N, N>, SVector<f64, N>)>;
    /// The state moved by `delta`.
    fn step(&self, state: &Self::State, delta: &SVector<f64, N>) -> Self::State;
    /// A scale of the state's size for the relative step test.
    fn size(&self, state: &Self::State) -> f64;
}

struct Model15<'a> {
    geometry: &'a Geometry,
    sample: &'a [Vec3],
}

impl Normal<15> for Model15<'_> {
    type State = DualDipole;

    fn normal(&self, p: &DualDipole) -> Option<(f64, SMatrix<f64, 15, 15>, SVector<f64, 15>)> {
        let mut a = SMatrix::<f64, 15, 15>::zeros();
        let mut g = SVector::<f64, 15>::zeros();
        let mut cost = 0.0;
        let model = self.geometry.field_model();
        for (s, b) in self.geometry.sensors_mm().iter().zip(self.sample) {
            let (field, blocks) = model.block15(p, s);
            let r = field - b;
            cost += r.norm_squared();
            let mut j = SMatrix::<f64, 3, 15>::zeros();
            for (c, block) in blocks.iter().enumerate() {
                j.fixed_view_mut::<3, 3>(0, 3 * c).copy_from(block);
            }
            accumulate_normal(&mut a, &j);
            g += j.transpose() * r;
        }
        a.fill_upper_triangle_with_lower_triangle();
        cost.is_finite().then_some((cost, a, g))
    }

    fn step(&self, p: &DualDipole, delta: &SVector<f64, 15>) -> DualDipole {
        DualDipole::from_vector(&(p.to_vector() + delta))
    }

    fn size(&self, p: &DualDipole) -> f64 {
        p.to_vector().norm()
    }
}

struct Model9<'a> {
    geometry: &'a Geometry,
    sample: &'a [Vec3],
    structure: &'a Structure,
}

impl Normal<9> for Model9<'_> {
    type State = RigidPose;

    fn normal(&self, pose: &RigidPose) -> Option<(f64, SMatrix<f64, 9, 9>, SVector<f64, 9>)> {
        let (p, axes) = self.geometry.rigid_sources(self.structure, pose);
        let model = self.geometry.field_model();
        let mut a = SMatrix::<f64, 9, 9>::zeros();
        let mut g = SVector::<f64, 9>::zeros();
        let mut cost = 0.0;
        for (s, b) in self.geometry.sensors_mm().iter().zip(self.sample) {
            let (field, blocks) = model.block9(&p, &axes, s);
            let r = field - b;
            cost += r.norm_squared();
            let mut j = SMatrix::<f64, 3, 9>::zeros();
            for (c, block) in blocks.iter().enumerate() {
                j.fixed_view_mut::<3, 3>(0, 3 * c).copy_from(block);
            }
            accumulate_normal(&mut a, &j);
            g += j.transpose() * r;
        }
        a.fill_upper_triangle_with_lower_triangle();
        cost.is_finite().then_some((cost, a, g))
    }

    fn step(&self, pose: &RigidPose, delta: &SVector<f64, 9>) -> RigidPose {
        RigidPose {
            r_mm: pose.r_mm + delta.fixed_rows::<3>(0),
            b_geo_ut: pose.b_geo_ut + delta.fixed_rows::<3>(3),
            rotation: exp_so3(&delta.fixed_rows::<3>(6).into()) * pose.rotation,
        }
    }

    fn size(&self, pose: &RigidPose) -> f64 {
        // The rotation enters in radians: count it as a unit-size parameter block.
        (pose.r_mm.norm_squared() + pose.b_geo_ut.norm_squared() + 3.0).sqrt()
    }
}

/// A += JᵀJ for one sensor's 3×N block, lower triangle only (three symmetric rank-1 updates:
/// half the work of the full product; the caller mirrors the triangle once at the end).
#[inline]
fn accumulate_normal<const N: usize>(a: &mut SMatrix<f64, N, N>, j: &SMatrix<f64, 3, N>) {
    for row in j.row_iter() {
        let v = row.transpose();
        a.syger(1.0, &v, &v, 1.0);
    }
}

/// Levenberg–Marquardt on the normal equations. Returns the final state, ‖r‖², iterations
/// (normal-equation evaluations), and whether a convergence test ended it.
fn minimise<const N: usize, M: Normal<N>>(
    model: &M,
    start: M::State,
    options: &FitOptions,
) -> (M::State, f64, u32, bool) {
    let Some((mut cost, mut a, mut g)) = model.normal(&start) else {
        return (start, f64::NAN, 1, false);
    };
    let mut x = start;
    let mut evaluations = 1u32;
    let max_evaluations = (options.patience * (N + 1)) as u32;
    let mut lambda = 1e-3;
    let mut nu = 2.0;
    loop {
        if cost == 0.0 {
            return (x, cost, evaluations, true);
        }
        // Jacobi scaling keeps the Cholesky well conditioned across mm, µT and mA·m² columns.
        let d = a.diagonal().map(|v| if v > 0.0 { v.sqrt() } else { 1.0 });
        let mut scaled = a;
        for i in 0..N {
            for j in 0..N {
                scaled[(i, j)] /= d[i] * d[j];
            }
            scaled[(i, i)] *= 1.0 + lambda;
        }
        let gs = g.component_div(&d);
        let Some(chol) = scaled.cholesky() else {
            lambda *= nu;
            nu *= 2.0;
            if evaluations >= max_evaluations || lambda > 1e16 {
                return (x, cost, evaluations, false);
            }
            continue;
        };
        let delta = -chol.solve(&gs).component_div(&d);
        let size = model.size(&x);
        if delta.norm() <= options.xtol * (size + options.xtol) {
            return (x, cost, evaluations, true);
        }
        let candidate = model.step(&x, &delta);
        evaluations += 1;
        // Predicted reduction of ‖r‖² by the damped Gauss–Newton model: δᵀ(λ·diag·δ − g)·…
        let predicted = -(2.0 * g.dot(&delta) + delta.dot(&(a * delta)));
        match model.normal(&candidate) {
            Some((new_cost, new_a, new_g)) if new_cost < cost => {
                let actual = cost - new_cost;
                let rho = if predicted > 0.0 { actual / predicted } else { 1.0 };
                x = candidate;
                let old = cost;
                (cost, a, g) = (new_cost, new_a, new_g);
                lambda *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                nu = 2.0;
                if actual <= options.ftol * old && predicted <= options.ftol * old {
                    return (x, cost, evaluations, true);
                }
            }
            _ => {
                lambda *= nu;
                nu *= 2.0;
            }
        }
        if evaluations >= max_evaluations || lambda > 1e16 {
            return (x, cost, evaluations, false);
        }
    }
}

fn report(geometry: &Geometry, cost: f64, evaluations: u32, converged: bool) -> FitReport {
    FitReport { rms_ut: (cost / (3 * geometry.len()) as f64).sqrt(), iterations: evaluations, evaluations, converged }
}

/// The 15-parameter fit by the direct solver (what [`crate::fit15`] runs by default).
pub(crate) fn fit15_direct(geometry: &Geometry, sample: &[Vec3], guess: &DualDipole, options: &FitOptions) -> Fit15 {
    let model = Model15 { geometry, sample };
    let (pose, cost, evaluations, converged) = minimise(&model, *guess, options);
    Fit15 { pose, report: report(geometry, cost, evaluations, converged && pose.is_finite()) }
}

/// The 9-parameter fit by the direct solver (what [`crate::fit9`] runs by default).
pub(crate) fn fit9_direct(
    geometry: &Geometry,
    sample: &[Vec3],
    structure: &Structure,
    guess: &RigidPose,
    options: &FitOptions,
) -> Fit9 {
    let model = Model9 { geometry, sample, structure };
    let (pose, cost, evaluations, converged) = minimise(&model, *guess, options);
    // Keep the rotation exactly orthogonal after the products of the steps.
    let mut rotation: Rotation3<f64> = pose.rotation;
    rotation.renormalize();
    Fit9 { pose: RigidPose { rotation, ..pose }, report: report(geometry, cost, evaluations, converged) }
}
