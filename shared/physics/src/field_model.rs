//! The field model every fit, residual and uncertainty uses: point dipoles (the paper's) or finite
//! magnets (each a dipole plus its l = 3 and l = 5 terms, see [`crate::finite`]), and the per-sensor
//! fields and Jacobian blocks of the 15- and 9-parameter problems.
//!
//! An axial magnet's axis is its moment's direction in the 15-parameter problem, and in the
//! 9-parameter one unless the structure holds identified axes (real magnets are magnetised a few
//! degrees off their cylinder's axis). A diametral magnet's axis is known only with a structure:
//! the 9-parameter problem rotates the configured (or identified) axis with U; the
//! 15-parameter one uses the part of the shape terms that is the same for every axis across the
//! moment (their exact average), so its residual keeps the axis-dependent part.

use serde::{Deserialize, Serialize};

use crate::finite::{self, Derivatives, Shape};
use crate::magnet::{MagnetSpec, Magnetisation, axes_in_frame};
use crate::model::DualDipole;
use crate::rotation::skew;
use crate::structure::Structure;
use crate::{Error, Mat3, Vec3};

/// `model = "dipole" | "finite"` in `[assembly]`.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum ModelName {
    /// Point dipoles.
    Dipole,
    /// Finite cylinders (dipole + l = 3 + l = 5).
    Finite,
}

impl ModelName {
    /// The name as configured and reported.
    pub fn as_str(&self) -> &'static str {
        match self {
            ModelName::Dipole => "dipole",
            ModelName::Finite => "finite",
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
struct MagnetModel {
    spec: Option<MagnetSpec>,
    /// The axis is the moment's direction in both problems.
    axial: bool,
    /// The shape with the true axis (9 parameters).
    shape: Shape,
    /// The shape about the moment's direction (15 parameters).
    shape15: Shape,
}

/// The field model of both magnets.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldModel {
    name: ModelName,
    magnets: [MagnetModel; 2],
}

impl Default for FieldModel {
    fn default() -> Self {
        Self::dipole()
    }
}

impl FieldModel {
    /// Point dipoles.
    pub fn dipole() -> Self {
        let point = MagnetModel { spec: None, axial: true, shape: Shape::POINT, shape15: Shape::POINT };
        Self { name: ModelName::Dipole, magnets: [point.clone(), point] }
    }

    /// Finite cylinders `specs` (m1's first) on an assembly of nominal structure `structure`
    /// (checks that a diametral axis is across its moment).
    pub fn finite(specs: &[MagnetSpec; 2], structure: &Mat3) -> Result<Self, Error> {
        axes_in_frame(specs, structure)?;
        let magnet = |spec: &MagnetSpec| {
            let shape = Shape::cylinder(spec.diameter_mm, spec.length_mm);
            let shape15 = match spec.magnetisation {
                Magnetisation::Axial => shape,
                Magnetisation::Diametral => shape.averaged_about_perpendicular_axes(),
            };
            let axial = spec.magnetisation == Magnetisation::Axial;
            MagnetModel { spec: Some(spec.clone()), axial, shape, shape15 }
        };
        Ok(Self { name: ModelName::Finite, magnets: [magnet(&specs[0]), magnet(&specs[1])] })
    }

    /// Which model this is.
    pub fn name(&self) -> ModelName {
        self.name
    }

    /// True when the twin (m2, m1, −D, r + D) is not an exact solution too: the two magnets'
    /// shapes differ, so swapping the labels moves a fit off its minimum and it must be refitted.
    pub fn labels_matter(&self) -> bool {
        self.magnets[0].shape15 != self.magnets[1].shape15
    }

    /// Each magnet's unit axis in the ξηζ frame of `structure` (the moment's direction where the
    /// axis is not configured or is parallel to the moment).
    pub fn axes_in_frame(&self, structure: &Mat3) -> [Vec3; 2] {
        [0, 1].map(|i| {
            let moment: Vec3 = structure.column(2 * i).into();
            let along_moment = moment.try_normalize(0.0).unwrap_or_else(Vec3::z);
            self.magnets[i].spec.as_ref().and_then(|s| s.axis_in_frame(&moment)).unwrap_or(along_moment)
        })
    }

    /// Each magnet's unit axis in the ξηζ frame of `structure`: its identified axes, else the
    /// rule of [`FieldModel::axes_in_frame`].
    pub fn structure_axes(&self, structure: &Structure) -> [Vec3; 2] {
        structure.axes_xi.unwrap_or_else(|| self.axes_in_frame(&structure.r))
    }

    /// One magnet in the 15-parameter problem: field, ∂B/∂d and the total ∂B/∂m (the axis follows m).
    #[inline]
    fn magnet15(&self, i: usize, m: &Vec3, d: &Vec3) -> (Vec3, Mat3, Mat3) {
        let shape = &self.magnets[i].shape15;
        let norm = m.norm();
        if shape.is_point() || !(norm > 0.0) {
            let der = finite::derivatives(&Shape::POINT, m, m, d);
            return (der.field, der.by_offset, der.by_moment);
        }
        // The axis is the moment's direction here, for every magnet (a diametral one's shape is
        // the average about it).
        let der = finite::axial_derivatives(shape, m, d);
        (der.field, der.by_offset, der.by_moment)
    }

    /// The 15-parameter model's field at sensor `s`, µT.
    #[inline]
    pub fn field15(&self, p: &DualDipole, s: &Vec3) -> Vec3 {
        let d1 = s - p.r_mm;
        let d2 = d1 - p.d_mm;
        let field = |i: usize, m: &Vec3, d: &Vec3| {
            let shape = &self.magnets[i].shape15;
            match m.try_normalize(0.0) {
                Some(n) if !shape.is_point() => finite::field(shape, &n, m, d),
                _ => finite::field(&Shape::POINT, m, m, d),
            }
        };
        p.b_geo_ut + field(0, &p.m1_mam2, &d1) + field(1, &p.m2_mam2, &d2)
    }

    /// The 15-parameter field at sensor `s` and its 3×15 Jacobian as blocks: r, B_geo, m1, D, m2.
    #[inline]
    pub(crate) fn block15(&self, p: &DualDipole, s: &Vec3) -> (Vec3, [Mat3; 5]) {
        let d1 = s - p.r_mm;
        let d2 = d1 - p.d_mm;
        let (b1, g1, t1) = self.magnet15(0, &p.m1_mam2, &d1);
        let (b2, g2, t2) = self.magnet15(1, &p.m2_mam2, &d2);
        (p.b_geo_ut + b1 + b2, [-(g1 + g2), Mat3::identity(), t1, -g2, t2])
    }

    /// The 9-parameter model's field at sensor `s`: state `p` = U·⟨R⟩, array-frame `axes` = U·axes_ξ.
    #[inline]
    pub fn field9(&self, p: &DualDipole, axes: &[Vec3; 2], s: &Vec3) -> Vec3 {
        let d1 = s - p.r_mm;
        let d2 = d1 - p.d_mm;
        p.b_geo_ut
            + finite::field(&self.magnets[0].shape, &axes[0], &p.m1_mam2, &d1)
            + finite::field(&self.magnets[1].shape, &axes[1], &p.m2_mam2, &d2)
    }

    /// The 9-parameter field at sensor `s` and its 3×9 Jacobian as blocks: r, B_geo, and the left
    /// rotation increment φ at φ = 0 (every rotated vector v moves by −[v]×φ).
    #[inline]
    pub(crate) fn block9(&self, p: &DualDipole, axes: &[Vec3; 2], s: &Vec3) -> (Vec3, [Mat3; 3]) {
        let d1 = s - p.r_mm;
        let d2 = d1 - p.d_mm;
        // Per magnet: field, ∂B/∂d and ∂B/∂φ without D's part (every rotated vector v moves by
        // −[v]×φ: the moment, and the axis where it is not the moment's direction).
        let magnet = |i: usize, m: &Vec3, axis: &Vec3, d: &Vec3| -> (Vec3, Mat3, Mat3) {
            let model = &self.magnets[i];
            let norm = m.norm();
            // The axial form needs the axis along the moment; an identified axis off it takes the
            // general form, whose rotation block moves the axis too.
            if model.axial
                && !model.shape.is_point()
                && norm > 0.0
                && (axis * norm - m).norm_squared() <= 1e-20 * norm * norm
            {
                let der = finite::axial_derivatives(&model.shape, m, d);
                (der.field, der.by_offset, -(der.by_direction / norm) * skew(m))
            } else {
                let der: Derivatives = finite::derivatives(&model.shape, axis, m, d);
                let mut rot = -(der.by_moment * skew(m));
                if !model.shape.is_point() {
                    rot -= der.by_axis * skew(axis);
                }
                (der.field, der.by_offset, rot)
            }
        };
        let (b1, g1, rot1) = magnet(0, &p.m1_mam2, &axes[0], &d1);
        let (b2, g2, rot2) = magnet(1, &p.m2_mam2, &axes[1], &d2);
        // ∂B₂/∂D = −∂B₂/∂d₂, and D itself rotates.
        let rot = rot1 + rot2 + g2 * skew(&p.d_mm);
        (p.b_geo_ut + b1 + b2, [-(g1 + g2), Mat3::identity(), rot])
    }
}
