//! Shared helpers of the physics tests: seeded random poses and noisy samples.
#![allow(dead_code)]

pub mod refine_data;

use magtrack_physics::{Config, DualDipole, Geometry, RigidPose, Vec3};
use nalgebra::{Quaternion, Rotation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

pub fn defaults() -> (Config, Geometry) {
    let config = Config::defaults();
    let geometry = config.geometry().unwrap();
    (config, geometry)
}

pub fn gaussian_vec(rng: &mut ChaCha8Rng) -> Vec3 {
    Vec3::new(StandardNormal.sample(rng), StandardNormal.sample(rng), StandardNormal.sample(rng))
}

/// A rotation uniformly distributed on SO(3).
pub fn random_rotation(rng: &mut ChaCha8Rng) -> Rotation3<f64> {
    let q = Quaternion::new(
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
        StandardNormal.sample(rng),
    );
    UnitQuaternion::from_quaternion(q).to_rotation_matrix()
}

/// The lock population: r within ±5 mm of the reference, any orientation, a 48 µT
/// ambient field in any direction.
pub fn random_rigid_pose(rng: &mut ChaCha8Rng, config: &Config) -> RigidPose {
    let reference = config.reference_rigid_pose();
    let offset = Vec3::new(rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0));
    RigidPose {
        r_mm: reference.r_mm + offset,
        b_geo_ut: gaussian_vec(rng).normalize() * 48.0,
        rotation: random_rotation(rng),
    }
}

pub fn random_dual(rng: &mut ChaCha8Rng, config: &Config) -> DualDipole {
    random_rigid_pose(rng, config).to_dual(&config.assembly.structure().unwrap())
}

pub fn noisy(geometry: &Geometry, pose: &DualDipole, sigma_ut: f64, rng: &mut ChaCha8Rng) -> Vec<Vec3> {
    geometry.predict(pose).into_iter().map(|b| b + gaussian_vec(rng) * sigma_ut).collect()
}

/// max over the five vectors of |a − b| / |b| (|b| floored at 1e-3 of the group's scale).
pub fn max_relative_error(a: &DualDipole, b: &DualDipole) -> f64 {
    [(a.r_mm, b.r_mm), (a.b_geo_ut, b.b_geo_ut), (a.m1_mam2, b.m1_mam2), (a.d_mm, b.d_mm), (a.m2_mam2, b.m2_mam2)]
        .iter()
        .map(|(x, y)| (x - y).norm() / y.norm().max(1e-3))
        .fold(0.0, f64::max)
}

/// The defaults with the fits' field model forced to point dipoles.
pub fn dipole_config() -> Config {
    let mut config = Config::defaults();
    config.assembly.model = Some(magtrack_physics::ModelName::Dipole);
    config
}

/// The defaults with m2 a diametral disk whose axis is along ξ (across its moment, mostly ζ).
pub fn diametral_config() -> Config {
    let mut config = Config::defaults();
    let m2 = config.assembly.m2_magnet.as_mut().unwrap();
    m2.magnetisation = magtrack_physics::Magnetisation::Diametral;
    m2.axis_xi = Some([1.0, 0.0, 0.0]);
    config
}

/// Every field model the fits have, by name: point dipoles, finite axial (the defaults), finite
/// with a diametral m2.
pub fn model_configs() -> Vec<(&'static str, Config)> {
    vec![("dipole", dipole_config()), ("finite", Config::defaults()), ("finite, diametral m2", diametral_config())]
}

/// A noisy sample of a rigid pose by the geometry's 9-parameter model.
pub fn noisy_rigid(
    geometry: &Geometry,
    structure: &magtrack_physics::Mat3,
    pose: &RigidPose,
    sigma_ut: f64,
    rng: &mut ChaCha8Rng,
) -> Vec<Vec3> {
    geometry
        .predict_rigid(&magtrack_physics::Structure::new(*structure), pose)
        .into_iter()
        .map(|b| b + gaussian_vec(rng) * sigma_ut)
        .collect()
}

/// The shipped configuration with its array shrunk by `factor` about its centroid.
pub fn scaled_array(factor: f64) -> Config {
    let config = Config::defaults();
    let sensors = &config.array.sensors_mm;
    let centroid = sensors.iter().map(|s| Vec3::from(*s)).sum::<Vec3>() / sensors.len() as f64;
    let scaled: Vec<[f64; 3]> =
        sensors.iter().map(|s| (centroid + (Vec3::from(*s) - centroid) * factor).into()).collect();
    let config = Config::from_toml(&Config::defaults_toml_with_sensors(&scaled)).unwrap();
    assert_eq!(config.array.sensors_mm, scaled);
    config
}
