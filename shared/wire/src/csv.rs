//! The CSV files of the contract: the samples CSV (`magtrack export`, the simulator's offline
//! mode, the input of `track`/`analyze`) and the poses CSV, whose row is a projection of a `Pose`.

use std::io::Write;

use crate::payload::{POSE_ACQUIRED, POSE_GAZE, POSE_LOCKED, POSE_PRECISION, Pose};

/// The samples CSV's header for `sensors` sensors: `seq,t_s,s0_x_uT,s0_y_uT,s0_z_uT,…`
/// (calibrated field per sensor, µT, array frame).
pub fn samples_header(sensors: usize) -> Vec<String> {
    let mut h = vec!["seq".to_owned(), "t_s".to_owned()];
    for k in 0..sensors {
        for axis in ["x", "y", "z"] {
            h.push(format!("s{k}_{axis}_uT"));
        }
    }
    h
}

/// Writes one samples-CSV line: the sequence, the time in s and the field per sensor in µT.
pub fn write_samples_row(
    w: &mut dyn Write,
    seq: u64,
    t_s: f64,
    field_ut: impl IntoIterator<Item = [f64; 3]>,
) -> std::io::Result<()> {
    write!(w, "{seq},{t_s}")?;
    for [x, y, z] in field_ut {
        write!(w, ",{x},{y},{z}")?;
    }
    writeln!(w)
}

/// The poses CSV's leading columns, fixed by contract.
pub const POSE_COLUMNS: [&str; 23] = [
    "seq", "t_s", "rx_mm", "ry_mm", "rz_mm", "bx_uT", "by_uT", "bz_uT", "m1x_mAm2", "m1y_mAm2", "m1z_mAm2", "dx_mm",
    "dy_mm", "dz_mm", "m2x_mAm2", "m2y_mAm2", "m2z_mAm2", "qw", "qx", "qy", "qz", "rms_nT", "status",
];

/// Further columns, after the fixed ones.
pub const EXTRA_COLUMNS: [&str; 23] = [
    "mode",
    "acquired",
    "iterations",
    "theta_mrad",
    "phi_mrad",
    "psi_mrad",
    "e",
    "f",
    "sd_rx_mm",
    "sd_ry_mm",
    "sd_rz_mm",
    "sd_bx_uT",
    "sd_by_uT",
    "sd_bz_uT",
    "sd_rot_x_mrad",
    "sd_rot_y_mrad",
    "sd_rot_z_mrad",
    "gaze_x",
    "gaze_y",
    "gaze_z",
    "torsion_deg",
    "field_model",
    "host_utc_ns",
];

/// The poses CSV's header: `POSE_COLUMNS` then `EXTRA_COLUMNS`.
pub fn poses_header() -> Vec<&'static str> {
    POSE_COLUMNS.iter().chain(&EXTRA_COLUMNS).copied().collect()
}

/// A pose as a poses-CSV record: `t_s` is the sample's time as its source gave it and
/// `field_model` names the fit's model; `host_utc_ns` is the sample's UTC receive time (empty
/// where the source had none, e.g. a samples CSV). A value the pose does not
/// have (not locked, no gaze reference, no e/f, no rotation uncertainty in 15 mode) is empty.
pub fn pose_record(pose: &Pose, t_s: f64, field_model: &str) -> Vec<String> {
    let locked = pose.status == POSE_LOCKED;
    let num = |v: f64| v.to_string();
    let when = |ok: bool, v: f64| if ok { num(v) } else { String::new() };
    let mut rec: Vec<String> = vec![pose.seq.to_string(), num(t_s)];
    for v in [pose.r_mm, pose.b_geo_ut, pose.m1_mam2, pose.d_mm, pose.m2_mam2] {
        rec.extend(v.iter().map(|x| when(locked, *x)));
    }
    rec.extend(pose.quaternion_wxyz.iter().map(|x| when(locked, *x)));
    rec.push(num(pose.rms_nt));
    rec.push(pose.status.to_string());
    rec.push(pose.mode.to_string());
    rec.push(u8::from(pose.flags & POSE_ACQUIRED != 0).to_string());
    rec.push(pose.iterations.to_string());
    rec.extend(pose.euler_zxz_mrad.iter().map(|a| when(locked, *a)));
    let precision = pose.flags & POSE_PRECISION != 0;
    rec.extend([when(precision, pose.e), when(precision, pose.f)]);
    // 9 mode: r, B_geo, rotation; 15 mode: r, B_geo (its moment uncertainties have no column).
    let sds = if pose.mode == 9 { 9 } else { 6 };
    rec.extend((0..9).map(|i| when(i < sds && !pose.sd[i].is_nan(), pose.sd[i])));
    let gaze = locked && pose.flags & POSE_GAZE != 0;
    rec.extend(pose.gaze.iter().map(|g| when(gaze, *g)));
    rec.push(when(gaze, pose.torsion_deg));
    rec.push(field_model.to_owned());
    rec.push(when_u64(pose.sample_host_utc_ns != 0, pose.sample_host_utc_ns));
    rec
}

fn when_u64(ok: bool, v: u64) -> String {
    if ok { v.to_string() } else { String::new() }
}
