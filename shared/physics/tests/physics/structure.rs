//! Structure (QR conventions, α β γ, ⟨R⟩), precision (e, f), twins and the tracking state machine.

use crate::common;

use common::*;
use magtrack_physics::structure::{Precision, StructureEstimator, qr, triplet_angles};
use magtrack_physics::{DualDipole, FitMode, Mat3, Status, Structure, Tracker, TrackerOptions, Vec3};

fn check_qr(m: &Mat3) {
    let d = qr(m).unwrap();
    let r = d.r;
    assert!((d.q.matrix() * r - m).norm() < 1e-12 * m.norm(), "QR = M");
    assert!((d.q.matrix().determinant() - 1.0).abs() < 1e-12, "det Q = +1");
    assert!(r[(1, 0)] == 0.0 && r[(2, 0)] == 0.0 && r[(2, 1)] == 0.0, "upper triangular");
    assert!(r[(0, 0)] > 0.0 && r[(1, 1)] > 0.0, "R11, R22 > 0");
    assert_eq!(r[(2, 2)] > 0.0, m.determinant() > 0.0, "R33 carries the handedness");
}

#[test]
fn qr_conventions_on_right_and_left_handed_triplets() {
    let (config, _) = defaults();
    let mut rng = rng(3);
    let mut seen = [false, false];
    for _ in 0..200 {
        let m = random_dual(&mut rng, &config).moment_matrix();
        check_qr(&m);
        // The mirror image has the other handedness.
        let mirrored = Mat3::from_diagonal(&Vec3::new(1.0, 1.0, -1.0)) * m;
        check_qr(&mirrored);
        seen[(m.determinant() > 0.0) as usize] = true;
        seen[(mirrored.determinant() > 0.0) as usize] = true;
    }
    assert_eq!(seen, [true, true]);
    // The left-handed case of the Appendix: Q C and C R with C = diag(1, 1, −1).
    let left = Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0);
    let d = qr(&left).unwrap();
    assert_eq!(d.r, left);
    assert!((d.q.matrix() - Mat3::identity()).norm() < 1e-15);
    assert!(qr(&Mat3::from_columns(&[Vec3::x(), Vec3::y(), Vec3::x() + Vec3::y()])).is_none(), "coplanar");
}

#[test]
fn structure_of_a_rotated_assembly_is_its_own_and_angles_match_the_configuration() {
    let (config, _) = defaults();
    let r = config.assembly.structure().unwrap();
    let mut rng = rng(4);
    for _ in 0..50 {
        let rigid = random_rigid_pose(&mut rng, &config);
        let d = qr(&rigid.to_dual(&r).moment_matrix()).unwrap();
        assert!((d.r - r).norm() < 1e-12 * r.norm());
        assert!((d.q.matrix() - rigid.rotation.matrix()).norm() < 1e-12);
    }
    let a = triplet_angles(&r);
    assert!((a.alpha_rad.to_degrees() - config.assembly.alpha_deg).abs() < 1e-12);
    assert!((a.beta_rad.to_degrees() - config.assembly.beta_deg).abs() < 1e-12);
    assert!((a.gamma_rad.to_degrees() - config.assembly.gamma_deg).abs() < 1e-12);
}

#[test]
fn e_and_f_vanish_for_exact_rotations_and_measure_distortion() {
    let (config, _) = defaults();
    let structure = Structure::new(config.assembly.structure().unwrap());
    let mut rng = rng(5);
    for _ in 0..100 {
        let rigid = random_rigid_pose(&mut rng, &config);
        let p = structure.precision(&rigid.to_dual(&structure.r).moment_matrix()).unwrap();
        assert!(p.e.abs() < 1e-12 && p.f.abs() < 1e-12, "{p:?}");
    }
    // A uniform 2 % scale: e = 0, f = 0.02. A 1 % stretch of one axis: e = 0.01.
    let p = Precision::of(&(Mat3::identity() * 1.02)).unwrap();
    assert!(p.e.abs() < 1e-12 && (p.f - 0.02).abs() < 1e-12);
    let p = Precision::of(&Mat3::from_diagonal(&Vec3::new(1.01, 1.0, 1.0))).unwrap();
    assert!((p.e - 0.01).abs() < 1e-12);
}

#[test]
fn mean_and_median_structure() {
    let a = Mat3::new(2.0, 1.0, 0.5, 0.0, 18.0, 0.2, 0.0, 0.0, 1.0);
    let rs = [a, a * 1.1, a * 0.9, a * 5.0];
    assert!((Structure::mean(&rs).unwrap().r - a * 2.0).norm() < 1e-12);
    assert!((Structure::median(&rs).unwrap().r - a * 1.05).norm() < 1e-12);
    let mut est = StructureEstimator::new(10, 1e-3);
    for _ in 0..19 {
        est.push(a);
    }
    assert!(est.stable().is_none(), "needs two full windows");
    est.push(a);
    assert_eq!(est.stable().unwrap().r, a);
}

#[test]
fn twins_give_the_same_field_and_are_relabelled() {
    let config = dipole_config();
    let geometry = config.geometry().unwrap();
    let pose = config.reference_dual().unwrap();
    let twin = pose.twin();
    let (a, b) = (geometry.predict(&pose), geometry.predict(&twin));
    assert!(a.iter().zip(&b).all(|(x, y)| (x - y).norm() < 1e-12));
    // Finite magnets of different shapes tell the twins apart (the lock refits a swapped twin).
    let finite = defaults().1;
    assert!(finite.field_model().labels_matter());
    let (a, b) = (finite.predict(&pose), finite.predict(&twin));
    let worst = a.iter().zip(&b).map(|(x, y)| (x - y).norm()).fold(0.0, f64::max);
    assert!(worst > 0.01, "finite twins differ by {worst} µT at most");
    let same = |(p, swapped): (DualDipole, bool), want: bool| max_relative_error(&p, &pose) < 1e-14 && swapped == want;
    assert!(same(twin.labelled_by_strength(), true));
    assert!(same(pose.labelled_by_strength(), false));
    assert!(same(twin.labelled_by_continuity(&pose.d_mm), true));
    assert!(same(pose.labelled_by_continuity(&pose.d_mm), false));
}

/// A slow rotation (≈1° and ≈0.1 mm a sample) with noise and a fixed calibration error that
/// lifts the residual floor to several times the noise.
fn trajectory(n: usize, floor_ut: f64) -> (Vec<DualDipole>, Vec<Vec<Vec3>>) {
    let (config, geometry) = defaults();
    let r = config.assembly.structure().unwrap();
    let reference = config.reference_rigid_pose();
    let mut rng = rng(6);
    let bias: Vec<Vec3> = (0..geometry.len()).map(|_| gaussian_vec(&mut rng) * floor_ut).collect();
    let mut truths = Vec::new();
    let mut samples = Vec::new();
    for i in 0..n {
        let t = i as f64;
        let mut pose = reference;
        pose.rotation =
            magtrack_physics::rotation::exp_so3(&(Vec3::new(0.1, 0.2, 1.0).normalize() * (t * 1f64.to_radians())))
                * reference.rotation;
        pose.r_mm += Vec3::new(0.0, 0.0, 0.01 * t);
        let truth = pose.to_dual(&r);
        let sample: Vec<Vec3> = noisy(&geometry, &truth, geometry.noise_ut(), &mut rng)
            .into_iter()
            .zip(&bias)
            .map(|(b, e)| b + e)
            .collect();
        truths.push(truth);
        samples.push(sample);
    }
    (truths, samples)
}

#[test]
fn tracking_keeps_lock_and_labels_over_a_full_turn_above_a_residual_floor() {
    let (_, geometry) = defaults();
    // A floor of 0.2 µT, eight times the sensor noise.
    let (truths, samples) = trajectory(720, 0.2);
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(geometry.noise_ut()));
    for (n, (truth, sample)) in truths.iter().zip(&samples).enumerate() {
        let est = tracker.update(sample);
        assert_eq!(est.status, Status::Locked, "sample {n}");
        assert_eq!(est.acquired, n == 0, "sample {n}: no relock expected");
        assert!((est.pose.r_mm - truth.r_mm).norm() < 1.0, "sample {n}");
        assert!(est.pose.d_mm.dot(&truth.d_mm) > 0.0, "sample {n}: labels");
    }
    assert_eq!(tracker.lock_losses(), 0);
}

#[test]
fn a_wrong_minimum_is_caught_at_once_and_relocked() {
    let (config, geometry) = defaults();
    let (truths, samples) = trajectory(40, 0.0);
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(geometry.noise_ut()));
    for sample in &samples[..20] {
        assert_eq!(tracker.update(sample).status, Status::Locked);
    }
    // The assembly jumps far (a blink moves the lens): the warm fit lands in a wrong minimum.
    let mut rng = rng(7);
    let far = loop {
        let candidate = random_dual(&mut rng, &config);
        if (candidate.r_mm - truths[19].r_mm).norm() > 4.0 {
            break candidate;
        }
    };
    let est = tracker.update(&noisy(&geometry, &far, geometry.noise_ut(), &mut rng));
    assert_eq!(est.status, Status::Locked);
    assert!(est.acquired, "relocked at the very sample");
    assert!((est.pose.r_mm - far.r_mm).norm() < 0.05, "{:?} vs {:?}", est.pose.r_mm, far.r_mm);
    assert_eq!(tracker.lock_losses(), 1);
}

#[test]
fn invalid_samples_are_flagged_and_not_fitted() {
    let (config, geometry) = defaults();
    let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(geometry.noise_ut()));
    let mut sample = geometry.predict(&config.reference_dual().unwrap());
    sample[3].y = f64::NAN;
    assert_eq!(tracker.update(&sample).status, Status::InvalidSample);
    assert_eq!(tracker.update(&sample[..7]).status, Status::InvalidSample);
    assert!(!tracker.is_locked());
}

/// Real magnets: samples made with the EXACT field of cylinders magnetised off their axes (not the
/// fits' own multipole model), the structure and axes identified from a window of them, then
/// another stretch of the motion tracked with the identified axes and with today's rule (axes =
/// the moments' directions).
mod real_magnets {
    use super::*;
    use common::refine_data::motion;
    use magtrack_physics::{
        Config, Geometry, IdentifyOptions, Imperfection, RealAssembly, RigidPose, identify, rotation::log_so3,
    };

    /// Poses of one motion kind, every `stride`-th of a 200 Sa/s run starting at `phase` s: the
    /// helical half of `motion` or its eye-like half.
    fn poses(config: &Config, eye: bool, n: usize, stride: usize, phase: f64) -> Vec<RigidPose> {
        let all = motion(config, 2 * n * stride, if eye { phase - (n * stride) as f64 / 200.0 } else { phase });
        let half = if eye { &all[n * stride..] } else { &all[..n * stride] };
        half.iter().step_by(stride).copied().collect()
    }

    /// The true poses (the real triplet's frame) and the noisy exact-field samples of `nominal`.
    fn samples(
        geometry: &Geometry,
        real: &RealAssembly,
        nominal: &[RigidPose],
        seed: u64,
    ) -> (Vec<RigidPose>, Vec<Vec<Vec3>>) {
        let mut rng = rng(seed);
        let sigma = geometry.noise_ut();
        nominal
            .iter()
            .map(|p| {
                let truth = RigidPose { rotation: p.rotation * real.to_nominal, ..*p };
                let dual = truth.to_dual(&real.structure);
                let sample = geometry
                    .sensors_mm()
                    .iter()
                    .map(|s| real.magnets.field_ut(&dual, &truth.rotation, s) + gaussian_vec(&mut rng) * sigma)
                    .collect();
                (truth, sample)
            })
            .unzip()
    }

    /// Median orientation error °, torsion error rms ° (the error's component about the line from
    /// the eye's centre through m1) and RMS residual / σ of `samples` tracked with `structure`.
    fn errors(
        geometry: &Geometry,
        structure: Structure,
        samples: &[Vec<Vec3>],
        truth: &[RigidPose],
        centre: Vec3,
    ) -> (f64, f64, f64) {
        let mut tracker =
            Tracker::new(geometry, FitMode::Rigid9(structure), TrackerOptions::for_noise(geometry.noise_ut()));
        let (mut angles, mut torsion, mut squares) = (Vec::new(), 0.0, 0.0);
        for (sample, pose) in samples.iter().zip(truth) {
            let e = tracker.update(sample);
            assert_eq!(e.status, Status::Locked);
            let error = log_so3(&(e.rotation * pose.rotation.inverse()));
            angles.push(error.norm().to_degrees());
            torsion += error.dot(&(pose.r_mm - centre).normalize()).to_degrees().powi(2);
            squares += e.report.rms_ut.powi(2);
        }
        angles.sort_by(f64::total_cmp);
        let n = samples.len() as f64;
        (angles[angles.len() / 2], (torsion / n).sqrt(), (squares / n).sqrt() / geometry.noise_ut())
    }

    /// The median ⟨R⟩ of a 15-parameter pass (auto mode's starting point).
    fn median15(geometry: &Geometry, samples: &[Vec<Vec3>]) -> Structure {
        let mut tracker = Tracker::new(geometry, FitMode::Full15, TrackerOptions::for_noise(geometry.noise_ut()));
        let rs: Vec<Mat3> = samples
            .iter()
            .filter_map(|s| {
                let e = tracker.update(s);
                (e.status == Status::Locked).then(|| qr(&e.pose.labelled_by_strength().0.moment_matrix()).unwrap().r)
            })
            .collect();
        Structure::median(&rs).unwrap()
    }

    /// The array of the real-magnet tests: the shipped one shrunk by half about its centroid. On the
    /// shipped array (nearest sensor ≈ 18 mm from m1) a 5° tilt changes the field by less than the
    /// noise: today's model tracks within 10 % of the true axes' errors there and the axes come
    /// out undetermined (sd 0.6–1.8° over 2000 samples), so nothing would be shown either way.
    const ARRAY_SCALE: f64 = 0.5;

    fn imperfect(tilt_deg: f64) -> [Imperfection; 2] {
        [
            Imperfection { tilt_deg, tilt_azimuth_deg: 30.0, strength: 1.05 },
            Imperfection { tilt_deg, tilt_azimuth_deg: 200.0, strength: 0.95 },
        ]
    }

    /// One row of the table: (identified tilts ± sd, today's and the identified errors).
    struct Row {
        tilts: [(f64, f64); 2],
        today: (f64, f64, f64),
        identified: (f64, f64, f64),
    }

    /// `seed`: the noise's (each case its own, so one unlucky draw does not repeat down the table).
    fn case(
        config: &Config,
        eye: bool,
        imperfections: &[Imperfection; 2],
        window: usize,
        eval: usize,
        seed: u64,
    ) -> Row {
        let geometry = config.geometry().unwrap();
        let specs = config.assembly.magnet_specs().unwrap().unwrap();
        let real = RealAssembly::new(specs, &config.assembly.structure().unwrap(), imperfections).unwrap();
        let centre = config.reference_rigid_pose().r_mm + Vec3::new(0.0, 0.0, 12.0);
        // Identification window and evaluation stretch: disjoint spans of the same motion.
        let (_, window_samples) = samples(&geometry, &real, &poses(config, eye, window, 10, 0.0), 2 * seed);
        let (truth, eval_samples) =
            samples(&geometry, &real, &poses(config, eye, eval, 10, window as f64 / 20.0 + 10.0), 2 * seed + 1);
        let start = median15(&geometry, &window_samples);
        let id = identify(&geometry, &window_samples, &start, &IdentifyOptions::default(), &mut |_| true).unwrap();
        assert!(id.axes.iter().all(|a| a.determined), "{:?}; unexcited {:?}", id.axes, id.unexcited);
        Row {
            tilts: id.axes.map(|a| (a.tilt_deg, a.tilt_sd_deg.unwrap())),
            today: errors(&geometry, start, &eval_samples, &truth, centre),
            identified: errors(&geometry, id.structure, &eval_samples, &truth, centre),
        }
    }

    /// The table of the issue, for `window` identification samples and `eval` tracked ones per
    /// motion (every 10th sample of a 200 Sa/s run: the window spans window/20 s).
    pub(super) fn table(window: usize, eval: usize) {
        let config = common::scaled_array(ARRAY_SCALE);
        eprintln!(
            "motion   tilt  | identified tilt m1, m2 (± sd)   | today: median °, torsion rms °, rms/σ | identified: median °, torsion rms °, rms/σ"
        );
        for eye in [true, false] {
            let name = if eye { "eye" } else { "helical" };
            let ideal = case(&config, eye, &[Imperfection::IDEAL; 2], window, eval, 100 * u64::from(eye));
            let show = |tilt: &str, r: &Row| {
                eprintln!(
                    "{name:8} {tilt:5} | {:.3} ± {:.3}°, {:.3} ± {:.3}° | {:.4} {:.4} {:.3} | {:.4} {:.4} {:.3}",
                    r.tilts[0].0,
                    r.tilts[0].1,
                    r.tilts[1].0,
                    r.tilts[1].1,
                    r.today.0,
                    r.today.1,
                    r.today.2,
                    r.identified.0,
                    r.identified.1,
                    r.identified.2
                )
            };
            show("ideal", &ideal);
            for (i, tilt) in [0.0, 1.0, 3.0, 5.0].into_iter().enumerate() {
                let row = case(&config, eye, &imperfect(tilt), window, eval, 100 * u64::from(eye) + 1 + i as u64);
                show(&format!("{tilt}°"), &row);
                for (m, (got, sd)) in row.tilts.iter().enumerate() {
                    // The ideal disks' identified tilt is the fits' own model error (l ≤ 5 against
                    // the exact cylinder) on this motion, a floor the noise's sd does not include:
                    // 0.03° for the thin m2 on 10 min of helical motion, 5 sd there.
                    let floor = ideal.tilts[m].0;
                    assert!(
                        (got - tilt).abs() <= 3.0 * sd + floor,
                        "{name} {tilt}°: m{} tilt {got:.3} ± {sd:.3}° (model floor {floor:.3}°)",
                        m + 1
                    );
                    if tilt == 3.0 {
                        assert!((got - tilt).abs() <= 0.3, "{name} 3°: m{} tilt {got:.3}°", m + 1);
                    }
                }
                let (median, torsion, rms) = row.identified;
                assert!(median <= 0.05 && torsion <= 0.03, "{name} {tilt}°: {median:.4}°, torsion {torsion:.4}°");
                assert!(median <= 1.2 * ideal.today.0.max(ideal.identified.0), "{name} {tilt}°: {median:.4}° vs ideal");
                assert!(
                    torsion <= 1.2 * ideal.today.1.max(ideal.identified.1),
                    "{name} {tilt}°: torsion {torsion:.4}° vs ideal"
                );
                assert!(rms <= 1.1, "{name} {tilt}°: rms {rms:.3} σ");
                if tilt >= 3.0 {
                    assert!(
                        row.today.0 >= 2.0 * median,
                        "{name} {tilt}°: today's model {:.4}° is not clearly worse",
                        row.today.0
                    );
                }
            }
        }
    }

    #[test]
    fn identified_axes_remove_the_error_of_tilted_magnetisation() {
        table(3000, 1000);
    }

    /// The 10 minutes per motion (every 10th sample of 10 min at 200 Sa/s = 12,000 for the
    /// window and as many tracked): `cargo test -p magtrack-physics --test physics structure::ten_minutes -- --ignored --nocapture`.
    #[test]
    #[ignore]
    fn ten_minutes_per_motion() {
        table(12_000, 12_000);
    }

    #[test]
    fn a_still_window_leaves_the_axes_undetermined() {
        let config = Config::defaults();
        let geometry = config.geometry().unwrap();
        let specs = config.assembly.magnet_specs().unwrap().unwrap();
        let real = RealAssembly::new(specs, &config.assembly.structure().unwrap(), &imperfect(3.0)).unwrap();
        let still = vec![config.reference_rigid_pose(); 400];
        let (_, window) = samples(&geometry, &real, &still, 3);
        let start = median15(&geometry, &window);
        let id = identify(&geometry, &window, &start, &IdentifyOptions::default(), &mut |_| true).unwrap();
        eprintln!("still window: {:?}, unexcited {:?}", id.axes, id.unexcited);
        assert!(id.axes.iter().all(|a| !a.determined && a.tilt_sd_deg.is_none()), "{:?}", id.axes);
        assert_eq!(id.structure.axes_xi, None, "undetermined axes stay the field model's rule");
        assert_eq!(id.structure.to_file(None, None).version, 1);
    }
}

#[test]
fn nine_parameter_fit_with_identified_axes_recovers_the_pose() {
    let config = magtrack_physics::Config::defaults();
    let geometry = config.geometry().unwrap();
    let r = config.assembly.structure().unwrap();
    let axes = geometry.field_model().axes_in_frame(&r).map(|a| {
        let across = a.cross(&Vec3::new(0.0, 0.6, 0.8)).normalize();
        a * 3f64.to_radians().cos() + across * 3f64.to_radians().sin()
    });
    let structure = Structure::with_axes(r, axes);
    let truth = config.reference_rigid_pose();
    let sample = geometry.predict_rigid(&structure, &truth);
    let guess = magtrack_physics::RigidPose {
        r_mm: truth.r_mm + Vec3::new(0.1, -0.05, 0.08),
        rotation: magtrack_physics::rotation::exp_so3(&Vec3::new(0.01, -0.008, 0.005)) * truth.rotation,
        ..truth
    };
    let fit = magtrack_physics::fit9(&geometry, &sample, &structure, &guess, &magtrack_physics::FitOptions::default());
    let angle = (fit.pose.rotation * truth.rotation.inverse()).angle();
    assert!(
        fit.report.converged && angle < 1e-9 && (fit.pose.r_mm - truth.r_mm).norm() < 1e-9,
        "{:?}, {angle:e}",
        fit.report
    );
    // Today's axes (the moments' directions) on the same data leave a residual.
    let today = magtrack_physics::fit9(
        &geometry,
        &sample,
        &Structure::new(r),
        &guess,
        &magtrack_physics::FitOptions::default(),
    );
    assert!(today.report.rms_ut > 10.0 * fit.report.rms_ut.max(1e-9), "{:?}", today.report);
}

#[test]
fn structure_documents_version_2_carry_the_axes_and_version_1_stays_readable() {
    let r = magtrack_physics::Config::defaults().assembly.structure().unwrap();
    let v1 = Structure::new(r).to_file(Some("median"), Some(400));
    assert_eq!(v1.version, 1);
    assert_eq!(Structure::from_json(&serde_json::to_string(&v1).unwrap()).unwrap(), Structure::new(r));
    let m1: Vec3 = r.column(0).into();
    let m2: Vec3 = r.column(2).into();
    let axes = [m1.normalize() + Vec3::new(0.0, 0.04, 0.0), m2.normalize() + Vec3::new(0.03, 0.0, 0.0)];
    let s = Structure::with_axes(r, axes);
    let doc = s.to_file(Some("identified"), Some(400));
    assert_eq!(doc.version, 2);
    let back = Structure::from_json(&serde_json::to_string(&doc).unwrap()).unwrap();
    assert!((back.axes_xi.unwrap()[0] - s.axes_xi.unwrap()[0]).norm() < 1e-15);
    assert!((back.axis_tilts_deg()[0] - 0.04f64.atan().to_degrees()).abs() < 1e-9, "{:?}", back.axis_tilts_deg());
    let text = |f: &magtrack_physics::structure::StructureFile| serde_json::to_string(f).unwrap();
    // Axes in a version 1 document, one axis alone, an axis 45° off its moment: refused, named.
    let mut bad = doc.clone();
    bad.version = 1;
    assert!(Structure::from_json(&text(&bad)).unwrap_err().to_string().contains("version 2"));
    let mut bad = doc.clone();
    bad.m2_axis_xi = None;
    assert!(Structure::from_json(&text(&bad)).unwrap_err().to_string().contains("both"));
    let mut bad = doc.clone();
    bad.m1_axis_xi = Some((m1.normalize() + Vec3::y()).into());
    assert!(Structure::from_json(&text(&bad)).unwrap_err().to_string().contains("m1_axis_xi"));
    let mut bad = doc;
    bad.version = 3;
    assert!(Structure::from_json(&text(&bad)).is_err());
}
