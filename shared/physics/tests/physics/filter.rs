//! The One-Euro pose filter on a synthetic eye-like trajectory (200 Sa/s, noisy fixations,
//! main-sequence saccades, torsion): fixation noise, saccade peak velocity and lag; SO(3) and
//! the double cover; reset, time and settings rules.

use std::f64::consts::{PI, TAU};

use magtrack_physics::Vec3;
use magtrack_physics::error::Error;
use magtrack_physics::filter::{FilterKind, FilterSettings, GazeFilter, PoseFilter};
use magtrack_physics::gaze::twist_angle;
use nalgebra::UnitQuaternion;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const STEP_US: u64 = 5_000;
const EYE_RADIUS_MM: f64 = 12.0;
/// Orientation noise per axis, degrees (a realistic tracker precision).
const ORIENTATION_NOISE_DEG: f64 = 0.04;
const POSITION_NOISE_MM: f64 = 0.005;
/// Fixation samples this soon after a saccade's end are left out of the noise figures: the
/// filter's cutoff is still coming down from the saccade.
const SETTLE_US: u64 = 50_000;

fn primary() -> Vec3 {
    -Vec3::z()
}

fn gaussian(rng: &mut ChaCha8Rng) -> Vec3 {
    Vec3::new(StandardNormal.sample(rng), StandardNormal.sample(rng), StandardNormal.sample(rng))
}

struct Saccade {
    start_us: u64,
    end_us: u64,
}

/// One fixation and the saccade after it: (saccade start s, end s, gaze from, to (Listing
/// vectors, rad), torsion from, to (deg)).
type Segment = (f64, f64, [f64; 2], [f64; 2], f64, f64);

struct Trajectory {
    t_us: Vec<u64>,
    truth: Vec<UnitQuaternion<f64>>,
    truth_mm: Vec<Vec3>,
    raw: Vec<UnitQuaternion<f64>>,
    raw_mm: Vec<Vec3>,
    saccades: Vec<Saccade>,
}

/// Eye-like motion about a centre 12 mm behind the lens: fixations of 300–800 ms, saccades of
/// 5–20° (within 20° of primary gaze) with peak velocity 900·(1 − e^(−A/7°)) °/s (the main
/// sequence, ≈ 460–850 °/s) and a raised-cosine velocity profile (duration 2A/peak, 22–47 ms),
/// Listing's law plus torsion: a step of up to ±0.5° with each saccade and a 0.2°, 0.3 Hz drift.
fn eye_trajectory(duration_s: f64, seed: u64) -> Trajectory {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut segs: Vec<Segment> = Vec::new();
    let (mut t, mut g, mut tor) = (0.0, [0.0f64, 0.0f64], 0.0f64);
    while t < duration_s {
        let fix_s = rng.random_range(0.3..0.8);
        let a = rng.random_range(5.0f64..20.0).to_radians();
        let mut to = g;
        for _ in 0..64 {
            let dir = rng.random_range(0.0..TAU);
            to = [g[0] + a * dir.cos(), g[1] + a * dir.sin()];
            if to[0].hypot(to[1]) <= 20f64.to_radians() {
                break;
            }
        }
        let amp_deg = (to[0] - g[0]).hypot(to[1] - g[1]).to_degrees();
        let peak_deg_s = 900.0 * (1.0 - (-amp_deg / 7.0).exp());
        let dur_s = 2.0 * amp_deg / peak_deg_s;
        let tor_to = tor + rng.random_range(-0.5..0.5);
        let start = t + fix_s;
        segs.push((start, start + dur_s, g, to, tor, tor_to));
        t = start + dur_s;
        g = to;
        tor = tor_to;
    }
    let state = |t_s: f64| -> (UnitQuaternion<f64>, Vec3) {
        let i = segs.partition_point(|s| s.1 <= t_s).min(segs.len() - 1);
        let s = segs[i];
        let u = ((t_s - s.0) / (s.1 - s.0)).clamp(0.0, 1.0);
        let f = u - (TAU * u).sin() / TAU;
        let g = [s.2[0] + f * (s.3[0] - s.2[0]), s.2[1] + f * (s.3[1] - s.2[1])];
        let tor_deg = s.4 + f * (s.5 - s.4) + 0.2 * (TAU * 0.3 * t_s).sin();
        let q_gaze = UnitQuaternion::from_scaled_axis(Vec3::new(g[0], g[1], 0.0));
        let axis = q_gaze * primary();
        let q = UnitQuaternion::from_scaled_axis(axis * tor_deg.to_radians()) * q_gaze;
        // The lens sits 12 mm in front (−z) of the eye's centre, which is at the origin.
        (q, q * (primary() * EYE_RADIUS_MM))
    };
    let n = (duration_s * 1e6 / STEP_US as f64) as usize;
    let mut tr = Trajectory {
        t_us: Vec::new(),
        truth: Vec::new(),
        truth_mm: Vec::new(),
        raw: Vec::new(),
        raw_mm: Vec::new(),
        saccades: segs
            .iter()
            .filter(|s| s.1 < duration_s - 0.1)
            .map(|s| Saccade { start_us: (s.0 * 1e6) as u64, end_us: (s.1 * 1e6) as u64 })
            .collect(),
    };
    for i in 0..n {
        // A little timing jitter, so the filter's variable step is exercised.
        let t_us = 1_000_000 + i as u64 * STEP_US + rng.random_range(0..100);
        let (q, p) = state((t_us - 1_000_000) as f64 * 1e-6);
        let noise = UnitQuaternion::from_scaled_axis(gaussian(&mut rng) * ORIENTATION_NOISE_DEG.to_radians());
        tr.t_us.push(t_us - 1_000_000);
        tr.truth.push(q);
        tr.truth_mm.push(p);
        tr.raw.push(noise * q);
        tr.raw_mm.push(p + gaussian(&mut rng) * POSITION_NOISE_MM);
    }
    tr
}

fn run(
    settings: &FilterSettings,
    t_us: &[u64],
    mm: &[Vec3],
    q: &[UnitQuaternion<f64>],
) -> (Vec<Vec3>, Vec<UnitQuaternion<f64>>) {
    let mut f = PoseFilter::new(settings);
    t_us.iter().zip(mm).zip(q).map(|((&t, &p), &q)| f.filter(t, p, q)).unzip()
}

fn gaze(q: &UnitQuaternion<f64>) -> Vec3 {
    q * primary()
}

fn torsion_deg(q: &UnitQuaternion<f64>) -> f64 {
    twist_angle(&q.to_rotation_matrix(), &primary()).to_degrees()
}

/// The per-axis gaze difference, degrees: the small rotation from `b`'s gaze to `a`'s.
fn gaze_diff_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> Vec3 {
    gaze(b).cross(&gaze(a)).map(f64::to_degrees)
}

#[derive(Debug)]
struct Figures {
    raw_gaze_sd_deg: f64,
    raw_torsion_sd_deg: f64,
    gaze_sd_deg: f64,
    torsion_sd_deg: f64,
    gaze_track_rms_deg: f64,
    torsion_track_rms_deg: f64,
    raw_pos_sd_um: f64,
    pos_sd_um: f64,
    peak_err_mean: f64,
    peak_err_worst: f64,
    /// Fraction of the saccades with the peak velocity within 10 %.
    peak_within_10: f64,
    lag_mean_ms: f64,
    lag_worst_ms: f64,
    saccades: usize,
}

/// The figures of `settings` on trajectory `tr`. Noise: the filter's output on the noisy input
/// minus its output on the noise-free input (the noise that gets through, without the filter's
/// own tracking error, which is reported apart), over fixations less the settling time; raw
/// noise: input minus truth. Per axis (gaze: sd of each of the 2 components, rms of the two).
/// Peak velocity: the largest finite-difference angular speed over a saccade (±25/50 ms),
/// filtered against truth. Lag: at the 50 % crossing of the saccade's rotation angle.
fn figures(settings: &FilterSettings, tr: &Trajectory) -> Figures {
    let (f_mm, f_q) = run(settings, &tr.t_us, &tr.raw_mm, &tr.raw);
    let (c_mm, c_q) = run(settings, &tr.t_us, &tr.truth_mm, &tr.truth);
    let in_fixation =
        |t: u64| tr.saccades.iter().all(|s| t < s.start_us || t >= s.end_us + SETTLE_US) && t > SETTLE_US * 4;
    let (mut n, mut rg, mut rt, mut fg, mut ft, mut tg, mut tt, mut rp, mut fp) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for i in 0..tr.t_us.len() {
        if !in_fixation(tr.t_us[i]) {
            continue;
        }
        n += 1.0;
        rg += gaze_diff_deg(&tr.raw[i], &tr.truth[i]).norm_squared() / 2.0;
        fg += gaze_diff_deg(&f_q[i], &c_q[i]).norm_squared() / 2.0;
        tg += gaze_diff_deg(&c_q[i], &tr.truth[i]).norm_squared() / 2.0;
        rt += (torsion_deg(&tr.raw[i]) - torsion_deg(&tr.truth[i])).powi(2);
        ft += (torsion_deg(&f_q[i]) - torsion_deg(&c_q[i])).powi(2);
        tt += (torsion_deg(&c_q[i]) - torsion_deg(&tr.truth[i])).powi(2);
        rp += (tr.raw_mm[i] - tr.truth_mm[i]).norm_squared() / 3.0;
        fp += (f_mm[i] - c_mm[i]).norm_squared() / 3.0;
    }
    let mut peak_errs = Vec::new();
    let mut lags = Vec::new();
    for s in &tr.saccades {
        let lo = tr.t_us.partition_point(|&t| t < s.start_us.saturating_sub(25_000)).max(1);
        let hi = tr.t_us.partition_point(|&t| t < s.end_us + 50_000);
        let speed = |q: &[UnitQuaternion<f64>], i: usize| {
            q[i].angle_to(&q[i - 1]).to_degrees() / ((tr.t_us[i] - tr.t_us[i - 1]) as f64 * 1e-6)
        };
        let peak = |q: &[UnitQuaternion<f64>]| (lo..hi).map(|i| speed(q, i)).fold(0.0, f64::max);
        let (pt, pf) = (peak(&tr.truth), peak(&f_q));
        peak_errs.push((pf - pt) / pt);
        let start = tr.truth[lo - 1];
        let amp = tr.truth[hi - 1].angle_to(&start);
        let crossing = |q: &[UnitQuaternion<f64>]| {
            (lo..hi).find(|&i| q[i].angle_to(&start) >= amp / 2.0).map(|i| {
                let (a0, a1) = (q[i - 1].angle_to(&start), q[i].angle_to(&start));
                let f = ((amp / 2.0 - a0) / (a1 - a0)).clamp(0.0, 1.0);
                tr.t_us[i - 1] as f64 + f * (tr.t_us[i] - tr.t_us[i - 1]) as f64
            })
        };
        let (ct, cf) = (crossing(&tr.truth).unwrap(), crossing(&f_q).unwrap());
        lags.push((cf - ct) * 1e-3);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    Figures {
        raw_gaze_sd_deg: (rg / n).sqrt(),
        raw_torsion_sd_deg: (rt / n).sqrt(),
        gaze_sd_deg: (fg / n).sqrt(),
        torsion_sd_deg: (ft / n).sqrt(),
        gaze_track_rms_deg: (tg / n).sqrt(),
        torsion_track_rms_deg: (tt / n).sqrt(),
        raw_pos_sd_um: (rp / n).sqrt() * 1e3,
        pos_sd_um: (fp / n).sqrt() * 1e3,
        peak_err_mean: mean(&peak_errs),
        peak_within_10: peak_errs.iter().filter(|e| e.abs() <= 0.10).count() as f64 / peak_errs.len() as f64,
        peak_err_worst: peak_errs.iter().fold(0.0, |m: f64, &e| if e.abs() > m.abs() { e } else { m }),
        lag_mean_ms: mean(&lags),
        lag_worst_ms: lags.iter().fold(f64::NEG_INFINITY, |m, &l| m.max(l)),
        saccades: lags.len(),
    }
}

#[test]
fn defaults_smooth_fixations_and_follow_saccades() {
    let settings = FilterSettings::default();
    settings.validate().unwrap();
    eprintln!("settings {settings:?}");
    // Four minutes of eye-like motion, four schedules (≈ 430 saccades): the defaults must hold on
    // each, not on the one they were tuned on.
    for seed in [7, 8, 9, 10] {
        let tr = eye_trajectory(60.0, seed);
        let f = figures(&settings, &tr);
        let gaze_ratio = f.gaze_sd_deg / f.raw_gaze_sd_deg;
        let torsion_ratio = f.torsion_sd_deg / f.raw_torsion_sd_deg;
        eprintln!("seed {seed}: {} saccades", f.saccades);
        eprintln!(
            "  fixation noise per axis: gaze {:.4}° → {:.4}° (ratio {gaze_ratio:.3}), torsion {:.4}° → {:.4}° (ratio {torsion_ratio:.3}), position {:.2} µm → {:.2} µm",
            f.raw_gaze_sd_deg, f.gaze_sd_deg, f.raw_torsion_sd_deg, f.torsion_sd_deg, f.raw_pos_sd_um, f.pos_sd_um
        );
        eprintln!(
            "  fixation tracking error of the noise-free filtered output: gaze {:.4}° rms, torsion {:.4}° rms",
            f.gaze_track_rms_deg, f.torsion_track_rms_deg
        );
        eprintln!(
            "  saccades: peak angular velocity error mean {:+.1} %, worst {:+.1} %, within 10 % for {:.0} % of them; lag at 50 % mean {:.2} ms, worst {:.2} ms",
            f.peak_err_mean * 100.0,
            f.peak_err_worst * 100.0,
            f.peak_within_10 * 100.0,
            f.lag_mean_ms,
            f.lag_worst_ms
        );
        assert!(gaze_ratio <= 1.0 / 3.0, "seed {seed}: gaze noise ratio {gaze_ratio}");
        assert!(torsion_ratio <= 1.0 / 3.0, "seed {seed}: torsion noise ratio {torsion_ratio}");
        // Every saccade, the shortest (5°, 4–5 samples) included.
        assert!(f.peak_err_worst.abs() <= 0.10, "seed {seed}: worst peak velocity error {}", f.peak_err_worst);
        assert!(f.lag_worst_ms <= 5.0, "seed {seed}: lag {} ms", f.lag_worst_ms);
    }
}

/// Not a check: a grid over the parameters, to retune the defaults
/// (`cargo test -p magtrack-physics --test physics filter:: -- --ignored --nocapture`).
#[test]
#[ignore]
fn tuning_grid() {
    let tr = eye_trajectory(60.0, 7);
    for min_cutoff_hz in [1.0, 2.0, 3.0] {
        for beta in [6.0, 10.0, 14.0, 17.0, 20.0] {
            for d_cutoff_hz in [10.0, 20.0, 45.0, 60.0] {
                let f = figures(&FilterSettings::one_euro(min_cutoff_hz, beta, d_cutoff_hz), &tr);
                eprintln!(
                    "min {min_cutoff_hz:4} beta {beta:4} d {d_cutoff_hz:4}: gaze {:.3} torsion {:.3} peak {:+.3}/{:+.3} lag {:.2}/{:.2} ms track {:.3}/{:.3}°",
                    f.gaze_sd_deg / f.raw_gaze_sd_deg,
                    f.torsion_sd_deg / f.raw_torsion_sd_deg,
                    f.peak_err_mean,
                    f.peak_err_worst,
                    f.lag_mean_ms,
                    f.lag_worst_ms,
                    f.gaze_track_rms_deg,
                    f.torsion_track_rms_deg
                );
            }
        }
    }
}

#[test]
fn orientation_stays_unit_and_ignores_the_sign_of_the_quaternion() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let settings = FilterSettings::default();
    let (mut plain, mut flipped) = (PoseFilter::new(&settings), PoseFilter::new(&settings));
    let mut q = UnitQuaternion::identity();
    for i in 0..20_000u64 {
        // Large random steps, and now and then half turns, to stress the log near π.
        let step = if i % 97 == 0 { Vec3::new(0.0, 0.0, PI - 1e-9) } else { gaussian(&mut rng) * 0.3 };
        q = UnitQuaternion::from_scaled_axis(step) * q;
        let neg = UnitQuaternion::new_unchecked(-q.into_inner());
        let sign_flip = rng.random_bool(0.5);
        let (_, a) = plain.filter(i * STEP_US, Vec3::zeros(), q);
        let (_, b) = flipped.filter(i * STEP_US, Vec3::zeros(), if sign_flip { neg } else { q });
        assert!((a.coords.norm() - 1.0).abs() < 1e-12, "sample {i}: |q| = {}", a.coords.norm());
        assert!(a.angle_to(&b) < 1e-9, "sample {i}: q and −q give rotations {}° apart", a.angle_to(&b).to_degrees());
        // The output takes the input's sign.
        assert!(b.coords.dot(&(if sign_flip { neg } else { q }).coords) >= 0.0);
    }
    // A still orientation given as q and −q alternately is a still orientation.
    let mut f = PoseFilter::new(&settings);
    let q = UnitQuaternion::from_scaled_axis(Vec3::new(0.1, 0.2, 0.3));
    for i in 0..200u64 {
        let input = if i % 2 == 0 { q } else { UnitQuaternion::new_unchecked(-q.into_inner()) };
        let (_, out) = f.filter(i * STEP_US, Vec3::zeros(), input);
        assert!(out.angle_to(&q) < 1e-12 && out.coords.dot(&input.coords) > 0.0);
    }
}

#[test]
fn first_sample_after_reset_and_non_increasing_time_pass_through() {
    let mut f = PoseFilter::new(&FilterSettings::default());
    let q0 = UnitQuaternion::from_scaled_axis(Vec3::new(0.1, 0.0, 0.0));
    let q1 = UnitQuaternion::from_scaled_axis(Vec3::new(0.0, 0.5, 0.0));
    let (p0, p1) = (Vec3::new(1.0, 2.0, 3.0), Vec3::new(5.0, 2.0, 3.0));
    assert_eq!(f.filter(1_000, p0, q0), (p0, q0), "the first sample");
    let (p, q) = f.filter(6_000, p1, q1);
    assert!(p != p1 && q.angle_to(&q1) > 1e-3, "the second is filtered");
    assert_eq!(f.filter(6_000, p0, q0), (p0, q0), "the same time again");
    assert_eq!(f.filter(2_000, p1, q1), (p1, q1), "time going back");
    let (p, _) = f.filter(7_000, p1, q1);
    assert_eq!(p, p1, "restarted from the pass-through sample");
    f.reset();
    assert_eq!(f.filter(8_000, p0, q0), (p0, q0), "after reset");
    let nan = Vec3::new(f64::NAN, 0.0, 0.0);
    assert!(f.filter(9_000, nan, q0).0.x.is_nan());
    assert_eq!(f.filter(10_000, p1, q1), (p1, q1), "after a non-finite sample");
    let mut off = PoseFilter::new(&FilterSettings::off());
    off.filter(0, p0, q0);
    assert_eq!(off.filter(5_000, p1, q1), (p1, q1), "off");
}

#[test]
fn settings_validate_and_serialise_snake_case() {
    let json = serde_json::to_string(&FilterSettings::one_euro(2.0, 0.5, 3.0)).unwrap();
    assert_eq!(json, r#"{"kind":"one_euro","min_cutoff_hz":2.0,"beta":0.5,"d_cutoff_hz":3.0}"#);
    assert_eq!(serde_json::from_str::<FilterSettings>(r#"{"kind":"off"}"#).unwrap(), FilterSettings::off());
    // Missing parameters take the defaults.
    let partial: FilterSettings = serde_json::from_str(r#"{"kind":"one_euro","beta":1.5}"#).unwrap();
    let FilterKind::OneEuro { beta, .. } = partial.kind else { panic!("{partial:?}") };
    assert_eq!(beta, 1.5);
    assert_eq!(serde_json::from_str::<FilterSettings>(r#"{"kind":"one_euro"}"#).unwrap(), FilterSettings::default());
    for (s, field) in [
        (FilterSettings::one_euro(0.0, 1.0, 1.0), "filter.min_cutoff_hz"),
        (FilterSettings::one_euro(1.0, 101.0, 1.0), "filter.beta"),
        (FilterSettings::one_euro(1.0, -0.1, 1.0), "filter.beta"),
        (FilterSettings::one_euro(1.0, 1.0, f64::NAN), "filter.d_cutoff_hz"),
        (FilterSettings::one_euro(1.0, 1.0, 101.0), "filter.d_cutoff_hz"),
    ] {
        let err = s.validate().unwrap_err();
        let Error::Invalid { what, ref detail } = err else { panic!("{err:?}") };
        assert_eq!(what, field, "{err}");
        assert!(detail.contains("allowed range"), "{err}");
        eprintln!("{err}");
    }
    FilterSettings::off().validate().unwrap();
}

#[test]
fn gaze_filter_smooths_and_unwraps_torsion() {
    let tr = eye_trajectory(20.0, 11);
    let mut f = GazeFilter::new(&FilterSettings::default());
    let (mut raw, mut out, mut n) = (0.0, 0.0, 0.0);
    for i in 0..tr.t_us.len() {
        let (g, _) = f.filter(tr.t_us[i], gaze(&tr.raw[i]), torsion_deg(&tr.raw[i]));
        assert!((g.norm() - 1.0).abs() < 1e-12);
        let fixating = tr.saccades.iter().all(|s| tr.t_us[i] < s.start_us || tr.t_us[i] >= s.end_us + 200_000);
        if fixating && i > 100 {
            n += 1.0;
            raw += gaze(&tr.raw[i]).cross(&gaze(&tr.truth[i])).norm_squared();
            out += g.cross(&gaze(&tr.truth[i])).norm_squared();
        }
    }
    eprintln!(
        "gaze filter: fixation gaze error {:.4}° → {:.4}° rms (incl. tracking error)",
        (raw / n).sqrt().to_degrees(),
        (out / n).sqrt().to_degrees()
    );
    assert!(out < raw / 4.0);
    // Torsion hovering at ±180° stays there instead of averaging to 0.
    let mut f = GazeFilter::new(&FilterSettings::default());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for i in 0..400u64 {
        let z: f64 = StandardNormal.sample(&mut rng);
        let t = 180.0 + 0.5 * z;
        let t = if t > 180.0 { t - 360.0 } else { t };
        let (_, out) = f.filter(i * STEP_US, primary(), t);
        assert!(out.abs() > 178.0 && out > -180.0 && out <= 180.0, "sample {i}: {out}");
    }
}
