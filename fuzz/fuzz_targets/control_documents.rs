//! The JSON control documents the gateway accepts (issue 15): the first byte picks the kind
//! (structure, calibration, acquisition config, filter, OpenTrack, OSC, Zenoh, the outlets
//! section, tracker request, acquisition request, LSL body, refine request),
//! the rest is the body, parsed with the serde types and checked with the validators the
//! gateway's handlers and the services call. Every document they ACCEPT is then held to the
//! oracle below, written independently of the validators from docs/src/reference/api.md's ranges: a validator
//! that lets an absurd value through makes the fuzzer crash.
#![no_main]

use libfuzzer_sys::fuzz_target;
use magtrack_acquisition::Calibration;
use magtrack_physics::Structure;
use magtrack_physics::filter::{FilterKind, FilterSettings};
use magtrack_physics::structure::StructureFile;
use magtrack_wire::control::{AcquisitionRequest, RefineBody, TrackerRequest};
use magtrack_wire::outlets::{
    LslBody, OpenTrackSettings, OscSettings, OutletsRequest, OutletsSettings, ZenohSettings,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;

fuzz_target!(|data: &[u8]| {
    let Some((&kind, body)) = data.split_first() else { return };
    // The gateway's `ApiJson`: axum's JSON extractor, then "a JSON object".
    let Ok(value) = serde_json::from_slice::<Value>(body) else { return };
    if !value.is_object() {
        return;
    }
    match kind % 12 {
        0 => structure(value),
        1 => calibration(value),
        2 => acquisition_config(value),
        3 => filter(value),
        4 => outlet::<OpenTrackSettings>(value, |settings| OutletsRequest::PutOpentrack { settings }),
        5 => outlet::<OscSettings>(value, |settings| OutletsRequest::PutOsc { settings }),
        6 => outlet::<ZenohSettings>(value, |settings| OutletsRequest::PutZenoh { settings }),
        7 => outlets_settings(value),
        8 => tracker_request(value),
        9 => acquisition_request(value),
        10 => lsl(value),
        _ => refine(value),
    }
});

// ---- the paths of the documents: gateway handler, then the service's check ----

/// `PUT /api/v1/tracker/structure`: `StructureFile` + `Structure::from_file` (the gateway's and
/// the tracker's rule).
fn structure(value: Value) {
    let Ok(file) = serde_json::from_value::<StructureFile>(value) else { return };
    let Ok(s) = Structure::from_file(&file) else { return };
    assert_structure(&file, &s);
    // The tracker reads the relayed (compact) document: the same structure again.
    let again = Structure::from_json(&serde_json::to_string(&file).unwrap()).expect("relayed structure refused");
    assert_eq!(again, s);
}

/// `PUT /api/v1/calibration`: the acquisition's `Calibration::from_value`.
fn calibration(value: Value) {
    let Ok(cal) = Calibration::from_value(value) else { return };
    assert_calibration(&cal);
    let again = Calibration::from_value(cal.to_value()).expect("relayed calibration refused");
    assert_eq!(again, cal);
}

/// `PUT /api/v1/acquisition/config`: the request the gateway builds (`set_config`), checked
/// by `AcquisitionRequest::validate` (`validate_config`), as the acquisition reads it.
fn acquisition_config(mut value: Value) {
    value.as_object_mut().unwrap().insert("op".into(), "set_config".into());
    acquisition_request(value);
}

/// `PUT /api/v1/tracker/filter`: `FilterSettings::from_json`, relayed canonically.
fn filter(value: Value) {
    let Ok(settings) = FilterSettings::from_json(value) else { return };
    assert_filter(&settings);
    let again = FilterSettings::from_json(serde_json::to_value(settings).unwrap()).expect("relayed filter refused");
    assert_eq!(again, settings);
}

/// `PUT /api/v1/outlets/{opentrack,osc,zenoh}`: the settings type, `OutletsRequest::validate`.
fn outlet<T: DeserializeOwned + Serialize>(value: Value, request: fn(T) -> OutletsRequest) {
    let Ok(settings) = serde_json::from_value::<T>(value) else { return };
    let r = request(settings);
    if r.validate().is_err() {
        return;
    }
    assert_outlets_request(&r);
    assert_relayed(&r, OutletsRequest::validate);
}

/// `PUT /api/v1/outlets/lsl`: the client's `LslBody` (no `library`), the settings it relays,
/// `OutletsRequest::validate`.
fn lsl(value: Value) {
    let refused_library = value.get("library").is_some();
    let Ok(body) = serde_json::from_value::<LslBody>(value) else { return };
    assert!(!refused_library, "an LSL body naming a library was accepted: {body:?}");
    let r = OutletsRequest::PutLsl { settings: body.settings() };
    if r.validate().is_err() {
        return;
    }
    let OutletsRequest::PutLsl { settings } = &r else { unreachable!() };
    assert!(settings.library.is_empty(), "a client's LSL settings name a library: {settings:?}");
    assert_relayed(&r, OutletsRequest::validate);
}

/// `POST /api/v1/calibration/refine`: `RefineBody`, the `refine_start` it relays, checked by
/// `AcquisitionRequest::validate` as the acquisition reads it.
fn refine(value: Value) {
    let Ok(body) = serde_json::from_value::<RefineBody>(value) else { return };
    let r = body.request();
    if r.validate().is_err() {
        return;
    }
    let AcquisitionRequest::RefineStart { recording, fixed_positions } = &r else { unreachable!() };
    assert_eq!((recording, *fixed_positions), (&body.recording, body.fixed_positions));
    assert_recording_name(recording, 128);
    assert_relayed(&r, AcquisitionRequest::validate);
}

/// The `[outlets]` settings (`OutletsSettings::validate`): every outlet at once.
fn outlets_settings(value: Value) {
    let Ok(s) = serde_json::from_value::<OutletsSettings>(value) else { return };
    if s.validate().is_err() {
        return;
    }
    assert_outlets_request(&OutletsRequest::PutOpentrack { settings: s.opentrack.clone() });
    assert_outlets_request(&OutletsRequest::PutOsc { settings: s.osc.clone() });
    assert_outlets_request(&OutletsRequest::PutZenoh { settings: s.zenoh.clone() });
    assert!(!s.file.folder.is_empty(), "accepted an empty poses folder");
    assert_relayed(&s, OutletsSettings::validate);
}

/// A tracker control request (`TrackerRequest::validate`, then the tracker's document checks).
fn tracker_request(value: Value) {
    let Ok(r) = serde_json::from_value::<TrackerRequest>(value) else { return };
    if r.validate().is_err() {
        return;
    }
    match &r {
        TrackerRequest::IdentifyStructure { samples } => {
            assert!((10..=100_000).contains(samples), "identify: {samples} samples accepted")
        }
        TrackerRequest::SetGazeReference { samples, direction } => {
            assert!((1..=100_000).contains(samples), "gaze: {samples} samples accepted");
            assert!(direction.iter().all(|x| x.is_finite()), "gaze: {direction:?} accepted");
            // The tracker normalises it: a finite unit vector.
            let [x, y, z] = direction.map(|v| v / direction.iter().fold(0.0_f64, |m, c| m.max(c.abs())));
            let n = (x * x + y * y + z * z).sqrt();
            assert!(n.is_finite() && n >= 1.0, "gaze: {direction:?} has no direction");
        }
        TrackerRequest::PutSensorOffsets { offsets_mm: Some(offsets) } => {
            for o in offsets {
                assert!(o.iter().all(|x| x.is_finite() && x.abs() <= 5.0), "sensor offset {o:?} accepted");
                assert!(o.iter().map(|x| x * x).sum::<f64>() <= 25.0 * (1.0 + 1e-12), "sensor offset {o:?} accepted");
            }
        }
        TrackerRequest::PutStructure { structure: doc } => structure(doc.clone()),
        TrackerRequest::PutFilter { filter: doc } if doc.is_object() => filter(doc.clone()),
        _ => {}
    }
    assert_relayed(&r, TrackerRequest::validate);
}

/// An acquisition control request (`AcquisitionRequest::validate`, then the acquisition's
/// calibration check for `calibration_load`).
fn acquisition_request(value: Value) {
    let Ok(r) = serde_json::from_value::<AcquisitionRequest>(value) else { return };
    if r.validate().is_err() {
        return;
    }
    match &r {
        AcquisitionRequest::SetConfig { rate_hz, range_ut, filter } => {
            if let Some(v) = rate_hz {
                assert!((1..=200).contains(v), "rate_hz {v} accepted");
            }
            if let Some(v) = range_ut {
                assert!(*v == 200 || *v == 500, "range_ut {v} accepted");
            }
            if let Some(v) = filter {
                assert!([1, 2, 4, 8, 16].contains(v), "filter {v} accepted");
            }
        }
        AcquisitionRequest::RefineStart { recording, .. } => assert_recording_name(recording, 128),
        AcquisitionRequest::CalibrationLoad { calibration: doc, .. } => calibration(doc.clone()),
        _ => {}
    }
    assert_relayed(&r, AcquisitionRequest::validate);
}

// ---- the oracle ----

/// The compact JSON of an accepted document (what the gateway relays) reads back as the same
/// document, which passes again.
fn assert_relayed<T, E: std::fmt::Debug>(doc: &T, validate: fn(&T) -> Result<(), E>)
where
    T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug,
{
    let text = serde_json::to_string(doc).unwrap();
    let again: T = serde_json::from_str(&text).unwrap_or_else(|e| panic!("relayed {text} unreadable: {e}"));
    assert_eq!(&again, doc);
    validate(&again).expect("relayed document refused");
}

/// Within `[lo, hi]` give or take rounding (the oracle computes norms its own way).
fn within(v: f64, lo: f64, hi: f64) -> bool {
    v.is_finite() && v >= lo * (1.0 - 1e-12) && v <= hi * (1.0 + 1e-12)
}

/// A structure: finite, |m1| = r11 and |m2| 0.01–1000 mA·m², |D| 0.5–200 mm, not coplanar
/// (r22 / |D| and |r33| / |m2| at least 0.001), so an invertible ⟨R⟩.
fn assert_structure(f: &StructureFile, s: &Structure) {
    let e = [f.r11_mam2, f.r12_mm, f.r22_mm, f.r13_mam2, f.r23_mam2, f.r33_mam2];
    assert!(e.iter().all(|v| v.is_finite()), "non-finite structure accepted: {f:?}");
    let [r11, r12, r22, r13, r23, r33] = e;
    let d = (r12 * r12 + r22 * r22).sqrt();
    let m2 = (r13 * r13 + r23 * r23 + r33 * r33).sqrt();
    assert!(within(r11, 0.01, 1000.0), "|m1| = r11 = {r11} accepted");
    assert!(within(d, 0.5, 200.0), "|D| = {d} accepted");
    assert!(within(m2, 0.01, 1000.0), "|m2| = {m2} accepted");
    assert!(r22 / d >= 1e-3 * (1.0 - 1e-9), "coplanar structure accepted: r22 / |D| = {}", r22 / d);
    assert!(r33.abs() / m2 >= 1e-3 * (1.0 - 1e-9), "coplanar structure accepted: |r33| / |m2| = {}", r33.abs() / m2);
    // Upper triangular: det = r11 r22 r33, at least 0.01 × 0.5e-3 × 1e-5 in size.
    let det = r11 * r22 * r33;
    assert!(det.is_finite() && det.abs() > 0.0, "singular structure accepted: det {det}");
    let r = &s.r;
    assert_eq!([r[(0, 0)], r[(0, 1)], r[(1, 1)], r[(0, 2)], r[(1, 2)], r[(2, 2)]], e);
    assert_eq!([r[(1, 0)], r[(2, 0)], r[(2, 1)]], [0.0; 3], "⟨R⟩ not upper triangular");
}

/// A calibration: 8 sensors, indices 0–7 once each, finite offsets within ±500 µT, every
/// matrix invertible (finite inverse, M·M⁻¹ = I) with gains 0.5–2 and condition number at most
/// 3 (docs/src/reference/api.md; estimated here from the Frobenius norms of M and M⁻¹, which bound the largest
/// singular values within √3), and a field within the sensors' range (±500 µT, the offsets
/// added) corrected to finite values.
fn assert_calibration(cal: &Calibration) {
    let doc = &cal.doc;
    assert_eq!((doc.format.as_str(), doc.version), ("magtrack-calibration", 1));
    assert_eq!(doc.sensors.len(), 8, "calibration with {} sensors accepted", doc.sensors.len());
    let mut seen = [false; 8];
    for s in &doc.sensors {
        assert!(s.index < 8 && !seen[s.index], "sensor index {} accepted", s.index);
        seen[s.index] = true;
        let m = s.matrix;
        let o = s.offset_ut;
        assert!(m.iter().flatten().chain(&o).all(|v| v.is_finite()), "sensor {}: non-finite {s:?} accepted", s.index);
        // The inverse by cofactors.
        let c = |i: usize, j: usize| {
            let (a, b) = ((i + 1) % 3, (i + 2) % 3);
            let (p, q) = ((j + 1) % 3, (j + 2) % 3);
            m[a][p] * m[b][q] - m[a][q] * m[b][p]
        };
        let det = m[0][0] * c(0, 0) + m[0][1] * c(0, 1) + m[0][2] * c(0, 2);
        assert!(
            det.is_finite() && det != 0.0,
            "sensor {}: singular or overflowing matrix accepted (det {det}): {m:?}",
            s.index
        );
        let inv: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| c(j, i) / det));
        assert!(
            inv.iter().flatten().all(|v| v.is_finite()),
            "sensor {}: matrix {m:?} has no finite inverse {inv:?}",
            s.index
        );
        assert!(o.iter().all(|v| v.abs() <= 500.0), "sensor {}: offset {o:?} µT accepted", s.index);
        let frobenius = |a: &[[f64; 3]; 3]| a.iter().flatten().map(|v| v * v).sum::<f64>().sqrt();
        // σmax ≤ ‖M‖F ≤ √3 σmax; likewise 1/σmin for M⁻¹.
        let (hi_max, inv_hi_max) = (frobenius(&m), frobenius(&inv));
        let tol = 1.0 + 1e-9;
        assert!(hi_max / 3f64.sqrt() <= 2.0 * tol, "sensor {}: gain above 2 accepted: {m:?}", s.index);
        assert!(inv_hi_max / 3f64.sqrt() <= 2.0 * tol, "sensor {}: gain below 0.5 accepted: {m:?}", s.index);
        assert!(hi_max * inv_hi_max / 3.0 <= 3.0 * tol, "sensor {}: condition above 3 accepted: {m:?}", s.index);
        let scale = m.iter().flatten().fold(0.0_f64, |a, v| a.max(v.abs()))
            * inv.iter().flatten().fold(0.0_f64, |a, v| a.max(v.abs()));
        for i in 0..3 {
            for j in 0..3 {
                let p: f64 = (0..3).map(|k| m[i][k] * inv[k][j]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!(
                    (p - want).abs() <= 1e-6 * scale.max(1.0),
                    "sensor {}: M·M⁻¹ = {p} at ({i},{j}) for {m:?}",
                    s.index
                );
            }
        }
        for corner in 0..8 {
            let raw: [f64; 3] = std::array::from_fn(|a| o[a] + if corner >> a & 1 == 1 { 500.0 } else { -500.0 });
            let out = cal.apply(s.index, raw);
            assert!(out.iter().all(|v| v.is_finite()), "sensor {}: {raw:?} µT corrected to {out:?}", s.index);
        }
    }
}

/// The filter: off, or One-Euro with min_cutoff_hz 0.01–100, beta 0–100, d_cutoff_hz 0.01–100.
fn assert_filter(s: &FilterSettings) {
    if let FilterKind::OneEuro { min_cutoff_hz, beta, d_cutoff_hz } = s.kind {
        assert!(min_cutoff_hz.is_finite() && (0.01..=100.0).contains(&min_cutoff_hz), "min_cutoff_hz {min_cutoff_hz}");
        assert!(beta.is_finite() && (0.0..=100.0).contains(&beta), "beta {beta}");
        assert!(d_cutoff_hz.is_finite() && (0.01..=100.0).contains(&d_cutoff_hz), "d_cutoff_hz {d_cutoff_hz}");
    }
}

fn assert_outlets_request(r: &OutletsRequest) {
    match r {
        OutletsRequest::PutOpentrack { settings } => assert_host_port(&settings.address, false),
        OutletsRequest::PutOsc { settings } => {
            assert_host_port(&settings.address, false);
            assert_osc_address(&settings.pitch_yaw_address);
            if !settings.eyes_closed_address.is_empty() {
                assert_osc_address(&settings.eyes_closed_address);
            }
        }
        OutletsRequest::PutZenoh { settings } => {
            for list in [&settings.connect, &settings.listen] {
                assert!(list.len() <= 8, "{} endpoints accepted", list.len());
                for e in list {
                    let address = e.strip_prefix("tcp/").or_else(|| e.strip_prefix("udp/"));
                    let address = address.unwrap_or_else(|| panic!("endpoint {e:?} accepted"));
                    assert_host_port(address, true);
                }
            }
        }
        OutletsRequest::FileStart { name: Some(name) } => assert_recording_name(name, 128),
        _ => {}
    }
}

/// HOST:PORT: a port 1–65535 (0 too for an endpoint) in decimal without a sign or leading
/// zero, and a host that is 1–253 of A–Z a–z 0–9 . _ - or [IPv6] (hex digits, ":" and ".").
fn assert_host_port(address: &str, port_0: bool) {
    let (host, port) = address.rsplit_once(':').unwrap_or_else(|| panic!("address {address:?} without a port"));
    assert!(port.bytes().all(|b| b.is_ascii_digit()) && (1..=5).contains(&port.len()), "port of {address:?}");
    assert!(port == "0" || !port.starts_with('0'), "port of {address:?}");
    let p: u32 = port.parse().unwrap();
    assert!(p <= 65_535 && (p >= 1 || port_0), "port {p} of {address:?} accepted");
    if let Some(v6) = host.strip_prefix('[') {
        let v6 = v6.strip_suffix(']').unwrap_or_else(|| panic!("host of {address:?}"));
        assert!((2..=251).contains(&v6.len()), "host of {address:?}");
        assert!(v6.bytes().all(|b| b.is_ascii_hexdigit() || b == b':' || b == b'.'), "host of {address:?}");
    } else {
        assert!((1..=253).contains(&host.len()), "host of {address:?}");
        assert!(host.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b)), "host of {address:?}");
    }
}

/// An OSC address: "/" then 1–255 of A–Z a–z 0–9 / _ . -.
fn assert_osc_address(a: &str) {
    let tail = a.strip_prefix('/').unwrap_or_else(|| panic!("OSC address {a:?} accepted"));
    assert!((1..=255).contains(&tail.len()), "OSC address {a:?} accepted");
    assert!(tail.bytes().all(|b| b.is_ascii_alphanumeric() || b"/_.-".contains(&b)), "OSC address {a:?} accepted");
}

/// A file name in a folder: 1–`max` of A–Z a–z 0–9 . _ -, not starting with a dot.
fn assert_recording_name(name: &str, max: usize) {
    assert!((1..=max).contains(&name.len()), "name {name:?} accepted");
    assert!(!name.starts_with('.'), "name {name:?} accepted");
    assert!(name.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b)), "name {name:?} accepted");
}
