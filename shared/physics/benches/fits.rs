//! Benchmarks of the hot paths: the warm 9- and 15-parameter fits (as in tracking: the previous
//! output, ≈1° and ≈0.1 mm away, is the guess for a noisy sample of the real disks' exact field)
//! with the finite-magnet model (the default) and with point dipoles, and the first-point lock.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use magtrack_physics::rotation::exp_so3;
use magtrack_physics::{
    Config, DualDipole, FitOptions, LockOptions, Locker, ModelName, RigidPose, Solver, Vec3, fit9, fit15,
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
    let structure = config.assembly.structure().unwrap();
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

criterion_group! {
    name = fits;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(4));
    targets = benches
}
criterion_main!(fits);
