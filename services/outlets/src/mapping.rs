//! From a `Pose` to the values other tools expect: OpenTrack's six and VRChat's gaze angles.
//! The array frame is x up, y to the wearer's left, z back (forward is −z, as the gaze
//! reference's default direction); every angle here is in degrees.

use magtrack_wire::Pose;
use magtrack_wire::outlets::OpenTrackSource;
use magtrack_wire::payload::{POSE_DISTURBED, POSE_FILTERED, POSE_GAZE, POSE_LOCKED};

/// Gaze direction as (yaw, pitch), degrees: yaw positive to the wearer's right, pitch positive
/// up, both 0 straight ahead (−z).
pub fn yaw_pitch_deg(gaze: [f64; 3]) -> [f64; 2] {
    let [x, y, z] = gaze;
    [(-y).atan2(-z).to_degrees(), x.atan2(y.hypot(z)).to_degrees()]
}

/// A rotation matrix (rows) from a unit quaternion (w, x, y, z).
fn matrix(q: [f64; 4]) -> [[f64; 3]; 3] {
    let [w, x, y, z] = q;
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// An orientation as (yaw, pitch, roll), degrees, from U = Rx(a)·Ry(b)·Rz(c) (about up, the
/// left axis and back, in that order): yaw = −a (to the right), pitch = −b (up), roll = −c
/// (clockwise as the wearer sees it).
pub fn yaw_pitch_roll_deg(q: [f64; 4]) -> [f64; 3] {
    let u = matrix(q);
    let b = u[0][2].clamp(-1.0, 1.0).asin();
    let (a, c) = if u[0][2].abs() < 1.0 - 1e-12 {
        ((-u[1][2]).atan2(u[2][2]), (-u[0][1]).atan2(u[0][0]))
    } else {
        // Gimbal lock (pitch ±90°): the roll is folded into the yaw.
        (u[2][1].atan2(u[1][1]), 0.0)
    };
    [-a.to_degrees(), -b.to_degrees(), -c.to_degrees()]
}

/// The position, orientation and gaze a pose offers an outlet: the pose filter's where asked
/// for and present, else the raw fit's.
#[derive(Debug, Clone, Copy)]
struct Chosen {
    r_mm: [f64; 3],
    quaternion_wxyz: [f64; 4],
    gaze: Option<([f64; 3], f64)>,
}

fn chosen(pose: &Pose, filtered: bool) -> Option<Chosen> {
    if pose.status != POSE_LOCKED {
        return None;
    }
    let use_filter = filtered && pose.flags & POSE_FILTERED != 0;
    let has_gaze = pose.flags & POSE_GAZE != 0;
    let c = if use_filter {
        Chosen {
            r_mm: pose.filtered_r_mm,
            quaternion_wxyz: pose.filtered_quaternion_wxyz,
            gaze: has_gaze.then_some((pose.filtered_gaze, pose.filtered_torsion_deg)),
        }
    } else {
        Chosen {
            r_mm: pose.r_mm,
            quaternion_wxyz: pose.quaternion_wxyz,
            gaze: has_gaze.then_some((pose.gaze, pose.torsion_deg)),
        }
    };
    let finite = c.r_mm.iter().chain(&c.quaternion_wxyz).all(|v| v.is_finite());
    finite.then_some(c)
}

/// OpenTrack's six values — x, y, z (cm) and yaw, pitch, roll (degrees) — in OpenTrack's own
/// axes (x to the right, y up, z forward; invert any of them in OpenTrack's Options if a game
/// wants it otherwise). None without a lock, or for the gaze without a gaze reference.
pub fn opentrack_values(pose: &Pose, source: OpenTrackSource, filtered: bool) -> Option<[f64; 6]> {
    let c = chosen(pose, filtered)?;
    let [rx, ry, rz] = c.r_mm;
    // Array → OpenTrack: right = −y, up = x, forward = −z; mm → cm.
    let position = [-ry / 10.0, rx / 10.0, -rz / 10.0];
    let [yaw, pitch, roll] = match source {
        OpenTrackSource::Gaze => {
            let (gaze, torsion_deg) = c.gaze?;
            let [yaw, pitch] = yaw_pitch_deg(gaze);
            [yaw, pitch, torsion_deg]
        }
        OpenTrackSource::Assembly => yaw_pitch_roll_deg(c.quaternion_wxyz),
    };
    let out = [position[0], position[1], position[2], yaw, pitch, roll];
    out.iter().all(|v| v.is_finite()).then_some(out)
}

/// The datagram OpenTrack's "UDP over network" input reads: the six values as little-endian f64.
pub fn opentrack_datagram(values: &[f64; 6]) -> [u8; 48] {
    let mut out = [0u8; 48];
    for (chunk, v) in out.chunks_exact_mut(8).zip(values) {
        chunk.copy_from_slice(&v.to_le_bytes());
    }
    out
}

/// The LSL pose stream's sample: m1's position (mm) and the orientation quaternion (w, x, y, z),
/// array frame; NaN without a lock.
pub fn lsl_pose_values(pose: &Pose, filtered: bool) -> [f64; 7] {
    match chosen(pose, filtered) {
        Some(c) => {
            let ([x, y, z], [w, qx, qy, qz]) = (c.r_mm, c.quaternion_wxyz);
            [x, y, z, w, qx, qy, qz]
        }
        None => [f64::NAN; 7],
    }
}

/// The LSL gaze stream's sample: the gaze direction (unit vector, array frame), the torsion
/// (degrees), the head's tilt against the ambient field (pitch, roll, degrees) and a
/// confidence (a locked pose with a gaze reference: 1, or 1/ρ while the field is disturbed, ρ
/// its normalised residual; else 0 and NaN values).
pub fn lsl_gaze_values(pose: &Pose, filtered: bool) -> [f64; 7] {
    match chosen(pose, filtered).and_then(|c| c.gaze) {
        Some(([x, y, z], torsion_deg)) => {
            let [pitch, roll] = pose.head_tilt_deg;
            [x, y, z, torsion_deg, pitch, roll, confidence(pose)]
        }
        None => [f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN, f64::NAN, 0.0],
    }
}

/// The confidence of a locked pose: 1, or 1/ρ (< 1) while it is flagged disturbed.
fn confidence(pose: &Pose) -> f64 {
    let rho = pose.residual_sigma;
    if pose.flags & POSE_DISTURBED != 0 && rho.is_finite() && rho > 1.0 { 1.0 / rho } else { 1.0 }
}

/// VRChat's `CenterPitchYaw`: the gaze's (pitch, yaw), degrees, positive down and right. None
/// without a lock or a gaze reference.
pub fn vrchat_pitch_yaw_deg(pose: &Pose, filtered: bool) -> Option<[f64; 2]> {
    let (gaze, _) = chosen(pose, filtered)?.gaze?;
    let [yaw, pitch_up] = yaw_pitch_deg(gaze);
    let out = [-pitch_up, yaw];
    out.iter().all(|v| v.is_finite()).then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use magtrack_wire::payload::POSE_NO_LOCK;

    fn close(a: &[f64], b: &[f64]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    }

    /// The quaternion of a rotation by `deg` about the unit `axis`.
    fn about(axis: [f64; 3], deg: f64) -> [f64; 4] {
        let (s, c) = (deg.to_radians() / 2.0).sin_cos();
        [c, axis[0] * s, axis[1] * s, axis[2] * s]
    }

    #[test]
    fn gaze_angles_follow_the_wearer() {
        assert!(close(&yaw_pitch_deg([0.0, 0.0, -1.0]), &[0.0, 0.0]));
        // To the wearer's right is −y; up is +x.
        assert!(close(&yaw_pitch_deg([0.0, -1.0, 0.0]), &[90.0, 0.0]));
        let s = 30f64.to_radians();
        assert!(close(&yaw_pitch_deg([s.sin(), 0.0, -s.cos()]), &[0.0, 30.0]));
    }

    #[test]
    fn orientation_angles_are_the_rotations_about_the_wearers_axes() {
        // Turning right is a rotation about up (+x) by a negative angle.
        assert!(close(&yaw_pitch_roll_deg(about([1.0, 0.0, 0.0], -20.0)), &[20.0, 0.0, 0.0]));
        // Looking up: forward (−z) toward +x, a rotation about +y by a negative angle.
        assert!(close(&yaw_pitch_roll_deg(about([0.0, 1.0, 0.0], -15.0)), &[0.0, 15.0, 0.0]));
        assert!(close(&yaw_pitch_roll_deg(about([0.0, 0.0, 1.0], -10.0)), &[0.0, 0.0, 10.0]));
        // A composed rotation comes back as its three angles.
        let q = compose(
            compose(about([1.0, 0.0, 0.0], -20.0), about([0.0, 1.0, 0.0], -15.0)),
            about([0.0, 0.0, 1.0], -10.0),
        );
        assert!(close(&yaw_pitch_roll_deg(q), &[20.0, 15.0, 10.0]), "{:?}", yaw_pitch_roll_deg(q));
    }

    fn compose(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
        let [aw, ax, ay, az] = a;
        let [bw, bx, by, bz] = b;
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    }

    #[test]
    fn the_lsl_confidence_falls_while_the_field_is_disturbed() {
        let mut pose = Pose::unfitted(9);
        pose.status = POSE_LOCKED;
        pose.flags = POSE_GAZE;
        (pose.r_mm, pose.quaternion_wxyz) = ([0.0, 0.0, 10.0], [1.0, 0.0, 0.0, 0.0]);
        (pose.gaze, pose.torsion_deg, pose.head_tilt_deg) = ([0.0, 0.0, -1.0], 1.0, [0.0, 0.0]);
        pose.residual_sigma = 4.0;
        assert_eq!(lsl_gaze_values(&pose, false)[6], 1.0);
        pose.flags |= POSE_DISTURBED;
        assert_eq!(lsl_gaze_values(&pose, false)[6], 0.25);
        pose.status = POSE_NO_LOCK;
        assert_eq!(lsl_gaze_values(&pose, false)[6], 0.0);
    }

    #[test]
    fn the_datagram_is_six_little_endian_doubles() {
        let d = opentrack_datagram(&[1.0, -2.0, 3.5, 10.0, 20.0, -30.0]);
        let back: Vec<f64> = d.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect();
        assert_eq!(back, [1.0, -2.0, 3.5, 10.0, 20.0, -30.0]);
    }
}
