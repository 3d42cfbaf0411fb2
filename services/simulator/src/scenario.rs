//! Scenario files: what moves (`[motion]`), how the sensors err (`[sensors]`) and which faults
//! happen (`[faults]`), parsed from TOML; the built-in presets are the files in `scenarios/`.

use std::path::Path;

use anyhow::{Context, bail};
use magtrack_physics::Imperfection;
use serde::{Deserialize, Serialize};

use crate::room::RoomSpec;

/// Names of the built-in presets, in `--scenario` order.
pub const PRESETS: [&str; 9] =
    ["static", "circular", "helical", "eye", "calibration", "refine", "refine-eye", "eye-real-magnets", "eye-room"];

/// The TOML text of a built-in preset.
pub fn preset_toml(name: &str) -> Option<&'static str> {
    Some(match name {
        "static" => include_str!("../scenarios/static.toml"),
        "circular" => include_str!("../scenarios/circular.toml"),
        "helical" => include_str!("../scenarios/helical.toml"),
        "eye" => include_str!("../scenarios/eye.toml"),
        "calibration" => include_str!("../scenarios/calibration.toml"),
        "refine" => include_str!("../scenarios/refine.toml"),
        "refine-eye" => include_str!("../scenarios/refine-eye.toml"),
        "eye-real-magnets" => include_str!("../scenarios/eye-real-magnets.toml"),
        "eye-room" => include_str!("../scenarios/eye-room.toml"),
        _ => return None,
    })
}

/// A whole scenario file.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Free-form name, copied into the truth file.
    #[serde(default = "default_name")]
    pub name: String,
    pub motion: MotionSpec,
    #[serde(default)]
    pub sensors: SensorSpec,
    #[serde(default)]
    pub faults: FaultSpec,
    #[serde(default)]
    pub magnets: MagnetFieldSpec,
    /// The room the array moves through: head motion, gradient, magnetised objects.
    #[serde(default)]
    pub room: Option<RoomSpec>,
}

/// `[magnets]`: how the magnets' true field is computed.
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MagnetFieldSpec {
    /// `exact` (default): each magnet the exact field of its cylinder (the geometry's
    /// `[assembly.m1_magnet]` and `[assembly.m2_magnet]`; point dipoles where the geometry has no
    /// shapes); `dipole`: point dipoles always.
    #[serde(default)]
    pub field: TrueField,
    /// m1's magnetisation as made: tilt off its nominal direction (an axial magnet's cylinder
    /// axis) and strength factor; absent: ideal.
    #[serde(default)]
    pub m1: Imperfection,
    /// m2's.
    #[serde(default)]
    pub m2: Imperfection,
}

impl MagnetFieldSpec {
    /// Both magnets' imperfections, m1's first.
    pub fn imperfections(&self) -> [Imperfection; 2] {
        [self.m1, self.m2]
    }
}

/// The true field of the magnets.
#[derive(Clone, Copy, Debug, Default, Deserialize, Serialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TrueField {
    /// Uniformly magnetised cylinders, exactly.
    #[default]
    Exact,
    /// Point dipoles.
    Dipole,
}

fn default_name() -> String {
    "custom".to_owned()
}

impl Scenario {
    /// A built-in preset by name.
    pub fn preset(name: &str) -> anyhow::Result<Scenario> {
        let text = preset_toml(name)
            .with_context(|| format!("no built-in scenario {name:?}; the presets are {}", PRESETS.join(", ")))?;
        Scenario::from_toml(text).with_context(|| format!("built-in scenario {name}"))
    }

    /// A preset name or a path to a TOML file.
    pub fn load(name_or_path: &str) -> anyhow::Result<Scenario> {
        if preset_toml(name_or_path).is_some() {
            return Scenario::preset(name_or_path);
        }
        let path = Path::new(name_or_path);
        if !path.exists() {
            bail!("{name_or_path:?} is neither a built-in scenario ({}) nor a file", PRESETS.join(", "));
        }
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Scenario::from_toml(&text).with_context(|| format!("in {}", path.display()))
    }

    /// Parses and checks scenario TOML.
    pub fn from_toml(text: &str) -> anyhow::Result<Scenario> {
        let scenario: Scenario = toml::from_str(text)?;
        scenario.validate()?;
        Ok(scenario)
    }

    /// Checks the ranges of every number.
    pub fn validate(&self) -> anyhow::Result<()> {
        let s = &self.sensors;
        if let Some(n) = s.noise_ut {
            ensure_range("sensors.noise_ut", n, 0.0, 100.0)?;
        }
        ensure_range("sensors.offset_max_ut", s.offset_max_ut, 0.0, 1000.0)?;
        ensure_range("sensors.gain_max", s.gain_max, 0.0, 0.5)?;
        ensure_range("sensors.misalignment_max_deg", s.misalignment_max_deg, 0.0, 20.0)?;
        ensure_range("sensors.drift_ut_per_min", s.drift_ut_per_min, 0.0, 100.0)?;
        ensure_range("sensors.residual_gain_sd", s.residual_gain_sd, 0.0, 0.1)?;
        ensure_range("sensors.residual_offset_sd_ut", s.residual_offset_sd_ut, 0.0, 100.0)?;
        ensure_range("sensors.residual_misalignment_sd_deg", s.residual_misalignment_sd_deg, 0.0, 10.0)?;
        ensure_range("sensors.position_sd_mm", s.position_sd_mm, 0.0, 5.0)?;
        if let Some(room) = &self.room {
            room.validate()?;
        }
        self.magnets.m1.validate("magnets.m1")?;
        self.magnets.m2.validate("magnets.m2")?;
        let f = &self.faults;
        ensure_range("faults.drop_rate", f.drop_rate, 0.0, 1.0)?;
        ensure_range("faults.corrupt_byte_rate", f.corrupt_byte_rate, 0.0, 1.0)?;
        ensure_range("faults.dropout_shift_mm", f.dropout_shift_mm, 0.0, 10.0)?;
        ensure_range("faults.dropout_turn_deg", f.dropout_turn_deg, 0.0, 180.0)?;
        for w in f.stalls.iter().chain(&f.disconnects).chain(&f.dropouts) {
            ensure_range("faults window at_s", w.at_s, 0.0, 1e9)?;
            ensure_range("faults window duration_s", w.duration_s, 0.0, 1e6)?;
        }
        match &self.motion {
            MotionSpec::Static => {}
            MotionSpec::Circular(r) | MotionSpec::Helical(r) => {
                ensure_range("motion.speed_deg_s", r.speed_deg_s, -10_000.0, 10_000.0)?;
                ensure_range("motion.axis_tilt_deg", r.axis_tilt_deg, 0.0, 90.0)?;
                ensure_range("motion.travel_mm", r.travel_mm, 0.0, 100.0)?;
                if let Some(p) = r.pitch_mm {
                    ensure_range("motion.pitch_mm", p, -100.0, 100.0)?;
                }
            }
            MotionSpec::Eye(e) => {
                ensure_range("motion.eye_radius_mm", e.eye_radius_mm, 0.0, 100.0)?;
                ensure_range("motion.fixation_min_s", e.fixation_min_s, 0.0, 100.0)?;
                ensure_range("motion.fixation_max_s", e.fixation_max_s, e.fixation_min_s, 100.0)?;
                ensure_range("motion.amplitude_min_deg", e.amplitude_min_deg, 0.0, 90.0)?;
                ensure_range("motion.amplitude_max_deg", e.amplitude_max_deg, e.amplitude_min_deg, 90.0)?;
                ensure_range("motion.eccentricity_max_deg", e.eccentricity_max_deg, 0.0, 90.0)?;
                ensure_range("motion.peak_velocity_deg_s", e.peak_velocity_deg_s, 1.0, 10_000.0)?;
                ensure_range("motion.main_sequence_deg", e.main_sequence_deg, 0.01, 1000.0)?;
                ensure_range("motion.torsion_amplitude_deg", e.torsion_amplitude_deg, 0.0, 90.0)?;
                ensure_range("motion.torsion_hz", e.torsion_hz, 0.0, 100.0)?;
            }
            MotionSpec::Calibration(c) => {
                ensure_range("motion.field_ut", c.field_ut, 0.0, 1000.0)?;
                for r in c.rates_deg_s {
                    ensure_range("motion.rates_deg_s", r, -1000.0, 1000.0)?;
                }
            }
        }
        Ok(())
    }
}

fn ensure_range(what: &str, v: f64, lo: f64, hi: f64) -> anyhow::Result<()> {
    if !(v.is_finite() && v >= lo && v <= hi) {
        bail!("{what} = {v}: must be a number within {lo}..={hi}");
    }
    Ok(())
}

/// `[motion]`: the kind of motion and its parameters (`kind = "static" | "circular" | …`).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum MotionSpec {
    /// At rest at the reference pose.
    Static,
    /// Motor rotation about a fixed axis (pitch 0 unless given).
    Circular(RotorSpec),
    /// Motor rotation on a threaded axis (pitch 1 mm unless given), back and forth.
    Helical(RotorSpec),
    /// Fixations, saccades and torsion about an eyeball centre.
    Eye(EyeSpec),
    /// No magnets; the array tumbles in a uniform field.
    Calibration(TumbleSpec),
}

impl MotionSpec {
    /// The `kind` string.
    pub fn kind(&self) -> &'static str {
        match self {
            MotionSpec::Static => "static",
            MotionSpec::Circular(_) => "circular",
            MotionSpec::Helical(_) => "helical",
            MotionSpec::Eye(_) => "eye",
            MotionSpec::Calibration(_) => "calibration",
        }
    }
}

/// A motor turning the assembly about an axis near z.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RotorSpec {
    /// Angular speed, °/s (sign = sense of rotation about the axis).
    pub speed_deg_s: f64,
    /// Angle between the axis and z, degrees.
    pub axis_tilt_deg: f64,
    /// Direction of the tilt in the xy plane (from x towards y), degrees.
    pub axis_tilt_azimuth_deg: f64,
    /// Point of the axis relative to m1's reference position, mm.
    pub pivot_offset_mm: [f64; 3],
    /// Advance along the axis per turn, mm: 0 for circular, 1 for helical by default.
    pub pitch_mm: Option<f64>,
    /// Helical sweep length, mm: the motor reverses after travel_mm / pitch turns, so the
    /// assembly stays within ±travel_mm/2 of the reference along the axis.
    pub travel_mm: f64,
}

impl Default for RotorSpec {
    fn default() -> Self {
        RotorSpec {
            speed_deg_s: 60.0,
            axis_tilt_deg: 3.0,
            axis_tilt_azimuth_deg: 30.0,
            pivot_offset_mm: [1.5, -1.0, 0.0],
            pitch_mm: None,
            travel_mm: 4.0,
        }
    }
}

/// Eye-like motion about an eyeball centre behind the assembly.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct EyeSpec {
    /// Distance of the eyeball centre behind (+z) the midpoint of the magnets, mm.
    pub eye_radius_mm: f64,
    pub fixation_min_s: f64,
    pub fixation_max_s: f64,
    pub amplitude_min_deg: f64,
    pub amplitude_max_deg: f64,
    /// Largest angle between the gaze and the primary (reference) gaze, degrees.
    pub eccentricity_max_deg: f64,
    /// Asymptotic peak velocity V of the main sequence Vp = V·(1 − exp(−A/A0)), °/s.
    pub peak_velocity_deg_s: f64,
    /// A0 of the main sequence, degrees.
    pub main_sequence_deg: f64,
    /// Torsional oscillation about the current gaze axis: amplitude (degrees) and frequency.
    pub torsion_amplitude_deg: f64,
    pub torsion_hz: f64,
}

impl Default for EyeSpec {
    fn default() -> Self {
        EyeSpec {
            eye_radius_mm: 12.0,
            fixation_min_s: 0.2,
            fixation_max_s: 1.0,
            amplitude_min_deg: 1.0,
            amplitude_max_deg: 15.0,
            eccentricity_max_deg: 15.0,
            peak_velocity_deg_s: 600.0,
            main_sequence_deg: 7.0,
            torsion_amplitude_deg: 1.0,
            torsion_hz: 0.5,
        }
    }
}

/// The array tumbling in a uniform field, magnets absent.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct TumbleSpec {
    /// |B| of the uniform field, µT (direction: the reference B_geo).
    pub field_ut: f64,
    /// Rates ω1, ω2 of the array rotation Rz(ω1 t)·Rx(ω2 t), °/s.
    pub rates_deg_s: [f64; 2],
}

impl Default for TumbleSpec {
    fn default() -> Self {
        TumbleSpec { field_ut: 48.0, rates_deg_s: [10.0, 6.18] }
    }
}

/// `[sensors]`: noise, per-sensor imperfections (drawn from the seed), the residuals the factory
/// calibration does not know (Gaussian, their own random stream) and ambient drift.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SensorSpec {
    /// Per-axis Gaussian noise σ of one conversion, µT; the geometry's `noise_ut` if absent.
    pub noise_ut: Option<f64>,
    /// Offsets uniform in ±offset_max_ut per axis.
    pub offset_max_ut: f64,
    /// Gains uniform in 1 ± gain_max per axis.
    pub gain_max: f64,
    /// Off-diagonal coupling uniform in ±sin(misalignment_max_deg).
    pub misalignment_max_deg: f64,
    /// Largest rate of change of the ambient drift, µT/min.
    pub drift_ut_per_min: f64,
    /// Residual gain error σ per axis, relative (0.002 = 0.2 %): diagonal of R = 1 + N(0, σ).
    pub residual_gain_sd: f64,
    /// Residual offset σ per axis, µT.
    pub residual_offset_sd_ut: f64,
    /// Residual misalignment σ, degrees: each off-diagonal entry of R is N(0, σ in radians).
    pub residual_misalignment_sd_deg: f64,
    /// σ per axis of each sensor's true position minus its configured position, mm.
    pub position_sd_mm: f64,
    /// The seed of the board (its imperfections, residuals and serial number); `--seed` if
    /// absent. Two sessions of one board are two runs with this equal and `--seed` different.
    pub board_seed: Option<u64>,
}

impl Default for SensorSpec {
    fn default() -> Self {
        SensorSpec {
            noise_ut: None,
            offset_max_ut: 2.0,
            gain_max: 0.03,
            misalignment_max_deg: 1.0,
            drift_ut_per_min: 0.1,
            residual_gain_sd: 0.0,
            residual_offset_sd_ut: 0.0,
            residual_misalignment_sd_deg: 0.0,
            position_sd_mm: 0.0,
            board_seed: None,
        }
    }
}

/// `[faults]`: link faults of the live board (the offline CSV mode ignores them, except dropouts:
/// it leaves their samples out and moves the assembly as the live board does).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct FaultSpec {
    /// Probability that a sample is produced (sequence +1) but not sent.
    pub drop_rate: f64,
    /// Probability per byte on the wire (board → host) of being replaced by another value.
    pub corrupt_byte_rate: f64,
    /// Windows in which the board sends nothing (samples dropped, replies delayed).
    pub stalls: Vec<Window>,
    /// Windows in which the pty is gone; a new one appears at the end.
    pub disconnects: Vec<Window>,
    /// Windows in which the board sends nothing, as a stall, and after which the assembly is
    /// elsewhere (a blink, the lens taken off and put back): from each window's start the motion
    /// runs on a displaced reference pose (`dropout_shift_mm`, `dropout_turn_deg`).
    pub dropouts: Vec<Window>,
    /// Largest shift of m1 per axis at a dropout, mm (uniform in ±this, from the reference).
    pub dropout_shift_mm: f64,
    /// Largest turn of the assembly about m1 at a dropout, degrees (random axis, angle uniform in
    /// 0–this; 180: any orientation).
    pub dropout_turn_deg: f64,
}

impl Default for FaultSpec {
    fn default() -> Self {
        FaultSpec {
            drop_rate: 0.0,
            corrupt_byte_rate: 0.0,
            stalls: Vec::new(),
            disconnects: Vec::new(),
            dropouts: Vec::new(),
            dropout_shift_mm: 2.0,
            dropout_turn_deg: 180.0,
        }
    }
}

impl FaultSpec {
    /// Whether the board sends nothing at `t_s` (a stall or a dropout).
    pub fn silent(&self, t_s: f64) -> bool {
        self.stalls.iter().chain(&self.dropouts).any(|w| w.contains(t_s))
    }
}

/// A time window in device time (seconds since the simulator's power-up).
#[derive(Clone, Copy, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Window {
    pub at_s: f64,
    pub duration_s: f64,
}

impl Window {
    /// Parses `AT:DURATION` (seconds), the form of the `--stall` / `--disconnect` flags.
    pub fn parse(text: &str) -> Result<Window, String> {
        let (a, d) = text.split_once(':').ok_or_else(|| format!("{text:?}: expected AT_S:DURATION_S"))?;
        let at_s: f64 = a.trim().parse().map_err(|_| format!("{a:?} is not a number of seconds"))?;
        let duration_s: f64 = d.trim().parse().map_err(|_| format!("{d:?} is not a number of seconds"))?;
        if !(at_s.is_finite() && at_s >= 0.0 && duration_s.is_finite() && duration_s >= 0.0) {
            return Err(format!("{text:?}: both times must be non-negative"));
        }
        Ok(Window { at_s, duration_s })
    }

    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.at_s && t_s < self.at_s + self.duration_s
    }

    pub fn end_s(&self) -> f64 {
        self.at_s + self.duration_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_parses() {
        // The refine presets are a board (the [sensors] residuals) on an existing motion kind.
        let kinds = [
            ("static", "static"),
            ("circular", "circular"),
            ("helical", "helical"),
            ("eye", "eye"),
            ("calibration", "calibration"),
            ("refine", "helical"),
            ("refine-eye", "eye"),
            ("eye-real-magnets", "eye"),
            ("eye-room", "eye"),
        ];
        assert_eq!(kinds.map(|(name, _)| name), PRESETS);
        for (name, kind) in kinds {
            let s = Scenario::preset(name).unwrap();
            assert_eq!(s.motion.kind(), kind, "{name}");
            assert_eq!(s.name, name);
        }
    }

    #[test]
    fn magnets_default_to_ideal_and_are_checked() {
        for name in ["static", "circular", "helical", "eye", "calibration", "refine", "refine-eye"] {
            let m = Scenario::preset(name).unwrap().magnets;
            assert_eq!(m.imperfections(), [Imperfection::IDEAL; 2], "{name}");
        }
        let real = Scenario::preset("eye-real-magnets").unwrap().magnets;
        assert_eq!(real.m1, Imperfection { tilt_deg: 2.5, tilt_azimuth_deg: 30.0, strength: 1.035 });
        assert_eq!(real.m2.tilt_deg, 3.0);
        for (key, bad) in [("tilt_deg", "-1"), ("tilt_deg", "31"), ("tilt_azimuth_deg", "400"), ("strength", "2")] {
            let text = format!("[motion]\nkind = \"static\"\n[magnets]\nm2 = {{ {key} = {bad} }}\n");
            let err = Scenario::from_toml(&text).unwrap_err();
            assert!(format!("{err:#}").contains(key) && format!("{err:#}").contains("magnets.m2"), "{err:#}");
        }
        let err = Scenario::from_toml("[motion]\nkind = \"static\"\n[magnets]\nm1 = { tilt = 1 }\n").unwrap_err();
        assert!(format!("{err:#}").contains("tilt"), "{err:#}");
    }

    #[test]
    fn residuals_default_to_zero_and_are_checked() {
        for name in ["static", "circular", "helical", "eye", "calibration"] {
            let s = Scenario::preset(name).unwrap().sensors;
            let sds = [s.residual_gain_sd, s.residual_offset_sd_ut, s.residual_misalignment_sd_deg, s.position_sd_mm];
            assert_eq!(sds, [0.0; 4], "{name}");
        }
        let refine = Scenario::preset("refine").unwrap().sensors;
        assert_eq!(refine, Scenario::preset("refine-eye").unwrap().sensors, "one board in both presets");
        assert_eq!(refine.residual_gain_sd, 0.002);
        assert_eq!(refine.residual_offset_sd_ut, 0.05);
        assert_eq!(refine.residual_misalignment_sd_deg, 0.2);
        assert_eq!(refine.position_sd_mm, 0.0);
        for (key, bad) in [
            ("residual_gain_sd", "0.2"),
            ("residual_offset_sd_ut", "-1"),
            ("residual_misalignment_sd_deg", "11"),
            ("position_sd_mm", "6"),
        ] {
            let err =
                Scenario::from_toml(&format!("[motion]\nkind = \"static\"\n[sensors]\n{key} = {bad}\n")).unwrap_err();
            assert!(format!("{err:#}").contains(key), "{err:#}");
        }
        let ok = Scenario::from_toml("[motion]\nkind = \"static\"\n[sensors]\nposition_sd_mm = 0.1\n").unwrap();
        assert_eq!(ok.sensors.position_sd_mm, 0.1);
    }

    #[test]
    fn unknown_fields_are_refused() {
        let err = Scenario::from_toml("[motion]\nkind = \"helical\"\nspeed = 3\n").unwrap_err();
        assert!(format!("{err:#}").contains("speed"), "{err:#}");
        assert!(Scenario::from_toml("[motion]\nkind = \"wobble\"\n").is_err());
        assert!(Scenario::from_toml("[motion]\nkind = \"static\"\n[faults]\ndrop_rate = 2\n").is_err());
    }

    #[test]
    fn faults_parse() {
        let s = Scenario::from_toml(
            "[motion]\nkind = \"static\"\n[faults]\ndrop_rate = 0.01\nstalls = [{ at_s = 1, duration_s = 0.5 }]\n",
        )
        .unwrap();
        assert_eq!(s.faults.stalls, vec![Window { at_s: 1.0, duration_s: 0.5 }]);
        assert_eq!(Window::parse("2.5:1").unwrap(), Window { at_s: 2.5, duration_s: 1.0 });
        assert!(Window::parse("2.5").is_err());
    }
}
