//! The forward model: point-dipole fields, their derivatives, the 15-parameter state
//! `DualDipole` (r, B_geo, m1, D, m2), the 9-parameter `RigidPose`, and the sensor `Geometry`
//! with the field model its fits use.

use nalgebra::{Rotation3, SVector};
use serde::{Deserialize, Serialize};

use crate::error::{Error, invalid};
use crate::field_model::FieldModel;
use crate::structure::Structure;
use crate::{Mat3, Vec3};

/// µ0/4π in the API's units: B[µT] = 1e5 · (3(m·û)û − m) / |d|³ with d in mm, m in mA·m².
pub const DIPOLE_CONSTANT: f64 = 1e5;

/// The field tensor G(d), B = G·m for a dipole m seen from offset d (field point − dipole).
#[inline]
pub fn dipole_tensor(d: &Vec3) -> Mat3 {
    let r2 = d.norm_squared();
    let inv_r = 1.0 / r2.sqrt();
    let inv_r3 = inv_r * inv_r * inv_r;
    let c3 = DIPOLE_CONSTANT * inv_r3;
    let c5 = 3.0 * c3 / r2;
    let mut g = d * d.transpose() * c5;
    g[(0, 0)] -= c3;
    g[(1, 1)] -= c3;
    g[(2, 2)] -= c3;
    g
}

/// The field of dipole `m` at offset `d` (field point − dipole position).
#[inline]
pub fn dipole_field(m: &Vec3, d: &Vec3) -> Vec3 {
    let r2 = d.norm_squared();
    let inv_r = 1.0 / r2.sqrt();
    let inv_r3 = inv_r * inv_r * inv_r;
    let md = m.dot(d);
    (d * (3.0 * md / r2) - m) * (DIPOLE_CONSTANT * inv_r3)
}

/// ∂B/∂d of `dipole_field(m, d)`; the matrix is symmetric:
/// c/|d|⁵ · [3(d mᵀ + m dᵀ + (m·d) I) − 15 (m·d) d dᵀ/|d|²].
#[inline]
pub fn dipole_field_gradient(m: &Vec3, d: &Vec3) -> Mat3 {
    let r2 = d.norm_squared();
    let inv_r = 1.0 / r2.sqrt();
    let inv_r5 = inv_r * inv_r * inv_r / r2;
    let c = DIPOLE_CONSTANT * inv_r5;
    let md = m.dot(d);
    let dm = d * m.transpose();
    let mut j = (dm + dm.transpose()) * (3.0 * c) - d * d.transpose() * (15.0 * c * md / r2);
    let diag = 3.0 * c * md;
    j[(0, 0)] += diag;
    j[(1, 1)] += diag;
    j[(2, 2)] += diag;
    j
}

/// The 15-parameter state: m1 at r, m2 at r + D, and the uniform ambient field.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DualDipole {
    /// Position of m1, mm.
    pub r_mm: Vec3,
    /// Uniform ambient field, µT.
    pub b_geo_ut: Vec3,
    /// First (stronger) dipole, mA·m².
    pub m1_mam2: Vec3,
    /// Position of m2 relative to m1, mm.
    pub d_mm: Vec3,
    /// Second dipole, mA·m².
    pub m2_mam2: Vec3,
}

impl DualDipole {
    /// Position of m2, mm.
    pub fn r2_mm(&self) -> Vec3 {
        self.r_mm + self.d_mm
    }

    /// The twin that produces the same field: (m2, m1, −D, r + D).
    pub fn twin(&self) -> Self {
        Self {
            r_mm: self.r_mm + self.d_mm,
            b_geo_ut: self.b_geo_ut,
            m1_mam2: self.m2_mam2,
            d_mm: -self.d_mm,
            m2_mam2: self.m1_mam2,
        }
    }

    /// Label by strength: the stronger dipole is m1. Returns the state and whether it swapped.
    pub fn labelled_by_strength(&self) -> (Self, bool) {
        if self.m1_mam2.norm() >= self.m2_mam2.norm() { (*self, false) } else { (self.twin(), true) }
    }

    /// Label by continuity: swap when D·D_prev < 0. Returns the state and whether it swapped.
    pub fn labelled_by_continuity(&self, previous_d_mm: &Vec3) -> (Self, bool) {
        if self.d_mm.dot(previous_d_mm) < 0.0 { (self.twin(), true) } else { (*self, false) }
    }

    /// M = (m1, D, m2) as columns (paper eq. 2).
    pub fn moment_matrix(&self) -> Mat3 {
        Mat3::from_columns(&[self.m1_mam2, self.d_mm, self.m2_mam2])
    }

    /// The field of two point dipoles at `p_mm`, µT (a geometry's [`Geometry::predict`] uses its
    /// field model instead).
    pub fn field_at(&self, p_mm: &Vec3) -> Vec3 {
        self.b_geo_ut
            + dipole_field(&self.m1_mam2, &(p_mm - self.r_mm))
            + dipole_field(&self.m2_mam2, &(p_mm - self.r_mm - self.d_mm))
    }

    /// The parameter vector (r, B_geo, m1, D, m2).
    pub fn to_vector(&self) -> SVector<f64, 15> {
        let mut x = SVector::<f64, 15>::zeros();
        for (i, v) in [self.r_mm, self.b_geo_ut, self.m1_mam2, self.d_mm, self.m2_mam2].iter().enumerate() {
            x.fixed_rows_mut::<3>(3 * i).copy_from(v);
        }
        x
    }

    /// Inverse of [`DualDipole::to_vector`].
    pub fn from_vector(x: &SVector<f64, 15>) -> Self {
        let v = |i: usize| Vec3::from(x.fixed_rows::<3>(3 * i));
        Self { r_mm: v(0), b_geo_ut: v(1), m1_mam2: v(2), d_mm: v(3), m2_mam2: v(4) }
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.to_vector().iter().all(|v| v.is_finite())
    }
}

/// The 9-parameter state: position, ambient field and the rotation U of a known structure,
/// (m1, D, m2) = U·⟨R⟩. U maps the intrinsic ξηζ frame to the array frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidPose {
    /// Position of m1, mm.
    pub r_mm: Vec3,
    /// Uniform ambient field, µT.
    pub b_geo_ut: Vec3,
    /// Intrinsic frame → array frame.
    pub rotation: Rotation3<f64>,
}

impl RigidPose {
    /// The 15-parameter state this pose gives for structure `r` (upper triangular ⟨R⟩).
    pub fn to_dual(&self, structure: &Mat3) -> DualDipole {
        let m = self.rotation.matrix() * structure;
        DualDipole {
            r_mm: self.r_mm,
            b_geo_ut: self.b_geo_ut,
            m1_mam2: m.column(0).into(),
            d_mm: m.column(1).into(),
            m2_mam2: m.column(2).into(),
        }
    }
}

/// The sensor array: K three-axis sensors at known positions, with a per-axis noise level, and
/// the field model of the magnets they see.
#[derive(Clone, Debug, PartialEq)]
pub struct Geometry {
    sensors_mm: Vec<Vec3>,
    noise_ut: f64,
    field: FieldModel,
}

/// Fewest sensors for which the 15-parameter problem is determined (3K ≥ 15).
pub const MIN_SENSORS: usize = 5;

impl Geometry {
    /// A geometry from sensor positions (mm) and the per-axis noise σ (µT), with point dipoles.
    pub fn new(sensors_mm: Vec<Vec3>, noise_ut: f64) -> Result<Self, Error> {
        if sensors_mm.len() < MIN_SENSORS {
            return Err(invalid(
                "sensors_mm",
                format!("{} sensors given; at least {MIN_SENSORS} are needed for 15 parameters", sensors_mm.len()),
            ));
        }
        if let Some(i) = sensors_mm.iter().position(|s| !s.iter().all(|v| v.is_finite())) {
            return Err(invalid("sensors_mm", format!("sensor {i} has a non-finite coordinate")));
        }
        if !(noise_ut.is_finite() && noise_ut > 0.0) {
            return Err(invalid("noise_ut", format!("{noise_ut} given; must be a positive number of µT")));
        }
        Ok(Self { sensors_mm, noise_ut, field: FieldModel::dipole() })
    }

    /// The same sensors with field model `field`.
    pub fn with_field_model(self, field: FieldModel) -> Self {
        Self { field, ..self }
    }

    /// The same array with every sensor moved by `offsets_mm` (a refinement's position corrections).
    pub fn with_sensors_moved(&self, offsets_mm: &[Vec3]) -> Result<Self, Error> {
        if offsets_mm.len() != self.len() {
            return Err(Error::SensorCount { expected: self.len(), got: offsets_mm.len() });
        }
        let sensors_mm = self.sensors_mm.iter().zip(offsets_mm).map(|(s, d)| s + d).collect();
        Ok(Self { sensors_mm: Geometry::new(sensors_mm, self.noise_ut)?.sensors_mm, ..self.clone() })
    }

    /// The field model of every fit on this geometry.
    pub fn field_model(&self) -> &FieldModel {
        &self.field
    }

    /// Sensor positions, mm.
    pub fn sensors_mm(&self) -> &[Vec3] {
        &self.sensors_mm
    }

    /// Number of sensors K.
    pub fn len(&self) -> usize {
        self.sensors_mm.len()
    }

    /// Always false: a geometry has at least five sensors.
    pub fn is_empty(&self) -> bool {
        self.sensors_mm.is_empty()
    }

    /// Per-axis noise σ, µT.
    pub fn noise_ut(&self) -> f64 {
        self.noise_ut
    }

    /// The field every sensor sees for state `pose`, by the 15-parameter model.
    pub fn predict(&self, pose: &DualDipole) -> Vec<Vec3> {
        self.sensors_mm.iter().map(|s| self.field.field15(pose, s)).collect()
    }

    /// The field every sensor sees for `pose` of structure `structure`, by the 9-parameter model.
    pub fn predict_rigid(&self, structure: &Structure, pose: &RigidPose) -> Vec<Vec3> {
        let (dual, axes) = self.rigid_sources(structure, pose);
        self.sensors_mm.iter().map(|s| self.field.field9(&dual, &axes, s)).collect()
    }

    /// The state and the magnets' array-frame axes of `pose` for structure `structure`.
    pub(crate) fn rigid_sources(&self, structure: &Structure, pose: &RigidPose) -> (DualDipole, [Vec3; 2]) {
        let axes = self.field.structure_axes(structure).map(|a| pose.rotation * a);
        (pose.to_dual(&structure.r), axes)
    }

    /// Checks that `sample` has one finite field vector per sensor.
    pub fn check_sample(&self, sample: &[Vec3]) -> Result<(), Error> {
        if sample.len() != self.len() {
            return Err(Error::SensorCount { expected: self.len(), got: sample.len() });
        }
        if let Some(i) = sample.iter().position(|b| !b.iter().all(|v| v.is_finite())) {
            return Err(invalid("sample", format!("sensor {i} has a non-finite field value")));
        }
        Ok(())
    }

    /// Root-mean-square of `predict(pose) − sample` over all 3K components, µT.
    pub fn rms_residual_ut(&self, pose: &DualDipole, sample: &[Vec3]) -> f64 {
        rms(self.predict(pose).iter().zip(sample).map(|(p, b)| (p - b).norm_squared()), self.len())
    }

    /// Root-mean-square of `predict_rigid(structure, pose) − sample`, µT.
    pub fn rms_residual_rigid_ut(&self, structure: &Structure, pose: &RigidPose, sample: &[Vec3]) -> f64 {
        rms(self.predict_rigid(structure, pose).iter().zip(sample).map(|(p, b)| (p - b).norm_squared()), self.len())
    }
}

fn rms(squares: impl Iterator<Item = f64>, sensors: usize) -> f64 {
    (squares.sum::<f64>() / (3 * sensors) as f64).sqrt()
}
