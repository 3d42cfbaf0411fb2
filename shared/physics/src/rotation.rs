//! Rotations: SO(3) exponential and its left Jacobian (for rotation-vector increments),
//! the z-x-z Euler angles θ, φ, ψ we report, quaternions and the nearest rotation to a matrix.

use nalgebra::{Rotation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::{Mat3, Vec3};

/// [v]×, the matrix with [v]× w = v × w.
#[inline]
pub fn skew(v: &Vec3) -> Mat3 {
    Mat3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// exp([φ]×), the rotation by |φ| about φ/|φ|.
#[inline]
pub fn exp_so3(phi: &Vec3) -> Rotation3<f64> {
    Rotation3::new(*phi)
}

/// log of a rotation: the rotation vector φ with exp([φ]×) = u, |φ| ≤ π. Stable near the
/// identity (it goes through the quaternion, not the trace).
pub fn log_so3(u: &Rotation3<f64>) -> Vec3 {
    let q = quaternion(u);
    let v = q.imag();
    let s = v.norm();
    if s < 1e-300 {
        return Vec3::zeros();
    }
    v * (2.0 * s.atan2(q.w) / s)
}

/// The left Jacobian J_l(φ) of SO(3): exp([φ + δ]×) ≈ exp([J_l(φ) δ]×) · exp([φ]×).
/// It makes ∂(exp([φ]×) U₀ v)/∂φ = −[exp([φ]×) U₀ v]× J_l(φ), exact for any φ with |φ| < π.
pub fn left_jacobian(phi: &Vec3) -> Mat3 {
    let theta2 = phi.norm_squared();
    let k = skew(phi);
    if theta2 < 1e-10 {
        // Series to second order; the neglected terms are below f64 resolution here.
        return Mat3::identity() + k * 0.5 + k * k * (1.0 / 6.0);
    }
    let theta = theta2.sqrt();
    let a = (1.0 - theta.cos()) / theta2;
    let b = (theta - theta.sin()) / (theta2 * theta);
    Mat3::identity() + k * a + k * k * b
}

/// The rotation closest to `a` in the Frobenius norm (its orthogonal polar factor with det +1).
/// Returns `None` for a matrix with non-finite entries.
pub fn nearest_rotation(a: &Mat3) -> Option<Rotation3<f64>> {
    if !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = a.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut d = Mat3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    Some(Rotation3::from_matrix_unchecked(u * d * v_t))
}

/// z-x-z (proper, "x-convention") Euler angles: U = Rz(φ) · Rx(θ) · Rz(ψ).
/// θ ∈ [0, π] is the nutation; φ, ψ ∈ (−π, π]. At θ = 0 or π (gimbal lock) ψ is set to 0.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EulerZxz {
    /// Nutation θ, rad.
    pub theta_rad: f64,
    /// First rotation about z, φ, rad.
    pub phi_rad: f64,
    /// Last rotation about z, ψ, rad.
    pub psi_rad: f64,
}

impl EulerZxz {
    /// The angles of rotation `u`.
    pub fn from_rotation(u: &Rotation3<f64>) -> Self {
        let m = u.matrix();
        let theta = m[(2, 2)].clamp(-1.0, 1.0).acos();
        let s = theta.sin();
        if s.abs() < 1e-12 {
            // Only φ ± ψ is defined: put it all in φ.
            let phi = m[(1, 0)].atan2(m[(0, 0)]);
            return Self { theta_rad: theta, phi_rad: phi, psi_rad: 0.0 };
        }
        Self { theta_rad: theta, phi_rad: m[(0, 2)].atan2(-m[(1, 2)]), psi_rad: m[(2, 0)].atan2(m[(2, 1)]) }
    }

    /// The rotation Rz(φ) · Rx(θ) · Rz(ψ).
    pub fn to_rotation(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vec3::z_axis(), self.phi_rad)
            * Rotation3::from_axis_angle(&Vec3::x_axis(), self.theta_rad)
            * Rotation3::from_axis_angle(&Vec3::z_axis(), self.psi_rad)
    }
}

/// The unit quaternion of `u`, with w ≥ 0 so that the sign is unique.
pub fn quaternion(u: &Rotation3<f64>) -> UnitQuaternion<f64> {
    let q = UnitQuaternion::from_rotation_matrix(u);
    if q.w < 0.0 { UnitQuaternion::new_unchecked(-q.into_inner()) } else { q }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_round_trip() {
        for (t, p, s) in [(2.279, 0.462, -0.305), (0.3, -2.9, 3.0), (3.0, 1.0, -1.0)] {
            let e = EulerZxz { theta_rad: t, phi_rad: p, psi_rad: s };
            let back = EulerZxz::from_rotation(&e.to_rotation());
            assert!(
                (back.theta_rad - t).abs() < 1e-12
                    && (back.phi_rad - p).abs() < 1e-12
                    && (back.psi_rad - s).abs() < 1e-12,
                "{back:?}"
            );
        }
    }

    #[test]
    fn left_jacobian_matches_finite_differences() {
        let phi = Vec3::new(0.7, -1.1, 0.4);
        let v = Vec3::new(0.3, 2.0, -1.0);
        let analytic = -skew(&(exp_so3(&phi) * v)) * left_jacobian(&phi);
        let h = 1e-6;
        for j in 0..3 {
            let mut e = Vec3::zeros();
            e[j] = h;
            let num = (exp_so3(&(phi + e)) * v - exp_so3(&(phi - e)) * v) / (2.0 * h);
            assert!((num - analytic.column(j)).norm() < 1e-8, "column {j}");
        }
    }

    #[test]
    fn nearest_rotation_of_a_scaled_rotation_is_the_rotation() {
        let u = exp_so3(&Vec3::new(0.2, 0.5, -0.9));
        let back = nearest_rotation(&(u.matrix() * 1.7)).unwrap();
        assert!((back.matrix() - u.matrix()).norm() < 1e-12);
    }
}
