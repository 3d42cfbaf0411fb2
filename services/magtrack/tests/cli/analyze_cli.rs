//! `magtrack analyze` end to end through the real binary: the tables recover a simulated
//! assembly, a static recording gives Table IV-like precision, the report is well formed and
//! self-contained, bad input writes nothing, and chunked runs equal the single-chunk run.

use std::path::{Path, PathBuf};
use std::process::Command;

use magtrack_physics::rotation::EulerZxz;
use magtrack_physics::{Config, RigidPose, Vec3};
use nalgebra::{Rotation3, Unit};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde_json::Value;

const NOISE_UT: f64 = 0.025;

fn header(k: usize) -> String {
    let mut h = String::from("seq,t_s");
    for s in 0..k {
        for a in ["x", "y", "z"] {
            h.push_str(&format!(",s{s}_{a}_uT"));
        }
    }
    h
}

/// The paper's dynamic condition (Table III): the assembly turns about an axis near z, through
/// the midpoint of its magnets, at 60°/s, advancing 1 mm per turn along the axis; sampled at
/// `rate_hz` with σ = 25 nT per axis. `turning = false` holds the reference pose (static).
fn simulate(n: usize, rate_hz: f64, turning: bool, seed: u64) -> (String, Vec<RigidPose>) {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let reference = config.reference_rigid_pose();
    let axis = Unit::new_normalize(Vec3::new(0.05, 0.03, 1.0));
    let centre = reference.r_mm + reference.rotation * (structure.column(1) * 0.5);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut text = header(geometry.len()) + "\n";
    let mut truths = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 / rate_hz;
        let angle = if turning { 60f64.to_radians() * t } else { 0.0 };
        let turn = Rotation3::from_axis_angle(&axis, angle);
        let pose = RigidPose {
            r_mm: centre + turn * (reference.r_mm - centre) + axis.into_inner() * (angle / std::f64::consts::TAU),
            b_geo_ut: reference.b_geo_ut,
            rotation: turn * reference.rotation,
        };
        text.push_str(&format!("{i},{t:.4}"));
        for b in geometry.predict(&pose.to_dual(&structure)) {
            for v in b.iter() {
                let noise: f64 = StandardNormal.sample(&mut rng);
                text.push_str(&format!(",{:.5}", v + noise * NOISE_UT));
            }
        }
        text.push('\n');
        truths.push(pose);
    }
    (text, truths)
}

fn magtrack(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_magtrack")).args(args).output().unwrap()
}

/// Writes `text` as samples.csv in a new temporary directory and analyses it into `out`.
fn analyze(text: &str, extra: &[&str]) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("samples.csv");
    std::fs::write(&input, text).unwrap();
    let out = dir.path().join("out");
    let mut args = vec!["analyze", input.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend(extra);
    let result = magtrack(&args);
    assert!(result.status.success(), "{}", String::from_utf8_lossy(&result.stderr));
    (dir, out)
}

fn tables(out: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("tables.json")).unwrap()).unwrap()
}

fn row<'a>(table: &'a Value, name: &str) -> &'a Value {
    table.as_array().unwrap().iter().find(|r| r["name"] == name).unwrap_or_else(|| panic!("no row {name}"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("{v} is not a number"))
}

/// Mean and standard deviation.
fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
}

/// The truth's z-x-z Euler angles, mrad, φ and ψ unwrapped along the series.
fn euler_mrad(truths: &[RigidPose]) -> [Vec<f64>; 3] {
    let mut out: [Vec<f64>; 3] = Default::default();
    for p in truths {
        let e = EulerZxz::from_rotation(&p.rotation);
        for (k, mut v) in [e.theta_rad, e.phi_rad, e.psi_rad].into_iter().enumerate() {
            if let Some(prev) = out[k].last() {
                let tau = std::f64::consts::TAU;
                v += tau * ((prev * 1e-3 - v) / tau).round();
            }
            out[k].push(v * 1e3);
        }
    }
    out
}

/// Tables II/III on the helical motion (3600 samples = 6 turns at 100 Sa/s). Asserted: for each
/// of |m1|, |m2|, |D|, α, β, γ, R11…R33, |mean − truth| ≤ max(RSD·|mean|, 1e-6) (one standard
/// deviation of the per-sample values; the truth is `Config::defaults().assembly`); the median
/// ⟨R⟩ within 1 % (Frobenius). Table IV: every standard deviation finite, B_geo's below 0.05 µT
/// (the simulated field is constant), r's and the Euler angles' within 0.05 mm / 5 mrad (plus
/// 2 %) of the true motion's own spread. Every sample locked, one acquisition.
#[test]
fn the_tables_recover_the_simulated_assembly() {
    let (text, truths) = simulate(3600, 100.0, true, 1);
    let (_dir, out) = analyze(&text, &[]);
    let t = tables(&out);
    let assembly = Config::defaults().assembly;
    let r = assembly.structure().unwrap();
    let truth = [
        ("m1_mam2", assembly.m1_mam2),
        ("m2_mam2", assembly.m2_mam2),
        ("d_mm", assembly.d_mm),
        ("alpha_rad", assembly.alpha_deg.to_radians()),
        ("beta_rad", assembly.beta_deg.to_radians()),
        ("gamma_rad", assembly.gamma_deg.to_radians()),
        ("r11_mam2", r[(0, 0)]),
        ("r12_mm", r[(0, 1)]),
        ("r22_mm", r[(1, 1)]),
        ("r13_mam2", r[(0, 2)]),
        ("r23_mam2", r[(1, 2)]),
        ("r33_mam2", r[(2, 2)]),
    ];
    for (name, want) in truth {
        let q = row(&t["structure_15"], name);
        let (mean, rsd) = (f(&q["mean"]), f(&q["rsd"]));
        assert_eq!(q["count"], 3600, "{name}");
        let bound = (rsd * mean.abs()).max(1e-6);
        eprintln!(
            "{name}: mean {mean:.6} truth {want:.6} |Δ| {:.2e} ≤ σ {bound:.2e} (RSD {rsd:.2e})",
            (mean - want).abs()
        );
        assert!((mean - want).abs() <= bound, "{name}: mean {mean} vs truth {want}, σ = {bound}");
    }
    let median = &t["structure"]["median"];
    let got = nalgebra::Matrix3::new(
        f(&median["r11_mam2"]),
        f(&median["r12_mm"]),
        f(&median["r13_mam2"]),
        0.0,
        f(&median["r22_mm"]),
        f(&median["r23_mam2"]),
        0.0,
        0.0,
        f(&median["r33_mam2"]),
    );
    assert!((got - r).norm() < 0.01 * r.norm(), "median ⟨R⟩ {got} vs {r}");

    let pose = &t["pose_9"];
    let true_r: [Vec<f64>; 3] = std::array::from_fn(|k| truths.iter().map(|p| p.r_mm[k]).collect());
    let true_euler = euler_mrad(&truths);
    for (k, name) in ["rx_mm", "ry_mm", "rz_mm"].iter().enumerate() {
        let (want_mean, want_std) = mean_std(&true_r[k]);
        let (mean, std) = (f(&row(pose, name)["mean"]), f(&row(pose, name)["std_dev"]));
        eprintln!("{name}: mean {mean:.4} ({want_mean:.4}), std {std:.4} ({want_std:.4})");
        assert!(std.is_finite() && (std - want_std).abs() <= 0.05 + 0.02 * want_std, "{name}: std {std} vs {want_std}");
        assert!((mean - want_mean).abs() <= 0.05, "{name}: mean {mean} vs {want_mean}");
    }
    for name in ["bx_uT", "by_uT", "bz_uT"] {
        let std = f(&row(pose, name)["std_dev"]);
        assert!(std.is_finite() && std < 0.05, "{name}: std {std} µT");
    }
    for (k, name) in ["theta_mrad", "phi_mrad", "psi_mrad"].iter().enumerate() {
        let (_, want_std) = mean_std(&true_euler[k]);
        let std = f(&row(pose, name)["std_dev"]);
        eprintln!("{name}: std {std:.3} ({want_std:.3})");
        assert!(std.is_finite() && (std - want_std).abs() <= 5.0 + 0.02 * want_std, "{name}: std {std} vs {want_std}");
    }
    for pass in t["tracking"].as_array().unwrap() {
        assert_eq!(pass["locked"], 3600, "{pass}");
        assert_eq!(pass["acquisitions"], 1, "{pass}");
        assert_eq!(pass["lock_losses"], 0, "{pass}");
        let median_nt = f(&pass["residual_median_nt"]);
        assert!((10.0..30.0).contains(&median_nt), "residual median {median_nt} nT for σ = 25 nT");
    }
    let e = f(&t["precision"]["e"]["median"]);
    assert!(e > 0.0 && e < 0.05, "median e {e}");
    assert!(out.join("figures/euler.svg").exists(), "without a gaze reference the Euler angles are plotted");
}

/// Table IV on a static recording (the paper's condition): small standard deviations, and
/// means within three of them of the reference pose. With a gaze reference, torsion is plotted.
#[test]
fn a_static_recording_gives_table_iv_precision() {
    let (text, _) = simulate(1000, 100.0, false, 2);
    let (_dir, out) = analyze(&text, &["--gaze-direction", "0,0,-1", "--gaze-samples", "50"]);
    let t = tables(&out);
    let config = Config::defaults();
    let p = &config.reference_pose;
    let truth = [
        ("rx_mm", p.r_mm[0], 0.1),
        ("ry_mm", p.r_mm[1], 0.1),
        ("rz_mm", p.r_mm[2], 0.1),
        ("bx_uT", p.b_geo_ut[0], 0.1),
        ("by_uT", p.b_geo_ut[1], 0.1),
        ("bz_uT", p.b_geo_ut[2], 0.1),
        ("theta_mrad", p.euler_mrad[0], 20.0),
        ("phi_mrad", p.euler_mrad[1], 20.0),
        ("psi_mrad", p.euler_mrad[2], 20.0),
    ];
    for (name, want, small) in truth {
        let q = row(&t["pose_9"], name);
        let (mean, std) = (f(&q["mean"]), f(&q["std_dev"]));
        eprintln!("{name}: mean {mean:.4} ({want}), std {std:.4}");
        assert!(std > 0.0 && std < small, "{name}: std {std}");
        assert!((mean - want).abs() <= 3.0 * std, "{name}: mean {mean} vs {want} (std {std})");
    }
    assert!(out.join("figures/torsion.svg").exists());
    let poses = std::fs::read_to_string(out.join("poses_9.csv")).unwrap();
    let mut lines = poses.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let torsion = head.iter().position(|h| *h == "torsion_deg").unwrap();
    for line in lines {
        let tau: f64 = line.split(',').nth(torsion).unwrap().parse().unwrap();
        assert!(tau.abs() < 1.0, "static torsion {tau}°");
    }
}

/// Every SVG parses as XML; index.html links only files that exist; no external resources.
#[test]
fn the_report_is_well_formed_and_self_contained() {
    let (text, _) = simulate(1500, 100.0, true, 3);
    let (_dir, out) = analyze(&text, &["--gaze-direction", "0,0,-1"]);
    let figures: Vec<PathBuf> = std::fs::read_dir(out.join("figures")).unwrap().map(|e| e.unwrap().path()).collect();
    assert!(figures.len() >= 8, "{figures:?}");
    for svg in &figures {
        assert_eq!(svg.extension().unwrap(), "svg");
        let text = std::fs::read_to_string(svg).unwrap();
        let mut reader = quick_xml::Reader::from_str(&text);
        let mut elements = 0;
        loop {
            match reader.read_event() {
                Ok(quick_xml::events::Event::Eof) => break,
                Ok(quick_xml::events::Event::Start(_) | quick_xml::events::Event::Empty(_)) => elements += 1,
                Ok(_) => {}
                Err(e) => panic!("{}: not well-formed at {}: {e}", svg.display(), reader.buffer_position()),
            }
        }
        assert!(elements > 50 && text.contains("<text"), "{}: {elements} elements", svg.display());
    }
    let html = std::fs::read_to_string(out.join("index.html")).unwrap();
    assert!(!html.contains("http:") && !html.contains("https:") && !html.contains("//"), "no external resource");
    let mut linked = 0;
    for attr in ["src=\"", "href=\""] {
        for piece in html.split(attr).skip(1) {
            let target = &piece[..piece.find('"').unwrap()];
            if target.starts_with('#') {
                continue;
            }
            assert!(out.join(target).is_file(), "index.html links {target}, which is not in {}", out.display());
            linked += 1;
        }
    }
    for f in &figures {
        let name = format!("figures/{}", f.file_name().unwrap().to_str().unwrap());
        assert!(html.contains(&format!("src=\"{name}\"")), "{name} is not on the page");
    }
    assert!(linked >= figures.len() + 8, "{linked} links");
    for file in ["tables.md", "tables.json", "structure_15.csv", "pose_9.csv", "poses_15.csv", "poses_9.csv"] {
        assert!(out.join(file).is_file(), "{file}");
    }
}

/// What a failed run leaves: `dir` holds exactly `expected` entries.
fn assert_rejected(input_text: &str, expect: &str) {
    let dir = tempfile::tempdir().unwrap();
    let input = dir.path().join("bad.csv");
    std::fs::write(&input, input_text).unwrap();
    let out = dir.path().join("out");
    let result = magtrack(&["analyze", input.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(!result.status.success(), "accepted: {input_text:.80}");
    assert!(stderr.contains(expect), "{stderr:?} should mention {expect:?}");
    assert!(!out.exists(), "no output directory");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "nothing else left behind");
}

#[test]
fn bad_input_is_rejected_and_nothing_is_written() {
    let (good, _) = simulate(3, 100.0, false, 4);
    assert_rejected(&good.replacen("s3_y_uT", "s3_q_uT", 1), "line 1, column 13: header \"s3_q_uT\"");
    let mut lines: Vec<String> = good.lines().map(str::to_owned).collect();
    let mut fields: Vec<&str> = lines[2].split(',').collect();
    fields[2] = "NaN";
    lines[2] = fields.join(",");
    assert_rejected(&lines.join("\n"), "line 3, column 3 (s0_x_uT)");
    let mut lines: Vec<String> = good.lines().map(str::to_owned).collect();
    lines[3] = lines[3].rsplit_once(',').unwrap().0.to_owned();
    assert_rejected(&lines.join("\n"), "line 4: 25 values where the header has 26 columns");
    assert_rejected("", "the file is empty");
    assert_rejected(&format!("{}\n", header(8)), "no samples after the header");
    // Samples that no array could have measured: nothing locks, so there is no ⟨R⟩.
    let junk: String = (0..5)
        .map(|i| {
            let values: String =
                (0..24).map(|j| format!(",{}", ((i * 7 + j * 13) % 17) as f64 * 100.0 - 800.0)).collect();
            format!("{i},{i}{values}\n")
        })
        .collect();
    assert_rejected(&format!("{}\n{junk}", header(8)), "cannot be identified");

    // An existing output directory is refused without --force, and left as it was either way.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    std::fs::write(out.join("keep.txt"), "mine").unwrap();
    let input = dir.path().join("bad.csv");
    std::fs::write(&input, "seq,t_s\n").unwrap();
    let (i, o) = (input.to_str().unwrap(), out.to_str().unwrap());
    let refused = magtrack(&["analyze", i, "--out", o]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("pass --force"));
    let failed = magtrack(&["analyze", i, "--out", o, "--force"]);
    assert!(!failed.status.success());
    assert_eq!(std::fs::read_to_string(out.join("keep.txt")).unwrap(), "mine");
    assert_eq!(std::fs::read_dir(&out).unwrap().count(), 1);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 2, "no staging left beside it");
}

/// The pose columns (r, B_geo, m1, D, m2) of each row of a poses CSV, and its status.
fn poses(path: &Path) -> Vec<(String, Vec<f64>)> {
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .skip(1)
        .map(|l| {
            let cells: Vec<&str> = l.split(',').collect();
            (cells[22].to_owned(), cells[2..17].iter().map(|c| c.parse().unwrap_or(f64::NAN)).collect())
        })
        .collect()
}

/// 1 chunk vs 5 chunks (seams at 600, 1200, 1800, 2400). Each chunk warms up over the 64
/// samples before it, so its first samples are not special: at the seams the states agree to
/// rounding (~1e-14). What differs: that rounding, carried along every later chunk (and into the
/// median ⟨R⟩, so the whole 9-parameter pass), and a few isolated samples (here 3 of 3000 with
/// 15 parameters, 19 with 9, anywhere in a chunk) where the rounding tips the LM's stopping test
/// (relative reduction 1e-8) by one iteration: up to ~1e-8 there, 1e-6 of the statistical σ of
/// r (≈ 0.02 mm). Asserted: the same status everywhere; every pose value (mm, µT, mA·m²) within
/// 1e-7; the median sample within 1e-12; ≤ 2 % of the samples beyond 1e-9; the first sample of
/// every 15-parameter chunk within 1e-9; and for a given chunking, the output does not depend
/// on the thread count at all (byte-identical files).
#[test]
fn chunked_runs_equal_the_single_chunk_run() {
    let (text, _) = simulate(3000, 100.0, true, 5);
    let (_d1, single) = analyze(&text, &["--chunks", "1", "--threads", "1"]);
    let (_d2, chunked) = analyze(&text, &["--chunks", "5", "--threads", "2"]);
    let (_d3, serial) = analyze(&text, &["--chunks", "5", "--threads", "1"]);
    for file in ["poses_15.csv", "poses_9.csv"] {
        let (a, b) = (poses(&single.join(file)), poses(&chunked.join(file)));
        assert_eq!((a.len(), b.len()), (3000, 3000));
        let diffs: Vec<f64> = a
            .iter()
            .zip(&b)
            .enumerate()
            .map(|(i, (x, y))| {
                assert_eq!(x.0, y.0, "{file} row {i}: status");
                x.1.iter().zip(&y.1).map(|(p, q)| (p - q).abs()).fold(0.0, f64::max)
            })
            .collect();
        let worst = diffs.iter().copied().fold(0.0, f64::max);
        let above: Vec<usize> = (0..diffs.len()).filter(|&i| diffs[i] > 1e-9).collect();
        eprintln!("{file}: largest difference {worst:.2e}; samples above 1e-9: {above:?}");
        assert!(worst <= 1e-7, "{file}: a sample differs by {worst}");
        assert!(above.len() <= diffs.len() / 50, "{file}: {} samples differ by more than 1e-9", above.len());
        let mut sorted = diffs.clone();
        sorted.sort_by(f64::total_cmp);
        assert!(sorted[sorted.len() / 2] <= 1e-12, "{file}: median difference {}", sorted[sorted.len() / 2]);
        if file == "poses_15.csv" {
            for seam in [0, 600, 1200, 1800, 2400] {
                assert!(diffs[seam] <= 1e-9, "the first sample of the chunk at {seam} differs by {}", diffs[seam]);
            }
        }
        let (c, s) = (std::fs::read(chunked.join(file)).unwrap(), std::fs::read(serial.join(file)).unwrap());
        assert!(c == s, "{file}: the thread count changed the output");
    }
    let t = tables(&chunked);
    assert_eq!(t["tracking"][0]["seams"], 4);
    assert_eq!(t["tracking"][0]["acquisitions"], 1, "the chunks' own locks are warm-up, not acquisitions");
}

/// `analyze` identifies each magnet's cylinder axis with ⟨R⟩ and uses it: both disks 3° off
/// axis, on the shipped array shrunk by half about its centroid (there a 3° tilt changes the
/// field by more than the noise; on the shipped array it does not), helical motion, exact field.
#[test]
fn the_magnets_axes_are_identified_and_used() {
    use magtrack_simulator::{Scenario, SimConfig, run_offline};
    let dir = tempfile::tempdir().unwrap();
    let (geometry, physics) = crate::half_array(dir.path());
    let mut scenario = Scenario::preset("helical").unwrap();
    [scenario.magnets.m1, scenario.magnets.m2] = crate::TILTED;
    let csv = dir.path().join("samples.csv");
    run_offline(&SimConfig { seed: 4, physics, ..SimConfig::new(scenario) }, 200, 3000, &csv).unwrap();
    let out = dir.path().join("out");
    let result = magtrack(&[
        "analyze",
        csv.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--geometry",
        geometry.to_str().unwrap(),
    ]);
    let stderr = String::from_utf8_lossy(&result.stderr);
    assert!(result.status.success(), "{stderr}");
    let axes = tables(&out)["structure"]["axes"].clone();
    println!("analyze: axes {axes}");
    assert_eq!(axes.as_array().map(Vec::len), Some(2), "{axes}");
    for axis in axes.as_array().unwrap() {
        assert!(axis["determined"] == true && axis["used"] == true, "{axis}");
        assert!((f(&axis["tilt_deg"]) - 3.0).abs() < 0.5, "{axis}");
    }
    assert!(stderr.contains("m1's cylinder axis is"), "{stderr}");
    let structure: Value = serde_json::from_str(&std::fs::read_to_string(out.join("structure.json")).unwrap()).unwrap();
    assert_eq!(structure["version"], 2, "structure.json holds the axes: {structure}");
    assert!(std::fs::read_to_string(out.join("tables.md")).unwrap().contains("cylinder axes"));
}
