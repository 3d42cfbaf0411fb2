//! Uncertainties: the covariance σ²(JᵀJ)⁻¹ of either fit at a solution, whose square-rooted
//! diagonal is each parameter's standard deviation; evaluated at the truth it is the
//! Cramér–Rao bound for white Gaussian noise of σ per axis.

use nalgebra::{SMatrix, SVector};

use crate::fit::{jacobian9, jacobian15};
use crate::model::{DualDipole, Geometry, RigidPose};
use crate::structure::Structure;

/// Covariance of (r, B_geo, m1, D, m2) at `pose` for per-axis noise `sigma_ut`.
pub fn covariance15(geometry: &Geometry, pose: &DualDipole, sigma_ut: f64) -> Option<SMatrix<f64, 15, 15>> {
    let j = jacobian15(geometry, pose);
    let jtj: SMatrix<f64, 15, 15> = (j.transpose() * &j).fixed_view::<15, 15>(0, 0).into();
    Some(jtj.cholesky()?.inverse() * (sigma_ut * sigma_ut))
}

/// Covariance of (r, B_geo, φ) at `pose`, φ the rotation vector of a left perturbation
/// exp([φ]×)·U (rad, array frame).
pub fn covariance9(
    geometry: &Geometry,
    structure: &Structure,
    pose: &RigidPose,
    sigma_ut: f64,
) -> Option<SMatrix<f64, 9, 9>> {
    let j = jacobian9(geometry, structure, pose);
    let jtj: SMatrix<f64, 9, 9> = (j.transpose() * &j).fixed_view::<9, 9>(0, 0).into();
    Some(jtj.cholesky()?.inverse() * (sigma_ut * sigma_ut))
}

/// Square roots of a covariance's diagonal.
pub fn std_devs<const N: usize>(covariance: &SMatrix<f64, N, N>) -> SVector<f64, N> {
    covariance.diagonal().map(|v| v.max(0.0).sqrt())
}

/// Cramér–Rao bound (standard deviations) of the 15 parameters at `truth`.
pub fn cramer_rao15(geometry: &Geometry, truth: &DualDipole, sigma_ut: f64) -> Option<SVector<f64, 15>> {
    covariance15(geometry, truth, sigma_ut).map(|c| std_devs(&c))
}

/// Cramér–Rao bound (standard deviations) of the 9 parameters (r, B_geo, φ) at `truth`.
pub fn cramer_rao9(
    geometry: &Geometry,
    structure: &Structure,
    truth: &RigidPose,
    sigma_ut: f64,
) -> Option<SVector<f64, 9>> {
    covariance9(geometry, structure, truth, sigma_ut).map(|c| std_devs(&c))
}
