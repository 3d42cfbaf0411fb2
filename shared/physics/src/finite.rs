//! The finite-magnet field model of the fits: a uniformly magnetised cylinder seen from outside as
//! its dipole plus the next two terms of its multipole expansion (l = 3 and l = 5), any direction
//! of magnetisation, with exact first derivatives by moment, offset and axis.
//!
//! Outside a uniformly magnetised body of volume V and moment m, B = (µ0/4π)·∇∇(Φ/V)·m, where
//! Φ(p) = ∫_V dV′/|p − p′| is the body's "shape potential" (the Newtonian potential of a unit
//! density). For a cylinder of axis n, diameter d and length L, centred at the origin, the shape is
//! even along n, so Φ/V = 1/ρ + k₂·P₂(x)/ρ³ + k₄·P₄(x)/ρ⁵ + O(ρ⁻⁷) with x = n·p/ρ and
//! k₂ = (L² − 3d²/4)/12, k₄ = L⁴/80 − L²d²/32 + d⁴/128 (the volume averages of r′²P₂ and r′⁴P₄).
//! The Hessian turns those shape terms into the field's l = 3 and l = 5 terms, for axial and
//! diametral magnetisation alike. For axial m the l = 3 term is the octupole
//! (µ0/4π)(m c/2)/ρ⁵·[4P₃(x)û + P₃′(x)(xû − n)] with c = 6k₂ = L²/2 − 3d²/8.
//!
//! Written with z = n·p and s = p·p, Φ/V = Σ cᵢ z^aᵢ s^bᵢ, so B = K·(A n + C p + E m) with
//! A = Φ_zz (n·m) + 2Φ_zs (p·m), C = 2Φ_zs (n·m) + 4Φ_ss (p·m), E = 2Φ_s; the derivatives below are
//! those of this form (checked against central differences and the exact field in the tests).

use crate::model::{DIPOLE_CONSTANT, dipole_field, dipole_field_gradient, dipole_tensor};
use crate::{Mat3, Vec3};

/// The shape constants of one magnet's multipole expansion; zero for a point dipole.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Shape {
    /// k₂ = ⟨r′²P₂(cos θ′)⟩ over the body, mm².
    pub k2_mm2: f64,
    /// k₄ = ⟨r′⁴P₄(cos θ′)⟩ over the body, mm⁴.
    pub k4_mm4: f64,
}

impl Shape {
    /// A point dipole.
    pub const POINT: Shape = Shape { k2_mm2: 0.0, k4_mm4: 0.0 };

    /// A solid cylinder of `diameter_mm` and `length_mm` (its axis is given separately).
    pub fn cylinder(diameter_mm: f64, length_mm: f64) -> Self {
        let (d2, l2) = (diameter_mm * diameter_mm, length_mm * length_mm);
        Self { k2_mm2: (l2 - 0.75 * d2) / 12.0, k4_mm4: l2 * l2 / 80.0 - l2 * d2 / 32.0 + d2 * d2 / 128.0 }
    }

    /// The shape averaged over every axis perpendicular to a fixed direction u, written as a
    /// shape of axis u: by the addition theorem ⟨P_l(n·û)⟩ = P_l(0)·P_l(u·û), so k₂ → −k₂/2 and
    /// k₄ → 3k₄/8. What the 15-parameter fit uses for a diametral magnet (its axis is unknown there;
    /// only its moment's direction u is).
    pub fn averaged_about_perpendicular_axes(&self) -> Self {
        Self { k2_mm2: -0.5 * self.k2_mm2, k4_mm4: 0.375 * self.k4_mm4 }
    }

    /// True for a point dipole.
    pub fn is_point(&self) -> bool {
        self.k2_mm2 == 0.0 && self.k4_mm4 == 0.0
    }

    /// The coefficients c of Φ/V = Σ c·z^a·s^(−1/2 − j), in the order of [`MONOMIALS`].
    #[inline]
    fn coefficients(&self) -> [f64; 6] {
        let (k2, k4) = (self.k2_mm2, self.k4_mm4);
        [1.0, -0.5 * k2, 1.5 * k2, 0.375 * k4, -3.75 * k4, 4.375 * k4]
    }
}

/// (a, j) of the monomials z^a·s^(−1/2 − j): 1/ρ; the two of k₂P₂/ρ³; the three of k₄P₄/ρ⁵.
const MONOMIALS: [(usize, usize); 6] = [(0, 0), (0, 1), (2, 2), (0, 2), (2, 3), (4, 4)];
/// (i, k) of the partial derivatives ∂z^i ∂s^k needed, in the order of [`Partials`]' fields.
const DERIVATIVES: [(usize, usize); 8] = [(0, 1), (2, 0), (1, 1), (0, 2), (3, 0), (2, 1), (1, 2), (0, 3)];

/// x(x − 1)…(x − n + 1).
const fn falling(x: f64, n: usize) -> f64 {
    let mut acc = 1.0;
    let mut k = 0;
    while k < n {
        acc *= x - k as f64;
        k += 1;
    }
    acc
}

/// (a)_i·(b)_k for every monomial and derivative: ∂z^i ∂s^k z^a s^b = (a)_i (b)_k z^(a−i) s^(b−k).
const FACTORS: [[f64; 8]; 6] = {
    let mut table = [[0.0; 8]; 6];
    let mut m = 0;
    while m < 6 {
        let (a, j) = MONOMIALS[m];
        let mut d = 0;
        while d < 8 {
            let (i, k) = DERIVATIVES[d];
            table[m][d] = falling(a as f64, i) * falling(-0.5 - j as f64, k);
            d += 1;
        }
        m += 1;
    }
    table
};

/// Partial derivatives of Φ/V in (z, s) that the field and its derivatives need.
#[derive(Clone, Copy, Debug, Default)]
struct Partials {
    s: f64,
    zz: f64,
    zs: f64,
    ss: f64,
    zzz: f64,
    zzs: f64,
    zss: f64,
    sss: f64,
}

#[inline]
fn partials(shape: &Shape, z: f64, s: f64) -> Partials {
    let inv_rho = 1.0 / s.sqrt();
    let inv_s = 1.0 / s;
    let mut inv_s_pow = [inv_rho; 8];
    for i in 1..8 {
        inv_s_pow[i] = inv_s_pow[i - 1] * inv_s;
    }
    let z_pow = [1.0, z, z * z, z * z * z, z * z * z * z];
    let c = shape.coefficients();
    let mut p = [0.0; 8];
    for (m, &(a, j)) in MONOMIALS.iter().enumerate() {
        for (d, &(i, k)) in DERIVATIVES.iter().enumerate() {
            if i <= a {
                p[d] += c[m] * FACTORS[m][d] * z_pow[a - i] * inv_s_pow[j + k];
            }
        }
    }
    let [s, zz, zs, ss, zzz, zzs, zss, sss] = p;
    Partials { s, zz, zs, ss, zzz, zzs, zss, sss }
}

/// The field of a magnet of shape `shape`, unit axis `axis` and moment `m` (mA·m²) at offset `d`
/// (field point − magnet centre, mm), µT.
#[inline]
pub fn field(shape: &Shape, axis: &Vec3, m: &Vec3, d: &Vec3) -> Vec3 {
    if shape.is_point() {
        return dipole_field(m, d);
    }
    let f = partials(shape, axis.dot(d), d.norm_squared());
    let (nm, pm) = (axis.dot(m), d.dot(m));
    let a = f.zz * nm + 2.0 * f.zs * pm;
    let c = 2.0 * f.zs * nm + 4.0 * f.ss * pm;
    (axis * a + d * c + m * (2.0 * f.s)) * DIPOLE_CONSTANT
}

/// The field of one magnet and its derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Derivatives {
    /// B, µT.
    pub field: Vec3,
    /// ∂B/∂m (symmetric: the field tensor), µT per mA·m².
    pub by_moment: Mat3,
    /// ∂B/∂d, the offset field point − centre, µT/mm.
    pub by_offset: Mat3,
    /// ∂B/∂n with the axis treated as a free vector, µT per unit.
    pub by_axis: Mat3,
}

/// [`field`] and its derivatives.
#[inline]
pub fn derivatives(shape: &Shape, axis: &Vec3, m: &Vec3, d: &Vec3) -> Derivatives {
    if shape.is_point() {
        return Derivatives {
            field: dipole_field(m, d),
            by_moment: dipole_tensor(d),
            by_offset: dipole_field_gradient(m, d),
            by_axis: Mat3::zeros(),
        };
    }
    finite_derivatives(shape, axis, m, d)
}

fn finite_derivatives(shape: &Shape, n: &Vec3, m: &Vec3, d: &Vec3) -> Derivatives {
    let f = partials(shape, n.dot(d), d.norm_squared());
    let (nm, pm) = (n.dot(m), d.dot(m));
    let a = f.zz * nm + 2.0 * f.zs * pm;
    let c = 2.0 * f.zs * nm + 4.0 * f.ss * pm;
    let e = 2.0 * f.s;
    let field = (n * a + d * c + m * e) * DIPOLE_CONSTANT;

    let ndt = n * d.transpose();
    let by_moment =
        (n * n.transpose() * f.zz + (ndt + ndt.transpose()) * (2.0 * f.zs) + d * d.transpose() * (4.0 * f.ss))
            .map(|v| v * DIPOLE_CONSTANT)
            + Mat3::identity() * (e * DIPOLE_CONSTANT);

    // ∂/∂d with ∂z/∂d = n, ∂s/∂d = 2d, ∂(d·m)/∂d = m.
    let grad_a = n * (f.zzz * nm + 2.0 * f.zzs * pm) + d * (2.0 * (f.zzs * nm + 2.0 * f.zss * pm)) + m * (2.0 * f.zs);
    let grad_c = n * (2.0 * f.zzs * nm + 4.0 * f.zss * pm)
        + d * (2.0 * (2.0 * f.zss * nm + 4.0 * f.sss * pm))
        + m * (4.0 * f.ss);
    let grad_e = n * (2.0 * f.zs) + d * (4.0 * f.ss);
    let by_offset = (n * grad_a.transpose() + d * grad_c.transpose() + m * grad_e.transpose() + Mat3::identity() * c)
        * DIPOLE_CONSTANT;

    // ∂/∂n with ∂z/∂n = d, ∂(n·m)/∂n = m.
    let grad_a = d * (f.zzz * nm + 2.0 * f.zzs * pm) + m * f.zz;
    let grad_c = d * (2.0 * f.zzs * nm + 4.0 * f.zss * pm) + m * (2.0 * f.zs);
    let grad_e = d * (2.0 * f.zs);
    let by_axis = (n * grad_a.transpose() + d * grad_c.transpose() + m * grad_e.transpose() + Mat3::identity() * a)
        * DIPOLE_CONSTANT;
    Derivatives { field, by_moment, by_offset, by_axis }
}

/// The field of an axial magnet (axis = the moment's direction n = m/|m|) and its derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxialDerivatives {
    /// B, µT.
    pub field: Vec3,
    /// ∂B/∂d, µT/mm.
    pub by_offset: Mat3,
    /// ∂B/∂n at fixed |m| (n treated as a free vector): what a rotation of the magnet moves.
    pub by_direction: Mat3,
    /// ∂B/∂m with the axis following m (the 15-parameter problem).
    pub by_moment: Mat3,
}

/// [`derivatives`] for an axial magnet, written in μ = |m| and n: B = Kμ(g n + h d) with
/// g = Φ_zz + 2zΦ_zs + 2Φ_s and h = 2Φ_zs + 4zΦ_ss (fewer products than the general form).
/// `m` must be non-zero.
pub fn axial_derivatives(shape: &Shape, m: &Vec3, d: &Vec3) -> AxialDerivatives {
    let mu = m.norm();
    let n = m / mu;
    let z = n.dot(d);
    let f = partials(shape, z, d.norm_squared());
    let g = f.zz + 2.0 * z * f.zs + 2.0 * f.s;
    let h = 2.0 * f.zs + 4.0 * z * f.ss;
    let g_z = f.zzz + 4.0 * f.zs + 2.0 * z * f.zzs;
    let g_s = f.zzs + 2.0 * z * f.zss + 2.0 * f.ss;
    let h_z = 2.0 * f.zzs + 4.0 * f.ss + 4.0 * z * f.zss;
    let h_s = 2.0 * f.zss + 4.0 * z * f.sss;
    let k = DIPOLE_CONSTANT * mu;
    let field = (n * g + d * h) * k;
    // ∂/∂d with ∂z/∂d = n and ∂s/∂d = 2d.
    let by_offset = (n * (n * g_z + d * (2.0 * g_s)).transpose() + d * (n * h_z + d * (2.0 * h_s)).transpose()) * k
        + Mat3::identity() * (h * k);
    // ∂/∂n with ∂z/∂n = d.
    let by_direction = (n * d.transpose() * g_z + d * d.transpose() * h_z) * k + Mat3::identity() * (g * k);
    // m = μn: ∂B/∂m = (B/μ)nᵀ + ∂B/∂n·(I − nnᵀ)/μ.
    let by_moment = field * (n.transpose() / mu) + by_direction * ((Mat3::identity() - n * n.transpose()) / mu);
    AxialDerivatives { field, by_offset, by_direction, by_moment }
}
