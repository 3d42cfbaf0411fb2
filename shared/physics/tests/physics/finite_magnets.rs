//! Finite magnets: the exact cylinder field against Magpylib 6.3 and across its special cases, and
//! the fits' finite model (dipole + l = 3 + l = 5) against the exact field, by distance.
// Magpylib's reference values are kept digit for digit as it prints them.
#![allow(clippy::excessive_precision)]

use crate::common;

use common::*;
use magtrack_physics::cylinder::cylinder_field_t;
use magtrack_physics::finite::{self, Shape};
use magtrack_physics::{Config, Magnetisation, Vec3};

/// A 2 mm × 0.5 mm cylinder, axis z, in SI units (Magpylib's).
fn disk_t(polarisation_t: [f64; 3], point_m: [f64; 3]) -> Vec3 {
    cylinder_field_t(&Vec3::from(polarisation_t), &Vec3::z(), 0.002, 0.0005, &Vec3::from(point_m))
}

fn assert_relative(got: Vec3, want: [f64; 3], what: &str) {
    let want = Vec3::from(want);
    let err = (got - want).norm() / want.norm();
    assert!(err <= 1e-9, "{what}: {got:?} vs Magpylib {want:?}: relative {err:e}");
    for i in 0..3 {
        // Components Magpylib gives as exactly 0 are 0 here to the same relative level.
        assert!((got[i] - want[i]).abs() <= 1e-9 * want.norm(), "{what}: component {i}");
    }
}

#[test]
fn exact_field_equals_magpylib() {
    assert_relative(disk_t([0.0, 0.0, 1.0], [0.0, 0.0, 0.01]), [0.0, 0.0, 2.4659765728184515e-4], "axial, on axis");
    let side = disk_t([0.0, 0.0, 1.0], [0.01, 0.0, 0.0]);
    assert!((side.z - -1.2630022112525429e-4).abs() <= 1e-9 * 1.2630022112525429e-4, "axial, side: {side:?}");
    assert!(side.x.abs() <= 1e-9 * side.norm() && side.y.abs() <= 1e-9 * side.norm(), "{side:?}");
    assert_relative(
        disk_t([0.0, 0.0, 1.0], [0.005, 0.003, 0.008]),
        [1.5631779175335664e-4, 9.3790675052014e-5, 1.2432405503906506e-4],
        "axial, off axis",
    );
    assert_relative(
        disk_t([0.6, 0.0, 0.8], [0.0, 0.0, 0.01]),
        [-7.3979297184573192e-5, 0.0, 1.9727812582547613e-4],
        "tilted, on axis",
    );
    assert_relative(
        disk_t([0.6, 0.0, 0.8], [0.02, -0.01, 0.015]),
        [8.8755425397406662e-6, -6.3582541529553993e-6, 4.4263215581778641e-6],
        "tilted, off axis",
    );
}

#[test]
fn exact_field_is_the_same_in_any_length_unit_and_rotates_with_the_magnet() {
    // mm instead of m: the field of a uniformly magnetised body depends on ratios of lengths only.
    let si = disk_t([0.6, 0.0, 0.8], [0.02, -0.01, 0.015]);
    let mm = cylinder_field_t(&Vec3::new(0.6, 0.0, 0.8), &Vec3::z(), 2.0, 0.5, &Vec3::new(20.0, -10.0, 15.0));
    assert!((si - mm).norm() <= 1e-12 * si.norm());
    // The same magnet and point, both rotated.
    let rotation = random_rotation(&mut rng(3));
    let rotated = cylinder_field_t(
        &(rotation * Vec3::new(0.6, 0.0, 0.8)),
        &(rotation * Vec3::z()),
        2.0,
        0.5,
        &(rotation * Vec3::new(20.0, -10.0, 15.0)),
    );
    let relative = (rotated - rotation * mm).norm() / mm.norm();
    assert!(relative <= 1e-10, "{rotated:?} vs {:?}: relative {relative:e}", rotation * mm);
    // A polarisation with a y component: the x-z case turned by 90° about the axis.
    let turned = cylinder_field_t(&Vec3::new(0.0, 0.6, 0.8), &Vec3::z(), 2.0, 0.5, &Vec3::new(10.0, 20.0, 15.0));
    let want = Vec3::new(-mm.y, mm.x, mm.z);
    assert!((turned - want).norm() <= 1e-10 * mm.norm(), "{turned:?} vs {want:?}");
}

#[test]
fn exact_field_is_continuous_across_its_special_cases() {
    let j = Vec3::new(0.6, 0.0, 0.8);
    let field = |p: Vec3| cylinder_field_t(&j, &Vec3::z(), 2.0, 0.5, &p);
    // Onto the axis (the diametral part's azimuth is undefined there).
    for z in [0.5, 3.0, -7.0] {
        let on = field(Vec3::new(0.0, 0.0, z));
        for eps in [1e-6, 1e-9] {
            for dir in [Vec3::x(), Vec3::y(), Vec3::new(-0.6, 0.8, 0.0)] {
                let near = field(Vec3::new(0.0, 0.0, z) + dir * eps);
                assert!((near - on).norm() <= 1e-5 * on.norm(), "axis at z = {z}: {near:?} vs {on:?}");
            }
        }
    }
    // Across the rim radius (r = 1 mm) above, below and beside the faces.
    for z in [0.5, 2.0, -4.0, 0.1] {
        let at = field(Vec3::new(1.0, 0.0, z));
        for eps in [1e-6, 1e-8] {
            let (inside, outside) = (field(Vec3::new(1.0 - eps, 0.0, z)), field(Vec3::new(1.0 + eps, 0.0, z)));
            if z.abs() > 0.25 {
                assert!((inside - at).norm() <= 1e-4 * at.norm(), "rim radius at z = {z}: {inside:?} vs {at:?}");
                assert!((outside - at).norm() <= 1e-4 * at.norm(), "rim radius at z = {z}: {outside:?} vs {at:?}");
            }
        }
    }
    // Far field: the dipole's, with the l = 3 correction falling as (size/distance)².
    let m = j * (2.0 * 2.0 * 0.5 * std::f64::consts::PI / 4.0) / (4e-1 * std::f64::consts::PI); // mA·m²
    for rho in [100.0, 1000.0] {
        let p = Vec3::new(0.3, -0.5, 0.8).normalize() * rho;
        let exact = field(p) * 1e6;
        let dipole = magtrack_physics::model::dipole_field(&m, &p);
        let relative = (exact - dipole).norm() / dipole.norm();
        assert!(relative < 2.0 / (rho * rho), "at {rho} mm: relative {relative:e}");
    }
}

#[test]
fn octupole_is_the_issue_formula_for_axial_magnets() {
    // B_oct = (µ0/4π)(m c/2)/ρ⁵ · [4P₃(x)û + P₃′(x)(xû − n)], c = L²/2 − 3d²/8, derived independently.
    let mut rng = rng(31);
    for (d, l) in [(2.0, 1.0), (2.0, 0.5)] {
        let shape = Shape { k4_mm4: 0.0, ..Shape::cylinder(d, l) };
        let c = l * l / 2.0 - 3.0 * d * d / 8.0;
        for _ in 0..100 {
            let n = gaussian_vec(&mut rng).normalize();
            let m = n * 2.0;
            let p = gaussian_vec(&mut rng).normalize() * 12.0;
            let rho = p.norm();
            let u = p / rho;
            let x = n.dot(&u);
            let p3 = 0.5 * (5.0 * x * x * x - 3.0 * x);
            let dp3 = 0.5 * (15.0 * x * x - 3.0);
            let want = (u * (4.0 * p3) + (u * x - n) * dp3) * (1e5 * 2.0 * c / 2.0 / rho.powi(5));
            let got = finite::field(&shape, &n, &m, &p) - magtrack_physics::model::dipole_field(&m, &p);
            assert!((got - want).norm() <= 1e-10 * want.norm(), "{got:?} vs {want:?}");
        }
    }
}

/// A unit vector perpendicular to `u`.
fn perpendicular(u: &Vec3, rng: &mut rand_chacha::ChaCha8Rng) -> Vec3 {
    let v = gaussian_vec(rng);
    (v - u * u.dot(&v)).normalize()
}

#[test]
fn finite_model_matches_the_exact_field_by_distance() {
    let config = Config::defaults();
    let moments = [config.assembly.m1_mam2, config.assembly.m2_mam2];
    let specs = config.assembly.magnet_specs().unwrap().unwrap();
    let distances = [10.0, 12.0, 15.0, 20.0, 30.0, 45.0];
    let mut rng = rng(10_000);
    eprintln!("worst |model − exact| over 10,000 random directions, nT (dipole model in brackets):");
    eprintln!("{:<22} {}", "magnet", distances.map(|d| format!("{d:>13} mm")).join(""));
    for (i, spec) in specs.iter().enumerate() {
        for magnetisation in [Magnetisation::Axial, Magnetisation::Diametral] {
            let shape = Shape::cylinder(spec.diameter_mm, spec.length_mm);
            let volume = spec.volume_mm3();
            let mut row = Vec::new();
            for rho in distances {
                let (mut worst, mut worst_dipole, mut worst_averaged) = (0.0f64, 0.0f64, 0.0f64);
                for _ in 0..10_000 {
                    // A random orientation of the magnet and a random direction to the field point.
                    let axis = gaussian_vec(&mut rng).normalize();
                    let u = match magnetisation {
                        Magnetisation::Axial => axis,
                        Magnetisation::Diametral => perpendicular(&axis, &mut rng),
                    };
                    let m = u * moments[i];
                    let p = gaussian_vec(&mut rng).normalize() * rho;
                    let j = m * (4e-1 * std::f64::consts::PI / volume);
                    let exact = cylinder_field_t(&j, &axis, spec.diameter_mm, spec.length_mm, &p) * 1e6;
                    let model = finite::field(&shape, &axis, &m, &p);
                    worst = worst.max((model - exact).norm() * 1e3);
                    worst_dipole =
                        worst_dipole.max((magtrack_physics::model::dipole_field(&m, &p) - exact).norm() * 1e3);
                    // What the 15-parameter fit knows of a diametral magnet: its moment's direction.
                    let averaged = finite::field(&shape.averaged_about_perpendicular_axes(), &u, &m, &p);
                    worst_averaged = worst_averaged.max((averaged - exact).norm() * 1e3);
                }
                let limit = if rho >= 15.0 { 5.0 } else { 50.0 };
                assert!(
                    worst <= limit,
                    "m{}, {magnetisation:?}, {rho} mm: worst error {worst:.2} nT > {limit} nT",
                    i + 1
                );
                row.push((worst, worst_dipole, worst_averaged));
            }
            let label = format!("m{} {:?}", i + 1, magnetisation).to_lowercase();
            eprintln!(
                "{label:<22} {}",
                row.iter().map(|(w, d, _)| format!("{w:>7.2} [{d:>6.0}]")).collect::<Vec<_>>().join("")
            );
            if magnetisation == Magnetisation::Diametral {
                eprintln!(
                    "{:<22} {}",
                    "  15-par. (axis unkn.)",
                    row.iter().map(|(_, _, a)| format!("{a:>7.1}         ")).collect::<Vec<_>>().join("")
                );
            }
        }
    }
}

#[test]
fn configuration_reports_polarisation_and_rejects_bad_magnets() {
    let config = Config::defaults();
    let notes = config.assembly.magnet_notes();
    assert_eq!(notes.len(), 2);
    // 2.666 mA·m² in a 2 mm × 1 mm cylinder: J = 4π·10⁻¹ · 2.666 / π = 1.066 T.
    assert!(notes[0].contains("J = 1.066 T") && !notes[0].contains("WARNING"), "{notes:?}");
    let mut strong = config.clone();
    strong.assembly.m1_mam2 = 6.0;
    strong.assembly.m2_mam2 = 5.0;
    assert!(strong.assembly.magnet_notes()[0].contains("WARNING"), "{:?}", strong.assembly.magnet_notes());
    assert_eq!(config.geometry().unwrap().field_model().name(), magtrack_physics::ModelName::Finite);

    let base = magtrack_physics::config::DEFAULTS_TOML;
    let (start, end) = (base.find("[assembly.m1_magnet]").unwrap(), base.find("[reference_pose]").unwrap());
    let without_magnets = format!("{}{}", &base[..start], &base[end..]).replace("model = \"finite\"", "");
    let dipole = Config::from_toml(&without_magnets).unwrap();
    assert_eq!(dipole.geometry().unwrap().field_model().name(), magtrack_physics::ModelName::Dipole);
    let finite_without_shapes = without_magnets.replace("gamma_deg = 20.0", "gamma_deg = 20.0\nmodel = \"finite\"");
    let err = Config::from_toml(&finite_without_shapes).unwrap_err().to_string();
    assert!(err.contains("model") && err.contains("m1_magnet"), "{err}");
    for (bad, needle) in [
        ("length_mm = 1.0", "length_mm = -1.0"),
        ("magnetisation = \"axial\"\n\n[assembly.m2", "magnetisation = \"sideways\"\n\n[assembly.m2"),
        ("magnetisation = \"axial\"\n\n[assembly.m2", "magnetisation = \"diametral\"\n\n[assembly.m2"),
        (
            "magnetisation = \"axial\"\n\n[assembly.m2",
            "magnetisation = \"axial\"\naxis_xi = [1.0, 0.0, 0.0]\n\n[assembly.m2",
        ),
        (
            "magnetisation = \"axial\"\n\n[assembly.m2",
            "magnetisation = \"diametral\"\naxis_xi = [1.0, 0.0, 0.0]\n\n[assembly.m2",
        ),
    ] {
        let text = base.replacen(bad, needle, 1);
        assert_ne!(text, base, "{needle}");
        let err = Config::from_toml(&text).unwrap_err().to_string();
        assert!(err.contains("m1_magnet") || err.contains("magnetisation"), "{needle}: {err}");
    }
}

#[test]
fn the_axial_form_equals_the_general_form() {
    let mut rng = rng(77);
    let shape = Shape::cylinder(2.0, 1.0);
    for _ in 0..100 {
        let m = gaussian_vec(&mut rng).normalize() * 2.666;
        let n = m.normalize();
        let d = gaussian_vec(&mut rng).normalize() * 15.0;
        let general = finite::derivatives(&shape, &n, &m, &d);
        let axial = finite::axial_derivatives(&shape, &m, &d);
        let close = |a: &magtrack_physics::Mat3, b: &magtrack_physics::Mat3| (a - b).norm() <= 1e-12 * b.norm();
        assert!((axial.field - general.field).norm() <= 1e-12 * general.field.norm());
        assert!(close(&axial.by_offset, &general.by_offset));
        // At fixed |m| the direction n moves both the moment (m = |m|n) and the axis; only
        // changes across n are directions (along n the two forms differ off the unit sphere).
        let projector = magtrack_physics::Mat3::identity() - n * n.transpose();
        assert!(close(
            &(axial.by_direction * projector),
            &((general.by_moment * m.norm() + general.by_axis) * projector)
        ));
        assert!(close(&axial.by_moment, &(general.by_moment + general.by_axis * projector / m.norm())));
    }
}
