//! The shipped defaults (`defaults.toml`) and the configuration a user may replace: the sensor
//! array, the assembly's structure and the reference pose, parsed from TOML text.

use serde::Deserialize;

use crate::error::{Error, invalid};
use crate::model::{DualDipole, Geometry, RigidPose};
use crate::rotation::EulerZxz;
use crate::{Mat3, Vec3};

/// The TOML text of the shipped defaults.
pub const DEFAULTS_TOML: &str = include_str!("../defaults.toml");

/// The whole configuration file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The sensors.
    pub array: SensorArray,
    /// The magnet assembly.
    pub assembly: Assembly,
    /// The reference pose of the assembly.
    pub reference_pose: ReferencePose,
}

/// `[array]`: sensor positions and noise.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SensorArray {
    /// Per-axis noise σ, µT.
    pub noise_ut: f64,
    /// Sensor positions, mm.
    pub sensors_mm: Vec<[f64; 3]>,
}

/// `[assembly]`: the rigid triplet in its intrinsic frame.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Assembly {
    /// |m1|, mA·m².
    pub m1_mam2: f64,
    /// |m2|, mA·m².
    pub m2_mam2: f64,
    /// |D|, mm.
    pub d_mm: f64,
    /// Angle between m1 and D, degrees.
    pub alpha_deg: f64,
    /// Azimuth of m2 in the ξη plane, degrees.
    pub beta_deg: f64,
    /// Polar angle of m2 from ζ, degrees.
    pub gamma_deg: f64,
}

/// `[reference_pose]`.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ReferencePose {
    /// Position of m1, mm.
    pub r_mm: [f64; 3],
    /// Ambient field, µT.
    pub b_geo_ut: [f64; 3],
    /// z-x-z Euler angles (θ, φ, ψ), mrad.
    pub euler_mrad: [f64; 3],
}

impl Config {
    /// The shipped defaults.
    pub fn defaults() -> Self {
        Self::from_toml(DEFAULTS_TOML).expect("the shipped defaults.toml parses")
    }

    /// Parses and validates a configuration.
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        let config: Config = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        config.geometry()?;
        config.assembly.structure()?;
        Ok(config)
    }

    /// The sensor geometry.
    pub fn geometry(&self) -> Result<Geometry, Error> {
        Geometry::new(self.array.sensors_mm.iter().map(|p| Vec3::from(*p)).collect(), self.array.noise_ut)
    }

    /// The reference pose as a rigid pose.
    pub fn reference_rigid_pose(&self) -> RigidPose {
        let [t, p, s] = self.reference_pose.euler_mrad.map(|v| v * 1e-3);
        RigidPose {
            r_mm: self.reference_pose.r_mm.into(),
            b_geo_ut: self.reference_pose.b_geo_ut.into(),
            rotation: EulerZxz { theta_rad: t, phi_rad: p, psi_rad: s }.to_rotation(),
        }
    }

    /// The reference pose as a 15-parameter state.
    pub fn reference_dual(&self) -> Result<DualDipole, Error> {
        Ok(self.reference_rigid_pose().to_dual(&self.assembly.structure()?))
    }
}

impl Assembly {
    /// The upper-triangular structure matrix R of the assembly (paper eq. 4).
    pub fn structure(&self) -> Result<Mat3, Error> {
        for (what, v) in [("m1_mam2", self.m1_mam2), ("m2_mam2", self.m2_mam2), ("d_mm", self.d_mm)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(invalid(what, format!("{v} given; must be positive")));
            }
        }
        if self.m2_mam2 > self.m1_mam2 {
            return Err(invalid("m2_mam2", "m1 is the stronger dipole by definition: need m2_mam2 <= m1_mam2"));
        }
        let (a, b, g) = (self.alpha_deg.to_radians(), self.beta_deg.to_radians(), self.gamma_deg.to_radians());
        if !(a.sin() > 1e-3) {
            return Err(invalid(
                "alpha_deg",
                format!("{} given; need 0 < α < 180 (D must not be parallel to m1)", self.alpha_deg),
            ));
        }
        if !(g.cos().abs() > 1e-3) {
            return Err(invalid(
                "gamma_deg",
                format!("{} given; γ = 90 puts m2 in the plane of m1 and D", self.gamma_deg),
            ));
        }
        Ok(Mat3::new(
            self.m1_mam2,
            self.d_mm * a.cos(),
            self.m2_mam2 * g.sin() * b.cos(),
            0.0,
            self.d_mm * a.sin(),
            self.m2_mam2 * g.sin() * b.sin(),
            0.0,
            0.0,
            self.m2_mam2 * g.cos(),
        ))
    }
}
