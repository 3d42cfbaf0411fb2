//! Benchmark of the One-Euro pose filter: one call (position and orientation) per sample of a
//! noisy, slowly turning pose at 200 Sa/s, with the default settings.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use magtrack_physics::Vec3;
use magtrack_physics::filter::{FilterSettings, PoseFilter};
use nalgebra::UnitQuaternion;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

fn gaussian(rng: &mut ChaCha8Rng) -> Vec3 {
    Vec3::new(StandardNormal.sample(rng), StandardNormal.sample(rng), StandardNormal.sample(rng))
}

fn filter(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    // 1024 precomputed samples, cycled, so the bench measures the filter, not the generator.
    let samples: Vec<(Vec3, UnitQuaternion<f64>)> = (0..1024)
        .map(|i| {
            let turn = Vec3::new(0.2, -0.1, 0.05) * (i as f64 * 0.01).sin();
            let q = UnitQuaternion::from_scaled_axis(gaussian(&mut rng) * 7e-4 + turn);
            (Vec3::new(1.0, 2.0, 30.0) + gaussian(&mut rng) * 0.005, q)
        })
        .collect();
    let mut f = PoseFilter::new(&FilterSettings::default());
    let mut t_us = 0u64;
    c.bench_function("pose_filter_one_euro", |b| {
        b.iter(|| {
            t_us += 5_000;
            let (p, q) = samples[(t_us / 5_000) as usize % samples.len()];
            black_box(f.filter(t_us, black_box(p), black_box(q)))
        })
    });
}

criterion_group!(benches, filter);
criterion_main!(benches);
