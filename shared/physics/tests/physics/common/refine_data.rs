//! Synthetic self-calibration data: a board with residual imperfections (gains, offsets,
//! misalignments, positions) and helical plus eye-like motion, for the refine tests and bench.
#![allow(dead_code)]

use magtrack_physics::rotation::exp_so3;
use magtrack_physics::{Config, Geometry, Mat3, RigidPose, Vec3};
use rand_chacha::ChaCha8Rng;

use super::{gaussian_vec, rng};

/// A board's residual imperfections: reading = A_k·B(s_k + δs_k) + o_k.
#[derive(Clone, Debug)]
pub struct Board {
    pub offsets_ut: Vec<Vec3>,
    pub responses: Vec<Mat3>,
    pub shifts_mm: Vec<Vec3>,
}

impl Board {
    /// Gains 0.2 % σ, offsets 50 nT σ, misalignments 0.2° σ, positions `position_sd_mm` σ (with no
    /// common translation, rotation or scale: those are the gauge's).
    pub fn draw(geometry: &Geometry, position_sd_mm: f64, rng: &mut ChaCha8Rng) -> Board {
        let k = geometry.len();
        let mis = 0.2f64.to_radians();
        let offsets_ut = (0..k).map(|_| gaussian_vec(rng) * 0.05).collect();
        let responses = (0..k)
            .map(|_| Mat3::from_fn(|i, j| if i == j { 1.0 + 0.002 * normal(rng) } else { mis * normal(rng) }))
            .collect();
        let mut shifts_mm: Vec<Vec3> = (0..k).map(|_| gaussian_vec(rng) * position_sd_mm).collect();
        remove_similarity(geometry.sensors_mm(), &mut shifts_mm);
        Board { offsets_ut, responses, shifts_mm }
    }

    pub fn reading(
        &self,
        geometry: &Geometry,
        structure: &Mat3,
        pose: &RigidPose,
        noise: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Vec3> {
        self.reading_of(geometry, &magtrack_physics::Structure::new(*structure), pose, noise, rng)
    }

    /// [`Board::reading`] of a structure that may hold the magnets' axes.
    pub fn reading_of(
        &self,
        geometry: &Geometry,
        structure: &magtrack_physics::Structure,
        pose: &RigidPose,
        noise: f64,
        rng: &mut ChaCha8Rng,
    ) -> Vec<Vec3> {
        let moved = geometry.with_sensors_moved(&self.shifts_mm).unwrap();
        moved
            .predict_rigid(structure, pose)
            .iter()
            .enumerate()
            .map(|(k, b)| self.responses[k] * b + self.offsets_ut[k] + gaussian_vec(rng) * noise)
            .collect()
    }
}

fn normal(rng: &mut ChaCha8Rng) -> f64 {
    gaussian_vec(rng).x
}

/// Removes the least-squares translation, rotation and scale from position errors.
fn remove_similarity(sensors: &[Vec3], shifts: &mut [Vec3]) {
    let centroid = sensors.iter().sum::<Vec3>() / sensors.len() as f64;
    for _ in 0..3 {
        let mean = shifts.iter().sum::<Vec3>() / shifts.len() as f64;
        shifts.iter_mut().for_each(|d| *d -= mean);
        let rel: Vec<Vec3> = sensors.iter().map(|s| s - centroid).collect();
        let scale = rel.iter().zip(shifts.iter()).map(|(s, d)| s.dot(d)).sum::<f64>()
            / rel.iter().map(|s| s.norm_squared()).sum::<f64>();
        shifts.iter_mut().zip(&rel).for_each(|(d, s)| *d -= s * scale);
        // Rotation ω minimising Σ|d − ω×s|²: (Σ [s]×ᵀ[s]×) ω = Σ s × d.
        let mut a = Mat3::zeros();
        let mut b = Vec3::zeros();
        for (s, d) in rel.iter().zip(shifts.iter()) {
            let k = magtrack_physics::rotation::skew(s);
            a += k.transpose() * k;
            b += s.cross(d);
        }
        let omega = a.try_inverse().unwrap() * b;
        shifts.iter_mut().zip(&rel).for_each(|(d, s)| *d -= omega.cross(s));
    }
}

/// Helical and eye-like motion about the reference pose: `n` poses at 200 Sa/s.
pub fn motion(config: &Config, n: usize, phase: f64) -> Vec<RigidPose> {
    let reference = config.reference_rigid_pose();
    let eye_centre = reference.r_mm + Vec3::new(0.0, 0.0, 12.0);
    (0..n)
        .map(|i| {
            let t = i as f64 / 200.0 + phase;
            if i < n / 2 {
                // A motor at 60 °/s about an axis tilted 3° from z, advancing 1 mm per turn.
                let axis = Vec3::new(3f64.to_radians().sin(), 0.0, 3f64.to_radians().cos());
                let angle = 60f64.to_radians() * t;
                let turn = exp_so3(&(axis * angle));
                let pivot = reference.r_mm + Vec3::new(1.5, -1.0, 0.0);
                let advance = axis * (2.0 * (angle / 8.0).sin());
                RigidPose {
                    r_mm: pivot + turn * (reference.r_mm - pivot) + advance,
                    b_geo_ut: reference.b_geo_ut,
                    rotation: turn * reference.rotation,
                }
            } else {
                // Gaze within ±15° (two incommensurate oscillations) and 1° of torsion at 0.5 Hz.
                let gaze = Vec3::new(
                    15f64.to_radians() * (0.9 * t).sin(),
                    15f64.to_radians() * (1.3 * t + 0.5).sin(),
                    1f64.to_radians() * (std::f64::consts::PI * t).sin(),
                );
                let turn = exp_so3(&gaze);
                RigidPose {
                    r_mm: eye_centre + turn * (reference.r_mm - eye_centre),
                    b_geo_ut: reference.b_geo_ut,
                    rotation: turn * reference.rotation,
                }
            }
        })
        .collect()
}

pub fn session(config: &Config, board: &Board, poses: &[RigidPose], seed: u64) -> Vec<Vec<Vec3>> {
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let mut rng = rng(seed);
    poses.iter().map(|p| board.reading(&geometry, &structure, p, geometry.noise_ut(), &mut rng)).collect()
}
