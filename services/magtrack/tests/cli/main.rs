//! The magtrack command's integration tests (track, analyze, calibrate --refine).
//! One test binary for the crate (each module was a test binary of its own: one link, not many).

/// A configuration file for the shipped array shrunk by half about its centroid (where a 3° tilt
/// of the magnetisation changes the field by more than the noise; on the shipped array it does
/// not), written to `dir/half.toml`; its path and the configuration.
fn half_array(dir: &std::path::Path) -> (std::path::PathBuf, magtrack_physics::Config) {
    use magtrack_physics::{Config, Vec3};
    let sensors = &Config::defaults().array.sensors_mm;
    let centroid = sensors.iter().map(|s| Vec3::from(*s)).sum::<Vec3>() / sensors.len() as f64;
    let half: Vec<[f64; 3]> = sensors.iter().map(|s| (centroid + (Vec3::from(*s) - centroid) * 0.5).into()).collect();
    let path = dir.join("half.toml");
    let text = Config::defaults_toml_with_sensors(&half);
    std::fs::write(&path, &text).unwrap();
    (path, Config::from_toml(&text).unwrap())
}

/// Both magnets 3° off their axes and 3 % off their strength.
const TILTED: [magtrack_physics::Imperfection; 2] = [
    magtrack_physics::Imperfection { tilt_deg: 3.0, tilt_azimuth_deg: 30.0, strength: 1.03 },
    magtrack_physics::Imperfection { tilt_deg: 3.0, tilt_azimuth_deg: 200.0, strength: 0.97 },
];

mod analyze_cli;
mod refine_cli;
mod track_cli;
