//! `magtrack track` end to end through the real binary: modes 15, 9 and auto on a simulated
//! rotation, the output contract, gaze/torsion, and every bad-input case.

use std::path::{Path, PathBuf};
use std::process::Command;

use magtrack_physics::rotation::exp_so3;
use magtrack_physics::{Config, DualDipole, Vec3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

const FIXED: &str = "seq,t_s,rx_mm,ry_mm,rz_mm,bx_uT,by_uT,bz_uT,m1x_mAm2,m1y_mAm2,m1z_mAm2,dx_mm,dy_mm,dz_mm,m2x_mAm2,m2y_mAm2,m2z_mAm2,qw,qx,qy,qz,rms_nT,status";

fn header(k: usize) -> String {
    let mut h = String::from("seq,t_s");
    for s in 0..k {
        for a in ["x", "y", "z"] {
            h.push_str(&format!(",s{s}_{a}_uT"));
        }
    }
    h
}

/// A rotation about the (tilted) z axis at 1° a sample, plus a 2° torsional wobble about the
/// gaze axis −z after sample 100; σ = 25 nT noise.
fn simulate(n: usize) -> (String, Vec<DualDipole>, Vec<f64>) {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let r = config.assembly.structure().unwrap();
    let reference = config.reference_rigid_pose();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut text = header(8) + "\n";
    let mut truths = Vec::new();
    let mut torsions = Vec::new();
    for i in 0..n {
        let t = i as f64;
        let torsion_deg = if i < 100 { 0.0 } else { 2.0 * (t * 0.1).sin() };
        let mut pose = reference;
        // Torsion about the gaze axis: applied in the array frame about the rotated gaze.
        pose.rotation = exp_so3(&(Vec3::new(0.0, 0.0, -1.0) * torsion_deg.to_radians())) * reference.rotation;
        let truth = pose.to_dual(&r);
        text.push_str(&format!("{i},{:.3}", t * 0.005));
        for b in geometry.predict(&truth) {
            for v in b.iter() {
                let noise: f64 = StandardNormal.sample(&mut rng);
                text.push_str(&format!(",{:.5}", v + noise * 0.025));
            }
        }
        text.push('\n');
        truths.push(truth);
        torsions.push(torsion_deg);
    }
    (text, truths, torsions)
}

fn magtrack(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_magtrack")).args(args).output().unwrap()
}

fn read_poses(path: &Path) -> (Vec<String>, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(str::to_owned).collect();
    (header, lines.map(|l| l.split(',').map(str::to_owned).collect()).collect())
}

fn column(header: &[String], name: &str) -> usize {
    header.iter().position(|h| h == name).unwrap_or_else(|| panic!("no column {name}"))
}

fn setup(n: usize) -> (tempfile::TempDir, PathBuf, Vec<DualDipole>, Vec<f64>) {
    let dir = tempfile::tempdir().unwrap();
    let (text, truths, torsions) = simulate(n);
    let input = dir.path().join("samples.csv");
    std::fs::write(&input, text).unwrap();
    (dir, input, truths, torsions)
}

#[test]
fn every_mode_tracks_the_simulated_motion() {
    let (dir, input, truths, torsions) = setup(400);
    for mode in ["15", "9", "auto"] {
        let output = dir.path().join(format!("poses-{mode}.csv"));
        let out = magtrack(&[
            "track",
            "--input",
            input.to_str().unwrap(),
            "--output",
            output.to_str().unwrap(),
            "--mode",
            mode,
            "--gaze-direction",
            "0,0,-1",
            "--gaze-samples",
            "50",
        ]);
        assert!(out.status.success(), "mode {mode}: {}", String::from_utf8_lossy(&out.stderr));
        let (header, rows) = read_poses(&output);
        assert_eq!(header[..23].join(","), FIXED, "the fixed columns come first, exactly so named");
        assert_eq!(rows.len(), 400);
        let c = |n| column(&header, n);
        let (rx, status, mode_col, torsion) = (c("rx_mm"), c("status"), c("mode"), c("torsion_deg"));
        let mut torsion_sq = 0.0;
        for (i, row) in rows.iter().enumerate() {
            assert_eq!(row[status], "0", "mode {mode}, row {i}: locked");
            let r: Vec<f64> = (rx..rx + 3).map(|j| row[j].parse().unwrap()).collect();
            let err = (Vec3::new(r[0], r[1], r[2]) - truths[i].r_mm).norm();
            assert!(err < 0.2, "mode {mode}, row {i}: position error {err} mm");
            let tau: f64 = row[torsion].parse().unwrap();
            torsion_sq += (tau - torsions[i]).powi(2);
        }
        let torsion_rms = (torsion_sq / rows.len() as f64).sqrt();
        eprintln!("mode {mode}: torsion error {torsion_rms:.4}° rms");
        assert!(torsion_rms < 0.2, "mode {mode}: torsion error {torsion_rms}° rms");
        let expected_mode = if mode == "15" { "15" } else { "9" };
        assert!(rows.iter().all(|r| r[mode_col] == expected_mode), "mode {mode}");
    }
}

#[test]
fn the_structure_saved_by_one_run_drives_the_next() {
    let (dir, input, _, _) = setup(300);
    let structure = dir.path().join("structure.json");
    let output = dir.path().join("poses.csv");
    let (i, o, s) = (input.to_str().unwrap(), output.to_str().unwrap(), structure.to_str().unwrap());
    let out = magtrack(&["track", "--input", i, "--output", o, "--mode", "15", "--save-structure", s]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let saved = magtrack_physics::Structure::from_json(&std::fs::read_to_string(&structure).unwrap()).unwrap();
    let truth = Config::defaults().assembly.structure().unwrap();
    assert!((saved.r - truth).norm() < 0.01 * truth.norm(), "identified ⟨R⟩ within 1 %");
    let out = magtrack(&["track", "--input", i, "--output", o, "--mode", "9", "--structure", s]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
}

/// A bad input fails with a message that names `expect`, and leaves no output behind.
fn assert_rejected(input_text: &str, expect: &str) {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("bad.csv");
    std::fs::write(&input, input_text).unwrap();
    let output = dir.path().join("poses.csv");
    let out = magtrack(&["track", "--input", input.to_str().unwrap(), "--output", output.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted: {input_text:.80}");
    assert!(stderr.contains(expect), "{stderr:?} should mention {expect:?}");
    assert!(!output.exists(), "no output written");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "no temporary file left");
}

#[test]
fn bad_input_is_rejected_naming_line_and_column() {
    let (good, _, _) = simulate(3);
    let mut lines: Vec<String> = good.lines().map(str::to_owned).collect();
    let h = lines[0].clone();
    assert_rejected(
        &good.replacen("s3_y_uT", "s3_q_uT", 1),
        "line 1, column 13: header \"s3_q_uT\" where \"s3_y_uT\" is expected",
    );
    let missing: Vec<&str> = h.split(',').take(21).collect();
    assert_rejected(&format!("{}\n", missing.join(",")), "line 1: the header ends after 21 columns");
    assert_rejected(&format!("{}\n{}\n", header(6), "0,0"), "the header has 6 sensors");
    let mut fields: Vec<&str> = lines[2].split(',').collect();
    fields[2] = "NaN";
    lines[2] = fields.join(",");
    let nan = lines.join("\n");
    assert_rejected(&nan, "line 3, column 3 (s0_x_uT)");
    let (good, _, _) = simulate(3);
    let mut lines: Vec<String> = good.lines().map(str::to_owned).collect();
    lines[3] = lines[3].rsplit_once(',').unwrap().0.to_owned();
    assert_rejected(&lines.join("\n"), "line 4: 25 values where the header has 26 columns");
    assert_rejected("", "the file is empty");
    assert_rejected(&format!("{h}\n"), "no samples");
    let (good, _, _) = simulate(2);
    assert_rejected(&good.replacen("\n1,", "\nx1,", 1), "line 3, column 1 (seq)");
}

#[test]
fn a_missing_input_file_is_named() {
    let out = magtrack(&["track", "--input", "/nonexistent/samples.csv", "--output", "/tmp/never.csv"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot open /nonexistent/samples.csv"));
}

#[test]
fn an_output_in_a_missing_folder_is_refused_before_the_work() {
    let (dir, input, _, _) = setup(50);
    let output = dir.path().join("no-such-folder").join("poses.csv");
    let out = magtrack(&["track", "--input", input.to_str().unwrap(), "--output", output.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    let folder = dir.path().join("no-such-folder");
    let wanted = format!("cannot write {}: the folder {} does not exist", output.display(), folder.display());
    assert!(err.contains(&wanted), "{err}");
    assert!(!err.contains("tracked"), "refused before tracking: {err}");
}
