//! Tracking a stream of samples: lock on the first, warm-start each fit from the previous
//! output, keep the twin labels continuous, and detect a lost lock from the residual.
//!
//! Continuity rule: a warm start, and with it the paper's continuity labels (swap when
//! D₍ₙ₋₁₎·Dₙ < 0), is taken only from a recent, close pose. A gap since the last locked sample
//! beyond [`MAX_GAP_US`] of device time or [`MAX_SEQ_STEP`] sequence numbers (or either going
//! back: a restart) drops the lock before the fit; a warm fit that moved beyond [`MAX_STEP_MM`]
//! or turned beyond [`MAX_TURN_DEG`] from the previous pose is a jump, and the sample is locked
//! afresh. Between unrelated poses the sign of D₍ₙ₋₁₎·Dₙ means nothing, and a warm fit from the
//! previous pose often converges to the twin (a quarter of 300 unrelated poses in a row were
//! labelled the wrong way round without this rule). A fresh lock labels by strength
//! (m1 the stronger); a 15-parameter warm fit whose |m2| exceeds [`STRENGTH_MARGIN`] × |m1| is
//! relabelled, which catches a wrong label that passed the jump test by chance.
//!
//! Lost-lock rule: a warm fit is suspect when its RMS residual exceeds both `lost_factor` × the
//! median of the recent accepted residuals and the absolute `lost_floor_ut`. Real data has a
//! residual floor of calibration and model error well above the sensor noise; comparing with the
//! recent level makes the test blind to that floor, while a wrong minimum (residuals 1–3 orders
//! of magnitude higher) trips it at once. A suspect fit is then compared with a fresh lock of
//! the same sample, and the lower residual wins, so a real change in the data (a magnet moved
//! fast, a disturbance) does not throw away a good track.

use std::collections::VecDeque;

use nalgebra::{Rotation3, SVector};

use crate::ambient::{AmbientModel, DEFAULT_WINDOW_S, GradientEstimator};
use crate::disturbance::{DisturbanceDetector, DisturbanceOptions, normalised_residual};
use crate::fit::{Fit15, FitOptions, FitReport, fit9, fit15, jacobian9, jacobian15, swapped_labels};
use crate::lock::{LockOptions, Locker};
use crate::model::{DualDipole, Geometry, RigidPose};
use crate::rotation::nearest_rotation;
use crate::stats::median;
use crate::structure::{Structure, qr};
use crate::uncertainty::{covariance9, covariance15, std_devs};
use crate::{Mat3, Vec3};

/// Longest interval of device time between a locked sample and the next across which the track
/// continues, µs. The fastest saccades turn the eye at ≈900 °/s: in 50 ms that is the
/// [`MAX_TURN_DEG`] the continuity labels are trusted across. A stream at 20 Sa/s (with the
/// clock's jitter) or slower is therefore locked afresh at most samples (≈1.5 ms each), labelled
/// by strength.
pub const MAX_GAP_US: u64 = 50_000;
/// Largest step of `seq` between a locked sample and the next across which the track continues:
/// 50 ms at the board's fastest rate, 200 Sa/s (at lower rates [`MAX_GAP_US`] is the tighter).
pub const MAX_SEQ_STEP: u64 = 10;
/// Largest move of r between two samples of a continuing track, mm: a lens 12 mm in front of the
/// eye's centre turning [`MAX_TURN_DEG`] moves 9.2 mm.
pub const MAX_STEP_MM: f64 = 10.0;
/// Largest turn of the assembly's frame between two samples of a continuing track, degrees: half
/// the 90° at which D₍ₙ₋₁₎·Dₙ changes sign, and 2.5× the step of the fastest saccade (≈900 °/s)
/// at 50 Sa/s (18°; 9° at 100 Sa/s, 4.5° at 200 Sa/s).
pub const MAX_TURN_DEG: f64 = 45.0;
/// A 15-parameter warm fit is relabelled when |m2| > this × |m1|: a clear contradiction of the
/// labels (the paper's pair is 2:1; fitted moments are good to ≪ 1 %), which magnets of nearly
/// equal strength never reach, so their labels stay with continuity.
pub const STRENGTH_MARGIN: f64 = 1.2;

/// When a sample was taken, for the gap rule: the board's sequence number and time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleTime {
    /// The board's sequence number.
    pub seq: u64,
    /// The board's time of the measurement, µs.
    pub device_time_us: u64,
}

impl SampleTime {
    /// Whether a track may continue from a locked sample at `self` to one at `next`.
    pub fn continues_to(&self, next: &SampleTime) -> bool {
        next.seq >= self.seq
            && next.seq - self.seq <= MAX_SEQ_STEP
            && next.device_time_us.abs_diff(self.device_time_us) <= MAX_GAP_US
    }
}

/// Which model is fitted.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum FitMode {
    /// 15 parameters: r, B_geo, m1, D, m2.
    Full15,
    /// 9 parameters: r, B_geo and the rotation of a known structure.
    Rigid9(Structure),
}

impl FitMode {
    /// 15 or 9.
    pub fn parameters(&self) -> u8 {
        match self {
            FitMode::Full15 => 15,
            FitMode::Rigid9(_) => 9,
        }
    }
}

/// The outcome of one sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Status {
    /// A fit in lock.
    Locked = 0,
    /// No acceptable solution: the lock failed on this sample (it is retried on the next).
    NoLock = 1,
    /// The sample was not fitted: wrong sensor count or a non-finite value.
    InvalidSample = 2,
}

/// The RMS per component of the sample's field about its mean over the sensors, µT: what the
/// magnets add to a uniform ambient field (plus the noise).
pub fn field_spread_ut(sample: &[Vec3]) -> f64 {
    let mean = sample.iter().sum::<Vec3>() / sample.len().max(1) as f64;
    (sample.iter().map(|b| (b - mean).norm_squared()).sum::<f64>() / (3 * sample.len().max(1)) as f64).sqrt()
}

/// Settings of the tracker.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackerOptions {
    /// A warm fit is suspect above this multiple of the recent median residual.
    pub lost_factor: f64,
    /// ... and above this absolute RMS residual, µT.
    pub lost_floor_ut: f64,
    /// Accepted residuals the recent median is taken over.
    pub history: usize,
    /// A lock is accepted only at or below this RMS residual, µT.
    pub max_lock_rms_ut: f64,
    /// A sample is fitted only when its field varies across the array by at least this RMS
    /// about the array's mean field (per component), µT: a uniform field is no magnet in range,
    /// whose fit would otherwise "lock" on vanishing moments at the noise level.
    pub min_magnet_field_ut: f64,
    /// Compute per-parameter standard deviations for every sample.
    pub uncertainties: bool,
    /// Solver settings of the warm fits.
    pub fit: FitOptions,
    /// Settings of the lock.
    pub lock: LockOptions,
    /// Settings of the disturbance flag.
    pub disturbance: DisturbanceOptions,
    /// The ambient field the fits assume ([`crate::ambient`]).
    pub ambient: AmbientModel,
    /// `Gradient`: the forgetting time of its estimate, s.
    pub ambient_window_s: f64,
}

impl TrackerOptions {
    /// Defaults for an array with per-axis noise `noise_ut`.
    pub fn for_noise(noise_ut: f64) -> Self {
        Self {
            lost_factor: 5.0,
            lost_floor_ut: 4.0 * noise_ut,
            history: 64,
            max_lock_rms_ut: 40.0 * noise_ut,
            // Noise alone spreads the sensors by ≈ noise_ut; the assembly at the far end of its
            // range by tens of µT.
            min_magnet_field_ut: 10.0 * noise_ut,
            uncertainties: true,
            fit: FitOptions::default(),
            lock: LockOptions::for_noise(noise_ut),
            disturbance: DisturbanceOptions::default(),
            ambient: AmbientModel::Auto,
            ambient_window_s: DEFAULT_WINDOW_S,
        }
    }
}

/// One tracked sample.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Estimate {
    /// Locked, no lock or invalid sample.
    pub status: Status,
    /// 15 or 9.
    pub parameters: u8,
    /// The state; for 9 parameters, (m1, D, m2) = U⟨R⟩.
    pub pose: DualDipole,
    /// Intrinsic frame → array frame: Q of the QR of M (15) or U (9).
    pub rotation: Rotation3<f64>,
    /// How the fit went.
    pub report: FitReport,
    /// A fresh lock was adopted at this sample (the first, after a lost lock, a gap or a jump).
    pub acquired: bool,
    /// The twin labels of the warm fit were swapped at this sample: to keep D continuous, or
    /// (15 parameters) because the strengths contradicted them.
    pub twin_swapped: bool,
    /// Standard deviations of (r, B_geo, m1, D, m2) (15) — in units mm, µT, mA·m², mm, mA·m².
    pub std15: Option<SVector<f64, 15>>,
    /// Standard deviations of (r, B_geo, φ) (9) — mm, µT, rad (array-frame rotation vector).
    pub std9: Option<SVector<f64, 9>>,
    /// The fit's normalised residual ρ = √(RSS/(N − p))/σ (`disturbance`); NaN unfitted.
    pub residual_sigma: f64,
    /// The residual has stayed above what the noise explains (`disturbance`): the field is not
    /// what the model describes (iron near the array, a gradient, calibration, the magnets).
    pub disturbed: bool,
    /// The ambient gradient taken out of the sample before its fit, µT/m, array frame (`None`:
    /// the uniform model, or `auto` while the data need none).
    pub gradient_ut_per_m: Option<Mat3>,
}

/// The tracking state machine over a stream of samples.
#[derive(Debug, Clone)]
pub struct Tracker {
    geometry: Geometry,
    locker: Locker,
    mode: FitMode,
    options: TrackerOptions,
    previous: Option<DualDipole>,
    previous_rotation: Option<Rotation3<f64>>,
    /// When the previous pose was taken, if the caller said (`update_at`).
    previous_at: Option<SampleTime>,
    /// When the sample being tracked was taken.
    current_at: Option<SampleTime>,
    recent_rms: VecDeque<f64>,
    lock_losses: u64,
    disturbance: DisturbanceDetector,
    /// The ambient gradient's estimate (`Gradient`, `Auto`): the room's, kept across a change
    /// of mode and a relock, forgotten at a sample that could not be locked.
    gradient: Option<GradientEstimator>,
}

impl Tracker {
    /// A tracker for `geometry` in `mode`.
    pub fn new(geometry: &Geometry, mode: FitMode, options: TrackerOptions) -> Self {
        Self {
            geometry: geometry.clone(),
            locker: Locker::new(geometry, options.lock),
            mode,
            options,
            previous: None,
            previous_rotation: None,
            previous_at: None,
            current_at: None,
            recent_rms: VecDeque::with_capacity(options.history),
            lock_losses: 0,
            disturbance: DisturbanceDetector::new(options.disturbance),
            gradient: Self::gradient_estimator(geometry, &options),
        }
    }

    fn gradient_estimator(geometry: &Geometry, options: &TrackerOptions) -> Option<GradientEstimator> {
        let auto = match options.ambient {
            AmbientModel::Uniform => return None,
            AmbientModel::Gradient => false,
            AmbientModel::Auto => true,
        };
        Some(GradientEstimator::new(geometry.sensors_mm(), geometry.noise_ut(), options.ambient_window_s, auto))
    }

    /// The ambient model in use.
    pub fn ambient(&self) -> AmbientModel {
        self.options.ambient
    }

    /// Changes the ambient model (a new gradient estimate starts from zero).
    pub fn set_ambient(&mut self, ambient: AmbientModel) {
        if ambient != self.options.ambient {
            self.options.ambient = ambient;
            self.gradient = Self::gradient_estimator(&self.geometry, &self.options);
        }
    }

    /// The current mode.
    pub fn mode(&self) -> FitMode {
        self.mode
    }

    /// Changes the mode; the track continues from the last output.
    pub fn set_mode(&mut self, mode: FitMode) {
        self.mode = mode;
        self.previous_rotation = None;
    }

    /// Drops the lock: the next sample is locked afresh.
    pub fn reset(&mut self) {
        self.previous = None;
        self.previous_rotation = None;
        self.previous_at = None;
        self.recent_rms.clear();
    }

    /// Whether the tracker holds a lock.
    pub fn is_locked(&self) -> bool {
        self.previous.is_some()
    }

    /// Times a suspect warm fit was replaced by a fresh lock.
    pub fn lock_losses(&self) -> u64 {
        self.lock_losses
    }

    /// Tracks one sample (one field vector per sensor, µT, array frame) of a stream with no
    /// timing: the jump rule applies, the gap rule cannot (see [`Tracker::update_at`]).
    pub fn update(&mut self, sample: &[Vec3]) -> Estimate {
        self.track(sample, None, true)
    }

    /// Tracks one sample taken `at`: after a gap (see [`SampleTime::continues_to`]) since the
    /// last locked sample the lock is dropped and this one is locked afresh.
    pub fn update_at(&mut self, sample: &[Vec3], at: SampleTime) -> Estimate {
        self.track(sample, Some(at), true)
    }

    /// Tracks one sample taken `at` that follows samples the caller chose not to fit (its
    /// latency bound): that step is exempt from the gap rule (the board measured throughout),
    /// but `at` is kept, so the gap rule judges the next sample's step from this one.
    pub fn update_at_after_skipped(&mut self, sample: &[Vec3], at: SampleTime) -> Estimate {
        self.track(sample, Some(at), false)
    }

    fn track(&mut self, sample: &[Vec3], at: Option<SampleTime>, gap_rule: bool) -> Estimate {
        if self.geometry.check_sample(sample).is_err() {
            return self.unfitted(Status::InvalidSample, sample);
        }
        let Some(gradient) = &self.gradient else { return self.track_valid(sample, at, gap_rule) };
        let corrected = gradient.correct(sample, self.geometry.sensors_mm());
        let mut est = self.track_valid(&corrected, at, gap_rule);
        if est.status == Status::Locked {
            let (predicted, jacobian) = match self.mode {
                FitMode::Full15 => (self.geometry.predict(&est.pose), jacobian15(&self.geometry, &est.pose)),
                FitMode::Rigid9(s) => {
                    let rigid = RigidPose { r_mm: est.pose.r_mm, b_geo_ut: est.pose.b_geo_ut, rotation: est.rotation };
                    (self.geometry.predict_rigid(&s, &rigid), jacobian9(&self.geometry, &s, &rigid))
                }
            };
            let residual = nalgebra::DVector::from_iterator(
                3 * corrected.len(),
                corrected.iter().zip(&predicted).flat_map(|(b, p)| (b - p).iter().copied().collect::<Vec<_>>()),
            );
            if let Some(g) = &mut self.gradient {
                g.observe(&residual, &jacobian, at.map(|a| a.device_time_us));
            }
        } else if let Some(g) = &mut self.gradient {
            g.reset();
        }
        est.gradient_ut_per_m = self.gradient.as_ref().and_then(GradientEstimator::applied_ut_per_m);
        est
    }

    /// [`Tracker::track`] of a valid sample (the gradient, if any, taken out).
    fn track_valid(&mut self, sample: &[Vec3], at: Option<SampleTime>, gap_rule: bool) -> Estimate {
        if field_spread_ut(sample) < self.options.min_magnet_field_ut {
            self.reset();
            return self.unfitted(Status::NoLock, sample);
        }
        // An invalid sample above leaves the lock alone: the gap is counted from the last locked one.
        if let (true, Some(now), Some(then)) = (gap_rule, at, self.previous_at)
            && !then.continues_to(&now)
        {
            self.reset();
        }
        self.current_at = at;
        let Some(previous) = self.previous else {
            return match self.fresh(sample) {
                Some(est) if est.report.rms_ut <= self.options.max_lock_rms_ut => self.accept(est, true),
                _ => self.unfitted(Status::NoLock, sample),
            };
        };
        let warm = self.warm(sample, &previous);
        if !self.suspect(&warm) {
            return match self.continued(&warm, &previous, sample) {
                Some(est) => self.accept(est, false),
                None => {
                    let fresh = self.fresh(sample);
                    self.relock(&warm, fresh, sample)
                }
            };
        }
        let fresh = self.fresh(sample);
        match fresh {
            Some(fresh) if fresh.report.rms_ut < 0.5 * warm.report.rms_ut || !warm.pose.is_finite() => {
                self.lock_losses += 1;
                self.recent_rms.clear();
                if fresh.report.rms_ut <= self.options.max_lock_rms_ut {
                    self.accept(fresh, true)
                } else {
                    self.reset();
                    self.unfitted(Status::NoLock, sample)
                }
            }
            _ if warm.pose.is_finite() => match self.continued(&warm, &previous, sample) {
                Some(est) => self.accept(est, false),
                None => self.relock(&warm, fresh, sample),
            },
            _ => {
                self.reset();
                self.unfitted(Status::NoLock, sample)
            }
        }
    }

    /// The warm fit `est` labelled from `previous` — by continuity (15 parameters; a 9-parameter
    /// fit's labels are the structure's), then by strength where that contradicts them by
    /// [`STRENGTH_MARGIN`] — or `None` when it moved or turned beyond what the assembly can
    /// between two samples: then continuity says nothing.
    fn continued(&self, est: &Estimate, previous: &DualDipole, sample: &[Vec3]) -> Option<Estimate> {
        let full = est.parameters == 15;
        let (pose, mut swapped) =
            if full { est.pose.labelled_by_continuity(&previous.d_mm) } else { (est.pose, false) };
        let step_mm = (pose.r_mm - previous.r_mm).norm();
        let turn_rad = match (frame(previous), frame(&pose)) {
            (Some(before), Some(after)) => (before.inverse() * after).angle(),
            _ => std::f64::consts::PI,
        };
        if !(step_mm <= MAX_STEP_MM && turn_rad <= MAX_TURN_DEG.to_radians()) {
            return None;
        }
        // Checked after the jump test: a relabelled pose moves by D, which is no jump.
        swapped ^= full && pose.m2_mam2.norm() > STRENGTH_MARGIN * pose.m1_mam2.norm();
        let mut est = if swapped { self.swapped(est, sample) } else { *est };
        est.twin_swapped = swapped;
        Some(est)
    }

    /// After a jump: the better of the fresh lock of this sample and the warm fit labelled by
    /// strength (the lock's rule), so a lock that misses does not throw away a good fit.
    fn relock(&mut self, warm: &Estimate, fresh: Option<Estimate>, sample: &[Vec3]) -> Estimate {
        let warm = self.by_strength(warm, sample);
        let best = match fresh {
            Some(fresh) if fresh.report.rms_ut <= warm.report.rms_ut || !warm.pose.is_finite() => fresh,
            _ => warm,
        };
        if best.pose.is_finite() && best.report.rms_ut <= self.options.max_lock_rms_ut {
            self.accept(best, true)
        } else {
            self.reset();
            self.unfitted(Status::NoLock, sample)
        }
    }

    /// `est` labelled by strength (15 parameters; 9 as it is).
    fn by_strength(&self, est: &Estimate, sample: &[Vec3]) -> Estimate {
        if est.parameters == 15 && est.pose.labelled_by_strength().1 { self.swapped(est, sample) } else { *est }
    }

    /// The 15-parameter `est` with its labels swapped, refitted where the field model tells the
    /// magnets apart.
    fn swapped(&self, est: &Estimate, sample: &[Vec3]) -> Estimate {
        let refit =
            swapped_labels(&self.geometry, sample, &Fit15 { pose: est.pose, report: est.report }, &self.options.fit);
        Estimate { pose: refit.pose, report: refit.report, ..*est }
    }

    fn suspect(&self, est: &Estimate) -> bool {
        if !est.pose.is_finite() || !est.report.rms_ut.is_finite() {
            return true;
        }
        let mut recent: Vec<f64> = self.recent_rms.iter().copied().collect();
        let level = median(&mut recent).unwrap_or(est.report.rms_ut);
        est.report.rms_ut > self.options.lost_factor * level && est.report.rms_ut > self.options.lost_floor_ut
    }

    /// Adopts a labelled estimate as the new previous pose.
    fn accept(&mut self, mut est: Estimate, acquired: bool) -> Estimate {
        est.acquired = acquired;
        if acquired {
            est.twin_swapped = false;
        }
        if est.parameters == 15 {
            est.rotation = qr(&est.pose.moment_matrix()).map(|d| d.q).unwrap_or_else(Rotation3::identity);
            self.previous_rotation = None;
        } else {
            self.previous_rotation = Some(est.rotation);
        }
        if self.options.uncertainties {
            let sigma = self.geometry.noise_ut();
            match self.mode {
                FitMode::Full15 => est.std15 = covariance15(&self.geometry, &est.pose, sigma).map(|c| std_devs(&c)),
                FitMode::Rigid9(s) => {
                    let rigid = RigidPose { r_mm: est.pose.r_mm, b_geo_ut: est.pose.b_geo_ut, rotation: est.rotation };
                    est.std9 = covariance9(&self.geometry, &s, &rigid, sigma).map(|c| std_devs(&c));
                }
            }
        }
        if self.recent_rms.len() == self.options.history {
            self.recent_rms.pop_front();
        }
        self.recent_rms.push_back(est.report.rms_ut);
        let (components, parameters) = (3 * self.geometry.len(), usize::from(est.parameters));
        est.residual_sigma = normalised_residual(est.report.rms_ut, components, parameters, self.geometry.noise_ut());
        est.disturbed = self.disturbance.update(est.residual_sigma, components.saturating_sub(parameters));
        self.previous = Some(est.pose);
        self.previous_at = self.current_at;
        est
    }

    fn estimate(&self, pose: DualDipole, rotation: Rotation3<f64>, report: FitReport) -> Estimate {
        Estimate {
            status: Status::Locked,
            parameters: self.mode.parameters(),
            pose,
            rotation,
            report,
            acquired: false,
            twin_swapped: false,
            std15: None,
            std9: None,
            residual_sigma: f64::NAN,
            disturbed: self.disturbance.disturbed(),
            gradient_ut_per_m: None,
        }
    }

    fn warm(&self, sample: &[Vec3], previous: &DualDipole) -> Estimate {
        match self.mode {
            FitMode::Full15 => {
                let fit = fit15(&self.geometry, sample, previous, &self.options.fit);
                self.estimate(fit.pose, Rotation3::identity(), fit.report)
            }
            FitMode::Rigid9(s) => {
                let rotation =
                    self.previous_rotation.or_else(|| rotation_of(previous, &s.r)).unwrap_or_else(Rotation3::identity);
                let guess = RigidPose { r_mm: previous.r_mm, b_geo_ut: previous.b_geo_ut, rotation };
                self.rigid(sample, &s, &guess)
            }
        }
    }

    fn rigid(&self, sample: &[Vec3], structure: &Structure, guess: &RigidPose) -> Estimate {
        let fit = fit9(&self.geometry, sample, structure, guess, &self.options.fit);
        self.estimate(fit.pose.to_dual(&structure.r), fit.pose.rotation, fit.report)
    }

    fn fresh(&self, sample: &[Vec3]) -> Option<Estimate> {
        let lock = self.locker.lock(sample);
        if !lock.fit.pose.is_finite() {
            return None;
        }
        Some(match self.mode {
            FitMode::Full15 => self.estimate(lock.fit.pose, Rotation3::identity(), lock.fit.report),
            FitMode::Rigid9(s) => {
                let rotation = rotation_of(&lock.fit.pose, &s.r)?;
                let guess = RigidPose { r_mm: lock.fit.pose.r_mm, b_geo_ut: lock.fit.pose.b_geo_ut, rotation };
                self.rigid(sample, &s, &guess)
            }
        })
    }

    fn unfitted(&self, status: Status, sample: &[Vec3]) -> Estimate {
        let zero = Vec3::zeros();
        let ss: f64 = sample.iter().map(|b| b.norm_squared()).sum();
        Estimate {
            status,
            parameters: self.mode.parameters(),
            pose: DualDipole { r_mm: zero, b_geo_ut: zero, m1_mam2: zero, d_mm: zero, m2_mam2: zero },
            rotation: Rotation3::identity(),
            report: FitReport {
                rms_ut: (ss / (3 * sample.len().max(1)) as f64).sqrt(),
                iterations: 0,
                evaluations: 0,
                converged: false,
            },
            acquired: false,
            twin_swapped: false,
            std15: None,
            std9: None,
            residual_sigma: f64::NAN,
            disturbed: self.disturbance.disturbed(),
            gradient_ut_per_m: None,
        }
    }
}

/// The state's frame: Q of the QR of M (U itself for U·⟨R⟩, ⟨R⟩ upper triangular).
fn frame(pose: &DualDipole) -> Option<Rotation3<f64>> {
    qr(&pose.moment_matrix()).map(|d| d.q)
}

/// The rotation U with M ≈ U·R for a 15-parameter state and structure R.
pub fn rotation_of(pose: &DualDipole, structure: &Mat3) -> Option<Rotation3<f64>> {
    nearest_rotation(&(pose.moment_matrix() * structure.try_inverse()?))
}
