//! The gauge of the joint problem, fixed explicitly, the prior sizes that make its unknowns
//! comparable, and the conditioned solve: a direction the data do not determine to a fraction
//! of its prior size is left at zero and named, not fitted to noise.
//!
//! Gauge freedoms (exact symmetries of the model, each fixed by linear constraints on the
//! increments, so every iterate keeps them):
//! - a common offset is the ambient field: Σ_k o_k = 0 (3);
//! - a common gain is the moments' scale: Σ_k tr(A_k − I) = 0 (1);
//! - with positions refined, a common translation, rotation and scale of the sensor positions is
//!   the magnets' position, the frame's rotation (together with the sensors' axes) and the
//!   assembly's size: Σ δs_k = 0 (3), Σ s̄_k × δs_k = 0 (3), Σ s̄_k · δs_k = 0 (1), s̄_k the positions
//!   about their centroid. Without position refinement δs_k = 0 (3K), and a common rotation of the
//!   sensors' axes is observable against the known positions, so it is estimated, not fixed.
//! - without axis unknowns the four axis angles are held at zero (the field model's rule);
//! - without sensor unknowns (the structure's identification) there is no sensor block at all.
//!
//! The structure itself has no continuous gauge: ⟨R⟩ upper triangular puts m1 along ξ and D in
//! the ξη plane, which fixes the intrinsic frame against the samples' rotations (the three
//! rotational freedoms a general (m1, D, m2) would share with every U); the moments' scale and
//! |D| are set by the fields themselves (the sensors' gains are not unknowns there); each axis is
//! a unit vector moved by two angles in its tangent plane, so its length is no unknown.

use nalgebra::{DMatrix, DVector, SymmetricEigen};

use super::linearise::{PER_SENSOR, R_UNKNOWNS, STRUCTURE};
use crate::rotation::skew;
use crate::{Mat3, Vec3};

/// Prior sizes: what a good precalibration leaves, the unit each unknown is measured in when
/// deciding whether the motion excited it.
pub(crate) const PRIOR_OFFSET_UT: f64 = 0.05;
pub(crate) const PRIOR_RESPONSE: f64 = 2e-3;
pub(crate) const PRIOR_POSITION_MM: f64 = 0.05;
pub(crate) const PRIOR_STRUCTURE_RELATIVE: f64 = 1e-3;
/// An axis angle's prior size, rad: 1°, a quarter of what suppliers allow.
pub(crate) const PRIOR_AXIS_RAD: f64 = 0.017_453_292_519_943_295;

const AXES: [&str; 3] = ["x", "y", "z"];
const STRUCTURE_NAMES: [&str; STRUCTURE] = [
    "R11",
    "R12",
    "R22",
    "R13",
    "R23",
    "R33",
    "m1 axis angle 1",
    "m1 axis angle 2",
    "m2 axis angle 1",
    "m2 axis angle 2",
];

/// Which global unknowns a problem has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Unknowns {
    /// The sensors' corrections (offset, response; positions if `positions`).
    pub(crate) sensors: bool,
    /// The sensors' positions (with `sensors`).
    pub(crate) positions: bool,
    /// The magnets' axes.
    pub(crate) axes: bool,
}

/// The constraints, the scaling and the names of the global unknowns.
#[derive(Debug, Clone)]
pub(crate) struct Gauge {
    /// Prior size of every global unknown (z = g / scale is in prior units).
    scale: DVector<f64>,
    /// Orthonormal basis (columns, z-space) of the increments that satisfy every constraint.
    basis: DMatrix<f64>,
    names: Vec<String>,
    /// One line per constraint family, for the report.
    pub(crate) description: Vec<&'static str>,
}

/// One conditioned solve.
#[derive(Debug, Clone)]
pub(crate) struct Solve {
    /// The increment of the global unknowns.
    pub(crate) delta: DVector<f64>,
    /// Names of what each undetermined direction moves most, one entry per direction.
    pub(crate) unexcited: Vec<String>,
    /// Free directions (after the gauge).
    pub(crate) free: usize,
    /// Covariance of the global unknowns per unit noise variance (excited directions only).
    pub(crate) covariance: DMatrix<f64>,
    /// The uncertainty left in the directions not excited: their prior size (absolute units).
    pub(crate) unexcited_covariance: DMatrix<f64>,
    /// Largest standard deviation of an excited direction, in prior units per unit noise.
    pub(crate) worst_excited_sd: f64,
    /// Every free direction: the kind of unknown it moves most, and whether it is excited.
    pub(crate) directions: Vec<(CorrectionKind, bool)>,
}

/// The kinds of global unknown, for telling a user which of them a motion has excited.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum CorrectionKind {
    /// The sensors' offsets.
    Offsets,
    /// The sensors' responses (gains, misalignment, cross-axis).
    Responses,
    /// The sensors' positions.
    Positions,
    /// The structure ⟨R⟩ (and the magnets' axes).
    Structure,
}

impl CorrectionKind {
    /// Every kind, in the order of a report.
    pub const ALL: [CorrectionKind; 4] =
        [CorrectionKind::Offsets, CorrectionKind::Responses, CorrectionKind::Positions, CorrectionKind::Structure];

    /// Its name in reports: "offsets", "responses", "positions", "structure".
    pub fn name(self) -> &'static str {
        match self {
            CorrectionKind::Offsets => "offsets",
            CorrectionKind::Responses => "responses",
            CorrectionKind::Positions => "positions",
            CorrectionKind::Structure => "structure",
        }
    }

    /// The kind of global unknown `index` of a problem with `n` of them (the layout of
    /// [`PER_SENSOR`] per sensor, then [`STRUCTURE`]).
    fn of_unknown(index: usize, n: usize) -> Self {
        if index + STRUCTURE >= n {
            return CorrectionKind::Structure;
        }
        match index % PER_SENSOR {
            0..3 => CorrectionKind::Offsets,
            3..12 => CorrectionKind::Responses,
            _ => CorrectionKind::Positions,
        }
    }
}

impl Gauge {
    pub(crate) fn new(sensors_mm: &[Vec3], structure: &Mat3, unknowns: Unknowns) -> Self {
        let positions = unknowns.positions;
        let k_count = if unknowns.sensors { sensors_mm.len() } else { 0 };
        let n = PER_SENSOR * k_count + STRUCTURE;
        let mut scale = DVector::zeros(n);
        let mut names = Vec::with_capacity(n);
        for k in 0..k_count {
            let base = PER_SENSOR * k;
            for a in 0..3 {
                scale[base + a] = PRIOR_OFFSET_UT;
                scale[base + 12 + a] = PRIOR_POSITION_MM;
            }
            for e in 3..12 {
                scale[base + e] = PRIOR_RESPONSE;
            }
            names.extend(AXES.map(|a| format!("sensor {k} offset {a}")));
            for i in AXES {
                names.extend(AXES.map(|j| format!("sensor {k} response {i}{j}")));
            }
            names.extend(AXES.map(|a| format!("sensor {k} position {a}")));
        }
        for (e, (_, j)) in crate::structure::R_ENTRIES.iter().enumerate() {
            scale[PER_SENSOR * k_count + e] = PRIOR_STRUCTURE_RELATIVE * structure.column(*j).norm().max(1e-6);
        }
        for e in R_UNKNOWNS..STRUCTURE {
            scale[PER_SENSOR * k_count + e] = PRIOR_AXIS_RAD;
        }
        names.extend(STRUCTURE_NAMES.map(|n| format!("structure {n}")));
        let mut rows: Vec<DVector<f64>> = Vec::new();
        let mut description = vec![
            "intrinsic frame: ⟨R⟩ upper triangular (m1 along ξ, D in the ξη plane) — no common rotation of the samples",
        ];
        if unknowns.axes {
            description.push("axes: unit vectors, 2 angles each in their tangent plane");
        } else {
            description
                .push("axes by the field model's rule (an axial magnet's is its moment's direction): angles = 0");
            for e in R_UNKNOWNS..STRUCTURE {
                let mut row = DVector::zeros(n);
                row[PER_SENSOR * k_count + e] = 1.0;
                rows.push(row);
            }
        }
        if unknowns.sensors {
            Self::sensor_constraints(sensors_mm, positions, n, &mut rows, &mut description);
        }
        Self::from_constraints(scale, names, rows, description)
    }

    /// The sensors' gauge rows (common offset, gain; positions' common motion or all of them).
    fn sensor_constraints(
        sensors_mm: &[Vec3],
        positions: bool,
        n: usize,
        rows: &mut Vec<DVector<f64>>,
        description: &mut Vec<&'static str>,
    ) {
        let k_count = sensors_mm.len();
        description.push("common offset = ambient field: Σ offsets = 0");
        description.push("common gain = the moments' scale: Σ trace(A − I) = 0");
        for a in 0..3 {
            let mut row = DVector::zeros(n);
            for k in 0..k_count {
                row[PER_SENSOR * k + a] = 1.0;
            }
            rows.push(row);
        }
        let mut trace = DVector::zeros(n);
        for k in 0..k_count {
            for i in 0..3 {
                trace[PER_SENSOR * k + 3 + 4 * i] = 1.0;
            }
        }
        rows.push(trace);
        if positions {
            description
                .push("common translation, rotation and scale of the positions: Σ δs = 0, Σ s̄×δs = 0, Σ s̄·δs = 0");
            let centroid = sensors_mm.iter().sum::<Vec3>() / k_count as f64;
            for a in 0..3 {
                let mut translation = DVector::zeros(n);
                let mut rotation = DVector::zeros(n);
                for (k, s) in sensors_mm.iter().enumerate() {
                    let about = skew(&(s - centroid));
                    translation[PER_SENSOR * k + 12 + a] = 1.0;
                    for c in 0..3 {
                        rotation[PER_SENSOR * k + 12 + c] = about[(a, c)];
                    }
                }
                rows.push(translation);
                rows.push(rotation);
            }
            let mut size = DVector::zeros(n);
            for (k, s) in sensors_mm.iter().enumerate() {
                for c in 0..3 {
                    size[PER_SENSOR * k + 12 + c] = s[c] - centroid[c];
                }
            }
            rows.push(size);
        } else {
            description.push("positions as configured: δs = 0");
            for k in 0..k_count {
                for a in 0..3 {
                    let mut row = DVector::zeros(n);
                    row[PER_SENSOR * k + 12 + a] = 1.0;
                    rows.push(row);
                }
            }
        }
    }

    fn from_constraints(
        scale: DVector<f64>,
        names: Vec<String>,
        rows: Vec<DVector<f64>>,
        description: Vec<&'static str>,
    ) -> Self {
        let n = scale.len();
        // In z-space a constraint c·g = 0 reads (c ∘ scale)·z = 0; the free increments are the
        // eigenvectors of the projector onto the constraints' orthogonal complement.
        let basis = if rows.is_empty() {
            DMatrix::identity(n, n)
        } else {
            let c = DMatrix::from_fn(rows.len(), n, |i, j| rows[i][j] * scale[j]);
            let gram = &c * c.transpose();
            let inverse = gram.pseudo_inverse(1e-12).unwrap_or_else(|_| DMatrix::zeros(rows.len(), rows.len()));
            let projector = DMatrix::identity(n, n) - c.transpose() * inverse * &c;
            let eigen = SymmetricEigen::new(projector);
            let free: Vec<usize> = (0..n).filter(|&i| eigen.eigenvalues[i] > 0.5).collect();
            DMatrix::from_fn(n, free.len(), |i, j| eigen.eigenvectors[(i, free[j])])
        };
        Gauge { scale, basis, names, description }
    }

    /// Solves `normal · δ = −gradient` within the gauge, over the directions whose standard
    /// deviation (noise `noise_ut`) is at most `limit` prior units; the others stay at zero.
    pub(crate) fn solve(&self, normal: &DMatrix<f64>, gradient: &DVector<f64>, noise_ut: f64, limit: f64) -> Solve {
        let scaled =
            DMatrix::from_fn(normal.nrows(), normal.ncols(), |i, j| normal[(i, j)] * self.scale[i] * self.scale[j]);
        let reduced = self.basis.transpose() * scaled * &self.basis;
        let reduced = (&reduced + reduced.transpose()) * 0.5;
        let eigen = SymmetricEigen::new(reduced);
        let gz = self.basis.transpose() * gradient.component_mul(&self.scale);
        // sd along an eigenvector = σ/√λ (prior units): excited when λ ≥ (σ/limit)².
        let floor = (noise_ut / limit).powi(2);
        let mut step = DVector::zeros(self.basis.ncols());
        let mut covariance_z = DMatrix::zeros(self.basis.ncols(), self.basis.ncols());
        let mut unexcited_z = DMatrix::zeros(self.basis.ncols(), self.basis.ncols());
        let mut unexcited = Vec::new();
        let mut worst = 0.0f64;
        let mut directions = Vec::with_capacity(self.basis.ncols());
        for (i, lambda) in eigen.eigenvalues.iter().enumerate() {
            let v = eigen.eigenvectors.column(i);
            directions.push((self.kind(&(&self.basis * v)), *lambda >= floor));
            if *lambda >= floor {
                step -= v * (v.dot(&gz) / lambda);
                covariance_z += v * v.transpose() / *lambda;
                worst = worst.max(1.0 / lambda.sqrt());
            } else {
                unexcited_z += v * v.transpose();
                let sd = noise_ut / lambda.max(0.0).sqrt();
                unexcited.push(format!("{} (sd {sd:.2} of its prior size)", self.describe(&(&self.basis * v))));
            }
        }
        let delta = (&self.basis * step).component_mul(&self.scale);
        let covariance = self.to_g_space(&covariance_z);
        let unexcited_covariance = self.to_g_space(&unexcited_z);
        Solve {
            delta,
            unexcited,
            free: self.basis.ncols(),
            covariance,
            unexcited_covariance,
            worst_excited_sd: worst,
            directions,
        }
    }

    /// The kind of unknown a z-space direction moves most (its largest share of squared size).
    fn kind(&self, direction: &DVector<f64>) -> CorrectionKind {
        let n = direction.len();
        let mut share = [0.0f64; 4];
        for (i, v) in direction.iter().enumerate() {
            share[CorrectionKind::of_unknown(i, n) as usize] += v * v;
        }
        let largest = (0..4).max_by(|a, b| share[*a].total_cmp(&share[*b])).unwrap_or(3);
        CorrectionKind::ALL[largest]
    }

    /// A covariance of the free z-space coordinates as one of the global unknowns.
    fn to_g_space(&self, z: &DMatrix<f64>) -> DMatrix<f64> {
        let full = &self.basis * z * self.basis.transpose();
        DMatrix::from_fn(full.nrows(), full.ncols(), |i, j| full[(i, j)] * self.scale[i] * self.scale[j])
    }

    /// What a z-space direction moves most (components within half of its largest, at most four).
    fn describe(&self, direction: &DVector<f64>) -> String {
        let largest = direction.amax();
        let mut parts: Vec<(usize, f64)> =
            direction.iter().enumerate().filter(|(_, v)| v.abs() >= 0.5 * largest).map(|(i, v)| (i, v.abs())).collect();
        parts.sort_by(|a, b| b.1.total_cmp(&a.1));
        parts.truncate(4);
        parts.iter().map(|(i, _)| self.names[*i].as_str()).collect::<Vec<_>>().join(" + ")
    }
}
