//! Benchmarks of the hot paths: the warm 9- and 15-parameter fits (as in tracking: the previous
//! output, ≈1° and ≈0.1 mm away, is the guess for a noisy sample of the real disks' exact field)
//! with the finite-magnet model (the default) and with point dipoles, the 9-parameter fit with
//! identified axes (real magnets, 3° off their moments), the first-point lock, the structure's
//! identification (⟨R⟩ and the axes) over a 400-sample window, and one tracked sample of a slow
//! turn with the uniform ambient model against the gradient's (its estimate's update included).

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use magtrack_physics::rotation::exp_so3;
use magtrack_physics::{
    AmbientModel, Config, DualDipole, FitMode, FitOptions, LockOptions, Locker, ModelName, RigidPose, Solver, Tracker,
    TrackerOptions, Vec3, fit9, fit15,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

struct Case {
    sample: Vec<Vec3>,
    guess15: DualDipole,
    guess9: RigidPose,
}

fn gaussian(rng: &mut ChaCha8Rng) -> Vec3 {
    Vec3::new(StandardNormal.sample(rng), StandardNormal.sample(rng), StandardNormal.sample(rng))
}

fn cases(n: usize) -> (Config, Vec<Case>) {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    let structure = config.assembly.structure().unwrap();
    let reference = config.reference_rigid_pose();
    let magnets = config.assembly.real_magnets().unwrap().expect("the defaults describe the magnets");
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let cases = (0..n)
        .map(|_| {
            let truth = RigidPose {
                r_mm: reference.r_mm
                    + Vec3::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)),
                b_geo_ut: reference.b_geo_ut,
                rotation: exp_so3(&(gaussian(&mut rng) * 0.5)) * reference.rotation,
            };
            let previous = RigidPose {
                r_mm: truth.r_mm + gaussian(&mut rng) * 0.06,
                b_geo_ut: truth.b_geo_ut + gaussian(&mut rng) * 0.02,
                rotation: exp_so3(&(gaussian(&mut rng) * 0.6f64.to_radians())) * truth.rotation,
            };
            let dual = truth.to_dual(&structure);
            let sample = geometry
                .sensors_mm()
                .iter()
                .map(|s| magnets.field_ut(&dual, &truth.rotation, s) + gaussian(&mut rng) * geometry.noise_ut())
                .collect();
            Case { sample, guess15: previous.to_dual(&structure), guess9: previous }
        })
        .collect();
    (config, cases)
}

fn benches(c: &mut Criterion) {
    let (config, cases) = cases(256);
    let geometry = config.geometry().unwrap();
    let structure = magtrack_physics::Structure::new(config.assembly.structure().unwrap());
    let options = FitOptions::default();
    let minpack = FitOptions { solver: Solver::Minpack, ..options };
    let mut i = 0;
    c.bench_function("warm_fit9_minpack", |b| {
        b.iter(|| {
            i = (i + 1) % cases.len();
            black_box(fit9(&geometry, &cases[i].sample, &structure, &cases[i].guess9, &minpack))
        })
    });
    c.bench_function("warm_fit15_minpack", |b| {
        b.iter(|| {
            i = (i + 1) % cases.len();
            black_box(fit15(&geometry, &cases[i].sample, &cases[i].guess15, &minpack))
        })
    });
    let mut dipole_config = config.clone();
    dipole_config.assembly.model = Some(ModelName::Dipole);
    let dipoles = dipole_config.geometry().unwrap();
    for (name, geometry) in [("finite", &geometry), ("dipole", &dipoles)] {
        c.bench_function(&format!("warm_fit9_direct_{name}"), |b| {
            b.iter(|| {
                i = (i + 1) % cases.len();
                black_box(fit9(geometry, &cases[i].sample, &structure, &cases[i].guess9, &options))
            })
        });
        c.bench_function(&format!("warm_fit15_direct_{name}"), |b| {
            b.iter(|| {
                i = (i + 1) % cases.len();
                black_box(fit15(geometry, &cases[i].sample, &cases[i].guess15, &options))
            })
        });
    }
    // Identified axes 3° off the moments: the general form of the field and its rotation block.
    let axes = geometry.field_model().axes_in_frame(&structure.r).map(|a| {
        let across = a.cross(&Vec3::new(0.0, 0.6, 0.8)).normalize();
        a * 3f64.to_radians().cos() + across * 3f64.to_radians().sin()
    });
    let with_axes = magtrack_physics::Structure::with_axes(structure.r, axes);
    c.bench_function("warm_fit9_direct_finite_axes", |b| {
        b.iter(|| {
            i = (i + 1) % cases.len();
            black_box(fit9(&geometry, &cases[i].sample, &with_axes, &cases[i].guess9, &options))
        })
    });
    // A 400-sample window of helical and eye-like motion (the self-calibration's), by the fits'
    // model with the tilted axes plus noise; identified from ⟨R⟩ as configured.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let window: Vec<Vec<Vec3>> = window_poses(&config, 400)
        .iter()
        .map(|p| {
            geometry
                .predict_rigid(&with_axes, p)
                .into_iter()
                .map(|b| b + gaussian(&mut rng) * geometry.noise_ut())
                .collect()
        })
        .collect();
    let options_id = magtrack_physics::IdentifyOptions::default();
    c.bench_function("identify_400_samples_with_axes", |b| {
        b.iter(|| {
            black_box(magtrack_physics::identify(&geometry, &window, &structure, &options_id, &mut |_| true).unwrap())
        })
    });
    // A slow turn (0.2° a sample), tracked back and forth so that every sample continues the track.
    let magnets = config.assembly.real_magnets().unwrap().unwrap();
    let reference = config.reference_rigid_pose();
    let turn: Vec<Vec<Vec3>> = (0..512)
        .map(|t| {
            let pose = RigidPose {
                rotation: exp_so3(&(Vec3::new(0.1, 0.2, 1.0).normalize() * (t as f64 * 0.2f64.to_radians())))
                    * reference.rotation,
                ..reference
            };
            let dual = pose.to_dual(&structure.r);
            geometry
                .sensors_mm()
                .iter()
                .map(|s| magnets.field_ut(&dual, &pose.rotation, s) + gaussian(&mut rng) * geometry.noise_ut())
                .collect()
        })
        .collect();
    for ambient in [AmbientModel::Uniform, AmbientModel::Gradient] {
        let options =
            TrackerOptions { ambient, uncertainties: false, ..TrackerOptions::for_noise(geometry.noise_ut()) };
        let mut tracker = Tracker::new(&geometry, FitMode::Rigid9(structure), options);
        let mut step = 0usize;
        c.bench_function(&format!("track9_{}", ambient.as_str()), |b| {
            b.iter(|| {
                step = (step + 1) % (2 * turn.len() - 2);
                let k = if step < turn.len() { step } else { 2 * turn.len() - 2 - step };
                black_box(tracker.update(&turn[k]))
            })
        });
    }
    let locker = Locker::new(&geometry, LockOptions::for_noise(geometry.noise_ut()));
    c.bench_function("first_point_lock", |b| {
        b.iter(|| {
            i = (i + 1) % cases.len();
            black_box(locker.lock(&cases[i].sample))
        })
    });
    c.bench_function("paper_multistart_50", |b| {
        b.iter(|| {
            i = (i + 1) % cases.len();
            black_box(locker.multistart(&cases[i].sample, 50, i as u64))
        })
    });
}

/// `n` poses: every 10th of a 200 Sa/s run, half helical, half eye-like (as the tests' `motion`).
fn window_poses(config: &Config, n: usize) -> Vec<RigidPose> {
    let reference = config.reference_rigid_pose();
    let eye_centre = reference.r_mm + Vec3::new(0.0, 0.0, 12.0);
    (0..n)
        .map(|i| {
            let t = (10 * i) as f64 / 200.0;
            let turn = if i < n / 2 {
                let axis = Vec3::new(3f64.to_radians().sin(), 0.0, 3f64.to_radians().cos());
                exp_so3(&(axis * 60f64.to_radians() * t))
            } else {
                exp_so3(&Vec3::new(
                    15f64.to_radians() * (0.9 * t).sin(),
                    15f64.to_radians() * (1.3 * t + 0.5).sin(),
                    1f64.to_radians() * (std::f64::consts::PI * t).sin(),
                ))
            };
            let pivot = if i < n / 2 { reference.r_mm } else { eye_centre };
            RigidPose {
                r_mm: pivot + turn * (reference.r_mm - pivot),
                b_geo_ut: reference.b_geo_ut,
                rotation: turn * reference.rotation,
            }
        })
        .collect()
}

criterion_group! {
    name = fits;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(4));
    targets = benches
}
criterion_main!(fits);
