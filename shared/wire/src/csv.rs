//! The CSV files of the contract: the samples CSV (`magtrack export`, the simulator's offline
//! mode, the input of `track`/`analyze`) and the poses CSV, whose row is a projection of a `Pose`.

use std::io::Write;

use crate::payload::{POSE_ACQUIRED, POSE_DISTURBED, POSE_GAZE, POSE_GRADIENT, POSE_LOCKED, POSE_PRECISION, Pose};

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
pub const EXTRA_COLUMNS: [&str; 26] = [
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
    "residual_sigma",
    "disturbed",
    "gradient",
];

/// The poses CSV's header: `POSE_COLUMNS` then `EXTRA_COLUMNS`.
pub fn poses_header() -> Vec<&'static str> {
    POSE_COLUMNS.iter().chain(&EXTRA_COLUMNS).copied().collect()
}

/// A poses-CSV record: its fields' text in one buffer (one allocation a row, not one a field:
/// the live poses file writes 200 rows a second).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Record {
    text: String,
    /// Where each field ends in `text`.
    ends: Vec<usize>,
}

impl Record {
    fn with_fields(n: usize) -> Self {
        Self { text: String::with_capacity(16 * n), ends: Vec::with_capacity(n) }
    }

    /// Adds a field of `value`'s text.
    fn field(&mut self, value: impl std::fmt::Display) {
        use std::fmt::Write as _;
        let _ = write!(self.text, "{value}");
        self.ends.push(self.text.len());
    }

    /// Adds a field of `value` if `ok`, else an empty one.
    fn when(&mut self, ok: bool, value: impl std::fmt::Display) {
        if ok {
            self.field(value);
        } else {
            self.ends.push(self.text.len());
        }
    }

    /// The fields, in order.
    pub fn fields(&self) -> impl Iterator<Item = &str> {
        std::iter::once(0).chain(self.ends.iter().copied()).zip(&self.ends).map(|(start, &end)| &self.text[start..end])
    }
}

/// A pose as a poses-CSV record: `t_s` is the sample's time as its source gave it and
/// `field_model` names the fit's model; `host_utc_ns` is the sample's UTC receive time (empty
/// where the source had none, e.g. a samples CSV). A value the pose does not
/// have (not locked, no gaze reference, no e/f, no rotation uncertainty in 15 mode) is empty.
pub fn pose_record(pose: &Pose, t_s: f64, field_model: &str) -> Record {
    let locked = pose.status == POSE_LOCKED;
    let mut rec = Record::with_fields(POSE_COLUMNS.len() + EXTRA_COLUMNS.len());
    rec.field(pose.seq);
    rec.field(t_s);
    for v in [pose.r_mm, pose.b_geo_ut, pose.m1_mam2, pose.d_mm, pose.m2_mam2] {
        v.iter().for_each(|x| rec.when(locked, x));
    }
    pose.quaternion_wxyz.iter().for_each(|x| rec.when(locked, x));
    rec.field(pose.rms_nt);
    rec.field(pose.status);
    rec.field(pose.mode);
    rec.field(u8::from(pose.flags & POSE_ACQUIRED != 0));
    rec.field(pose.iterations);
    pose.euler_zxz_mrad.iter().for_each(|a| rec.when(locked, a));
    let precision = pose.flags & POSE_PRECISION != 0;
    rec.when(precision, pose.e);
    rec.when(precision, pose.f);
    // 9 mode: r, B_geo, rotation; 15 mode: r, B_geo (its moment uncertainties have no column).
    let sds = if pose.mode == 9 { 9 } else { 6 };
    (0..9).for_each(|i| rec.when(i < sds && !pose.sd[i].is_nan(), pose.sd[i]));
    let gaze = locked && pose.flags & POSE_GAZE != 0;
    pose.gaze.iter().for_each(|g| rec.when(gaze, g));
    rec.when(gaze, pose.torsion_deg);
    rec.field(field_model);
    rec.when(pose.sample_host_utc_ns != 0, pose.sample_host_utc_ns);
    rec.when(locked, pose.residual_sigma);
    rec.field(u8::from(pose.flags & POSE_DISTURBED != 0));
    rec.field(u8::from(pose.flags & POSE_GRADIENT != 0));
    rec
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_record_has_a_field_per_column_written_as_the_values_display() {
        let mut pose = Pose::unfitted(9);
        pose.seq = 7;
        pose.status = POSE_LOCKED;
        pose.r_mm = [1.5, -0.25, 1e-7];
        pose.rms_nt = 31.0;
        pose.sample_host_utc_ns = 1_765_000_000_000_000_001;
        let record = pose_record(&pose, 0.005, "finite");
        let fields: Vec<&str> = record.fields().collect();
        let header = poses_header();
        assert_eq!(fields.len(), header.len());
        let column = |name: &str| fields[header.iter().position(|h| *h == name).unwrap()];
        assert_eq!((column("seq"), column("t_s")), ("7", "0.005"));
        assert_eq!(fields[2..5], ["1.5", "-0.25", "0.0000001"]);
        assert_eq!((column("field_model"), column("host_utc_ns")), ("finite", "1765000000000000001"));
        assert_eq!(column("torsion_deg"), "", "no gaze reference: empty");
        pose.status = crate::payload::POSE_NO_LOCK;
        pose.sample_host_utc_ns = 0;
        let fields: Vec<String> = pose_record(&pose, 0.005, "finite").fields().map(str::to_owned).collect();
        let column = |name: &str| &fields[header.iter().position(|h| *h == name).unwrap()];
        assert!(fields[2..5].iter().all(String::is_empty) && column("host_utc_ns").is_empty(), "{fields:?}");
        assert_eq!((column("residual_sigma").as_str(), column("disturbed").as_str()), ("", "0"));
        pose.flags |= crate::payload::POSE_DISTURBED;
        let fields: Vec<String> = pose_record(&pose, 0.005, "finite").fields().map(str::to_owned).collect();
        let column = |name: &str| &fields[header.iter().position(|h| *h == name).unwrap()];
        assert_eq!(column("disturbed"), "1", "the flag holds through a lost lock");
        assert_eq!(column("gradient"), "0");
        pose.flags |= crate::payload::POSE_GRADIENT;
        let fields: Vec<String> = pose_record(&pose, 0.005, "finite").fields().map(str::to_owned).collect();
        assert_eq!(fields.last().unwrap(), "1", "the gradient flag is the last column");
    }
}
