//! Pose smoothing with the One-Euro filter (Casiez, Roussel & Vogel, "1 € Filter: A Simple
//! Speed-based Low-pass Filter for Noisy Input in Interactive Systems", CHI 2012): position in
//! R³, orientation on SO(3) (tangent-space steps), gaze on the unit sphere and torsion as an angle.

use std::f64::consts::PI;

use nalgebra::{Quaternion, UnitQuaternion};
use serde::{Deserialize, Serialize};

use crate::Vec3;
use crate::error::{Error, invalid};

/// Which filter, and its parameters. Serialised flat: `{"kind": "off"}` or
/// `{"kind": "one_euro", "min_cutoff_hz": 2.0, "beta": 0.5, "d_cutoff_hz": 2.0}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
pub struct FilterSettings {
    /// The filter and its parameters.
    #[serde(flatten)]
    pub kind: FilterKind,
}

/// The filters.
// The schema's bounds are `MIN_CUTOFF_HZ`, `BETA` and `D_CUTOFF_HZ` written out (the attributes
// take literals; the gateway's tests compare them).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "openapi", derive(utoipa::ToSchema))]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum FilterKind {
    /// Every sample passes through unchanged.
    Off,
    /// The One-Euro filter: a first-order low-pass whose cutoff is
    /// `min_cutoff_hz + beta · |filtered speed|`, the speed low-passed at `d_cutoff_hz`.
    OneEuro {
        /// Cutoff at rest, Hz (0.01–100): lower smooths fixations more and lags slow motion more.
        #[serde(default = "default_min_cutoff_hz")]
        #[cfg_attr(feature = "openapi", schema(minimum = 0.01, maximum = 100.0, default = 2.0))]
        min_cutoff_hz: f64,
        /// Cutoff gained per unit of speed (0–100): Hz per mm/s (= per mm) for the position,
        /// Hz per rad/s (= per rad) for orientation, gaze and torsion. Higher follows fast motion
        /// (saccades) with less lag and lets more noise through while moving.
        #[serde(default = "default_beta")]
        #[cfg_attr(feature = "openapi", schema(minimum = 0.0, maximum = 100.0, default = 17.0))]
        beta: f64,
        /// Cutoff of the low-pass on the speed, Hz (0.01–100).
        #[serde(default = "default_d_cutoff_hz")]
        #[cfg_attr(feature = "openapi", schema(minimum = 0.01, maximum = 100.0, default = 45.0))]
        d_cutoff_hz: f64,
    },
}

/// Defaults tuned on eye-like motion at 200 Sa/s (fixations with 0.02–0.05° noise, saccades of
/// 5–20° at up to ≈ 900 °/s): a high `beta` because the speed must open the filter within the
/// first 5–10 ms of a 22–47 ms saccade (the shortest, 4–5 samples, set it: at beta 10 their peak
/// velocity came out 14 % low), a quick speed low-pass (`d_cutoff_hz`) for the same reason, both
/// as high as the fixation noise target (≤ 1/3 of the raw, torsion the binding one) allows;
/// `min_cutoff_hz` to follow slow torsion. See tests/physics/filter.rs for the figures they give.
pub const DEFAULT_MIN_CUTOFF_HZ: f64 = 2.0;
/// See [`DEFAULT_MIN_CUTOFF_HZ`].
pub const DEFAULT_BETA: f64 = 17.0;
/// See [`DEFAULT_MIN_CUTOFF_HZ`].
pub const DEFAULT_D_CUTOFF_HZ: f64 = 45.0;
/// The range of `min_cutoff_hz`, Hz.
pub const MIN_CUTOFF_HZ: (f64, f64) = (0.01, 100.0);
/// The range of `beta`, per mm (position) or per rad (orientation).
pub const BETA: (f64, f64) = (0.0, 100.0);
/// The range of `d_cutoff_hz`, Hz.
pub const D_CUTOFF_HZ: (f64, f64) = (0.01, 100.0);

fn default_min_cutoff_hz() -> f64 {
    DEFAULT_MIN_CUTOFF_HZ
}
fn default_beta() -> f64 {
    DEFAULT_BETA
}
fn default_d_cutoff_hz() -> f64 {
    DEFAULT_D_CUTOFF_HZ
}

impl Default for FilterKind {
    /// The One-Euro filter with the tuned defaults.
    fn default() -> Self {
        FilterKind::OneEuro {
            min_cutoff_hz: DEFAULT_MIN_CUTOFF_HZ,
            beta: DEFAULT_BETA,
            d_cutoff_hz: DEFAULT_D_CUTOFF_HZ,
        }
    }
}

impl FilterSettings {
    /// No filtering.
    pub fn off() -> Self {
        Self { kind: FilterKind::Off }
    }

    /// The One-Euro filter with these parameters (not validated: see [`Self::validate`]).
    pub fn one_euro(min_cutoff_hz: f64, beta: f64, d_cutoff_hz: f64) -> Self {
        Self { kind: FilterKind::OneEuro { min_cutoff_hz, beta, d_cutoff_hz } }
    }

    /// The settings of a JSON document (`PUT /api/v1/tracker/filter`), checked: `kind` must be
    /// one of the names (serde alone also takes a variant's index, `"kind": 0`), every
    /// parameter within its range. The tracker and the gateway both read the document so.
    pub fn from_json(doc: serde_json::Value) -> Result<Self, Error> {
        const EXPECTED: &str =
            r#"expected {"kind": "off"} or {"kind": "one_euro", "min_cutoff_hz", "beta", "d_cutoff_hz"}"#;
        match doc.get("kind") {
            Some(serde_json::Value::String(_)) => {}
            Some(other) => return Err(invalid("filter.kind", format!("{other} is not a filter's name; {EXPECTED}"))),
            None => return Err(invalid("filter.kind", format!("missing; {EXPECTED}"))),
        }
        let settings: Self = serde_json::from_value(doc).map_err(|e| invalid("filter", format!("{e}; {EXPECTED}")))?;
        settings.validate()?;
        Ok(settings)
    }

    /// Checks every parameter against its range; the error names the field.
    pub fn validate(&self) -> Result<(), Error> {
        if let FilterKind::OneEuro { min_cutoff_hz, beta, d_cutoff_hz } = self.kind {
            check("filter.min_cutoff_hz", min_cutoff_hz, MIN_CUTOFF_HZ, "Hz")?;
            check("filter.beta", beta, BETA, "per mm (position) or per rad (orientation)")?;
            check("filter.d_cutoff_hz", d_cutoff_hz, D_CUTOFF_HZ, "Hz")?;
        }
        Ok(())
    }

    fn params(&self) -> Option<Params> {
        match self.kind {
            FilterKind::Off => None,
            FilterKind::OneEuro { min_cutoff_hz, beta, d_cutoff_hz } => {
                Some(Params { min_cutoff_hz, beta, d_cutoff_hz })
            }
        }
    }
}

fn check(what: &'static str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<(), Error> {
    // `!(..)` so that NaN fails too.
    if !(v >= lo && v <= hi) {
        return Err(invalid(what, format!("{v} is outside the allowed range {lo}–{hi} ({unit})")));
    }
    Ok(())
}

#[derive(Clone, Copy, Debug)]
struct Params {
    min_cutoff_hz: f64,
    beta: f64,
    d_cutoff_hz: f64,
}

/// The smoothing factor of a first-order low-pass at cutoff `fc_hz` for a step `te_s`:
/// α = 1 / (1 + τ/Tₑ), τ = 1/(2π f_c) (Casiez et al. 2012).
#[inline]
fn alpha(fc_hz: f64, te_s: f64) -> f64 {
    1.0 / (1.0 + 1.0 / (2.0 * PI * fc_hz * te_s))
}

/// The One-Euro core on a tangent vector: given the step `delta` from the previous filtered
/// value to the raw one (in whatever space), returns the fraction α of it to take, after
/// updating the low-passed velocity `dx`. The speed is measured against the previous *filtered*
/// value, as in the paper's pseudocode, so a lagging output raises the cutoff.
#[inline]
fn one_euro_step(p: &Params, te_s: f64, delta: &Vec3, dx: &mut Vec3) -> f64 {
    let ad = alpha(p.d_cutoff_hz, te_s);
    // The velocity is smoothed as a vector, not its norm: noise averages out in a vector, while
    // the norm of noise has a positive mean that would keep the cutoff up during fixations.
    *dx += (delta / te_s - *dx) * ad;
    alpha(p.min_cutoff_hz + p.beta * dx.norm(), te_s)
}

/// Time bookkeeping shared by the filters: the step from the device time.
#[derive(Clone, Copy, Debug, Default)]
struct Clock {
    t_prev_us: Option<u64>,
}

impl Clock {
    /// The step in seconds, or `None` on the first sample or when time does not increase (a
    /// device restart or reordered samples: the caller then passes the sample through and
    /// starts over from it).
    #[inline]
    fn step(&mut self, t_us: u64) -> Option<f64> {
        let prev = self.t_prev_us.replace(t_us)?;
        (t_us > prev).then(|| (t_us - prev) as f64 * 1e-6)
    }
}

/// log of a unit quaternion as a rotation vector (|φ| ≤ π), taking the shorter of q and −q so
/// that the double cover never turns a small step into a near-2π one.
#[inline]
fn log_q(q: &UnitQuaternion<f64>) -> Vec3 {
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let s = v.norm();
    if s < 1e-300 {
        return Vec3::zeros();
    }
    v * (2.0 * s.atan2(w) / s)
}

/// exp of a rotation vector as a unit quaternion.
#[inline]
fn exp_q(phi: &Vec3) -> UnitQuaternion<f64> {
    let theta = phi.norm();
    let half = 0.5 * theta;
    // sin(θ/2)/θ → 1/2 at 0; the series keeps full precision for tiny steps.
    let k = if theta < 1e-6 { 0.5 - theta * theta / 48.0 } else { half.sin() / theta };
    UnitQuaternion::new_unchecked(Quaternion::from_parts(half.cos(), phi * k))
}

/// A One-Euro filter of a pose: position (mm) and orientation (unit quaternion).
/// Call [`PoseFilter::reset`] on a fresh lock; the first sample after it passes through.
#[derive(Clone, Debug)]
pub struct PoseFilter {
    params: Option<Params>,
    clock: Clock,
    position_mm: Vec3,
    velocity_mm_s: Vec3,
    orientation: UnitQuaternion<f64>,
    angular_velocity_rad_s: Vec3,
}

impl PoseFilter {
    /// A filter with these settings (validate them first: out-of-range values are not checked).
    pub fn new(settings: &FilterSettings) -> Self {
        Self {
            params: settings.params(),
            clock: Clock::default(),
            position_mm: Vec3::zeros(),
            velocity_mm_s: Vec3::zeros(),
            orientation: UnitQuaternion::identity(),
            angular_velocity_rad_s: Vec3::zeros(),
        }
    }

    /// Forgets the history: the next sample passes through unchanged.
    pub fn reset(&mut self) {
        self.clock = Clock::default();
    }

    /// The filtered pose at device time `t_us`. The first sample after [`Self::reset`], a time
    /// that does not increase and a non-finite input pass through unchanged and restart the
    /// filter from that sample (a non-finite one restarts it from the next). The orientation is
    /// returned with the sign (q or −q) of the input's.
    pub fn filter(
        &mut self,
        t_us: u64,
        position_mm: Vec3,
        orientation: UnitQuaternion<f64>,
    ) -> (Vec3, UnitQuaternion<f64>) {
        let Some(p) = self.params else {
            return (position_mm, orientation);
        };
        let finite = position_mm.iter().chain(orientation.coords.iter()).all(|v| v.is_finite());
        if !finite {
            self.reset();
            return (position_mm, orientation);
        }
        let Some(te_s) = self.clock.step(t_us) else {
            self.position_mm = position_mm;
            self.orientation = orientation;
            self.velocity_mm_s = Vec3::zeros();
            self.angular_velocity_rad_s = Vec3::zeros();
            return (position_mm, orientation);
        };

        let dp = position_mm - self.position_mm;
        let a = one_euro_step(&p, te_s, &dp, &mut self.velocity_mm_s);
        self.position_mm += dp * a;

        // The geodesic step from the filtered to the raw orientation, in the space (world) frame:
        // exp(α·log(q_raw q_f⁻¹))·q_f is the same point as q_f·exp(α·log(q_f⁻¹ q_raw)).
        let step = log_q(&(orientation * self.orientation.inverse()));
        let a = one_euro_step(&p, te_s, &step, &mut self.angular_velocity_rad_s);
        // Renormalised every time so rounding cannot walk the state off SO(3).
        self.orientation = UnitQuaternion::new_normalize((exp_q(&(step * a)) * self.orientation).into_inner());

        let out = if self.orientation.coords.dot(&orientation.coords) < 0.0 {
            UnitQuaternion::new_unchecked(-self.orientation.into_inner())
        } else {
            self.orientation
        };
        (self.position_mm, out)
    }
}

/// A One-Euro filter of a gaze direction (unit vector, stepped along great circles) and a
/// torsion (degrees, unwrapped across ±180°), for when they do not come from an orientation that
/// is filtered already (the gaze and torsion of a filtered orientation need no second filter).
/// The gaze's speed is in rad/s; the torsion's, for its own adaptive cutoff, in rad/s too, so
/// one `beta` (per rad) serves both.
#[derive(Clone, Debug)]
pub struct GazeFilter {
    params: Option<Params>,
    clock: Clock,
    gaze: Vec3,
    gaze_rate_rad_s: Vec3,
    torsion_deg: f64,
    /// The torsion's rate in x (y, z stay 0), so the vector step serves the scalar too.
    torsion_rate_rad_s: Vec3,
}

impl GazeFilter {
    /// A filter with these settings.
    pub fn new(settings: &FilterSettings) -> Self {
        Self {
            params: settings.params(),
            clock: Clock::default(),
            gaze: Vec3::z(),
            gaze_rate_rad_s: Vec3::zeros(),
            torsion_deg: 0.0,
            torsion_rate_rad_s: Vec3::zeros(),
        }
    }

    /// Forgets the history: the next sample passes through unchanged.
    pub fn reset(&mut self) {
        self.clock = Clock::default();
    }

    /// The filtered gaze (unit) and torsion (degrees in (−180, 180]) at `t_us`; the same
    /// pass-through rules as [`PoseFilter::filter`].
    pub fn filter(&mut self, t_us: u64, gaze: Vec3, torsion_deg: f64) -> (Vec3, f64) {
        let Some(p) = self.params else {
            return (gaze, torsion_deg);
        };
        let n = gaze.norm();
        if !(n > 0.0 && n.is_finite() && torsion_deg.is_finite()) {
            self.reset();
            return (gaze, torsion_deg);
        }
        let gaze = gaze / n;
        let Some(te_s) = self.clock.step(t_us) else {
            self.gaze = gaze;
            self.torsion_deg = wrap_deg(torsion_deg);
            self.gaze_rate_rad_s = Vec3::zeros();
            self.torsion_rate_rad_s = Vec3::zeros();
            return (gaze, self.torsion_deg);
        };

        // The shortest rotation from the filtered gaze to the raw one, as a rotation vector.
        let cross = self.gaze.cross(&gaze);
        let s = cross.norm();
        let angle = s.atan2(self.gaze.dot(&gaze));
        let step = if s > 1e-300 {
            cross * (angle / s)
        } else if angle > 1.0 {
            // Antipodal: any axis ⊥ the gaze is a shortest path; take one.
            self.gaze.cross(&Vec3::x()).try_normalize(1e-6).unwrap_or_else(|| self.gaze.cross(&Vec3::y()).normalize())
                * PI
        } else {
            Vec3::zeros()
        };
        let a = one_euro_step(&p, te_s, &step, &mut self.gaze_rate_rad_s);
        self.gaze = (exp_q(&(step * a)) * self.gaze).normalize();

        // Unwrapped: the step is taken the short way round, so 179° → −179° is a 2° step.
        let dt_deg = wrap_deg(torsion_deg - self.torsion_deg);
        let step = Vec3::new(dt_deg.to_radians(), 0.0, 0.0);
        let a = one_euro_step(&p, te_s, &step, &mut self.torsion_rate_rad_s);
        self.torsion_deg = wrap_deg(self.torsion_deg + dt_deg * a);
        (self.gaze, self.torsion_deg)
    }
}

/// An angle in degrees brought into (−180, 180].
fn wrap_deg(a: f64) -> f64 {
    let r = a - 360.0 * ((a + 180.0) / 360.0).floor();
    if r == -180.0 { 180.0 } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_document_names_its_filter_by_name_only() {
        let one_euro = FilterSettings::from_json(serde_json::json!({"kind": "one_euro", "beta": 1.0})).unwrap();
        assert_eq!(one_euro, FilterSettings::one_euro(DEFAULT_MIN_CUTOFF_HZ, 1.0, DEFAULT_D_CUTOFF_HZ));
        for bad in [
            serde_json::json!({"kind": 0}),
            serde_json::json!({}),
            serde_json::json!({"kind": "one_euro", "beta": 101}),
        ] {
            assert!(FilterSettings::from_json(bad.clone()).is_err(), "{bad}");
        }
    }

    #[test]
    fn wrap_keeps_the_half_open_interval() {
        for (a, w) in [(180.0, 180.0), (-180.0, 180.0), (181.0, -179.0), (-541.0, 179.0), (10.0, 10.0)] {
            assert!((wrap_deg(a) - w).abs() < 1e-12, "{a} → {}", wrap_deg(a));
        }
    }

    #[test]
    fn log_and_exp_are_inverse() {
        let phi = Vec3::new(0.3, -1.2, 2.0);
        assert!((log_q(&exp_q(&phi)) - phi).norm() < 1e-12);
        let tiny = Vec3::new(1e-9, 0.0, -2e-9);
        assert!((log_q(&exp_q(&tiny)) - tiny).norm() < 1e-20);
    }
}
