//! The one projection of a fit (`Estimate`) onto the published `Pose`: units, the
//! uncertainties' layout, e/f, gaze and torsion, the head's tilt. The tracker service and the
//! offline `magtrack track`/`analyze` both call it (the poses CSV row is a projection of the Pose).

use magtrack_physics::rotation::{EulerZxz, quaternion};
use magtrack_physics::structure::Precision;
use magtrack_physics::{Estimate, GazeReference, Status, Vec3};
use magtrack_wire::Pose;
use magtrack_wire::payload::{
    POSE_ACQUIRED, POSE_DISTURBED, POSE_GAZE, POSE_GRADIENT, POSE_INVALID_SAMPLE, POSE_LOCKED, POSE_NO_LOCK,
    POSE_PRECISION, POSE_TWIN_SWAPPED,
};

/// The pose of a fit: `precision` is e/f against a known structure, `gaze` the reference in
/// effect (both only where the caller has them). Values a pose without a lock lacks stay NaN.
pub fn pose_of(e: &Estimate, precision: Option<&Precision>, gaze: Option<&GazeReference>) -> Pose {
    let mut pose = Pose::unfitted(e.parameters);
    pose.iterations = e.report.iterations;
    pose.rms_nt = e.report.rms_ut * 1e3;
    // The flag is the stream's state: a sample that lost its lock in a disturbed field keeps it.
    if e.disturbed {
        pose.flags |= POSE_DISTURBED;
    }
    if e.gradient_ut_per_m.is_some() {
        pose.flags |= POSE_GRADIENT;
    }
    if e.status != Status::Locked {
        pose.status = if e.status == Status::NoLock { POSE_NO_LOCK } else { POSE_INVALID_SAMPLE };
        return pose;
    }
    pose.status = POSE_LOCKED;
    pose.residual_sigma = e.residual_sigma;
    let p = &e.pose;
    let arr = |v: Vec3| [v.x, v.y, v.z];
    (pose.r_mm, pose.r2_mm, pose.d_mm) = (arr(p.r_mm), arr(p.r2_mm()), arr(p.d_mm));
    (pose.m1_mam2, pose.m2_mam2, pose.b_geo_ut) = (arr(p.m1_mam2), arr(p.m2_mam2), arr(p.b_geo_ut));
    let q = quaternion(&e.rotation);
    pose.quaternion_wxyz = [q.w, q.i, q.j, q.k];
    let euler = EulerZxz::from_rotation(&e.rotation);
    pose.euler_zxz_mrad = [euler.theta_rad * 1e3, euler.phi_rad * 1e3, euler.psi_rad * 1e3];
    if let Some(s) = e.std15 {
        pose.sd.copy_from_slice(s.as_slice());
    }
    if let Some(s) = e.std9 {
        // r mm, B_geo µT, then the rotation vector in mrad; zeros after the nine.
        pose.sd = [0.0; 15];
        for i in 0..9 {
            pose.sd[i] = if i >= 6 { s[i] * 1e3 } else { s[i] };
        }
    }
    if e.acquired {
        pose.flags |= POSE_ACQUIRED;
    }
    if e.twin_swapped {
        pose.flags |= POSE_TWIN_SWAPPED;
    }
    if let Some(prec) = precision {
        (pose.e, pose.f) = (prec.e, prec.f);
        pose.flags |= POSE_PRECISION;
    }
    let b_hat = p.b_geo_ut.try_normalize(1e-9);
    if let Some(b) = b_hat {
        pose.head_tilt_deg = head_tilt_deg(&b);
    }
    if let Some(g) = gaze.and_then(|g| g.evaluate(&p.moment_matrix())) {
        pose.gaze = arr(g.gaze);
        pose.torsion_deg = g.torsion_deg;
        pose.flags |= POSE_GAZE;
        if let Some(b) = b_hat {
            pose.gaze_vs_field_deg = gaze_vs_field_deg(&g.gaze, &b);
        }
    }
    pose
}

/// The ambient field's direction in the head (array) frame: its elevation from the y–z plane
/// (toward +x, vertical) and its azimuth in that plane from −z (forward), degrees. A head tilt
/// changes both; a turn about the field's own axis changes neither (Section V of the paper).
pub fn head_tilt_deg(b: &Vec3) -> [f64; 2] {
    [b.x.clamp(-1.0, 1.0).asin().to_degrees(), b.y.atan2(-b.z).to_degrees()]
}

/// The gaze relative to the ambient field: its angle from the field and its azimuth about the
/// field from the plane containing the field and the array's vertical (x), degrees.
pub fn gaze_vs_field_deg(gaze: &Vec3, b: &Vec3) -> [f64; 2] {
    let angle = gaze.dot(b).clamp(-1.0, 1.0).acos().to_degrees();
    let e1 = (Vec3::x() - b * b.x).try_normalize(1e-9).unwrap_or_else(|| (Vec3::y() - b * b.y).normalize());
    let e2 = b.cross(&e1);
    [angle, gaze.dot(&e2).atan2(gaze.dot(&e1)).to_degrees()]
}
