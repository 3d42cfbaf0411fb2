//! One sample from (sequence, device time): the motion gives the world, the magnets the true
//! field at each sensor's true position (exact cylinders, or point dipoles), the sensor model the
//! reading; averaging N takes N conversions spread evenly over the sample period, each with its
//! own noise, and reports their mean.

use magtrack_physics::magnet::real_triplet;
use magtrack_physics::rotation::quaternion;
use magtrack_physics::{Config, DualDipole, Geometry, Mat3, RealMagnets, Vec3};
use nalgebra::Rotation3;

use crate::motion::{Motion, WorldState};
use crate::room::RoomSpec;
use crate::scenario::{MotionSpec, Scenario, TrueField, Window};
use crate::sensor::SensorModel;
use crate::truth::{TRUTH_FORMAT, TruthFrame, TruthHeader, TruthPose, TruthSensor, rows};

/// Scenario + geometry + sensor model: everything needed to produce samples.
#[derive(Clone, Debug)]
pub struct Sampler {
    motion: Motion,
    /// The configured array (what the simulator reports; the truth's `position_mm`).
    geometry: Geometry,
    /// The real magnets, or `None` for point dipoles.
    real_magnets: Option<RealMagnets>,
    /// Point dipoles on the TRUE sensor positions (configured + position errors): the field is
    /// always computed where the sensors really are.
    dipoles: Geometry,
    /// The true triplet (m1, D, m2) in the NOMINAL intrinsic frame (the motion's U maps it to
    /// the array): the configured structure for ideal magnets.
    moments_nominal_frame: Mat3,
    /// R of the true triplet (its own intrinsic frame), what the truth file records.
    structure: Mat3,
    /// True intrinsic frame → nominal intrinsic frame (I for ideal magnets): the true rotation is
    /// U · this.
    to_nominal: Rotation3<f64>,
    /// Each cylinder's axis in the true intrinsic frame, where the magnets have shapes.
    axes_xi: Option<[Vec3; 2]>,
    magnets: bool,
    pub model: SensorModel,
    scenario_name: String,
    seed: u64,
    calibrated: bool,
    /// The scenario's dropouts (the motion moves the assembly at each).
    dropouts: Vec<Window>,
    /// The room the array moves through, and the array's centre (configured), mm.
    room: Option<RoomSpec>,
    centre_mm: Vec3,
}

/// One sample, measured and true.
#[derive(Clone, Debug)]
pub struct Measurement {
    pub seq: u64,
    pub time_us: u64,
    /// The world at the trigger time.
    pub state: WorldState,
    pub dual: DualDipole,
    /// True field per sensor at its true position, µT: the mean over the conversions.
    pub true_field_ut: Vec<Vec3>,
    /// The reading per sensor, µT, averaged: raw (A·(R·B + o_res) + o + noise) or, calibrated,
    /// R·B + o_res + noise.
    pub reading_ut: Vec<Vec3>,
    /// The ambient field per sensor (the room's, without the magnets), µT, array frame, in a
    /// room; empty without one (every sensor's is then `dual.b_geo_ut`).
    pub ambient_ut: Vec<Vec3>,
}

impl Sampler {
    /// `calibrated`: factory-calibrated sensors (the offline CSV mode: only the residuals), else
    /// factory imperfections and residuals from the seed. The residuals are the same either way.
    pub fn new(scenario: &Scenario, physics: &Config, seed: u64, calibrated: bool) -> anyhow::Result<Sampler> {
        let geometry = physics.geometry()?;
        let nominal = physics.assembly.structure()?;
        let reference = physics.reference_rigid_pose();
        let noise_ut = scenario.sensors.noise_ut.unwrap_or(geometry.noise_ut());
        let model = if calibrated {
            SensorModel::calibrated(&scenario.sensors, geometry.len(), noise_ut, seed)
        } else {
            SensorModel::draw(&scenario.sensors, geometry.len(), noise_ut, seed)
        };
        let motion = Motion::new(&scenario.motion, &reference, &nominal, scenario.sensors.drift_ut_per_min, seed)
            .with_dropouts(&scenario.faults, seed);
        let imperfections = scenario.magnets.imperfections();
        let real = match scenario.magnets.field {
            TrueField::Exact => physics.assembly.real_assembly(&imperfections)?,
            TrueField::Dipole => None,
        };
        let (structure, to_nominal) = match &real {
            Some(real) => (real.structure, real.to_nominal),
            None => real_triplet(&nominal, &imperfections)?,
        };
        let axes_xi = real.as_ref().map(|r| r.axes_xi);
        let real_magnets = real.map(|r| r.magnets);
        let dipoles = Geometry::new(geometry.sensors_mm().to_vec(), geometry.noise_ut())?
            .with_sensors_moved(&model.position_errors_mm())?;
        Ok(Sampler {
            motion,
            real_magnets,
            dipoles,
            geometry,
            moments_nominal_frame: to_nominal.matrix() * structure,
            structure,
            to_nominal,
            axes_xi,
            magnets: !matches!(scenario.motion, MotionSpec::Calibration(_)),
            model,
            scenario_name: scenario.name.clone(),
            seed,
            calibrated,
            dropouts: scenario.faults.dropouts.clone(),
            room: scenario.room.clone(),
            centre_mm: geometry_centre(physics)?,
        })
    }

    /// Whether `t_s` falls in a dropout of the scenario (the board sends nothing).
    pub fn in_dropout(&self, t_s: f64) -> bool {
        self.dropouts.iter().any(|w| w.contains(t_s))
    }

    /// The configured array.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Where the sensors really are (configured + position errors), mm.
    pub fn true_sensors_mm(&self) -> &[Vec3] {
        self.dipoles.sensors_mm()
    }

    /// "exact" (cylinders) or "dipole": what the true field is made of.
    pub fn magnet_field(&self) -> &'static str {
        if self.real_magnets.is_some() { "exact" } else { "dipole" }
    }

    /// Sample `seq` triggered at `time_us`; `averaging` conversions over `period_us`.
    pub fn measure(&mut self, seq: u64, time_us: u64, period_us: f64, averaging: u8) -> Measurement {
        let n = usize::from(averaging.max(1));
        let k = self.geometry.len();
        let mut rng = self.model.noise_rng(seq);
        let mut true_sum = vec![Vec3::zeros(); k];
        let mut reading_sum = vec![Vec3::zeros(); k];
        let mut ambient_sum = vec![Vec3::zeros(); k];
        let t0 = time_us as f64 * 1e-6;
        let mut first = None;
        for j in 0..n {
            let t = t0 + j as f64 * period_us * 1e-6 / n as f64;
            let mut state = self.motion.state(t);
            let mut dual = state.dual(&self.moments_nominal_frame);
            // The true frame is the true triplet's: U_true = U · to_nominal.
            state.rotation *= self.to_nominal;
            // In a room the ambient differs per sensor: the magnets' field alone, plus each
            // sensor's; the truth's b_geo is the room's field at the array's centre.
            let ambient: Vec<Vec3> = match &self.room {
                Some(room) => {
                    let b0 = dual.b_geo_ut;
                    dual.b_geo_ut = room.ambient_ut(&[self.centre_mm], &self.centre_mm, &b0, t)[0];
                    room.ambient_ut(self.dipoles.sensors_mm(), &self.centre_mm, &b0, t)
                }
                None => vec![dual.b_geo_ut; k],
            };
            let magnets_only = DualDipole { b_geo_ut: Vec3::zeros(), ..dual };
            let field: Vec<Vec3> = match &self.real_magnets {
                Some(magnets) => {
                    self.true_sensors_mm().iter().map(|s| magnets.field_ut(&magnets_only, &state.rotation, s)).collect()
                }
                None => self.dipoles.predict(&magnets_only),
            };
            for (s, (b, a)) in field.iter().zip(&ambient).enumerate() {
                let b = &(b + a);
                ambient_sum[s] += a;
                true_sum[s] += b;
                reading_sum[s] += self.model.reading_ut(s, b) + self.model.noise(&mut rng);
            }
            first.get_or_insert((state, dual));
        }
        let (state, dual) = first.expect("at least one conversion");
        let scale = 1.0 / n as f64;
        Measurement {
            seq,
            time_us,
            state,
            dual,
            true_field_ut: true_sum.into_iter().map(|b| b * scale).collect(),
            reading_ut: reading_sum.into_iter().map(|b| b * scale).collect(),
            ambient_ut: match self.room {
                Some(_) => ambient_sum.into_iter().map(|b| b * scale).collect(),
                None => Vec::new(),
            },
        }
    }

    /// The truth file's first line.
    pub fn truth_header(&self) -> TruthHeader {
        TruthHeader {
            format: TRUTH_FORMAT.to_owned(),
            scenario: self.scenario_name.clone(),
            seed: self.seed,
            calibrated: self.calibrated,
            noise_ut: self.model.noise_ut,
            model: "field_ut = the true field at the true position (position_mm + position_error_mm); \
                    b_res = residual_matrix · field_ut + residual_offset_ut (what the factory calibration \
                    leaves); raw_ut = matrix · b_res + offset_ut + noise (live; calibrated: b_res + noise; \
                    σ = noise_ut per conversion, mean of `averaging` conversions); counts = round(raw_ut · \
                    8192 / range_ut) clamped to −8192..=8191"
                .to_owned(),
            sensors: self
                .geometry
                .sensors_mm()
                .iter()
                .zip(self.model.errors.iter().zip(&self.model.residuals))
                .enumerate()
                .map(|(i, (p, (e, r)))| TruthSensor::new(i, p, e, r))
                .collect(),
            structure: rows(&self.structure),
            magnet_axes_xi: self.axes_xi.map(|a| a.map(|v| v.into())),
            magnets: self.magnets,
            magnet_field: self.magnet_field().to_owned(),
        }
    }
}

/// The configured array's centre (the mean sensor position), mm: the room's rest position.
fn geometry_centre(physics: &Config) -> anyhow::Result<Vec3> {
    let geometry = physics.geometry()?;
    Ok(geometry.sensors_mm().iter().sum::<Vec3>() / geometry.len().max(1) as f64)
}

impl Measurement {
    /// The truth line of this sample as sent with these settings.
    pub fn truth(&self, rate_hz: u16, range_ut: u16, averaging: u8, corrupted: bool) -> TruthFrame {
        let q = |r: &Rotation3<f64>| {
            let q = quaternion(r);
            [q.w, q.i, q.j, q.k]
        };
        TruthFrame {
            seq: self.seq,
            time_us: self.time_us,
            t_s: self.time_us as f64 * 1e-6,
            rate_hz,
            range_ut,
            averaging,
            corrupted,
            pose: TruthPose {
                r_mm: self.dual.r_mm.into(),
                b_geo_ut: self.dual.b_geo_ut.into(),
                m1_mam2: self.dual.m1_mam2.into(),
                d_mm: self.dual.d_mm.into(),
                m2_mam2: self.dual.m2_mam2.into(),
                quaternion_wxyz: q(&self.state.rotation),
                array_quaternion_wxyz: q(&self.state.array_rotation),
            },
            field_ut: self.true_field_ut.iter().map(|b| (*b).into()).collect(),
            ambient_ut: self.ambient_ut.iter().map(|a| (*a).into()).collect(),
        }
    }
}
