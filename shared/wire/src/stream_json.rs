//! The stream JSON documents: a pose and a sample as the WebSocket clients and the Zenoh
//! subscribers receive them (docs/src/reference/api.md), non-finite numbers as null.

use serde::Serialize;

use crate::payload::{
    POSE_ACQUIRED, POSE_DISTURBED, POSE_FILTERED, POSE_GAZE, POSE_GRADIENT, POSE_PRECISION, POSE_TWIN_SWAPPED,
};
use crate::payload::{SAMPLE_CALIBRATED, SAMPLE_READ_ERROR, SAMPLE_REPLAY, SAMPLE_SATURATED};
use crate::{MAX_SENSORS, Pose, Sample};

/// `value`'s JSON text, written into a buffer of a stream document's size (serde_json's 128
/// bytes, grown to a pose's 1.5 KB, reallocated four times a pose).
fn to_json(value: &impl Serialize) -> String {
    let mut out = Vec::with_capacity(2048);
    match serde_json::to_writer(&mut out, value) {
        // serde_json writes UTF-8 only.
        Ok(()) => String::from_utf8(out).unwrap_or_else(|_| "{}".into()),
        Err(_) => "{}".into(),
    }
}

fn finite(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}
fn finite3(v: [f64; 3]) -> [Option<f64>; 3] {
    v.map(finite)
}

#[derive(Serialize)]
struct PoseOut<'a> {
    seq: u64,
    device_time_us: u64,
    sample_host_monotonic_ns: u64,
    sample_host_utc_ns: u64,
    sample_published_monotonic_ns: u64,
    fit_done_monotonic_ns: u64,
    sample_stream_index: u64,
    skipped: u64,
    status: u8,
    status_name: &'a str,
    mode: u8,
    flags: u16,
    acquired: bool,
    twin_swapped: bool,
    disturbed: bool,
    gradient: bool,
    iterations: u32,
    r_mm: [Option<f64>; 3],
    r2_mm: [Option<f64>; 3],
    d_mm: [Option<f64>; 3],
    m1_mam2: [Option<f64>; 3],
    m2_mam2: [Option<f64>; 3],
    b_geo_ut: [Option<f64>; 3],
    quaternion_wxyz: [Option<f64>; 4],
    euler_zxz_mrad: [Option<f64>; 3],
    sd: Vec<Option<f64>>,
    rms_nt: Option<f64>,
    residual_sigma: Option<f64>,
    e: Option<f64>,
    f: Option<f64>,
    gaze: Option<[Option<f64>; 3]>,
    torsion_deg: Option<f64>,
    head_tilt_deg: [Option<f64>; 2],
    gaze_vs_field_deg: Option<[Option<f64>; 2]>,
    /// The pose filter's values (null when it is off or the pose has no lock); the values above
    /// are always the raw fit's.
    filtered: Option<FilteredOut>,
}

#[derive(Serialize)]
struct FilteredOut {
    r_mm: [Option<f64>; 3],
    quaternion_wxyz: [Option<f64>; 4],
    gaze: Option<[Option<f64>; 3]>,
    torsion_deg: Option<f64>,
}

/// A pose as the JSON text the clients receive, without the leading `missed`.
pub fn pose_json(p: &Pose) -> String {
    let gaze = p.flags & POSE_GAZE != 0;
    let precision = p.flags & POSE_PRECISION != 0;
    let out = PoseOut {
        seq: p.seq,
        device_time_us: p.device_time_us,
        sample_host_monotonic_ns: p.sample_host_monotonic_ns,
        sample_host_utc_ns: p.sample_host_utc_ns,
        sample_published_monotonic_ns: p.sample_published_monotonic_ns,
        fit_done_monotonic_ns: p.fit_done_monotonic_ns,
        sample_stream_index: p.sample_stream_index,
        skipped: p.skipped,
        status: p.status,
        status_name: match p.status {
            0 => "locked",
            1 => "no_lock",
            2 => "invalid_sample",
            _ => "unknown",
        },
        mode: p.mode,
        flags: p.flags,
        acquired: p.flags & POSE_ACQUIRED != 0,
        twin_swapped: p.flags & POSE_TWIN_SWAPPED != 0,
        disturbed: p.flags & POSE_DISTURBED != 0,
        gradient: p.flags & POSE_GRADIENT != 0,
        iterations: p.iterations,
        r_mm: finite3(p.r_mm),
        r2_mm: finite3(p.r2_mm),
        d_mm: finite3(p.d_mm),
        m1_mam2: finite3(p.m1_mam2),
        m2_mam2: finite3(p.m2_mam2),
        b_geo_ut: finite3(p.b_geo_ut),
        quaternion_wxyz: p.quaternion_wxyz.map(finite),
        euler_zxz_mrad: finite3(p.euler_zxz_mrad),
        // The entries the mode fills (`Pose::sd_labels`); the unused rest of a 9-mode pose as null.
        sd: p.sd.iter().enumerate().map(|(i, v)| if i < p.sd_labels().len() { finite(*v) } else { None }).collect(),
        rms_nt: finite(p.rms_nt),
        residual_sigma: finite(p.residual_sigma),
        e: if precision { finite(p.e) } else { None },
        f: if precision { finite(p.f) } else { None },
        gaze: gaze.then(|| finite3(p.gaze)),
        torsion_deg: if gaze { finite(p.torsion_deg) } else { None },
        head_tilt_deg: p.head_tilt_deg.map(finite),
        gaze_vs_field_deg: gaze.then(|| p.gaze_vs_field_deg.map(finite)),
        filtered: (p.flags & POSE_FILTERED != 0).then(|| FilteredOut {
            r_mm: finite3(p.filtered_r_mm),
            quaternion_wxyz: p.filtered_quaternion_wxyz.map(finite),
            gaze: gaze.then(|| finite3(p.filtered_gaze)),
            torsion_deg: if gaze { finite(p.filtered_torsion_deg) } else { None },
        }),
    };
    to_json(&out)
}

#[derive(Serialize)]
struct SampleOut {
    seq: u64,
    device_time_us: u64,
    host_monotonic_ns: u64,
    host_utc_ns: u64,
    published_monotonic_ns: u64,
    stream_index: u64,
    sensor_count: u16,
    field_ut: Vec<[Option<f64>; 3]>,
    raw_counts: Vec<[i16; 3]>,
    sensor_status: Vec<u8>,
    config_epoch: u32,
    flags: u32,
    calibrated: bool,
    saturated: bool,
    read_error: bool,
    replay: bool,
    rate_hz: u16,
    range_ut: u16,
    averaging: u16,
}

/// A sample as the JSON text the clients receive, without the leading `missed`.
pub fn sample_json(s: &Sample) -> String {
    let n = (s.sensor_count as usize).min(MAX_SENSORS);
    let out = SampleOut {
        seq: s.seq,
        device_time_us: s.device_time_us,
        host_monotonic_ns: s.host_monotonic_ns,
        host_utc_ns: s.host_utc_ns,
        published_monotonic_ns: s.published_monotonic_ns,
        stream_index: s.stream_index,
        sensor_count: s.sensor_count,
        field_ut: s.field_ut[..n].iter().map(|v| finite3(*v)).collect(),
        raw_counts: s.raw_counts[..n].to_vec(),
        sensor_status: s.sensor_status[..n].to_vec(),
        config_epoch: s.config_epoch,
        flags: s.flags,
        calibrated: s.flags & SAMPLE_CALIBRATED != 0,
        saturated: s.flags & SAMPLE_SATURATED != 0,
        read_error: s.flags & SAMPLE_READ_ERROR != 0,
        replay: s.flags & SAMPLE_REPLAY != 0,
        rate_hz: s.rate_hz,
        range_ut: s.range_ut,
        averaging: s.averaging,
    };
    to_json(&out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_nine_parameter_pose_has_nine_standard_deviations_and_nulls() {
        let mut p = Pose::unfitted(9);
        p.sd = [0.5; 15];
        let v: serde_json::Value = serde_json::from_str(&pose_json(&p)).unwrap();
        let sd = v["sd"].as_array().unwrap();
        assert_eq!(sd.len(), 15);
        assert!(sd[..9].iter().all(|x| x == 0.5) && sd[9..].iter().all(serde_json::Value::is_null), "{sd:?}");
        p.mode = 15;
        let v: serde_json::Value = serde_json::from_str(&pose_json(&p)).unwrap();
        assert!(v["sd"].as_array().unwrap().iter().all(|x| x == 0.5));
    }
}
