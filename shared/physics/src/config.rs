//! The shipped defaults (`defaults.toml`) and the configuration a user may replace: the sensor
//! array, the assembly's structure, its magnets and field model, and the reference pose, parsed
//! from TOML text.

use serde::Deserialize;

use crate::error::{Error, invalid};
use crate::field_model::{FieldModel, ModelName};
use crate::magnet::{Imperfection, MAX_POLARISATION_T, MagnetSpec, RealAssembly, RealMagnets};
use crate::model::{DualDipole, Geometry, RigidPose};
use crate::rotation::EulerZxz;
use crate::structure::MIN_NON_COPLANARITY;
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
    /// The field model of the fits; `finite` when both magnets are described, else `dipole`.
    #[serde(default)]
    pub model: Option<ModelName>,
    /// The first magnet's cylinder (absent: a point dipole).
    #[serde(default)]
    pub m1_magnet: Option<MagnetSpec>,
    /// The second magnet's cylinder.
    #[serde(default)]
    pub m2_magnet: Option<MagnetSpec>,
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

    /// The shipped defaults' TOML with the array's `sensors_mm` replaced by `sensors_mm` (a
    /// configuration file for another array of the same assembly, e.g. for `--geometry`).
    pub fn defaults_toml_with_sensors(sensors_mm: &[[f64; 3]]) -> String {
        let start = DEFAULTS_TOML.find("sensors_mm = [").expect("the shipped defaults list sensors_mm");
        let end = start + DEFAULTS_TOML[start..].find("\n]").expect("sensors_mm's list ends") + 2;
        let rows: Vec<String> = sensors_mm.iter().map(|p| format!("[{}, {}, {}]", p[0], p[1], p[2])).collect();
        format!("{}sensors_mm = [{}]{}", &DEFAULTS_TOML[..start], rows.join(", "), &DEFAULTS_TOML[end..])
    }

    /// Parses and validates a configuration.
    pub fn from_toml(text: &str) -> Result<Self, Error> {
        let config: Config = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        config.geometry()?;
        config.assembly.structure()?;
        Ok(config)
    }

    /// The sensor geometry, with the assembly's field model.
    pub fn geometry(&self) -> Result<Geometry, Error> {
        let geometry =
            Geometry::new(self.array.sensors_mm.iter().map(|p| Vec3::from(*p)).collect(), self.array.noise_ut)?;
        Ok(geometry.with_field_model(self.assembly.field_model()?))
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
    /// Both magnets' cylinders, when the configuration describes them.
    pub fn magnet_specs(&self) -> Result<Option<[MagnetSpec; 2]>, Error> {
        match (&self.m1_magnet, &self.m2_magnet) {
            (Some(a), Some(b)) => {
                a.validate("m1_magnet")?;
                b.validate("m2_magnet")?;
                Ok(Some([a.clone(), b.clone()]))
            }
            (None, None) => Ok(None),
            _ => Err(invalid(
                "m1_magnet",
                "describe both magnets ([assembly.m1_magnet] and [assembly.m2_magnet]) or neither",
            )),
        }
    }

    /// The field model the fits use: `model` if given, else `finite` when the magnets are described.
    pub fn field_model(&self) -> Result<FieldModel, Error> {
        let specs = self.magnet_specs()?;
        match (self.model, specs) {
            (Some(ModelName::Dipole), _) | (None, None) => Ok(FieldModel::dipole()),
            (Some(ModelName::Finite) | None, Some(specs)) => FieldModel::finite(&specs, &self.structure()?),
            (Some(ModelName::Finite), None) => Err(invalid(
                "model",
                "\"finite\" needs the magnets' shapes: add [assembly.m1_magnet] and [assembly.m2_magnet]",
            )),
        }
    }

    /// The real magnets (what the simulator's exact field is made of), when described.
    pub fn real_magnets(&self) -> Result<Option<RealMagnets>, Error> {
        self.magnet_specs()?.map(|specs| RealMagnets::new(specs, &self.structure()?)).transpose()
    }

    /// The real magnets with `imperfections` (what the simulator's exact field is made of), when
    /// described.
    pub fn real_assembly(&self, imperfections: &[Imperfection; 2]) -> Result<Option<RealAssembly>, Error> {
        self.magnet_specs()?.map(|specs| RealAssembly::new(specs, &self.structure()?, imperfections)).transpose()
    }

    /// One line per magnet: its cylinder and the polarisation J = µ0|m|/V its moment implies, with
    /// a warning where J is beyond what Nd-Fe-B reaches. Empty without magnet geometry.
    pub fn magnet_notes(&self) -> Vec<String> {
        let Ok(Some(specs)) = self.magnet_specs() else { return Vec::new() };
        [("m1", self.m1_mam2), ("m2", self.m2_mam2)]
            .iter()
            .zip(&specs)
            .map(|((name, moment), spec)| {
                let j = spec.polarisation_t(*moment);
                let mut line = format!(
                    "{name}: {} × {} mm cylinder, {:?} magnetisation, |m| = {moment} mA·m² → J = {j:.3} T",
                    spec.diameter_mm, spec.length_mm, spec.magnetisation
                )
                .replace("Axial", "axial")
                .replace("Diametral", "diametral");
                if j > MAX_POLARISATION_T {
                    line.push_str(&format!(
                        " — WARNING: beyond the ≈{MAX_POLARISATION_T} T Nd-Fe-B can have; check the moment or the size"
                    ));
                }
                line
            })
            .collect()
    }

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
        if !(a.sin() > MIN_NON_COPLANARITY) {
            return Err(invalid(
                "alpha_deg",
                format!("{} given; need 0 < α < 180 (D must not be parallel to m1)", self.alpha_deg),
            ));
        }
        if !(g.cos().abs() > MIN_NON_COPLANARITY) {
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
