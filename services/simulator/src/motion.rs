//! Motion: the true state of the world at device time t (the assembly's pose, the ambient field
//! in the array frame with its slow drift, the array's orientation) for every scenario kind.

use std::f64::consts::TAU;

use magtrack_physics::rotation::exp_so3;
use magtrack_physics::{DualDipole, Mat3, RigidPose, Vec3};
use nalgebra::Rotation3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scenario::{EyeSpec, FaultSpec, MotionSpec, RotorSpec, TumbleSpec};

/// Salt of the eye schedule's random stream (the seed is shared with the other streams).
const EYE_STREAM: u64 = 0x6579_655f_7363_6864;
/// Salt of the drift's random stream.
const DRIFT_STREAM: u64 = 0x6472_6966_7400_0001;
/// Salt of the dropouts' displacements' random stream.
const DROPOUT_STREAM: u64 = 0x6472_6f70_6f75_7401;

/// What is true at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WorldState {
    /// Device time, s.
    pub t_s: f64,
    /// Position of m1 in the array frame, mm.
    pub r_mm: Vec3,
    /// Assembly rotation U (intrinsic ξηζ frame → array frame).
    pub rotation: Rotation3<f64>,
    /// Uniform ambient field in the array frame, µT (drift included).
    pub b_geo_ut: Vec3,
    /// Array frame → world frame (identity except in the calibration scenario).
    pub array_rotation: Rotation3<f64>,
    /// False when the magnets are absent (calibration): m1 = m2 = 0.
    pub magnets: bool,
}

impl WorldState {
    /// The 15-parameter state (m1, D, m2) = U·R; zero moments without magnets.
    pub fn dual(&self, structure: &Mat3) -> DualDipole {
        let mut dual =
            RigidPose { r_mm: self.r_mm, b_geo_ut: self.b_geo_ut, rotation: self.rotation }.to_dual(structure);
        if !self.magnets {
            dual.m1_mam2 = Vec3::zeros();
            dual.m2_mam2 = Vec3::zeros();
        }
        dual
    }
}

/// Slow, bounded ambient drift: one sinusoid per axis with a seeded period (20–40 min) and
/// phase, zero at t = 0, each axis' slope at most rate/√3 so |dB/dt| ≤ rate.
#[derive(Clone, Debug)]
pub struct Drift {
    amplitude_ut: [f64; 3],
    period_s: [f64; 3],
    phase: [f64; 3],
}

impl Drift {
    pub fn new(rate_ut_per_min: f64, seed: u64) -> Drift {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ DRIFT_STREAM);
        let mut d = Drift { amplitude_ut: [0.0; 3], period_s: [1.0; 3], phase: [0.0; 3] };
        for i in 0..3 {
            let period_s = rng.random_range(1200.0..2400.0);
            d.period_s[i] = period_s;
            d.phase[i] = rng.random_range(0.0..TAU);
            d.amplitude_ut[i] = rate_ut_per_min / 3f64.sqrt() / 60.0 * period_s / TAU;
        }
        d
    }

    /// The drift at `t_s`, µT (zero at t = 0).
    pub fn at(&self, t_s: f64) -> Vec3 {
        Vec3::from_fn(|i, _| {
            self.amplitude_ut[i] * ((TAU * t_s / self.period_s[i] + self.phase[i]).sin() - self.phase[i].sin())
        })
    }
}

/// The motion of a scenario: `state(t)` for non-decreasing or arbitrary t (the eye schedule is
/// generated lazily, always in the same order, so any query order gives the same answer).
#[derive(Clone, Debug)]
pub struct Motion {
    kind: Kind,
    reference: RigidPose,
    drift: Drift,
    /// From each dropout's start (s, ascending), the reference pose the motion runs on.
    displaced: Vec<(f64, RigidPose)>,
}

#[derive(Clone, Debug)]
enum Kind {
    Static,
    Rotor(Rotor),
    Eye(Box<Eye>),
    Tumble(Tumble),
}

impl Motion {
    /// The motion of `spec` around `reference`, for an assembly of structure `structure`.
    pub fn new(spec: &MotionSpec, reference: &RigidPose, structure: &Mat3, drift_ut_per_min: f64, seed: u64) -> Motion {
        let kind = match spec {
            MotionSpec::Static => Kind::Static,
            MotionSpec::Circular(r) => Kind::Rotor(Rotor::new(r, 0.0, reference)),
            MotionSpec::Helical(r) => Kind::Rotor(Rotor::new(r, 1.0, reference)),
            MotionSpec::Eye(e) => Kind::Eye(Box::new(Eye::new(e, reference, structure, seed))),
            MotionSpec::Calibration(c) => Kind::Tumble(Tumble::new(c, reference)),
        };
        Motion { kind, reference: *reference, drift: Drift::new(drift_ut_per_min, seed), displaced: Vec::new() }
    }

    /// The same motion with the dropouts of `faults`: from each one's start the reference pose is
    /// the original one with m1 shifted and the assembly turned about m1 (drawn from `seed` on
    /// their own stream, each from the original reference, so the assembly stays within
    /// `dropout_shift_mm` of it).
    pub fn with_dropouts(mut self, faults: &FaultSpec, seed: u64) -> Motion {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ DROPOUT_STREAM);
        let mut starts: Vec<f64> = faults.dropouts.iter().map(|w| w.at_s).collect();
        starts.sort_by(f64::total_cmp);
        let (shift_mm, turn_rad) = (faults.dropout_shift_mm, faults.dropout_turn_deg.to_radians());
        self.displaced = starts
            .into_iter()
            .map(|at_s| {
                let shift =
                    Vec3::from_fn(|_, _| if shift_mm > 0.0 { rng.random_range(-shift_mm..=shift_mm) } else { 0.0 });
                // A uniformly distributed axis (a point of the unit ball by rejection, normalised).
                let axis = loop {
                    let v = Vec3::from_fn(|_, _| rng.random_range(-1.0..=1.0));
                    if (1e-3..=1.0).contains(&v.norm()) {
                        break v.normalize();
                    }
                };
                let angle = if turn_rad > 0.0 { rng.random_range(0.0..=turn_rad) } else { 0.0 };
                let turn = Rotation3::from_scaled_axis(axis * angle);
                let pose = RigidPose {
                    r_mm: self.reference.r_mm + shift,
                    b_geo_ut: self.reference.b_geo_ut,
                    rotation: turn * self.reference.rotation,
                };
                (at_s, pose)
            })
            .collect();
        self
    }

    /// The world at device time `t_s`.
    pub fn state(&mut self, t_s: f64) -> WorldState {
        let reference =
            self.displaced.iter().rev().find(|(at_s, _)| *at_s <= t_s).map_or(self.reference, |(_, pose)| *pose);
        let drift = self.drift.at(t_s);
        let mut state = WorldState {
            t_s,
            r_mm: reference.r_mm,
            rotation: reference.rotation,
            b_geo_ut: reference.b_geo_ut + drift,
            array_rotation: Rotation3::identity(),
            magnets: true,
        };
        match &mut self.kind {
            Kind::Static => {}
            Kind::Rotor(rotor) => {
                let (r_mm, rotation) = rotor.pose(t_s, &reference);
                state.r_mm = r_mm;
                state.rotation = rotation;
            }
            Kind::Eye(eye) => {
                let q = eye.eye_rotation(t_s);
                state.r_mm = eye.centre_mm + q * (reference.r_mm - eye.centre_mm);
                state.rotation = q * reference.rotation;
            }
            Kind::Tumble(tumble) => {
                let q = tumble.array_rotation(t_s);
                state.array_rotation = q;
                state.b_geo_ut = q.inverse() * (tumble.field_world_ut + drift);
                state.magnets = false;
            }
        }
        state
    }
}

/// A motor axis through a pivot; with a pitch the assembly also advances along the axis and the
/// motor reverses at the ends of its travel.
#[derive(Clone, Debug)]
struct Rotor {
    axis: nalgebra::Unit<Vec3>,
    pivot_mm: Vec3,
    omega_rad_s: f64,
    pitch_mm: f64,
    /// Rotation angle of one sweep (travel / pitch turns), rad; 0 = no reversal.
    sweep_rad: f64,
}

impl Rotor {
    fn new(spec: &RotorSpec, default_pitch_mm: f64, reference: &RigidPose) -> Rotor {
        let (tilt, az) = (spec.axis_tilt_deg.to_radians(), spec.axis_tilt_azimuth_deg.to_radians());
        let axis = nalgebra::Unit::new_normalize(Vec3::new(tilt.sin() * az.cos(), tilt.sin() * az.sin(), tilt.cos()));
        let pitch_mm = spec.pitch_mm.unwrap_or(default_pitch_mm);
        let sweep_rad =
            if pitch_mm.abs() > 0.0 && spec.travel_mm > 0.0 { TAU * spec.travel_mm / pitch_mm.abs() } else { 0.0 };
        Rotor {
            axis,
            pivot_mm: reference.r_mm + Vec3::from(spec.pivot_offset_mm),
            omega_rad_s: spec.speed_deg_s.to_radians(),
            pitch_mm,
            sweep_rad,
        }
    }

    /// Rotation angle about the axis at `t_s`, rad (0 at t = 0).
    fn angle(&self, t_s: f64) -> f64 {
        if self.sweep_rad == 0.0 {
            return self.omega_rad_s * t_s;
        }
        // Triangle wave in [−sweep/2, sweep/2], starting at 0 and going up.
        let period = 2.0 * self.sweep_rad;
        let u = (self.omega_rad_s.abs() * t_s + self.sweep_rad / 2.0).rem_euclid(period);
        let tri = if u < self.sweep_rad { u } else { period - u };
        (tri - self.sweep_rad / 2.0) * self.omega_rad_s.signum()
    }

    fn pose(&self, t_s: f64, reference: &RigidPose) -> (Vec3, Rotation3<f64>) {
        let angle = self.angle(t_s);
        let rot = Rotation3::from_axis_angle(&self.axis, angle);
        let advance_mm = if self.sweep_rad == 0.0 { 0.0 } else { self.pitch_mm * angle / TAU };
        let r = self.pivot_mm + rot * (reference.r_mm - self.pivot_mm) + self.axis.into_inner() * advance_mm;
        (r, rot * reference.rotation)
    }
}

/// One fixation followed by one saccade, gaze as a rotation vector in Listing's plane (rad).
#[derive(Clone, Copy, Debug)]
struct Segment {
    saccade_start_s: f64,
    saccade_end_s: f64,
    from: [f64; 2],
    to: [f64; 2],
}

#[derive(Clone, Debug)]
struct Eye {
    spec: EyeSpec,
    centre_mm: Vec3,
    /// Primary gaze: from the eyeball centre towards the lens.
    primary: Vec3,
    /// Orthonormal basis of Listing's plane (⊥ primary).
    listing: [Vec3; 2],
    rng: ChaCha8Rng,
    segments: Vec<Segment>,
}

impl Eye {
    fn new(spec: &EyeSpec, reference: &RigidPose, structure: &Mat3, seed: u64) -> Eye {
        let d_mm: Vec3 = (reference.rotation.matrix() * structure).column(1).into();
        let lens_mm = reference.r_mm + d_mm / 2.0;
        let centre_mm = lens_mm + Vec3::z() * spec.eye_radius_mm;
        let primary = -Vec3::z();
        let mut eye = Eye {
            spec: spec.clone(),
            centre_mm,
            primary,
            listing: [Vec3::x(), Vec3::y()],
            rng: ChaCha8Rng::seed_from_u64(seed ^ EYE_STREAM),
            segments: Vec::new(),
        };
        eye.push_segment(0.0, [0.0, 0.0]);
        eye
    }

    fn push_segment(&mut self, start_s: f64, from: [f64; 2]) {
        let s = &self.spec;
        let fixation_s = if s.fixation_max_s > s.fixation_min_s {
            self.rng.random_range(s.fixation_min_s..s.fixation_max_s)
        } else {
            s.fixation_min_s
        };
        let max_ecc = s.eccentricity_max_deg.to_radians();
        let mut to = from;
        let mut amplitude_rad = 0.0;
        for attempt in 0..64 {
            let a = if s.amplitude_max_deg > s.amplitude_min_deg {
                self.rng.random_range(s.amplitude_min_deg..s.amplitude_max_deg)
            } else {
                s.amplitude_min_deg
            }
            .to_radians();
            let dir = self.rng.random_range(0.0..TAU);
            let cand = [from[0] + a * dir.cos(), from[1] + a * dir.sin()];
            if cand[0].hypot(cand[1]) <= max_ecc || attempt == 63 {
                if cand[0].hypot(cand[1]) <= max_ecc {
                    to = cand;
                } else {
                    // No luck: head back towards primary gaze by up to the amplitude.
                    let n = from[0].hypot(from[1]).max(1e-12);
                    let step = a.min(n);
                    to = [from[0] - from[0] / n * step, from[1] - from[1] / n * step];
                }
                amplitude_rad = (to[0] - from[0]).hypot(to[1] - from[1]);
                break;
            }
        }
        let amplitude_deg = amplitude_rad.to_degrees();
        let peak_deg_s = s.peak_velocity_deg_s * (1.0 - (-amplitude_deg / s.main_sequence_deg).exp());
        // Raised-cosine velocity: mean = peak / 2, so the duration is 2A / peak.
        let duration_s = if amplitude_deg > 0.0 { 2.0 * amplitude_deg / peak_deg_s } else { 0.0 };
        let saccade_start_s = start_s + fixation_s;
        self.segments.push(Segment { saccade_start_s, saccade_end_s: saccade_start_s + duration_s, from, to });
    }

    /// Gaze rotation vector (in Listing's plane coordinates) at `t_s`.
    fn gaze(&mut self, t_s: f64) -> [f64; 2] {
        while self.segments.last().is_some_and(|s| s.saccade_end_s <= t_s) {
            let last = *self.segments.last().unwrap();
            self.push_segment(last.saccade_end_s, last.to);
        }
        let i = self.segments.partition_point(|s| s.saccade_end_s <= t_s);
        let seg = self.segments[i.min(self.segments.len() - 1)];
        if t_s < seg.saccade_start_s {
            return seg.from;
        }
        let duration = seg.saccade_end_s - seg.saccade_start_s;
        let tau = ((t_s - seg.saccade_start_s) / duration).clamp(0.0, 1.0);
        let s = tau - (TAU * tau).sin() / TAU;
        [seg.from[0] + s * (seg.to[0] - seg.from[0]), seg.from[1] + s * (seg.to[1] - seg.from[1])]
    }

    /// The eye's rotation from primary position at `t_s`: torsion about the current gaze after
    /// the Listing's-law gaze rotation.
    fn eye_rotation(&mut self, t_s: f64) -> Rotation3<f64> {
        let g = self.gaze(t_s);
        let q_gaze = exp_so3(&(self.listing[0] * g[0] + self.listing[1] * g[1]));
        let gaze_axis = q_gaze * self.primary;
        let torsion = self.spec.torsion_amplitude_deg.to_radians() * (TAU * self.spec.torsion_hz * t_s).sin();
        exp_so3(&(gaze_axis * torsion)) * q_gaze
    }
}

/// The array tumbling: Rz(ω1 t)·Rx(ω2 t), array → world.
#[derive(Clone, Debug)]
struct Tumble {
    rates_rad_s: [f64; 2],
    field_world_ut: Vec3,
}

impl Tumble {
    fn new(spec: &TumbleSpec, reference: &RigidPose) -> Tumble {
        let dir = reference.b_geo_ut.try_normalize(1e-12).unwrap_or(Vec3::x());
        Tumble { rates_rad_s: spec.rates_deg_s.map(f64::to_radians), field_world_ut: dir * spec.field_ut }
    }

    fn array_rotation(&self, t_s: f64) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vec3::z_axis(), self.rates_rad_s[0] * t_s)
            * Rotation3::from_axis_angle(&Vec3::x_axis(), self.rates_rad_s[1] * t_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::{Scenario, Window};
    use magtrack_physics::Config;
    use std::f64::consts::PI;

    fn motion(name: &str) -> (Motion, RigidPose, Mat3) {
        let config = Config::defaults();
        let structure = config.assembly.structure().unwrap();
        let reference = config.reference_rigid_pose();
        let s = Scenario::preset(name).unwrap();
        (Motion::new(&s.motion, &reference, &structure, 0.0, 7), reference, structure)
    }

    fn angle_between(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
        (a * b.inverse()).angle()
    }

    #[test]
    fn a_dropout_moves_the_assembly_from_its_start_within_the_bounds() {
        let (plain, reference, _) = motion("helical");
        let mut faults = FaultSpec {
            dropouts: vec![Window { at_s: 2.0, duration_s: 0.5 }, Window { at_s: 5.0, duration_s: 0.1 }],
            ..FaultSpec::default()
        };
        let (mut before, mut after) = (plain.clone(), plain.clone().with_dropouts(&faults, 3));
        // Untouched before the first dropout; elsewhere from its start on.
        assert_eq!(before.state(1.99), after.state(1.99));
        for t in [2.0, 2.5, 4.9, 5.0, 9.0] {
            let (a, b) = (before.state(t), after.state(t));
            assert!((a.r_mm - b.r_mm).norm() > 0.05 || angle_between(&a.rotation, &b.rotation) > 0.01, "t = {t}");
        }
        // Each dropout draws its own displacement from the reference, within the bounds.
        let displaced = &after.displaced;
        assert_eq!(displaced.len(), 2);
        assert_ne!(displaced[0].1, displaced[1].1);
        for (_, pose) in displaced {
            let shift = pose.r_mm - reference.r_mm;
            assert!(shift.iter().all(|d| d.abs() <= 2.0), "{shift}");
            assert!(angle_between(&pose.rotation, &reference.rotation) <= PI + 1e-12);
        }
        // Seeded: the same seed, the same displacements; no turn when the turn bound is 0.
        assert_eq!(plain.clone().with_dropouts(&faults, 3).displaced, after.displaced);
        faults.dropout_turn_deg = 0.0;
        let still = plain.with_dropouts(&faults, 3);
        assert!(still.displaced.iter().all(|(_, p)| angle_between(&p.rotation, &reference.rotation) < 1e-12));
    }

    #[test]
    fn circular_turns_at_60_deg_per_s() {
        let (mut m, reference, _) = motion("circular");
        let a = m.state(1.0);
        let b = m.state(1.01);
        let speed = angle_between(&b.rotation, &a.rotation).to_degrees() / 0.01;
        assert!((speed - 60.0).abs() < 1e-6, "{speed}");
        // Full turn after 6 s: back to the reference.
        let full = m.state(6.0);
        assert!((full.r_mm - reference.r_mm).norm() < 1e-9);
    }

    #[test]
    fn helical_stays_within_its_travel() {
        let (mut m, reference, _) = motion("helical");
        let axis = Vec3::new(
            3f64.to_radians().sin() * 30f64.to_radians().cos(),
            3f64.to_radians().sin() * 30f64.to_radians().sin(),
            3f64.to_radians().cos(),
        );
        let mut max_advance: f64 = 0.0;
        for i in 0..1000 {
            let s = m.state(f64::from(i) * 0.1);
            let pivot = reference.r_mm + Vec3::new(1.5, -1.0, 0.0);
            let along = (s.r_mm - pivot).dot(&axis) - (reference.r_mm - pivot).dot(&axis);
            max_advance = max_advance.max(along.abs());
        }
        assert!((max_advance - 2.0).abs() < 0.02, "{max_advance}");
        // 1 mm per turn: after 6 s (one turn) the assembly has advanced 1 mm.
        let s = m.state(6.0);
        assert!(((s.r_mm - reference.r_mm).dot(&axis) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn eye_saccades_follow_the_main_sequence() {
        let (mut m, _, _) = motion("eye");
        let dt = 0.0005;
        let mut prev = m.state(0.0);
        let mut peak: f64 = 0.0;
        let mut max_ecc: f64 = 0.0;
        for i in 1..60_000 {
            let s = m.state(f64::from(i) * dt);
            let v = angle_between(&s.rotation, &prev.rotation).to_degrees() / dt;
            peak = peak.max(v);
            max_ecc = max_ecc.max(angle_between(&s.rotation, &m.reference.rotation).to_degrees());
            prev = s;
        }
        assert!(peak > 300.0 && peak <= 601.0, "peak {peak} °/s");
        assert!(max_ecc <= 16.1, "eccentricity {max_ecc}°");
    }

    #[test]
    fn calibration_covers_many_directions() {
        let (mut m, _, structure) = motion("calibration");
        let mut octants = [false; 8];
        for i in 0..600 {
            let s = m.state(f64::from(i));
            assert!((s.b_geo_ut.norm() - 48.0).abs() < 1e-9);
            let d = s.dual(&structure);
            assert_eq!(d.m1_mam2, Vec3::zeros());
            let b = s.b_geo_ut;
            octants[usize::from(b.x > 0.0) + 2 * usize::from(b.y > 0.0) + 4 * usize::from(b.z > 0.0)] = true;
        }
        assert!(octants.iter().all(|&o| o), "{octants:?}");
    }

    #[test]
    fn drift_is_slow_and_bounded() {
        let d = Drift::new(0.1, 3);
        assert_eq!(d.at(0.0), Vec3::zeros());
        for i in 0..1000 {
            let t = f64::from(i) * 10.0;
            let rate = (d.at(t + 1.0) - d.at(t)).norm() * 60.0;
            assert!(rate <= 0.1 + 1e-9, "{rate} µT/min");
        }
    }
}
