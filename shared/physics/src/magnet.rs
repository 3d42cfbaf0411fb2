//! The assembly's real magnets as the configuration describes them (cylinders: diameter, length,
//! axial or diametral magnetisation), the polarisation their moments imply, the axis of each in
//! the intrinsic ξηζ frame, their imperfections (a magnetisation tilted off the axis, a strength
//! off nominal) and their exact field (what the simulator produces).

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

/// One magnet's departure from its nominal magnetisation: the moment tilted by `tilt_deg` from its
/// nominal direction (an axial magnet's: the cylinder axis) towards the azimuth `tilt_azimuth_deg`,
/// and its size scaled by `strength`. The azimuth is measured about the nominal direction u from
/// e₁ = the part of D across u, towards e₂ = u × e₁ (both in the assembly frame), so it means the
/// same whatever the assembly's pose.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Imperfection {
    /// Angle between the moment and its nominal direction, degrees.
    pub tilt_deg: f64,
    /// Direction of the tilt about the nominal direction, degrees.
    pub tilt_azimuth_deg: f64,
    /// |m| / nominal |m|.
    pub strength: f64,
}

impl Default for Imperfection {
    fn default() -> Self {
        Self::IDEAL
    }
}

/// The largest magnetisation tilt accepted, degrees: production tolerances are ≤ 5°, 0–7° seen.
pub const MAX_TILT_DEG: f64 = 30.0;
/// The strength factors accepted: remanence and thickness tolerances are a few percent.
pub const STRENGTH_RANGE: std::ops::RangeInclusive<f64> = 0.5..=1.5;

impl Imperfection {
    /// A magnet magnetised exactly as nominal.
    pub const IDEAL: Imperfection = Imperfection { tilt_deg: 0.0, tilt_azimuth_deg: 0.0, strength: 1.0 };

    /// Checks the ranges; `which` names the magnet in errors.
    pub fn validate(&self, which: &'static str) -> Result<(), Error> {
        if !(self.tilt_deg.is_finite() && (0.0..=MAX_TILT_DEG).contains(&self.tilt_deg)) {
            return Err(invalid(which, format!("tilt_deg = {} given; allowed 0–{MAX_TILT_DEG}", self.tilt_deg)));
        }
        if !(self.tilt_azimuth_deg.is_finite() && self.tilt_azimuth_deg.abs() <= 360.0) {
            return Err(invalid(
                which,
                format!("tilt_azimuth_deg = {} given; allowed −360–360", self.tilt_azimuth_deg),
            ));
        }
        if !(self.strength.is_finite() && STRENGTH_RANGE.contains(&self.strength)) {
            return Err(invalid(
                which,
                format!(
                    "strength = {} given; allowed {}–{}",
                    self.strength,
                    STRENGTH_RANGE.start(),
                    STRENGTH_RANGE.end()
                ),
            ));
        }
        Ok(())
    }

    /// True for a magnet exactly as nominal.
    pub fn is_ideal(&self) -> bool {
        self.tilt_deg == 0.0 && self.strength == 1.0
    }

    /// The real moment of a magnet whose nominal moment is `moment` on an assembly of separation
    /// `d` (both in one frame).
    pub fn moment(&self, moment: &Vec3, d: &Vec3) -> Vec3 {
        let Some(u) = moment.try_normalize(0.0) else { return *moment };
        let across = d - u * u.dot(d);
        let e1 =
            across.try_normalize(1e-9).unwrap_or_else(|| u.cross(&Vec3::x()).try_normalize(1e-9).unwrap_or(Vec3::y()));
        let e2 = u.cross(&e1);
        let (t, a) = (self.tilt_deg.to_radians(), self.tilt_azimuth_deg.to_radians());
        (u * t.cos() + (e1 * a.cos() + e2 * a.sin()) * t.sin()) * (self.strength * moment.norm())
    }
}

/// An assembly of imperfect magnets: its true structure and each cylinder's axis, both in the
/// intrinsic frame of the TRUE triplet (QR of the real m1, D, m2), and the rotation from that
/// frame to the nominal one (the assembly's rotation is then U_nominal · `to_nominal`).
#[derive(Clone, Debug, PartialEq)]
pub struct RealAssembly {
    /// The real magnets (their axes in the true intrinsic frame).
    pub magnets: RealMagnets,
    /// R of the real triplet (upper triangular).
    pub structure: Mat3,
    /// Each cylinder's unit axis in the true intrinsic frame.
    pub axes_xi: [Vec3; 2],
    /// True intrinsic frame → nominal intrinsic frame.
    pub to_nominal: Rotation3<f64>,
}

impl RealAssembly {
    /// The magnets `specs` on an assembly of nominal structure `nominal`, each with its
    /// imperfection. Ideal magnets give the nominal structure exactly (`to_nominal` = I).
    pub fn new(specs: [MagnetSpec; 2], nominal: &Mat3, imperfections: &[Imperfection; 2]) -> Result<Self, Error> {
        let nominal_axes = axes_in_frame(&specs, nominal)?;
        let (structure, to_nominal) = real_triplet(nominal, imperfections)?;
        let axes_xi = nominal_axes.map(|a| to_nominal.inverse() * a);
        Ok(Self { magnets: RealMagnets { specs, axes_xi }, structure, axes_xi, to_nominal })
    }
}

/// R of the real triplet of an assembly of nominal structure `nominal` whose magnets have
/// `imperfections`, and its frame's rotation to the nominal frame (I for ideal magnets, whose R is
/// `nominal` exactly).
pub fn real_triplet(nominal: &Mat3, imperfections: &[Imperfection; 2]) -> Result<(Mat3, Rotation3<f64>), Error> {
    imperfections[0].validate("m1 imperfection")?;
    imperfections[1].validate("m2 imperfection")?;
    if imperfections.iter().all(Imperfection::is_ideal) {
        return Ok((*nominal, Rotation3::identity()));
    }
    let d: Vec3 = nominal.column(1).into();
    let m = |i: usize| imperfections[i].moment(&nominal.column(2 * i).into(), &d);
    let qr = crate::structure::qr(&Mat3::from_columns(&[m(0), d, m(1)]))
        .ok_or_else(|| invalid("imperfection", "the real triplet (m1, D, m2) is coplanar"))?;
    Ok((qr.r, qr.q))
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

    /// Each cylinder's unit axis in the intrinsic frame.
    pub fn axes_xi(&self) -> [Vec3; 2] {
        self.axes_xi
    }

    /// The exact field at `point_mm`, µT: the ambient field plus both cylinders, each centred where
    /// the state puts its dipole, polarised along its moment (which need not be along its axis),
    /// its axis rotated by `rotation` (the intrinsic frame → the array frame).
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
