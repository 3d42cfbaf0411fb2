//! The first-point lock: finding the solution of a sample with no guess.
//!
//! The deterministic lock exploits that the field is linear in (B_geo, m1, m2) once the two
//! positions are fixed. On a grid over the tracking volume it (1) scores every point as a single
//! dipole plus a uniform field by linear least squares, (2) for the best local minima, scores
//! every second point given the first, and (3) polishes the best pairs with the full
//! 15-parameter LM, keeping the lowest residual. No random numbers; the same sample always
//! gives the same lock. The paper's random multistart is kept for comparison.

use levenberg_marquardt::{LeastSquaresProblem, LevenbergMarquardt};
use nalgebra::storage::Owned;
use std::ops::AddAssign;

use nalgebra::{DMatrix, DVector, Dyn, Matrix6, SMatrix, SVector, Vector6};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::fit::{Fit15, FitOptions, fit15, swapped_labels};
use crate::model::{DualDipole, Geometry, dipole_field_gradient, dipole_tensor};
use crate::{Mat3, Vec3};

/// Settings of the lock.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LockOptions {
    /// Spacing of the search grid, mm.
    pub grid_step_mm: f64,
    /// How far the grid extends beyond the sensors' bounding box, mm.
    pub margin_mm: f64,
    /// Grid points closer than this to a sensor are skipped, mm.
    pub min_sensor_distance_mm: f64,
    /// Smallest separation of the two dipoles considered, mm.
    pub min_separation_mm: f64,
    /// Single-dipole local minima tried as the first position.
    pub first_candidates: usize,
    /// Second positions tried for each first one.
    pub second_candidates: usize,
    /// Patience of the variable-projection polish (evaluations per parameter).
    pub varpro_patience: usize,
    /// Refine candidate pairs by variable projection before the full fit.
    pub refine_pairs: bool,
    /// Separations of the straddling candidate pairs, mm.
    pub separations_mm: [f64; 3],
    /// Directions of the straddling candidate pairs (evenly over the sphere).
    pub directions: usize,
    /// Candidates polished per single-dipole centre, best linear cost first.
    pub polish_per_centre: usize,
    /// A polished candidate at or below this RMS residual ends the search early, µT.
    pub accept_rms_ut: f64,
    /// Solver settings for the polishing fits.
    pub fit: FitOptions,
}

impl LockOptions {
    /// Defaults for an array with per-axis noise `noise_ut`.
    pub fn for_noise(noise_ut: f64) -> Self {
        Self {
            grid_step_mm: 5.0,
            margin_mm: 15.0,
            min_sensor_distance_mm: 4.0,
            min_separation_mm: 4.0,
            first_candidates: 3,
            second_candidates: 4,
            varpro_patience: 30,
            separations_mm: [10.0, 18.0, 26.0],
            refine_pairs: true,
            directions: 48,
            polish_per_centre: 6,
            accept_rms_ut: 4.0 * noise_ut,
            fit: FitOptions { patience: 100, ..FitOptions::default() },
        }
    }
}

/// A lock: the best fit found, labelled by strength (|m1| ≥ |m2|).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LockOutcome {
    /// The fit, already labelled by strength.
    pub fit: Fit15,
    /// Polishing fits run.
    pub attempts: u32,
}

type Normal6 = Matrix6<f64>;

/// Precomputed grid kernels for one geometry; build once, lock many samples.
#[derive(Debug, Clone)]
pub struct Locker {
    geometry: Geometry,
    options: LockOptions,
    points: Vec<Vec3>,
    /// Field tensors G(s_k − p_i), point-major: `tensors[i * K + k]`.
    tensors: Vec<Mat3>,
    /// Inverse normal matrix of the single-dipole problem [I | G_i] per point.
    normal_inv: Vec<Normal6>,
    /// Grid index → point index (None where skipped), and the grid's dimensions.
    cells: Vec<Option<usize>>,
    dims: [usize; 3],
    point_cell: Vec<[usize; 3]>,
    directions: Vec<Vec3>,
}

struct Stage1 {
    cost: Vec<f64>,
    /// N_i⁻¹·rhs_i: (B_geo, m) of the single-dipole fit at each point.
    solution: Vec<Vector6<f64>>,
}

impl Locker {
    /// Precomputes the kernels of `geometry`'s grid.
    pub fn new(geometry: &Geometry, options: LockOptions) -> Self {
        let sensors = geometry.sensors_mm();
        let k = sensors.len();
        let mut lo = sensors[0];
        let mut hi = sensors[0];
        for s in sensors {
            lo = lo.inf(s);
            hi = hi.sup(s);
        }
        lo -= Vec3::repeat(options.margin_mm);
        hi += Vec3::repeat(options.margin_mm);
        let step = options.grid_step_mm;
        let dims = [0, 1, 2].map(|a| ((hi[a] - lo[a]) / step).floor() as usize + 1);
        let mut cells = vec![None; dims[0] * dims[1] * dims[2]];
        let (mut points, mut tensors, mut normal_inv, mut point_cell) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for ix in 0..dims[0] {
            for iy in 0..dims[1] {
                for iz in 0..dims[2] {
                    let p = lo + Vec3::new(ix as f64, iy as f64, iz as f64) * step;
                    if sensors.iter().any(|s| (s - p).norm() < options.min_sensor_distance_mm) {
                        continue;
                    }
                    let g: Vec<Mat3> = sensors.iter().map(|s| dipole_tensor(&(s - p))).collect();
                    let sg: Mat3 = g.iter().sum();
                    let sgg: Mat3 = g.iter().map(|m| m * m).sum();
                    let mut n = Normal6::zeros();
                    n.fixed_view_mut::<3, 3>(0, 0).copy_from(&(Mat3::identity() * k as f64));
                    n.fixed_view_mut::<3, 3>(0, 3).copy_from(&sg);
                    n.fixed_view_mut::<3, 3>(3, 0).copy_from(&sg);
                    n.fixed_view_mut::<3, 3>(3, 3).copy_from(&sgg);
                    let Some(inv) = n.cholesky().map(|c| c.inverse()) else {
                        continue;
                    };
                    cells[(ix * dims[1] + iy) * dims[2] + iz] = Some(points.len());
                    points.push(p);
                    tensors.extend(g);
                    normal_inv.push(inv);
                    point_cell.push([ix, iy, iz]);
                }
            }
        }
        let directions = sphere_directions(options.directions);
        Self { geometry: geometry.clone(), options, points, tensors, normal_inv, cells, dims, point_cell, directions }
    }

    /// The geometry this locker was built for.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Grid points searched.
    pub fn grid_points(&self) -> usize {
        self.points.len()
    }

    fn stage1(&self, sample: &[Vec3]) -> Stage1 {
        let k = sample.len();
        let sum_b: Vec3 = sample.iter().sum();
        let bb: f64 = sample.iter().map(|b| b.norm_squared()).sum();
        let n = self.points.len();
        let (mut cost, mut solution) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for i in 0..n {
            let g = &self.tensors[i * k..(i + 1) * k];
            let gbi: Vec3 = g.iter().zip(sample).map(|(g, b)| g * b).sum();
            let rhs = Vector6::new(sum_b.x, sum_b.y, sum_b.z, gbi.x, gbi.y, gbi.z);
            let sol = self.normal_inv[i] * rhs;
            cost.push(bb - rhs.dot(&sol));
            solution.push(sol);
        }
        Stage1 { cost, solution }
    }

    /// Points that are local minima of `cost` over their 26 grid neighbours, best first.
    fn local_minima(&self, cost: &[f64], allowed: impl Fn(usize) -> bool, limit: usize) -> Vec<usize> {
        let mut minima: Vec<usize> = (0..self.points.len())
            .filter(|&i| allowed(i) && cost[i].is_finite())
            .filter(|&i| {
                let [x, y, z] = self.point_cell[i];
                let mut is_min = true;
                for dx in -1i64..=1 {
                    for dy in -1i64..=1 {
                        for dz in -1i64..=1 {
                            let (nx, ny, nz) = (x as i64 + dx, y as i64 + dy, z as i64 + dz);
                            if (dx, dy, dz) == (0, 0, 0)
                                || nx < 0
                                || ny < 0
                                || nz < 0
                                || nx >= self.dims[0] as i64
                                || ny >= self.dims[1] as i64
                                || nz >= self.dims[2] as i64
                            {
                                continue;
                            }
                            let cell = (nx as usize * self.dims[1] + ny as usize) * self.dims[2] + nz as usize;
                            if let Some(j) = self.cells[cell]
                                && allowed(j)
                                && cost[j] < cost[i]
                            {
                                is_min = false;
                            }
                        }
                    }
                }
                is_min
            })
            .collect();
        minima.sort_by(|&a, &b| cost[a].total_cmp(&cost[b]));
        minima.truncate(limit);
        minima
    }

    /// For a first dipole at `p1` (anywhere, not only on the grid), the cost of every grid
    /// point as the second position, with the linear optimum there.
    fn stage2(&self, sample: &[Vec3], s1: &Stage1, p1: &Vec3) -> Vec<f64> {
        let k = sample.len();
        let gi: Vec<Mat3> = self.geometry.sensors_mm().iter().map(|s| dipole_tensor(&(s - p1))).collect();
        let sum_g: Mat3 = gi.iter().sum();
        let sum_gg: Mat3 = gi.iter().map(|g| g * g).sum();
        let gb: Vec3 = gi.iter().zip(sample).map(|(g, b)| g * b).sum();
        let min_sep2 = self.options.min_separation_mm.powi(2);
        let mut cost = vec![f64::INFINITY; self.points.len()];
        for (j, c_j) in cost.iter_mut().enumerate() {
            if (self.points[j] - p1).norm_squared() < min_sep2 {
                continue;
            }
            let gj = &self.tensors[j * k..(j + 1) * k];
            // C = [I | G_j]ᵀ G_1 (6×3); eliminating (B_geo, m_j) leaves a 3×3 system in m_1
            // whose Schur complement gives the pair's cost from the single-dipole cost at j.
            let cross: Mat3 = gj.iter().zip(&gi).map(|(a, b)| a * b).sum();
            let mut c = SMatrix::<f64, 6, 3>::zeros();
            c.fixed_view_mut::<3, 3>(0, 0).copy_from(&sum_g);
            c.fixed_view_mut::<3, 3>(3, 0).copy_from(&cross);
            let schur: Mat3 = sum_gg - c.transpose() * (self.normal_inv[j] * c);
            let u: Vec3 = gb - c.transpose() * s1.solution[j];
            if let Some(chol) = schur.cholesky() {
                *c_j = s1.cost[j] - u.dot(&chol.solve(&u));
            }
        }
        cost
    }

    /// Locks onto `sample` with no guess (deterministic). The sample must match the geometry.
    ///
    /// Candidate pairs of positions come from the best single-dipole minima on the grid, each
    /// refined off the grid (variable projection): (a) the best grid partners of that position
    /// and (b), because with magnets close together the single-dipole optimum lies between
    /// them, pairs straddling it along a fixed set of directions and separations. Every
    /// candidate is scored by its linear least-squares cost; the best are refined off the grid
    /// as pairs and polished with the full 15-parameter fit, in order of cost. The first
    /// polished fit at or below `accept_rms_ut` ends the search; otherwise a second, wider pass
    /// (two more centres, twice the candidates each) runs, and then the lowest wins. The wider pass
    /// is for the rare sample whose true pair scores low by the linear (point-dipole) cost, which
    /// finite magnets make a little less exact.
    pub fn lock(&self, sample: &[Vec3]) -> LockOutcome {
        let sensors = self.geometry.sensors_mm();
        let patience = self.options.varpro_patience;
        let s1 = self.stage1(sample);
        let mut best: Option<Fit15> = None;
        let mut attempts = 0;
        let mut tried: Vec<(Vec3, Vec3)> = Vec::new();
        let passes = [
            (self.options.first_candidates, self.options.polish_per_centre),
            (self.options.first_candidates + 2, 2 * self.options.polish_per_centre),
        ];
        // Centres in order of their single-dipole cost; the next is looked at only when the
        // candidates of this one gave no acceptable fit.
        for (first_candidates, polish_per_centre) in passes {
            let firsts = self.local_minima(&s1.cost, |_| true, first_candidates);
            for &i in &firsts {
                let centre = refine_positions(sensors, sample, &[self.points[i]], patience)
                    .map(|(p, _, _)| p[0])
                    .filter(|p| (p - self.points[i]).norm() < 3.0 * self.options.grid_step_mm)
                    .unwrap_or(self.points[i]);
                let mut candidates: Vec<(f64, Vec3, Vec3)> = Vec::new();
                let cost = self.stage2(sample, &s1, &centre);
                for j in self.local_minima(&cost, |j| cost[j].is_finite(), self.options.second_candidates) {
                    candidates.push((cost[j], centre, self.points[j]));
                }
                for u in &self.directions {
                    for &separation in &self.options.separations_mm {
                        for fraction in [1.0 / 3.0, 0.5] {
                            let (p1, p2) =
                                (centre - u * (fraction * separation), centre + u * ((1.0 - fraction) * separation));
                            if let Some(c) = pair_cost(sensors, sample, &p1, &p2) {
                                candidates.push((c, p1, p2));
                            }
                        }
                    }
                }
                candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
                for (_, p1, p2) in candidates.into_iter().take(polish_per_centre) {
                    let refined = if self.options.refine_pairs {
                        refine_positions(sensors, sample, &[p1, p2], patience)
                    } else {
                        linear_guess(sensors, sample, &[p1, p2])
                    };
                    let Some((p, b_geo, m)) = refined else {
                        continue;
                    };
                    // Candidates that refine to a pair already polished add nothing.
                    let same = |(a, b): &(Vec3, Vec3)| {
                        ((a - p[0]).norm() < 0.5 && (b - p[1]).norm() < 0.5)
                            || ((a - p[1]).norm() < 0.5 && (b - p[0]).norm() < 0.5)
                    };
                    if tried.iter().any(same) {
                        continue;
                    }
                    tried.push((p[0], p[1]));
                    let guess =
                        DualDipole { r_mm: p[0], b_geo_ut: b_geo, m1_mam2: m[0], d_mm: p[1] - p[0], m2_mam2: m[1] };
                    let fit = fit15(&self.geometry, sample, &guess, &self.options.fit);
                    attempts += 1;
                    if fit.pose.is_finite() && best.is_none_or(|b| fit.report.rms_ut < b.report.rms_ut) {
                        best = Some(fit);
                    }
                    if best.is_some_and(|b| b.report.rms_ut <= self.options.accept_rms_ut) {
                        return finish(best, attempts, &self.geometry, sample, &self.options.fit);
                    }
                }
            }
        }
        finish(best, attempts, &self.geometry, sample, &self.options.fit)
    }

    /// The paper's first-point procedure: `attempts` LM fits from guesses drawn uniformly in the
    /// hypervolume r = array centre ± 30 mm, D ± 30 mm, B_geo ± 50 µT, m ± 3 mA·m²; the lowest
    /// residual wins. Reproducible for a given `seed`; kept for comparison with [`Locker::lock`].
    pub fn multistart(&self, sample: &[Vec3], attempts: u32, seed: u64) -> LockOutcome {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let centre: Vec3 = self.geometry.sensors_mm().iter().sum::<Vec3>() / self.geometry.len() as f64;
        let mut draw = |half: f64| {
            Vec3::new(rng.random_range(-half..half), rng.random_range(-half..half), rng.random_range(-half..half))
        };
        let mut best: Option<Fit15> = None;
        for _ in 0..attempts {
            let guess = DualDipole {
                r_mm: centre + draw(30.0),
                b_geo_ut: draw(50.0),
                m1_mam2: draw(3.0),
                d_mm: draw(30.0),
                m2_mam2: draw(3.0),
            };
            let fit = fit15(&self.geometry, sample, &guess, &self.options.fit);
            if fit.pose.is_finite() && best.is_none_or(|b| fit.report.rms_ut < b.report.rms_ut) {
                best = Some(fit);
            }
        }
        finish(best, attempts, &self.geometry, sample, &self.options.fit)
    }
}

/// The lock's polishing problem: only the dipoles' positions are free (one or two); for each
/// choice B_geo and the moments are the linear least-squares optimum (variable projection).
/// Eliminating the linear parameters removes most of the 15-parameter problem's local minima,
/// so this converges from the grid's coarse points where the full fit does not. Jacobian:
/// Kaufman's approximation P⊥ · ∂(A x)/∂p, P⊥ the projector onto the complement of A's columns.
struct VarPro<'a> {
    sensors: &'a [Vec3],
    sample: &'a [Vec3],
    x: DVector<f64>,
}

/// A, the linear optimum x and the Cholesky factor of AᵀA.
type LinearSolution = (DMatrix<f64>, DVector<f64>, nalgebra::Cholesky<f64, Dyn>);

impl VarPro<'_> {
    fn dipoles(&self) -> usize {
        self.x.len() / 3
    }

    fn position(&self, n: usize) -> Vec3 {
        self.x.fixed_rows::<3>(3 * n).into()
    }

    /// A = [I | G(s − p1) | G(s − p2) …] and the linear optimum (B_geo, m1, m2 …).
    fn linear(&self) -> Option<LinearSolution> {
        let k = self.sensors.len();
        let n = self.dipoles();
        let mut a = DMatrix::<f64>::zeros(3 * k, 3 + 3 * n);
        let mut b = DVector::<f64>::zeros(3 * k);
        for (i, (s, f)) in self.sensors.iter().zip(self.sample).enumerate() {
            a.fixed_view_mut::<3, 3>(3 * i, 0).copy_from(&Mat3::identity());
            for d in 0..n {
                a.fixed_view_mut::<3, 3>(3 * i, 3 + 3 * d).copy_from(&dipole_tensor(&(s - self.position(d))));
            }
            b.fixed_rows_mut::<3>(3 * i).copy_from(f);
        }
        let chol = (a.transpose() * &a).cholesky()?;
        let x = chol.solve(&(a.transpose() * &b));
        Some((a, x, chol))
    }

    /// The linear optimum: B_geo and one moment per position.
    fn moments(&self) -> Option<(Vec3, Vec<Vec3>)> {
        let (_, x, _) = self.linear()?;
        Some((x.fixed_rows::<3>(0).into(), (0..self.dipoles()).map(|d| x.fixed_rows::<3>(3 + 3 * d).into()).collect()))
    }
}

impl LeastSquaresProblem<f64, Dyn, Dyn> for VarPro<'_> {
    type ResidualStorage = Owned<f64, Dyn>;
    type JacobianStorage = Owned<f64, Dyn, Dyn>;
    type ParameterStorage = Owned<f64, Dyn>;

    fn set_params(&mut self, x: &DVector<f64>) {
        self.x.copy_from(x);
    }

    fn params(&self) -> DVector<f64> {
        self.x.clone()
    }

    fn residuals(&self) -> Option<DVector<f64>> {
        let (a, x, _) = self.linear()?;
        let mut r = a * x;
        for (i, f) in self.sample.iter().enumerate() {
            let mut row = r.fixed_rows_mut::<3>(3 * i);
            row -= f;
        }
        Some(r)
    }

    fn jacobian(&self) -> Option<DMatrix<f64>> {
        let (a, x, chol) = self.linear()?;
        let k = self.sensors.len();
        let n = self.dipoles();
        let mut da = DMatrix::<f64>::zeros(3 * k, 3 * n);
        for (i, s) in self.sensors.iter().enumerate() {
            for d in 0..n {
                let m: Vec3 = x.fixed_rows::<3>(3 + 3 * d).into();
                // The field of a dipole at p seen at s depends on s − p: ∂/∂p = −∂/∂(s − p).
                da.fixed_view_mut::<3, 3>(3 * i, 3 * d)
                    .copy_from(&(-dipole_field_gradient(&m, &(s - self.position(d)))));
            }
        }
        let coef = chol.solve(&(a.transpose() * &da));
        Some(da - a * coef)
    }
}

/// The linear least-squares cost ‖b − A x‖² of dipoles at `p1` and `p2` with the best
/// (B_geo, m1, m2); `None` where A is rank-deficient.
fn pair_cost(sensors: &[Vec3], sample: &[Vec3], p1: &Vec3, p2: &Vec3) -> Option<f64> {
    let mut n = SMatrix::<f64, 9, 9>::zeros();
    let mut rhs = SVector::<f64, 9>::zeros();
    let mut bb = 0.0;
    for (s, b) in sensors.iter().zip(sample) {
        let g1 = dipole_tensor(&(s - p1));
        let g2 = dipole_tensor(&(s - p2));
        let blocks = [Mat3::identity(), g1, g2];
        for (r, br) in blocks.iter().enumerate() {
            for (c, bc) in blocks.iter().enumerate().skip(r) {
                let prod = br.transpose() * bc;
                n.fixed_view_mut::<3, 3>(3 * r, 3 * c).add_assign(&prod);
                if c != r {
                    n.fixed_view_mut::<3, 3>(3 * c, 3 * r).add_assign(&prod.transpose());
                }
            }
            rhs.fixed_rows_mut::<3>(3 * r).add_assign(&(br.transpose() * b));
        }
        bb += b.norm_squared();
    }
    let x = n.cholesky()?.solve(&rhs);
    Some(bb - rhs.dot(&x))
}

/// `count` unit vectors spread evenly over the sphere (a Fibonacci lattice).
fn sphere_directions(count: usize) -> Vec<Vec3> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..count)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / count as f64;
            let rho = (1.0 - z * z).sqrt();
            let a = golden * i as f64;
            Vec3::new(rho * a.cos(), rho * a.sin(), z)
        })
        .collect()
}

/// The linear optimum at fixed positions, without moving them.
fn linear_guess(sensors: &[Vec3], sample: &[Vec3], positions: &[Vec3]) -> Option<(Vec<Vec3>, Vec3, Vec<Vec3>)> {
    let x = DVector::from_iterator(3 * positions.len(), positions.iter().flat_map(|p| p.iter().copied()));
    let (b_geo, moments) = VarPro { sensors, sample, x }.moments()?;
    Some((positions.to_vec(), b_geo, moments))
}

/// Minimises the variable-projection residual over the positions `start` (one or two).
fn refine_positions(
    sensors: &[Vec3],
    sample: &[Vec3],
    start: &[Vec3],
    patience: usize,
) -> Option<(Vec<Vec3>, Vec3, Vec<Vec3>)> {
    let x = DVector::from_iterator(3 * start.len(), start.iter().flat_map(|p| p.iter().copied()));
    let problem = VarPro { sensors, sample, x };
    let (problem, _) = LevenbergMarquardt::new()
        .with_ftol(1e-8)
        .with_xtol(1e-8)
        .with_patience(patience)
        .minimize::<Dyn, Dyn, _>(problem);
    let positions: Vec<Vec3> = (0..problem.dipoles()).map(|d| problem.position(d)).collect();
    if !positions.iter().all(|p| p.iter().all(|v| v.is_finite())) {
        return None;
    }
    let (b_geo, moments) = problem.moments()?;
    Some((positions, b_geo, moments))
}

fn finish(
    best: Option<Fit15>,
    attempts: u32,
    geometry: &Geometry,
    sample: &[Vec3],
    options: &FitOptions,
) -> LockOutcome {
    let fit = match best {
        Some(fit) if fit.pose.labelled_by_strength().1 => {
            let swapped = swapped_labels(geometry, sample, &fit, options);
            if swapped.pose.is_finite() { swapped } else { Fit15 { pose: fit.pose.twin(), report: fit.report } }
        }
        Some(fit) => fit,
        // Nothing finite came out (a degenerate sample): report an unconverged zero state.
        None => {
            let zero = DualDipole {
                r_mm: Vec3::zeros(),
                b_geo_ut: Vec3::zeros(),
                m1_mam2: Vec3::zeros(),
                d_mm: Vec3::zeros(),
                m2_mam2: Vec3::zeros(),
            };
            Fit15 {
                pose: zero,
                report: crate::fit::FitReport {
                    rms_ut: (sample.iter().map(|b| b.norm_squared()).sum::<f64>() / (3 * geometry.len()) as f64).sqrt(),
                    iterations: 0,
                    evaluations: 0,
                    converged: false,
                },
            }
        }
    };
    LockOutcome { fit, attempts }
}
