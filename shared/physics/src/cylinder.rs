//! The exact field of a uniformly magnetised solid cylinder, any direction of magnetisation: the
//! axial part by Derby & Olbert (Am. J. Phys. 78, 229, 2010), the transverse part by Caciagli et al.
//! (JMMM 456, 423, 2018), both through Bulirsch's `cel`, as ported from Magpylib by the `magba` crate.
//!
//! The field of a uniformly magnetised body depends on its polarisation J and on lengths only
//! through their ratios, so any one length unit works; the result is in the unit of J (T).

use magba::fields::cylinder_B;
use nalgebra::{Point3, UnitQuaternion};

use crate::Vec3;

/// The field, T, at `offset` (field point − the cylinder's centre) of a cylinder of `diameter`
/// and `length` (the same length unit as `offset`) whose axis is the unit vector `axis` and whose
/// polarisation is `polarisation_t` (T), all in one frame. On the rim itself (a line of
/// singularity) the field is returned as zero, Magpylib's convention.
pub fn cylinder_field_t(polarisation_t: &Vec3, axis: &Vec3, diameter: f64, length: f64, offset: &Vec3) -> Vec3 {
    // The cylinder's local frame has its axis along z; J is given to magba in that frame.
    let orientation = UnitQuaternion::rotation_between(&Vec3::z(), axis)
        .unwrap_or_else(|| UnitQuaternion::from_axis_angle(&Vec3::x_axis(), std::f64::consts::PI));
    let local_polarisation = orientation.inverse() * polarisation_t;
    let local = orientation.inverse() * offset;
    let radius = 0.5 * diameter;
    let r = local.xy().norm();
    let field = |p: Vec3| {
        orientation
            * cylinder_B(
                Point3::from(p),
                Point3::origin(),
                UnitQuaternion::identity(),
                local_polarisation,
                diameter,
                length,
            )
    };
    let on_rim = (local.z.abs() - 0.5 * length).abs() <= 1e-12 * length;
    if (r / radius - 1.0).abs() < RIM_RADIUS_BAND && !on_rim {
        // At the rim radius the elliptic kernel divides 0 by 0 (magba returns NaN) although the
        // field is smooth there off the faces: the mean of two points just inside and outside,
        // whose error is second order in the step (≈1e-14 relative).
        let (x, y) = if r > 0.0 { (local.x / r, local.y / r) } else { (1.0, 0.0) };
        let radial = Vec3::new(x, y, 0.0) * (RIM_STEP * radius);
        let at = Vec3::new(x * radius, y * radius, local.z);
        return (field(at - radial) + field(at + radial)) * 0.5;
    }
    field(local)
}

/// Points closer than this (relative) to the rim radius are evaluated by [`RIM_STEP`] nudges.
const RIM_RADIUS_BAND: f64 = 1e-9;
/// The relative radial step either side of the rim radius.
const RIM_STEP: f64 = 1e-7;
