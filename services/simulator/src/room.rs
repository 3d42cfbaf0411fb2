//! The room the head-mounted array moves through (`[room]`): the head's turns and sway, a room
//! field that is the uniform ambient plus a first-order gradient in room coordinates, and
//! magnetised objects (point dipoles: a steel chair's induced moment, keys) at room positions,
//! fixed or moved along a path. A sensor at array position s sees `Hᵀ·B_room(p + H·(s − c))`,
//! H and p the head's rotation and the array centre c's room position.

use std::f64::consts::TAU;

use anyhow::bail;
use magtrack_physics::model::dipole_field;
use magtrack_physics::{Mat3, Vec3};
use nalgebra::Rotation3;
use serde::{Deserialize, Serialize};

/// `[room]`; absent: no room (the array at rest in a uniform field, as before rooms existed).
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RoomSpec {
    /// The head's motion in the room.
    #[serde(default)]
    pub head: HeadSpec,
    /// The room field's gradient ∂B_i/∂x_j, µT/m, room coordinates (rows i): symmetric and
    /// traceless, as a current-free field's must be. The room field is the scenario's ambient
    /// field at the array's rest position plus this times the offset from it.
    #[serde(default)]
    pub gradient_ut_per_m: [[f64; 3]; 3],
    /// Magnetised objects (`[[room.objects]]`).
    #[serde(default)]
    pub objects: Vec<ObjectSpec>,
}

/// The head's turns and sway: sinusoids about the rest pose (room axes = array axes: x up, y
/// across, z back), each with its own period so the motion does not repeat soon.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct HeadSpec {
    /// Yaw amplitude (a turn about the vertical, x), degrees.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Pitch amplitude (a nod, about y), degrees.
    #[serde(default)]
    pub pitch_deg: f64,
    /// Sway amplitude along each horizontal room axis (y, z), mm.
    #[serde(default)]
    pub sway_mm: f64,
    /// The yaw's period, s; pitch and sway take 1.37 and 1.71 times it.
    #[serde(default = "default_period_s")]
    pub period_s: f64,
}

impl Default for HeadSpec {
    fn default() -> Self {
        Self { yaw_deg: 0.0, pitch_deg: 0.0, sway_mm: 0.0, period_s: default_period_s() }
    }
}

fn default_period_s() -> f64 {
    8.0
}

/// One magnetised object: a point dipole moved along a path of room positions.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    /// Its moment in room coordinates, mA·m² (0.2 A·m², a steel chair in the Earth's field, is 200).
    pub moment_mam2: [f64; 3],
    /// Where it is when (`{t_s, at_mm}`, room coordinates from the array's rest position, times
    /// increasing): straight lines between the points, held before the first and after the last.
    pub path: Vec<Waypoint>,
}

/// A point of an object's path.
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Waypoint {
    pub t_s: f64,
    pub at_mm: [f64; 3],
}

impl ObjectSpec {
    /// Its room position at `t_s`, mm.
    pub fn at_mm(&self, t_s: f64) -> Vec3 {
        let points = &self.path;
        let Some(first) = points.first() else { return Vec3::repeat(f64::INFINITY) };
        if t_s <= first.t_s {
            return first.at_mm.into();
        }
        for w in points.windows(2) {
            let (a, b) = (w[0], w[1]);
            if t_s <= b.t_s {
                let f = if b.t_s > a.t_s { (t_s - a.t_s) / (b.t_s - a.t_s) } else { 1.0 };
                return Vec3::from(a.at_mm) + (Vec3::from(b.at_mm) - Vec3::from(a.at_mm)) * f;
            }
        }
        points.last().map_or(Vec3::zeros(), |w| w.at_mm.into())
    }
}

/// The head's pose in the room at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HeadPose {
    /// Array frame → room frame.
    pub rotation: Rotation3<f64>,
    /// The array centre's room position, mm (from its rest position).
    pub centre_mm: Vec3,
}

impl RoomSpec {
    /// Checks the ranges, the gradient's symmetry and trace, and the paths' times.
    pub fn validate(&self) -> anyhow::Result<()> {
        let h = &self.head;
        for (what, v, hi) in [
            ("room.head.yaw_deg", h.yaw_deg, 90.0),
            ("room.head.pitch_deg", h.pitch_deg, 90.0),
            ("room.head.sway_mm", h.sway_mm, 2000.0),
        ] {
            if !(v.is_finite() && (0.0..=hi).contains(&v)) {
                bail!("{what} = {v}: must be a number within 0..={hi}");
            }
        }
        if !(h.period_s.is_finite() && (0.1..=3600.0).contains(&h.period_s)) {
            bail!("room.head.period_s = {}: must be a number within 0.1..=3600", h.period_s);
        }
        let g = self.gradient();
        if !g.iter().all(|v| v.is_finite() && v.abs() <= 1e4) {
            bail!("room.gradient_ut_per_m: every entry must be a number within ±10000 µT/m");
        }
        let scale = g.abs().max().max(1e-9);
        if (g - g.transpose()).abs().max() > 1e-9 * scale || g.trace().abs() > 1e-9 * scale {
            bail!(
                "room.gradient_ut_per_m must be symmetric and traceless (a current-free field's gradient): \
                 asymmetry {:.3e}, trace {:.3e} µT/m",
                (g - g.transpose()).abs().max(),
                g.trace()
            );
        }
        for (k, o) in self.objects.iter().enumerate() {
            if o.path.is_empty() {
                bail!("room.objects[{k}].path is empty: give at least one {{t_s, at_mm}}");
            }
            if !o.moment_mam2.iter().all(|v| v.is_finite() && v.abs() <= 1e5) {
                bail!("room.objects[{k}].moment_mam2: every component must be within ±100000 mA·m² (100 A·m²)");
            }
            for w in &o.path {
                if !(w.t_s.is_finite() && w.t_s >= 0.0 && w.at_mm.iter().all(|v| v.is_finite())) {
                    bail!("room.objects[{k}].path: times ≥ 0 s and finite positions, mm");
                }
            }
            if o.path.windows(2).any(|w| w[1].t_s < w[0].t_s) {
                bail!("room.objects[{k}].path: the times must not decrease");
            }
        }
        Ok(())
    }

    /// The gradient as a matrix, µT/m.
    pub fn gradient(&self) -> Mat3 {
        let g = &self.gradient_ut_per_m;
        Mat3::from_fn(|i, j| g[i][j])
    }

    /// The head's pose at `t_s`.
    pub fn head_pose(&self, t_s: f64) -> HeadPose {
        let h = &self.head;
        let phase = |factor: f64| (TAU * t_s / (h.period_s * factor)).sin();
        let yaw = h.yaw_deg.to_radians() * phase(1.0);
        let pitch = h.pitch_deg.to_radians() * phase(1.37);
        let rotation =
            Rotation3::from_axis_angle(&Vec3::x_axis(), yaw) * Rotation3::from_axis_angle(&Vec3::y_axis(), pitch);
        let centre_mm =
            Vec3::new(0.0, h.sway_mm * phase(1.71), h.sway_mm * (TAU * t_s / (h.period_s * 2.23)).cos() - h.sway_mm);
        HeadPose { rotation, centre_mm }
    }

    /// The room field at room position `x_mm` and time `t_s`, less the uniform `b0_ut` (the
    /// ambient at the rest position): the gradient's and the objects' part, µT, room frame.
    pub fn non_uniform_ut(&self, x_mm: &Vec3, t_s: f64) -> Vec3 {
        let mut b = self.gradient() * x_mm * 1e-3;
        for o in &self.objects {
            let d = x_mm - o.at_mm(t_s);
            if d.iter().all(|v| v.is_finite()) && d.norm() > 1.0 {
                b += dipole_field(&Vec3::from(o.moment_mam2), &d);
            }
        }
        b
    }

    /// Each sensor's ambient field in the array frame, µT, for sensors at array positions
    /// `sensors_mm` about `centre_mm`, `b0_ut` the room's uniform field (room frame), at `t_s`.
    pub fn ambient_ut(&self, sensors_mm: &[Vec3], centre_mm: &Vec3, b0_ut: &Vec3, t_s: f64) -> Vec<Vec3> {
        let head = self.head_pose(t_s);
        let to_array = head.rotation.inverse();
        sensors_mm
            .iter()
            .map(|s| {
                let x = head.centre_mm + head.rotation * (s - centre_mm);
                to_array * (b0_ut + self.non_uniform_ut(&x, t_s))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_room_without_gradient_objects_or_motion_is_the_uniform_field() {
        let room = RoomSpec::default();
        let b0 = Vec3::new(20.0, -5.0, 40.0);
        let sensors = [Vec3::new(10.0, 0.0, 0.0), Vec3::new(-10.0, 5.0, 3.0)];
        for b in room.ambient_ut(&sensors, &Vec3::zeros(), &b0, 3.0) {
            assert!((b - b0).norm() < 1e-12);
        }
    }

    #[test]
    fn a_gradient_is_felt_across_the_array_and_turns_with_the_head() {
        let g = [[2.0, 0.0, 0.0], [0.0, -1.0, 0.5], [0.0, 0.5, -1.0]];
        let room = RoomSpec { gradient_ut_per_m: g, ..RoomSpec::default() };
        room.validate().unwrap();
        let b0 = Vec3::new(0.0, 0.0, 48.0);
        // 20 mm up: 2 µT/m · 0.02 m = 0.04 µT more along x.
        let b = room.ambient_ut(&[Vec3::new(20.0, 0.0, 0.0)], &Vec3::zeros(), &b0, 0.0);
        assert!((b[0] - Vec3::new(0.04, 0.0, 48.0)).norm() < 1e-12, "{:?}", b[0]);
        // A yawing head sees the uniform field turn about x.
        let turning = RoomSpec { head: HeadSpec { yaw_deg: 30.0, ..HeadSpec::default() }, ..RoomSpec::default() };
        let b = turning.ambient_ut(&[Vec3::zeros()], &Vec3::zeros(), &b0, 2.0);
        let expected = turning.head_pose(2.0).rotation.inverse() * b0;
        assert!((b[0] - expected).norm() < 1e-12);
        assert!((b[0] - b0).norm() > 10.0, "the field turned by the yaw: {:?}", b[0]);
    }

    #[test]
    fn a_gradient_that_a_field_cannot_have_is_refused_by_name() {
        let bad =
            RoomSpec { gradient_ut_per_m: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], ..RoomSpec::default() };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("traceless"), "{e}");
        let bad =
            RoomSpec { gradient_ut_per_m: [[0.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], ..RoomSpec::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("symmetric"));
    }

    #[test]
    fn an_object_follows_its_path_and_its_field_falls_with_the_cube_of_distance() {
        let object = ObjectSpec {
            moment_mam2: [200.0, 0.0, 0.0],
            path: vec![
                Waypoint { t_s: 1.0, at_mm: [1000.0, 0.0, 0.0] },
                Waypoint { t_s: 3.0, at_mm: [200.0, 0.0, 0.0] },
            ],
        };
        assert_eq!(object.at_mm(0.0), Vec3::new(1000.0, 0.0, 0.0));
        assert_eq!(object.at_mm(2.0), Vec3::new(600.0, 0.0, 0.0));
        assert_eq!(object.at_mm(9.0), Vec3::new(200.0, 0.0, 0.0));
        let room = RoomSpec { objects: vec![object], ..RoomSpec::default() };
        room.validate().unwrap();
        // On its axis at 0.2 m: 1e5 · 2 · 200 / 200³ = 5 µT.
        let b = room.non_uniform_ut(&Vec3::zeros(), 9.0);
        assert!((b - Vec3::new(5.0, 0.0, 0.0)).norm() < 1e-9, "{b:?}");
    }
}
