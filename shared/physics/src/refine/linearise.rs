//! One sample of the joint problem: the corrected prediction `A_k·B(s_k + δs_k; pose, ⟨R⟩, axes) + o_k`
//! of every sensor, its residual against the reading, and the Jacobian blocks by the sample's
//! pose (9), by each sensor's correction (15) and by the structure (6 entries of ⟨R⟩, then 2
//! angles per magnet's cylinder axis).

use nalgebra::{SMatrix, SVector};

use crate::field_model::FieldModel;
use crate::model::RigidPose;
use crate::structure::{R_ENTRIES, Structure};
use crate::{Mat3, Vec3};

/// Parameters of one sensor's correction: offset (3), response A − I row-major (9), position (3).
pub(crate) const PER_SENSOR: usize = 15;
/// Free entries of the upper-triangular structure.
pub(crate) const R_UNKNOWNS: usize = 6;
/// The structure's unknowns: ⟨R⟩'s entries, then each magnet's axis as 2 angles (rad) in the
/// tangent plane of its current direction ([`tangent_basis`]).
pub(crate) const STRUCTURE: usize = R_UNKNOWNS + 4;

/// The global unknowns: every sensor's response `reading = A_k·B + o_k` at position `s_k + δs_k`
/// (when the sensors are refined), the structure ⟨R⟩ and the magnets' axes.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Globals {
    pub(crate) offsets_ut: Vec<Vec3>,
    /// A_k (the sensor's response; its inverse is the correction matrix).
    pub(crate) responses: Vec<Mat3>,
    pub(crate) shifts_mm: Vec<Vec3>,
    pub(crate) structure: Mat3,
    /// The axes as unknowns (unit, ξηζ frame), or `None`: the field model's rule, which follows ⟨R⟩.
    pub(crate) axes_xi: Option<[Vec3; 2]>,
    /// The sensors' corrections are unknowns (self-calibration); else they stay as they are and
    /// are not in the increment at all (the structure's identification).
    pub(crate) sensors_free: bool,
}

impl Globals {
    pub(crate) fn identity(sensors: usize, structure: &Structure, sensors_free: bool) -> Self {
        Self {
            offsets_ut: vec![Vec3::zeros(); sensors],
            responses: vec![Mat3::identity(); sensors],
            shifts_mm: vec![Vec3::zeros(); sensors],
            structure: structure.r,
            axes_xi: structure.axes_xi,
            sensors_free,
        }
    }

    /// The structure these globals hold.
    pub(crate) fn structure(&self) -> Structure {
        Structure { r: self.structure, axes_xi: self.axes_xi }
    }

    /// Where the structure's unknowns start in the increment.
    pub(crate) fn structure_offset(&self) -> usize {
        if self.sensors_free { PER_SENSOR * self.offsets_ut.len() } else { 0 }
    }

    pub(crate) fn len(&self) -> usize {
        self.structure_offset() + STRUCTURE
    }

    /// The state moved by the increment `delta` (the layout of [`PER_SENSOR`] per sensor when
    /// they are free, then [`STRUCTURE`]).
    pub(crate) fn stepped(&self, delta: &[f64]) -> Self {
        let mut next = self.clone();
        let sensors = if self.sensors_free { self.offsets_ut.len() } else { 0 };
        for k in 0..sensors {
            let d = &delta[PER_SENSOR * k..PER_SENSOR * (k + 1)];
            next.offsets_ut[k] += Vec3::new(d[0], d[1], d[2]);
            for i in 0..3 {
                for j in 0..3 {
                    next.responses[k][(i, j)] += d[3 + 3 * i + j];
                }
            }
            next.shifts_mm[k] += Vec3::new(d[12], d[13], d[14]);
        }
        let base = self.structure_offset();
        for (e, (i, j)) in R_ENTRIES.iter().enumerate() {
            next.structure[(*i, *j)] += delta[base + e];
        }
        if let Some(axes) = &mut next.axes_xi {
            for (m, axis) in axes.iter_mut().enumerate() {
                let o = base + R_UNKNOWNS + 2 * m;
                *axis = tilted(axis, delta[o], delta[o + 1]);
            }
        }
        next
    }
}

/// Two unit vectors across `a` (and across each other), the same for the same `a`: the
/// directions its two angles move it.
pub(crate) fn tangent_basis(a: &Vec3) -> (Vec3, Vec3) {
    let helper = if a.x.abs() <= a.y.abs() && a.x.abs() <= a.z.abs() {
        Vec3::x()
    } else if a.y.abs() <= a.z.abs() {
        Vec3::y()
    } else {
        Vec3::z()
    };
    let e1 = a.cross(&helper).normalize();
    (e1, a.cross(&e1).normalize())
}

/// `a` moved by the angles (t1, t2) along its [`tangent_basis`], renormalised.
pub(crate) fn tilted(a: &Vec3, t1: f64, t2: f64) -> Vec3 {
    let (e1, e2) = tangent_basis(a);
    (a + e1 * t1 + e2 * t2).normalize()
}

/// The fixed inputs of every sample's linearisation.
pub(crate) struct Model<'a> {
    pub(crate) field: &'a FieldModel,
    /// Nominal (configured) sensor positions, mm.
    pub(crate) sensors_mm: &'a [Vec3],
}

/// A sample's residual and Jacobian, sensor by sensor.
pub(crate) struct SampleBlocks {
    /// Model − reading, µT, per sensor.
    pub(crate) residual: Vec<Vec3>,
    /// ∂residual/∂(r, B_geo, φ) per sensor (φ a left rotation increment).
    pub(crate) by_pose: Vec<SMatrix<f64, 3, 9>>,
    /// ∂residual/∂(o, A − I, δs) of the sensor's own correction.
    pub(crate) by_sensor: Vec<SMatrix<f64, 3, PER_SENSOR>>,
    /// ∂residual/∂ structure entries ([`R_ENTRIES`] order).
    pub(crate) by_structure: Vec<SMatrix<f64, 3, STRUCTURE>>,
}

impl Model<'_> {
    fn positions<'g>(&'g self, g: &'g Globals) -> impl Iterator<Item = Vec3> + 'g {
        self.sensors_mm.iter().zip(&g.shifts_mm).map(|(s, d)| s + d)
    }

    /// The sensors' corrected predictions for `pose` (no Jacobian).
    pub(crate) fn predict(&self, g: &Globals, pose: &RigidPose) -> Vec<Vec3> {
        let axes = self.field.structure_axes(&g.structure()).map(|a| pose.rotation * a);
        let dual = pose.to_dual(&g.structure);
        self.positions(g)
            .enumerate()
            .map(|(k, s)| g.responses[k] * self.field.field9(&dual, &axes, &s) + g.offsets_ut[k])
            .collect()
    }

    /// ‖residual‖² of one sample.
    pub(crate) fn cost(&self, g: &Globals, pose: &RigidPose, reading: &[Vec3]) -> f64 {
        self.predict(g, pose).iter().zip(reading).map(|(p, b)| (p - b).norm_squared()).sum()
    }

    /// Residual and Jacobian blocks of one sample.
    ///
    /// The structure enters the field through the moments and, for finite magnets, through the
    /// magnets' axes (unknowns of their own, or by the field model's rule rebuilt from ⟨R⟩); its
    /// columns are central differences of that same field function, so they cannot drift from it.
    /// Without axis unknowns their four columns are zero (the gauge holds them).
    pub(crate) fn linearise(&self, g: &Globals, pose: &RigidPose, reading: &[Vec3]) -> SampleBlocks {
        let k_count = self.sensors_mm.len();
        let axes = self.field.structure_axes(&g.structure()).map(|a| pose.rotation * a);
        let dual = pose.to_dual(&g.structure);
        let positions: Vec<Vec3> = self.positions(g).collect();
        let mut out = SampleBlocks {
            residual: Vec::with_capacity(k_count),
            by_pose: Vec::with_capacity(k_count),
            by_sensor: Vec::with_capacity(k_count),
            by_structure: vec![SMatrix::zeros(); k_count],
        };
        for (k, s) in positions.iter().enumerate() {
            let a = g.responses[k];
            let (field, [jr, jb, jphi]) = self.field.block9(&dual, &axes, s);
            out.residual.push(a * field + g.offsets_ut[k] - reading[k]);
            let mut jp = SMatrix::<f64, 3, 9>::zeros();
            jp.fixed_view_mut::<3, 3>(0, 0).copy_from(&(a * jr));
            jp.fixed_view_mut::<3, 3>(0, 3).copy_from(&(a * jb));
            jp.fixed_view_mut::<3, 3>(0, 6).copy_from(&(a * jphi));
            out.by_pose.push(jp);
            let mut js = SMatrix::<f64, 3, PER_SENSOR>::zeros();
            js.fixed_view_mut::<3, 3>(0, 0).copy_from(&Mat3::identity());
            for i in 0..3 {
                for j in 0..3 {
                    js[(i, 3 + 3 * i + j)] = field[j];
                }
            }
            // B depends on s − r: ∂B/∂s = −∂B/∂r.
            js.fixed_view_mut::<3, 3>(0, 12).copy_from(&(-(a * jr)));
            out.by_sensor.push(js);
        }
        let field_at = |structure: &Structure| -> Vec<Vec3> {
            let axes = self.field.structure_axes(structure).map(|a| pose.rotation * a);
            let dual = pose.to_dual(&structure.r);
            positions.iter().map(|s| self.field.field9(&dual, &axes, s)).collect()
        };
        let mut column = |e: usize, h: f64, plus: Structure, minus: Structure| {
            let (fp, fm) = (field_at(&plus), field_at(&minus));
            for (k, block) in out.by_structure.iter_mut().enumerate() {
                block.set_column(e, &(g.responses[k] * (fp[k] - fm[k]) / (2.0 * h)));
            }
        };
        let base = g.structure();
        for (e, (i, j)) in R_ENTRIES.iter().enumerate() {
            let h = 1e-6 * g.structure.column(*j).norm().max(1e-3);
            let (mut plus, mut minus) = (base, base);
            plus.r[(*i, *j)] += h;
            minus.r[(*i, *j)] -= h;
            column(e, h, plus, minus);
        }
        if let Some(axes) = g.axes_xi {
            const H_RAD: f64 = 1e-6;
            for (m, axis) in axes.iter().enumerate() {
                for t in 0..2 {
                    let step = |sign: f64| {
                        let mut moved = axes;
                        moved[m] =
                            if t == 0 { tilted(axis, sign * H_RAD, 0.0) } else { tilted(axis, 0.0, sign * H_RAD) };
                        Structure { axes_xi: Some(moved), ..base }
                    };
                    column(R_UNKNOWNS + 2 * m + t, H_RAD, step(1.0), step(-1.0));
                }
            }
        }
        out
    }
}

/// The pose moved by a local increment (r, B_geo, φ): the rotation as exp([φ]×)·U, the
/// convention of [`FieldModel`]'s rotation block.
pub(crate) fn step_pose(pose: &RigidPose, delta: &SVector<f64, 9>) -> RigidPose {
    RigidPose {
        r_mm: pose.r_mm + delta.fixed_rows::<3>(0),
        b_geo_ut: pose.b_geo_ut + delta.fixed_rows::<3>(3),
        rotation: crate::rotation::exp_so3(&delta.fixed_rows::<3>(6).into()) * pose.rotation,
    }
}
