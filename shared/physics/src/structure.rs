//! The assembly's structure: QR of M = (m1, D, m2) with the Appendix's sign conventions, the
//! angles α, β, γ of eq. (1), ⟨R⟩ as mean or element-wise median, its stability over a window,
//! and the SVD precision figures e, f of eq. (6).

use std::collections::VecDeque;
use std::ops::RangeInclusive;

use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

use crate::stats::median;
use crate::{Mat3, Vec3};

/// QR of a moment matrix: M = Q·R with det Q = +1 and R upper triangular, R11, R22 > 0.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct QrDecomposition {
    /// The rotation from the intrinsic ξηζ frame to the array frame.
    pub q: Rotation3<f64>,
    /// The triplet in its intrinsic frame (paper eq. 4). R33 < 0 for a left-handed triplet.
    pub r: Mat3,
}

/// QR of M = (m1, D, m2): all diagonal elements positive first, then, where det Q = −1,
/// Q → Q·C and R → C·R with C = diag(1, 1, −1), so that Q is a rotation and the triplet's
/// handedness stays in the sign of R33. Returns `None` for a (numerically) singular M.
pub fn qr(m: &Mat3) -> Option<QrDecomposition> {
    // Gram–Schmidt with one re-orthogonalisation pass is exact enough for 3×3 and gives the
    // positive-diagonal factorisation directly.
    let (a1, a2, a3): (Vec3, Vec3, Vec3) = (m.column(0).into(), m.column(1).into(), m.column(2).into());
    let scale = m.norm();
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    let r11 = a1.norm();
    if r11 <= 1e-12 * scale {
        return None;
    }
    let q1 = a1 / r11;
    let mut v2 = a2 - q1 * q1.dot(&a2);
    v2 -= q1 * q1.dot(&v2);
    let r22 = v2.norm();
    if r22 <= 1e-12 * scale {
        return None;
    }
    let q2 = v2 / r22;
    let mut v3 = a3 - q1 * q1.dot(&a3) - q2 * q2.dot(&a3);
    v3 -= q1 * q1.dot(&v3) + q2 * q2.dot(&v3);
    let r33 = v3.norm();
    if r33 <= 1e-12 * scale {
        return None;
    }
    let mut q3 = v3 / r33;
    let mut r = Mat3::new(r11, q1.dot(&a2), q1.dot(&a3), 0.0, r22, q2.dot(&a3), 0.0, 0.0, r33);
    if Mat3::from_columns(&[q1, q2, q3]).determinant() < 0.0 {
        q3 = -q3;
        r[(2, 2)] = -r33;
    }
    Some(QrDecomposition { q: Rotation3::from_matrix_unchecked(Mat3::from_columns(&[q1, q2, q3])), r })
}

/// The relative angles of eq. (1), rad.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TripletAngles {
    /// α = atan2(R22, R12): angle of D from m1 in the ξη plane.
    pub alpha_rad: f64,
    /// β = atan2(R23, R13): azimuth of m2 in the ξη plane.
    pub beta_rad: f64,
    /// γ = arccos(R33 / |m2|): polar angle of m2 from ζ.
    pub gamma_rad: f64,
}

/// α, β, γ of an upper-triangular R (paper eq. 1).
pub fn triplet_angles(r: &Mat3) -> TripletAngles {
    let m2 = Vec3::new(r[(0, 2)], r[(1, 2)], r[(2, 2)]).norm();
    TripletAngles {
        alpha_rad: r[(1, 1)].atan2(r[(0, 1)]),
        beta_rad: r[(1, 2)].atan2(r[(0, 2)]),
        gamma_rad: (r[(2, 2)] / m2).clamp(-1.0, 1.0).acos(),
    }
}

/// The structure of an assembly: ⟨R⟩, the triplet (m1, D, m2) in its intrinsic frame, and each
/// magnet's cylinder axis in that frame where it is known.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Structure {
    /// Upper triangular; columns m1 (mA·m²), D (mm), m2 (mA·m²).
    pub r: Mat3,
    /// Each magnet's cylinder axis in the ξηζ frame (unit vectors, m1's first), as identified or
    /// measured. `None`: the field model's rule — an axial magnet's axis is its moment's direction,
    /// a diametral one's the configured `axis_xi` (what a version 1 document means).
    #[serde(default)]
    pub axes_xi: Option<[Vec3; 2]>,
}

/// The element-wise positions of the six free entries of an upper-triangular R.
pub const R_ENTRIES: [(usize, usize); 6] = [(0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2)];

impl Structure {
    /// ⟨R⟩ = `r` with the field model's axes.
    pub const fn new(r: Mat3) -> Self {
        Self { r, axes_xi: None }
    }

    /// ⟨R⟩ = `r` with the cylinder axes `axes_xi` (normalised here).
    pub fn with_axes(r: Mat3, axes_xi: [Vec3; 2]) -> Self {
        Self { r, axes_xi: Some(axes_xi.map(|a| a.normalize())) }
    }

    /// ⟨R⟩ as the mean of the R⁽ⁿ⁾ (the paper's choice).
    pub fn mean(rs: &[Mat3]) -> Option<Self> {
        if rs.is_empty() {
            return None;
        }
        Some(Self::new(rs.iter().sum::<Mat3>() / rs.len() as f64))
    }

    /// ⟨R⟩ as the element-wise median of the R⁽ⁿ⁾ (robust to outliers).
    pub fn median(rs: &[Mat3]) -> Option<Self> {
        if rs.is_empty() {
            return None;
        }
        let mut r = Mat3::zeros();
        let mut column = Vec::with_capacity(rs.len());
        for (i, j) in R_ENTRIES {
            column.clear();
            column.extend(rs.iter().map(|m| m[(i, j)]));
            r[(i, j)] = median(&mut column)?;
        }
        Some(Self::new(r))
    }

    /// α, β, γ of this structure.
    pub fn angles(&self) -> TripletAngles {
        triplet_angles(&self.r)
    }

    /// The precision figures of a measured M against this structure.
    pub fn precision(&self, m: &Mat3) -> Option<Precision> {
        Precision::of(&(m * self.r.try_inverse()?))
    }
}

/// The structure as a JSON document (`magtrack-structure`), entries named with units: version 1
/// holds ⟨R⟩; version 2 adds each magnet's cylinder axis (`m1_axis_xi`, `m2_axis_xi`, required
/// there, refused in version 1, whose axes are the field model's: an axial magnet's is its
/// moment's direction). Its schema gives each entry the range `check_plausible` implies for it
/// alone (from the same constants); the rules across entries (|D|, |m2|, not coplanar, an axis
/// within [`MAX_AXIS_TILT_DEG`] of its moment or across it) are in the descriptions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(deny_unknown_fields)]
pub struct StructureFile {
    /// Always "magtrack-structure".
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::format))]
    pub format: String,
    /// Format version, 1 (⟨R⟩) or 2 (⟨R⟩ and the axes).
    #[cfg_attr(feature = "openapi", schema(minimum = 1, maximum = 2))]
    pub version: u32,
    /// R11 = |m1|, mA·m².
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::r11))]
    pub r11_mam2: f64,
    /// R12 = D·ξ, mm.
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::r12))]
    pub r12_mm: f64,
    /// R22 = D·η, mm.
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::r22))]
    pub r22_mm: f64,
    /// R13 = m2·ξ, mA·m².
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::r13))]
    pub r13_mam2: f64,
    /// R23 = m2·η, mA·m².
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::r23))]
    pub r23_mam2: f64,
    /// R33 = m2·ζ, mA·m² (negative for a left-handed triplet).
    #[cfg_attr(feature = "openapi", schema(schema_with = schema::r33))]
    pub r33_mam2: f64,
    /// Version 2: m1's cylinder axis in the ξηζ frame (any length; normalised on reading).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m1_axis_xi: Option<[f64; 3]>,
    /// Version 2: m2's cylinder axis in the ξηζ frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub m2_axis_xi: Option<[f64; 3]>,
    /// How ⟨R⟩ was obtained ("median", "mean", "configured", "identified"), if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub method: Option<String>,
    /// Samples averaged, if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<u64>,
}

/// The `format` value of a structure document.
pub const STRUCTURE_FORMAT: &str = "magtrack-structure";

impl Structure {
    /// The JSON document of this structure: version 2 where it holds axes, else version 1.
    pub fn to_file(&self, method: Option<&str>, samples: Option<u64>) -> StructureFile {
        let r = &self.r;
        let axis = |i: usize| self.axes_xi.map(|a| a[i].into());
        StructureFile {
            format: STRUCTURE_FORMAT.into(),
            version: if self.axes_xi.is_some() { 2 } else { 1 },
            m1_axis_xi: axis(0),
            m2_axis_xi: axis(1),
            r11_mam2: r[(0, 0)],
            r12_mm: r[(0, 1)],
            r22_mm: r[(1, 1)],
            r13_mam2: r[(0, 2)],
            r23_mam2: r[(1, 2)],
            r33_mam2: r[(2, 2)],
            method: method.map(str::to_owned),
            samples,
        }
    }

    /// Reads and validates a structure document.
    pub fn from_json(text: &str) -> Result<Self, crate::Error> {
        let f: StructureFile =
            serde_json::from_str(text).map_err(|e| crate::Error::Config(format!("structure JSON: {e}")))?;
        Self::from_file(&f)
    }

    /// Validates a structure document (every reader's one rule: the tracker's control requests,
    /// `--structure FILE`, the gateway's PUT).
    pub fn from_file(f: &StructureFile) -> Result<Self, crate::Error> {
        use crate::error::invalid;
        if f.format != STRUCTURE_FORMAT || !(1..=2).contains(&f.version) {
            return Err(invalid(
                "format",
                format!("{:?} version {} given; expected {STRUCTURE_FORMAT:?} version 1 or 2", f.format, f.version),
            ));
        }
        let r = Mat3::new(f.r11_mam2, f.r12_mm, f.r13_mam2, 0.0, f.r22_mm, f.r23_mam2, 0.0, 0.0, f.r33_mam2);
        check_plausible(&r)?;
        let axes = match (f.version, f.m1_axis_xi, f.m2_axis_xi) {
            (1, None, None) => None,
            (1, _, _) => return Err(invalid("m1_axis_xi", "the axes are version 2 entries: give \"version\": 2")),
            (_, Some(a1), Some(a2)) => {
                Some([check_axis("m1_axis_xi", a1, &r, 0)?, check_axis("m2_axis_xi", a2, &r, 2)?])
            }
            _ => return Err(invalid("m1_axis_xi", "version 2 needs both m1_axis_xi and m2_axis_xi")),
        };
        Ok(Self { r, axes_xi: axes })
    }

    /// The angle between each magnet's axis and its moment, degrees (0 without axes).
    pub fn axis_tilts_deg(&self) -> [f64; 2] {
        [0, 1].map(|i| match self.axes_xi {
            Some(a) => axis_tilt_deg(&a[i], &self.r.column(2 * i).into()),
            None => 0.0,
        })
    }
}

/// The largest angle a cylinder axis may make with its moment in a structure document, degrees,
/// other than across it (a diametral magnet: within this of 90°): an axial magnet is made within
/// 3–5° of its axis, so anything beyond this is a wrong document, not a magnet.
pub const MAX_AXIS_TILT_DEG: f64 = 20.0;

/// The angle between an axis and a moment, degrees, folded into 0–90° (an axis has no sense).
pub fn axis_tilt_deg(axis: &Vec3, moment: &Vec3) -> f64 {
    let c = axis.dot(moment) / (axis.norm() * moment.norm());
    c.abs().clamp(0.0, 1.0).acos().to_degrees()
}

/// A document's axis `a` for the moment in column `column` of `r`: finite, non-zero, within
/// [`MAX_AXIS_TILT_DEG`] of the moment or of across it; normalised.
fn check_axis(what: &'static str, a: [f64; 3], r: &Mat3, column: usize) -> Result<Vec3, crate::Error> {
    let v = Vec3::from(a);
    if !(a.iter().all(|x| x.is_finite()) && v.norm() > 1e-9) {
        return Err(crate::error::invalid(what, "must be a finite, non-zero vector [ξ, η, ζ]"));
    }
    let tilt = axis_tilt_deg(&v, &r.column(column).into());
    if !(tilt <= MAX_AXIS_TILT_DEG || tilt >= 90.0 - MAX_AXIS_TILT_DEG) {
        return Err(crate::error::invalid(
            what,
            format!(
                "{tilt:.2}° from its moment given; allowed within {MAX_AXIS_TILT_DEG}° of it (axial) or of across it (diametral)"
            ),
        ));
    }
    Ok(v.normalize())
}

/// The moments |m1|, |m2| a structure may have, mA·m²: from a 0.2 mm cube of Nd-Fe-B to about
/// a 1 cm one (the shipped assembly's are 2.666 and 1.332).
pub const STRUCTURE_MOMENT_MAM2: RangeInclusive<f64> = 0.01..=1000.0;
/// The separation |D| a structure may have, mm: two magnets side by side up to well beyond
/// the array's size (the shipped assembly's is 18.85).
pub const STRUCTURE_SEPARATION_MM: RangeInclusive<f64> = 0.5..=200.0;
/// The least sin∠(m1, D) and |cos γ| (m2 out of the plane of m1 and D): a (nearly) coplanar
/// triplet has no orientation to fit. The configured assembly's α and γ are held to it too.
pub const MIN_NON_COPLANARITY: f64 = 1e-3;

/// Each entry's range alone, as `check_plausible` implies it from `STRUCTURE_MOMENT_MAM2`,
/// `STRUCTURE_SEPARATION_MM` and `MIN_NON_COPLANARITY`: r11 = |m1| is the moment range; r12 and
/// r22 are components of D (|r12| ≤ |D|, and r22 ≥ 0.001 |D| > 0); r13, r23, r33 of m2.
#[cfg(feature = "openapi")]
mod schema {
    use utoipa::openapi::schema::{ObjectBuilder, Schema, Type};

    use super::{MIN_NON_COPLANARITY, STRUCTURE_FORMAT, STRUCTURE_MOMENT_MAM2, STRUCTURE_SEPARATION_MM};

    fn number(lo: f64, hi: f64, what: &str) -> Schema {
        ObjectBuilder::new()
            .schema_type(Type::Number)
            .minimum(Some(lo))
            .maximum(Some(hi))
            .description(Some(format!("{what}; alone {lo}–{hi}")))
            .into()
    }
    pub fn format() -> Schema {
        ObjectBuilder::new().schema_type(Type::String).enum_values(Some([STRUCTURE_FORMAT])).into()
    }
    pub fn r11() -> Schema {
        let m = &STRUCTURE_MOMENT_MAM2;
        number(*m.start(), *m.end(), "R11 = |m1|, mA·m²")
    }
    pub fn r12() -> Schema {
        let d = *STRUCTURE_SEPARATION_MM.end();
        number(-d, d, "R12 = D·ξ, mm (|D| = hypot(r12, r22) within the separation range)")
    }
    pub fn r22() -> Schema {
        let d = &STRUCTURE_SEPARATION_MM;
        number(
            MIN_NON_COPLANARITY * d.start(),
            *d.end(),
            "R22 = D·η, mm (r22 / |D| at least the non-coplanarity minimum: D not along m1)",
        )
    }
    fn m2(what: &str) -> Schema {
        let m = *STRUCTURE_MOMENT_MAM2.end();
        number(-m, m, what)
    }
    pub fn r13() -> Schema {
        m2("R13 = m2·ξ, mA·m² (|m2| = hypot(r13, r23, r33) within the moment range)")
    }
    pub fn r23() -> Schema {
        m2("R23 = m2·η, mA·m²")
    }
    pub fn r33() -> Schema {
        m2("R33 = m2·ζ, mA·m² (|r33| / |m2| at least the non-coplanarity minimum; negative: left-handed)")
    }
}

/// Checks that an upper-triangular R is a structure the fits can use: finite, each moment and
/// the separation in their plausible range, and not coplanar (right- or left-handed alike).
/// `Structure::from_file` applies it, so every structure document (the tracker's control
/// requests, `--structure FILE`, the gateway's PUT) is held to the same rule.
pub fn check_plausible(r: &Mat3) -> Result<(), crate::Error> {
    use crate::error::invalid;
    let [r11, r12, r22, r13, r23, r33] = R_ENTRIES.map(|(i, j)| r[(i, j)]);
    if ![r11, r12, r22, r13, r23, r33].iter().all(|v| v.is_finite()) {
        return Err(invalid("structure", "every entry must be a finite number"));
    }
    let (m1, d, m2) = (r11, r12.hypot(r22), r13.hypot(r23).hypot(r33));
    let range = |what: &'static str, name: &str, value: f64, allowed: &RangeInclusive<f64>, unit: &str| {
        if allowed.contains(&value) {
            Ok(())
        } else {
            Err(invalid(
                what,
                format!("{name} = {value} {unit} given; allowed {}–{} {unit}", allowed.start(), allowed.end()),
            ))
        }
    };
    range("r11_mam2", "|m1| = r11_mam2", m1, &STRUCTURE_MOMENT_MAM2, "mA·m²")?;
    range("r12_mm, r22_mm", "|D|", d, &STRUCTURE_SEPARATION_MM, "mm")?;
    range("r13_mam2, r23_mam2, r33_mam2", "|m2|", m2, &STRUCTURE_MOMENT_MAM2, "mA·m²")?;
    if !(r22 / d >= MIN_NON_COPLANARITY) {
        return Err(invalid(
            "r22_mm",
            format!(
                "r22_mm / |D| = {} given; allowed at least {MIN_NON_COPLANARITY} (D must not lie along m1)",
                r22 / d
            ),
        ));
    }
    if !(r33.abs() / m2 >= MIN_NON_COPLANARITY) {
        return Err(invalid(
            "r33_mam2",
            format!(
                "|r33_mam2| / |m2| = {} given; allowed at least {MIN_NON_COPLANARITY} (m2 must not lie in the plane of m1 and D; negative: left-handed)",
                r33.abs() / m2
            ),
        ));
    }
    Ok(())
}

/// Non-orthogonality of B = M⟨R⟩⁻¹ (paper eq. 6): both zero for an exact rotation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Precision {
    /// Singular values λ1 ≥ λ2 ≥ λ3.
    pub singular_values: [f64; 3],
    /// Anisotropy e = λ1/λ3 − 1.
    pub e: f64,
    /// Scale f = sqrt((λ1² + λ2² + λ3²)/3) − 1.
    pub f: f64,
}

impl Precision {
    /// e and f of matrix `b`.
    pub fn of(b: &Mat3) -> Option<Self> {
        if !b.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mut s: Vec<f64> = b.singular_values().iter().copied().collect();
        s.sort_by(|a, b| b.total_cmp(a));
        let (l1, l2, l3) = (s[0], s[1], s[2]);
        Some(Self {
            singular_values: [l1, l2, l3],
            e: l1 / l3 - 1.0,
            f: ((l1 * l1 + l2 * l2 + l3 * l3) / 3.0).sqrt() - 1.0,
        })
    }
}

/// Decides when the structure seen over the last samples is stable enough for 9 parameters:
/// the element-wise medians of two consecutive windows of `window` samples agree within
/// `tolerance` (relative, Frobenius norm).
#[derive(Clone, Debug)]
pub struct StructureEstimator {
    window: usize,
    tolerance: f64,
    recent: VecDeque<Mat3>,
    /// The samples of `recent`, where the caller gave them (`push_with_sample`): the window the
    /// axes are identified over.
    samples: VecDeque<Vec<Vec3>>,
}

impl StructureEstimator {
    /// An estimator over two windows of `window` samples each.
    pub fn new(window: usize, tolerance: f64) -> Self {
        let window = window.max(2);
        Self { window, tolerance, recent: VecDeque::with_capacity(2 * window), samples: VecDeque::new() }
    }

    /// Adds the R of one locked sample.
    pub fn push(&mut self, r: Mat3) {
        if self.recent.len() == 2 * self.window {
            self.recent.pop_front();
        }
        self.recent.push_back(r);
        self.samples.clear();
    }

    /// Adds the R of one locked sample and the sample itself (one field vector per sensor, µT),
    /// so that [`StructureEstimator::stable_identified`] can identify the axes too.
    pub fn push_with_sample(&mut self, r: Mat3, sample: &[Vec3]) {
        // Kept only while every R of the windows has its sample (a plain `push` stops it).
        let aligned = self.samples.len() == self.recent.len();
        if self.recent.len() == 2 * self.window {
            self.recent.pop_front();
            self.samples.pop_front();
        }
        self.recent.push_back(r);
        if aligned {
            self.samples.push_back(sample.to_vec());
        }
    }

    /// Forgets everything (after a lost lock).
    pub fn clear(&mut self) {
        self.recent.clear();
        self.samples.clear();
    }

    /// The stable structure of [`StructureEstimator::stable`] refined over both windows' samples
    /// with the magnets' axes ([`crate::refine::identify`]), where they were kept; the
    /// identification's report beside it (`None`: the median ⟨R⟩ alone, without samples or when
    /// the identification failed).
    pub fn stable_identified(&self, geometry: &crate::Geometry) -> Option<(Structure, Option<crate::Identification>)> {
        let median = self.stable()?;
        if self.samples.len() != self.recent.len() {
            return Some((median, None));
        }
        let samples: Vec<Vec<Vec3>> = self.samples.iter().cloned().collect();
        let options = crate::IdentifyOptions::default();
        match crate::refine::identify(geometry, &samples, &median, &options, &mut |_| true) {
            Ok(id) => Some((id.structure, Some(id))),
            Err(_) => Some((median, None)),
        }
    }

    /// The median structure of the last window, once both windows are full and agree.
    pub fn stable(&self) -> Option<Structure> {
        if self.recent.len() < 2 * self.window {
            return None;
        }
        let (older, newer): (Vec<Mat3>, Vec<Mat3>) = (
            self.recent.iter().take(self.window).copied().collect(),
            self.recent.iter().skip(self.window).copied().collect(),
        );
        let (a, b) = (Structure::median(&older)?, Structure::median(&newer)?);
        ((a.r - b.r).norm() <= self.tolerance * b.r.norm()).then_some(b)
    }
}
