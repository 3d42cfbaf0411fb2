//! The self-calibration wizard's live measure: how far the motion excites the refinement's
//! correction directions, from the tracker's own locked fits, decimated in device time.

use std::time::Instant;

use magtrack_physics::{ExcitationMeter, Geometry, RefineOptions, RigidPose, Structure, Vec3};
use magtrack_wire::control::{ExcitationKind, ExcitationReport};

/// Device time between the samples the meter takes in, µs (50 Sa/s): each stands, with its
/// weight, for the locked samples since the last (an update costs a 130 × 130 Schur product).
pub const EXCITATION_INTERVAL_US: u64 = 20_000;
/// A measure ends by itself after this long, s: a self-calibration session is minutes long, and
/// a page left open must not keep the tracker's thread busy.
pub const EXCITATION_MAX_S: f64 = 900.0;
/// Wall time between two evaluations of the report, s (an eigen-decomposition of ≈ 115
/// directions): a page polling faster gets the last one with its counts brought up to date.
const REPORT_EVERY_S: f64 = 0.5;

/// The refinement's options, without the magnets' axes: a refinement that finds no axis off its
/// moment (the shipped array, where a tilt is below the noise) solves again without their
/// unknowns and judges its excitation so; where an axis is significant, 4 more directions count.
const METER_OPTIONS: RefineOptions = RefineOptions { axes: false, ..RefineOptions::DEFAULT };

/// One measure, from its start.
#[derive(Debug)]
pub struct Excitation {
    meter: ExcitationMeter,
    started: Instant,
    /// Device time of the last sample taken in, and the locked samples since.
    last_fed_us: Option<u64>,
    pending: f64,
    locked: u64,
    running: bool,
    report: Option<(Instant, ExcitationReport)>,
}

impl Excitation {
    /// A measure for the array and structure the fits use, judged as a live refinement is.
    pub fn new(geometry: &Geometry, structure: &Structure) -> Self {
        Self {
            meter: ExcitationMeter::new(geometry, structure, &METER_OPTIONS),
            started: Instant::now(),
            last_fed_us: None,
            pending: 0.0,
            locked: 0,
            running: true,
            report: None,
        }
    }

    /// Takes in a locked fit's pose and its sample's field (µT per sensor) at `device_time_us`.
    pub fn observe(&mut self, pose: &RigidPose, field: &[Vec3], device_time_us: u64) {
        if !self.running {
            return;
        }
        if self.started.elapsed().as_secs_f64() > EXCITATION_MAX_S {
            self.stop();
            return;
        }
        self.locked += 1;
        self.pending += 1.0;
        let due = match self.last_fed_us {
            Some(last) => device_time_us.wrapping_sub(last) >= EXCITATION_INTERVAL_US || device_time_us < last,
            None => true,
        };
        if due {
            self.meter.add(pose, field, self.pending);
            self.pending = 0.0;
            self.last_fed_us = Some(device_time_us);
        }
    }

    /// Stops taking samples in (the next report is evaluated afresh: it is the final one).
    pub fn stop(&mut self) {
        self.running = false;
        self.report = None;
    }

    /// The report now (re-evaluated at most every [`REPORT_EVERY_S`] while running, and once
    /// more at the stop).
    pub fn report(&mut self) -> ExcitationReport {
        let fresh = match &self.report {
            Some((at, _)) => at.elapsed().as_secs_f64() < REPORT_EVERY_S,
            None => false,
        };
        if !fresh {
            let e = self.meter.report();
            let count = |n: usize| u32::try_from(n).unwrap_or(u32::MAX);
            let report = ExcitationReport {
                free: count(e.free),
                excited: count(e.excited),
                needed: count(e.needed),
                enough: e.enough(),
                kinds: e
                    .kinds
                    .iter()
                    .map(|k| ExcitationKind {
                        kind: k.kind.name().into(),
                        free: count(k.free),
                        excited: count(k.excited),
                    })
                    .collect(),
                unexcited: e.unexcited.clone(),
                ..ExcitationReport::default()
            };
            self.report = Some((Instant::now(), report));
        }
        let mut report = self.report.as_ref().map(|(_, r)| r.clone()).unwrap_or_default();
        report.running = self.running;
        report.samples = self.locked;
        report.elapsed_s = self.started.elapsed().as_secs_f64();
        report
    }
}
