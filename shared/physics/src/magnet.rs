//! The assembly's real magnets as the configuration describes them (cylinders: diameter, length,
//! axial or diametral magnetisation), the polarisation their moments imply, the axis of each in
//! the intrinsic ξηζ frame, and their exact field (what the simulator produces).

use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

use crate::cylinder::cylinder_field_t;
use crate::error::{Error, invalid};
use crate::model::DualDipole;
use crate::{Mat3, Vec3};

/// The largest polarisation J = µ0·M a sintered Nd-Fe-B magnet reaches, T (N52 grades ≈ 1.45 T).
pub const MAX_POLARISATION_T: f64 = 1.5;

/// µ0·m/V in T for m in mA·m² and V in mm³ (4π·10⁻⁷ · 10⁻³ / 10⁻⁹).
const POLARISATION_T_PER_MAM2_PER_MM3: f64 = 4.0e-1 * std::f64::consts::PI;

/// How a cylinder is magnetised.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Magnetisation {
    /// Along the cylinder's axis: the axis is the moment's direction.
    Axial,
    /// Across the axis: the axis is `axis_xi`, perpendicular to the moment.
    Diametral,
}

/// `[assembly.m1_magnet]`, `[assembly.m2_magnet]`: one magnet, a uniformly magnetised cylinder.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MagnetSpec {
    /// Diameter, mm.
    pub diameter_mm: f64,
    /// Length along the axis (a stack of disks counts as one cylinder), mm.
    pub length_mm: f64,
    /// `axial` or `diametral`.
    pub magnetisation: Magnetisation,
    /// For a diametral magnet: the direction of the cylinder's axis in the assembly's ξηζ frame
    /// (its component along the moment is removed). Not allowed for an axial one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub axis_xi: Option<[f64; 3]>,
}

impl MagnetSpec {
    /// Volume, mm³.
    pub fn volume_mm3(&self) -> f64 {
        std::f64::consts::PI * 0.25 * self.diameter_mm * self.diameter_mm * self.length_mm
    }

    /// The polarisation J = µ0|m|/V a moment of `moment_mam2` implies in this cylinder, T.
    pub fn polarisation_t(&self, moment_mam2: f64) -> f64 {
        POLARISATION_T_PER_MAM2_PER_MM3 * moment_mam2 / self.volume_mm3()
    }

    /// Checks the numbers; `which` names the section in errors.
    pub(crate) fn validate(&self, which: &'static str) -> Result<(), Error> {
        for v in [self.diameter_mm, self.length_mm] {
            if !(v.is_finite() && v > 0.0 && v <= 50.0) {
                return Err(invalid(which, format!("diameter_mm and length_mm must be within (0, 50] mm; got {v}")));
            }
        }
        match (self.magnetisation, self.axis_xi) {
            (Magnetisation::Axial, Some(_)) => {
                Err(invalid(which, "axis_xi is for a diametral magnet; an axial one's axis is its moment"))
            }
            (Magnetisation::Diametral, None) => Err(invalid(
                which,
                "a diametral magnet needs axis_xi = [ξ, η, ζ], the direction of its cylinder axis in the assembly frame",
            )),
            (Magnetisation::Diametral, Some(a)) if !(a.iter().all(|v| v.is_finite()) && Vec3::from(a).norm() > 0.0) => {
                Err(invalid(which, "axis_xi must be a finite, non-zero vector"))
            }
            _ => Ok(()),
        }
    }

    /// The unit axis in the ξηζ frame for a moment of intrinsic direction `moment_xi`: the moment's
    /// direction (axial), or `axis_xi` with its component along the moment removed (diametral).
    /// `None` when a diametral axis is parallel to the moment.
    pub fn axis_in_frame(&self, moment_xi: &Vec3) -> Option<Vec3> {
        let u = moment_xi.try_normalize(0.0)?;
        match (self.magnetisation, self.axis_xi) {
            (Magnetisation::Diametral, Some(a)) => {
                let a = Vec3::from(a);
                (a - u * u.dot(&a)).try_normalize(1e-6 * a.norm())
            }
            _ => Some(u),
        }
    }
}

/// The two real magnets, as the simulator's exact field sees them.
#[derive(Clone, Debug, PartialEq)]
pub struct RealMagnets {
    specs: [MagnetSpec; 2],
    /// Each cylinder's axis in the ξηζ frame.
    axes_xi: [Vec3; 2],
}

impl RealMagnets {
    /// The magnets `specs` on an assembly of structure `structure` (columns m1, D, m2).
    pub fn new(specs: [MagnetSpec; 2], structure: &Mat3) -> Result<Self, Error> {
        let axes_xi = axes_in_frame(&specs, structure)?;
        Ok(Self { specs, axes_xi })
    }

    /// The exact field at `point_mm`, µT: the ambient field plus both cylinders, each centred where
    /// the state puts its dipole, polarised along its moment, its axis rotated by `rotation` (the
    /// intrinsic frame → the array frame).
    pub fn field_ut(&self, state: &DualDipole, rotation: &Rotation3<f64>, point_mm: &Vec3) -> Vec3 {
        let magnets = [(state.r_mm, state.m1_mam2), (state.r2_mm(), state.m2_mam2)];
        let mut b = state.b_geo_ut;
        for ((centre, m), (spec, axis_xi)) in magnets.iter().zip(self.specs.iter().zip(&self.axes_xi)) {
            let polarisation = m * (POLARISATION_T_PER_MAM2_PER_MM3 / spec.volume_mm3());
            let axis = rotation * axis_xi;
            b += cylinder_field_t(&polarisation, &axis, spec.diameter_mm, spec.length_mm, &(point_mm - centre)) * 1e6;
        }
        b
    }
}

/// Each magnet's unit axis in the ξηζ frame of `structure`.
pub(crate) fn axes_in_frame(specs: &[MagnetSpec; 2], structure: &Mat3) -> Result<[Vec3; 2], Error> {
    let axis = |i: usize, what: &'static str| {
        specs[i].axis_in_frame(&structure.column(2 * i).into()).ok_or_else(|| {
            invalid(what, "axis_xi is parallel to the magnet's moment: a diametral axis must be across it")
        })
    };
    Ok([axis(0, "m1_magnet")?, axis(1, "m2_magnet")?])
}
