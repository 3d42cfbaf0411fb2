//! `magtrack calibrate --refine` and `track --correction` end to end through the real binary on
//! the simulator's board with residual imperfections (exact cylinders, finite model): a 60 s
//! session of helical and eye-like motion refined, a second session of the same board tracked
//! with and without the correction against the truth; bad input refused with nothing written.

use std::path::{Path, PathBuf};
use std::process::Command;

use magtrack_physics::rotation::log_so3;
use magtrack_physics::{Config, Vec3};
use magtrack_simulator::{Scenario, SimConfig, TrueField, TruthLine, read_truth, run_offline};
use nalgebra::{Quaternion, Rotation3, UnitQuaternion};

const BOARD_SEED: u64 = 21;
/// Present in a test's directory: point dipoles (true field and fits), else finite cylinders.
const DIPOLE_GEOMETRY: &str = "dipole.toml";

/// The `--geometry` arguments of a test directory.
fn geometry_args(dir: &Path) -> Vec<String> {
    let path = dir.join(DIPOLE_GEOMETRY);
    if path.exists() { vec!["--geometry".into(), path.display().to_string()] } else { Vec::new() }
}

fn magtrack(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_magtrack")).args(args).output().unwrap()
}

/// `samples` samples at 200 Sa/s of preset `preset` on board BOARD_SEED with noise seed `seed`:
/// (samples CSV, truth file).
fn session(dir: &Path, preset: &str, seed: u64, samples: u64) -> (PathBuf, PathBuf) {
    session_of(dir, preset, seed, samples, false)
}

/// As [`session`]; `perfect`: the same motion and noise on a board without residuals.
fn session_of(dir: &Path, preset: &str, seed: u64, samples: u64, perfect: bool) -> (PathBuf, PathBuf) {
    let mut scenario = Scenario::preset(preset).unwrap();
    if dir.join(DIPOLE_GEOMETRY).exists() {
        scenario.magnets.field = TrueField::Dipole;
    }
    scenario.sensors.board_seed = Some(BOARD_SEED);
    if perfect {
        scenario.sensors.residual_gain_sd = 0.0;
        scenario.sensors.residual_offset_sd_ut = 0.0;
        scenario.sensors.residual_misalignment_sd_deg = 0.0;
    }
    let name = if perfect { "perfect" } else { "board" };
    let csv = dir.join(format!("{preset}-{seed}-{name}.csv"));
    let truth = dir.join(format!("{preset}-{seed}-{name}.jsonl"));
    let physics = match dir.join(DIPOLE_GEOMETRY).exists() {
        true => Config::from_toml(&std::fs::read_to_string(dir.join(DIPOLE_GEOMETRY)).unwrap()).unwrap(),
        false => Config::defaults(),
    };
    let config = SimConfig { seed, truth: Some(truth.clone()), physics, ..SimConfig::new(scenario) };
    run_offline(&config, 200, samples, &csv).unwrap();
    (csv, truth)
}

fn rotation(q: [f64; 4]) -> Rotation3<f64> {
    UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3])).to_rotation_matrix()
}

/// Per sample of a poses CSV against the truth: (orientation error °, torsion error ° about the
/// gaze — the reference gaze −z carried by the true rotation, RMS residual nT).
fn errors(poses: &Path, truth: &Path) -> Vec<(f64, f64, f64)> {
    let (_, lines) = read_truth(truth).unwrap();
    let truths: Vec<Rotation3<f64>> = lines
        .iter()
        .filter_map(|l| match l {
            TruthLine::Frame(f) => Some(rotation(f.pose.quaternion_wxyz)),
            _ => None,
        })
        .collect();
    let reference = Config::defaults().reference_rigid_pose().rotation;
    let text = std::fs::read_to_string(poses).unwrap();
    let mut rows = text.lines();
    let header: Vec<&str> = rows.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let (qw, status, rms_nt) = (col("qw"), col("status"), col("rms_nT"));
    rows.zip(&truths)
        .filter_map(|(row, truth)| {
            let v: Vec<&str> = row.split(',').collect();
            if v[status] != "0" {
                return None;
            }
            let q = [0, 1, 2, 3].map(|i| v[qw + i].parse::<f64>().unwrap());
            let error = log_so3(&(rotation(q) * truth.inverse()));
            let gaze = truth * reference.inverse() * Vec3::new(0.0, 0.0, -1.0);
            let rms_nt = v[rms_nt].parse::<f64>().unwrap();
            Some((error.norm().to_degrees(), error.dot(&gaze).to_degrees(), rms_nt))
        })
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn rms(v: &[f64]) -> f64 {
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Tracks `input` (with `correction` if given): (median orientation error °, torsion rms °,
/// RMS residual in units of the noise σ).
fn tracked(dir: &Path, input: &Path, truth: &Path, correction: Option<&Path>) -> (f64, f64, f64) {
    let out = dir.join("poses.csv");
    let mut args: Vec<String> =
        ["track", "--input", input.to_str().unwrap(), "--output", out.to_str().unwrap()].map(String::from).into();
    if let Some(c) = correction {
        args.extend(["--correction".into(), c.display().to_string()]);
    }
    args.extend(geometry_args(dir));
    let run = Command::new(env!("CARGO_BIN_EXE_magtrack")).args(&args).output().unwrap();
    assert!(run.status.success(), "{}", String::from_utf8_lossy(&run.stderr));
    let e = errors(&out, truth);
    let torsion: Vec<f64> = e.iter().map(|x| x.1).collect();
    let residual: Vec<f64> = e.iter().map(|x| x.2 / 25.0).collect();
    (median(e.iter().map(|x| x.0).collect()), rms(&torsion), rms(&residual))
}

#[test]
fn a_refinement_fixes_a_second_session_of_the_same_board_finite_magnets() {
    second_session_fixed(false);
}

#[test]
fn a_refinement_fixes_a_second_session_of_the_same_board_point_dipoles() {
    second_session_fixed(true);
}

fn second_session_fixed(dipoles: bool) {
    let dir = tempfile::tempdir().unwrap();
    if dipoles {
        let text = magtrack_physics::config::DEFAULTS_TOML.replace("model = \"finite\"", "model = \"dipole\"");
        std::fs::write(dir.path().join(DIPOLE_GEOMETRY), text).unwrap();
    }
    let model = if dipoles { "point dipoles" } else { "finite magnets" };
    let (helical, _) = session(dir.path(), "refine", 1, 6000);
    let (eye, _) = session(dir.path(), "refine-eye", 2, 6000);
    let doc = dir.path().join("refinement.json");
    let mut args: Vec<String> =
        ["calibrate", "--refine", helical.to_str().unwrap(), eye.to_str().unwrap()].map(String::from).into();
    args.extend(["--out".into(), doc.display().to_string()]);
    args.extend(geometry_args(dir.path()));
    let run = Command::new(env!("CARGO_BIN_EXE_magtrack")).args(&args).output().unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    eprintln!("{stderr}");
    assert!(stderr.contains("RMS residual"), "{stderr}");
    let written: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&doc).unwrap()).unwrap();
    assert_eq!(written["format"], "magtrack-calibration-refinement");

    // The truth of the board, for the recovered offsets (after the gauge: less their mean).
    let (header, _) = read_truth(&dir.path().join("refine-1-board.jsonl")).unwrap();
    let truth_offsets: Vec<Vec3> = header.sensors.iter().map(|s| Vec3::from(s.residual_offset_ut)).collect();
    let mean = truth_offsets.iter().sum::<Vec3>() / truth_offsets.len() as f64;
    let mut within = 0;
    for (k, s) in written["sensors"].as_array().unwrap().iter().enumerate() {
        for a in 0..3 {
            let got = s["offset_ut"][a].as_f64().unwrap();
            let sd = s["offset_sd_ut"][a].as_f64().unwrap();
            within += usize::from((got - (truth_offsets[k][a] - mean[a])).abs() <= 3.0 * sd);
        }
    }
    eprintln!("{model}: offsets within 3 sd of the truth: {within} of 24");
    assert!(within >= 22, "{within} of 24 offsets within 3 sd");

    for (preset, seed) in [("refine", 3), ("refine-eye", 4)] {
        let (input, truth) = session(dir.path(), preset, seed, 2000);
        let (before_deg, before_torsion, before_rms) = tracked(dir.path(), &input, &truth, None);
        let (after_deg, after_torsion, after_rms) = tracked(dir.path(), &input, &truth, Some(&doc));
        let (input, truth) = session_of(dir.path(), preset, seed, 2000, true);
        let (floor_deg, floor_torsion, floor_rms) = tracked(dir.path(), &input, &truth, None);
        eprintln!(
            "{model}, {preset}: median orientation error {before_deg:.4}° → {after_deg:.4}° (perfect board {floor_deg:.4}°), \
             torsion rms {before_torsion:.4}° → {after_torsion:.4}° (perfect board {floor_torsion:.4}°), \
             RMS residual {before_rms:.2} σ → {after_rms:.2} σ (perfect board {floor_rms:.2} σ)"
        );
        assert!(before_rms > 3.0 && after_rms < 1.2, "{preset}: residual {before_rms} σ → {after_rms} σ");
        assert!(after_deg < 0.6 * before_deg, "{preset}: {before_deg} → {after_deg}");
        // Corrected, the board is within a quarter of a perfect one (the precision's floor).
        assert!(after_deg < 1.25 * floor_deg, "{preset}: {after_deg} vs perfect {floor_deg}");
        assert!(after_torsion < 1.25 * floor_torsion, "{preset}: torsion {after_torsion} vs perfect {floor_torsion}");
    }
}

#[test]
fn bad_inputs_are_refused_and_nothing_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let (csv, _) = session(dir.path(), "refine", 1, 400);
    let doc = dir.path().join("out.json");
    let refine = |inputs: &[&Path]| {
        let mut args = vec!["calibrate".to_owned(), "--refine".to_owned()];
        args.extend(inputs.iter().map(|p| p.display().to_string()));
        args.extend(["--out".to_owned(), doc.display().to_string()]);
        let out = Command::new(env!("CARGO_BIN_EXE_magtrack")).args(&args).output().unwrap();
        (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    // Too few samples.
    let (ok, err) = refine(&[&csv]);
    assert!(!ok && err.contains("at least 1000"), "{err}");
    // A NaN.
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_owned).collect();
    lines[5] = lines[5].replacen(",", ",NaN,", 2).replacen(",NaN,", ",", 1);
    let nan = dir.path().join("nan.csv");
    std::fs::write(&nan, lines.join("\n")).unwrap();
    let (ok, err) = refine(&[&nan]);
    assert!(!ok && (err.contains("line 6") || err.contains("NaN") || err.contains("finite")), "{err}");
    // Too few sensors (another array).
    let short: Vec<String> = text.lines().map(|l| l.split(',').take(2 + 3 * 7).collect::<Vec<_>>().join(",")).collect();
    let seven = dir.path().join("seven.csv");
    std::fs::write(&seven, short.join("\n")).unwrap();
    let (ok, err) = refine(&[&seven]);
    assert!(!ok && err.contains("7 sensors"), "{err}");
    // A static session.
    let mut scenario = Scenario::preset("static").unwrap();
    scenario.sensors.residual_gain_sd = 0.002;
    let still = dir.path().join("still.csv");
    run_offline(&SimConfig { seed: 1, ..SimConfig::new(scenario) }, 200, 2000, &still).unwrap();
    let (ok, err) = refine(&[&still]);
    assert!(!ok && err.contains("did not excite"), "{err}");
    assert!(!doc.exists(), "a refused refinement wrote {}", doc.display());
    // --refine without --out.
    let out = magtrack(&["calibrate", "--refine", csv.to_str().unwrap()]);
    assert!(!out.status.success());
}

/// A refinement on a session the uniform model cannot explain — the `refine` motion through the
/// `eye-room` preset's room (a 2 µT/m gradient, head turns and sway, a steel chair rolled to
/// 0.35 m at 20 s) — is refused, naming the residual, and writes nothing; `--force` writes it.
#[test]
fn a_refinement_the_room_leaves_unexplained_is_refused_unless_forced() {
    let dir = tempfile::tempdir().unwrap();
    let mut scenario = Scenario::preset("refine").unwrap();
    scenario.room = Scenario::preset("eye-room").unwrap().room;
    scenario.sensors.board_seed = Some(BOARD_SEED);
    let csv = dir.path().join("room.csv");
    run_offline(&SimConfig { seed: 5, ..SimConfig::new(scenario) }, 200, 8000, &csv).unwrap();
    let doc = dir.path().join("refinement.json");
    let refine = |force: bool| {
        let mut args = vec!["calibrate", "--refine", csv.to_str().unwrap(), "--out", doc.to_str().unwrap()];
        if force {
            args.push("--force");
        }
        let out = magtrack(&args);
        (out.status.success(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let (ok, stderr) = refine(false);
    eprintln!("{stderr}");
    assert!(!ok, "{stderr}");
    assert!(stderr.contains("does not explain the data") && stderr.contains("σ of residual is left"), "{stderr}");
    assert!(stderr.contains("iron") && stderr.contains("--force writes it anyway"), "{stderr}");
    assert!(!doc.exists(), "nothing written without --force");
    let (ok, stderr) = refine(true);
    assert!(ok, "{stderr}");
    assert!(stderr.contains("warning: the refinement does not explain the data"), "{stderr}");
    let written: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&doc).unwrap()).unwrap();
    let q = &written["quality"];
    let sigma = q["fitted_noise_ut"].as_f64().unwrap() / q["noise_ut"].as_f64().unwrap();
    eprintln!("the room's session: {sigma:.2} σ left after the refinement");
    assert!(sigma > magtrack_physics::EXPLAINED_RESIDUAL_SIGMA, "{q}");
}

/// The refinement refines the magnets' axes with the sensors and ⟨R⟩ and puts them in its
/// document: the `refine` board (residues its factory calibration does not know) with both disks
/// 3° off axis, on the half-size array; the installed structure (`refined_structure`) holds them.
#[test]
fn the_magnets_axes_are_refined_and_written() {
    let dir = tempfile::tempdir().unwrap();
    let (geometry, physics) = crate::half_array(dir.path());
    let mut scenario = Scenario::preset("refine").unwrap();
    [scenario.magnets.m1, scenario.magnets.m2] = crate::TILTED;
    scenario.sensors.board_seed = Some(BOARD_SEED);
    let csv = dir.path().join("tilted.csv");
    run_offline(&SimConfig { seed: 6, physics, ..SimConfig::new(scenario) }, 200, 6000, &csv).unwrap();
    let doc = dir.path().join("refinement.json");
    let (c, d, g) = (csv.to_str().unwrap(), doc.to_str().unwrap(), geometry.to_str().unwrap());
    let out = magtrack(&["calibrate", "--refine", c, "--out", d, "--geometry", g]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stderr}");
    assert!(out.status.success(), "{stderr}");
    assert!(stderr.contains("m1's cylinder axis: ") && stderr.contains("(refined, in the structure)"), "{stderr}");
    let written = magtrack_acquisition::refinement::RefinementDoc::load(&doc).unwrap();
    assert_eq!(written.axes.len(), 2);
    for a in &written.axes {
        assert!(a.determined && a.used && (a.tilt_deg - 3.0).abs() < 0.3, "{a:?}");
    }
    let structure = written.refined_structure();
    let tilts = structure.axis_tilts_deg();
    assert!(structure.axes_xi.is_some() && tilts.iter().all(|t| (t - 3.0).abs() < 0.3), "{tilts:?}");
}
