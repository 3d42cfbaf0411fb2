//! Gaze and torsion (paper Section V, and beyond it): a fixation on a known direction u⁽⁰⁾ gives
//! ⟨M⁽⁰⁾⟩; later A = M⁽ⁿ⁾⟨M⁽⁰⁾⟩⁻¹, projected to the nearest rotation, gives the gaze
//! u⁽ⁿ⁾ = A u⁽⁰⁾ and the torsion, the twist of A about the gaze axis (swing–twist).

use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

use crate::rotation::{nearest_rotation, quaternion};
use crate::{Mat3, Vec3};

/// A gaze reference: the mean moment matrix of a fixation and the direction fixated.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GazeReference {
    /// ⟨M⁽⁰⁾⟩, the mean of (m1, D, m2) over the fixation.
    pub m0: Mat3,
    /// u⁽⁰⁾, unit vector from the eye to the target, array frame.
    pub u0: Vec3,
    m0_inv: Mat3,
}

/// Gaze and torsion at one sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GazeResult {
    /// u⁽ⁿ⁾ = A u⁽⁰⁾, unit vector, array frame.
    pub gaze: Vec3,
    /// Twist of A about the gaze axis, degrees in (−180, 180], right-handed about the gaze.
    pub torsion_deg: f64,
    /// A projected to the nearest rotation.
    pub rotation: Rotation3<f64>,
}

impl GazeReference {
    /// The reference from the moment matrices of a fixation on direction `u0`.
    /// `None` when there are no samples, `u0` is zero or ⟨M⁽⁰⁾⟩ is singular.
    pub fn from_fixation(ms: &[Mat3], u0: Vec3) -> Option<Self> {
        if ms.is_empty() || !(u0.norm() > 0.0) {
            return None;
        }
        let m0 = ms.iter().sum::<Mat3>() / ms.len() as f64;
        let m0_inv = m0.try_inverse()?;
        Some(Self { m0, u0: u0.normalize(), m0_inv })
    }

    /// Gaze and torsion for moment matrix `m`.
    pub fn evaluate(&self, m: &Mat3) -> Option<GazeResult> {
        let rotation = nearest_rotation(&(m * self.m0_inv))?;
        Some(GazeResult {
            gaze: rotation * self.u0,
            torsion_deg: twist_angle(&rotation, &self.u0).to_degrees(),
            rotation,
        })
    }
}

/// The twist of rotation `a` about unit axis `axis`: `a` = swing · twist(axis), where the swing
/// turns about an axis perpendicular to `axis`. The same angle is the twist about `a·axis`
/// applied after the swing. Radians in (−π, π].
pub fn twist_angle(a: &Rotation3<f64>, axis: &Vec3) -> f64 {
    let q = quaternion(a);
    let along = q.imag().dot(axis);
    let angle = 2.0 * along.atan2(q.w);
    if angle > std::f64::consts::PI {
        angle - 2.0 * std::f64::consts::PI
    } else if angle <= -std::f64::consts::PI {
        angle + 2.0 * std::f64::consts::PI
    } else {
        angle
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::exp_so3;

    #[test]
    fn torsion_of_a_pure_twist_and_of_swing_then_twist() {
        let u0 = Vec3::new(0.0, 0.0, -1.0);
        let m0 = Mat3::new(2.6, 3.0, 0.4, 0.0, 18.0, 0.3, 0.0, 0.0, 1.2);
        let reference = GazeReference::from_fixation(&[m0], u0).unwrap();
        // Swing the gaze by 20° about x, then twist 3° about the new gaze.
        let swing = exp_so3(&(Vec3::x() * 20f64.to_radians()));
        let gaze = swing * u0;
        let twist = exp_so3(&(gaze * 3f64.to_radians()));
        let a = twist * swing;
        let out = reference.evaluate(&(a.matrix() * m0)).unwrap();
        assert!((out.gaze - gaze).norm() < 1e-12);
        assert!((out.torsion_deg - 3.0).abs() < 1e-9, "{}", out.torsion_deg);
        // A pure swing has no torsion.
        let out = reference.evaluate(&(swing.matrix() * m0)).unwrap();
        assert!(out.torsion_deg.abs() < 1e-9);
    }
}
