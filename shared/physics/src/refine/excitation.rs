//! How far a motion has excited the self-calibration's correction directions, sample by sample
//! as a session is recorded: the refinement's reduced normal matrix at zero correction, summed
//! over the live poses, and the very excitation test [`refine`](super::refine) applies at its end.

use nalgebra::{DMatrix, DVector, Dyn, OMatrix, U9};

use super::gauge::{CorrectionKind, Gauge, Unknowns};
use super::linearise::{Globals, Model};
use super::{RefineOptions, local_system};
use crate::Vec3;
use crate::model::{Geometry, RigidPose};
use crate::structure::Structure;

/// The excitation so far of one kind of correction.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KindExcitation {
    /// What these directions move most.
    pub kind: CorrectionKind,
    /// Free directions of this kind (after the gauge).
    pub free: usize,
    /// Of them, those the samples determine to the refinement's limit.
    pub excited: usize,
}

/// What [`ExcitationMeter::report`] says.
#[derive(Clone, Debug, PartialEq)]
pub struct Excitation {
    /// Samples taken in (weights summed).
    pub samples: f64,
    /// Free directions in all.
    pub free: usize,
    /// Directions excited.
    pub excited: usize,
    /// The fewest excited directions a refinement accepts (its `max_unexcited_fraction`).
    pub needed: usize,
    /// By kind, in [`CorrectionKind::ALL`]'s order.
    pub kinds: Vec<KindExcitation>,
    /// The first few directions not yet excited, named by what they move most.
    pub unexcited: Vec<String>,
}

impl Excitation {
    /// Enough directions are excited for a refinement to accept the session.
    pub fn enough(&self) -> bool {
        self.excited >= self.needed
    }
}

/// Sums the refinement's reduced normal matrix over samples and their 9-parameter poses.
///
/// Each sample adds its Schur complement `Jgᵀ Jg − Jgᵀ Jp (Jpᵀ Jp)⁻¹ Jpᵀ Jg` (its own pose
/// eliminated, as the refinement eliminates it), evaluated with every correction at zero — the
/// refinement's first iteration. The excitation test then is the refinement's own
/// (`Gauge::solve`): the same gauge, prior sizes, noise and limit.
#[derive(Clone, Debug)]
pub struct ExcitationMeter {
    geometry: Geometry,
    globals: Globals,
    gauge: Gauge,
    normal: DMatrix<f64>,
    samples: f64,
    options: RefineOptions,
}

impl ExcitationMeter {
    /// A meter for `geometry`'s sensors and the assembly `structure`, judging as a refinement
    /// with `options` would (its positions and axes choices, its limits).
    pub fn new(geometry: &Geometry, structure: &Structure, options: &RefineOptions) -> Self {
        let unknowns = Unknowns { sensors: true, positions: options.positions, axes: options.axes };
        let gauge = Gauge::new(geometry.sensors_mm(), &structure.r, unknowns);
        let structure = if options.axes {
            Structure { axes_xi: Some(geometry.field_model().structure_axes(structure)), ..*structure }
        } else {
            *structure
        };
        let globals = Globals::identity(geometry.len(), &structure, true);
        let n = globals.len();
        Self {
            geometry: geometry.clone(),
            globals,
            gauge,
            normal: DMatrix::zeros(n, n),
            samples: 0.0,
            options: *options,
        }
    }

    /// Takes in one sample (one field vector per sensor, µT) at its pose, counted `weight` times
    /// (the samples a decimating caller stands it for). A sample whose pose block is singular is
    /// left out, as the refinement leaves it out.
    pub fn add(&mut self, pose: &RigidPose, reading: &[Vec3], weight: f64) {
        if reading.len() != self.geometry.len() || !(weight > 0.0) {
            return;
        }
        let model = Model { field: self.geometry.field_model(), sensors_mm: self.geometry.sensors_mm() };
        let n = self.globals.len();
        let mut own = DMatrix::zeros(n, n);
        let mut gradient = DVector::zeros(n);
        let mut b = OMatrix::<f64, U9, Dyn>::zeros(n);
        let Some((chol, _, _)) =
            local_system(&model, &self.globals, pose, reading, 0.0, &mut b, Some((&mut own, &mut gradient)))
        else {
            return;
        };
        // Bᵀ A⁻¹ B = WᵀW with W = L⁻¹B.
        let Some(w) = chol.l().solve_lower_triangular(&b) else { return };
        own.gemm(-1.0, &w.transpose(), &w, 1.0);
        self.normal += own * weight;
        self.samples += weight;
    }

    /// Samples taken in so far (weights summed).
    pub fn samples(&self) -> f64 {
        self.samples
    }

    /// The excitation of the samples so far (an eigen-decomposition of the free directions: a
    /// few ms for 8 sensors; call it when a report is wanted, not per sample).
    pub fn report(&self) -> Excitation {
        let n = self.normal.nrows();
        let solve =
            self.gauge.solve(&self.normal, &DVector::zeros(n), self.geometry.noise_ut(), self.options.excitation_limit);
        let kinds = CorrectionKind::ALL
            .iter()
            .map(|kind| {
                let of_kind = solve.directions.iter().filter(|(k, _)| k == kind);
                KindExcitation {
                    kind: *kind,
                    free: of_kind.clone().count(),
                    excited: of_kind.filter(|(_, excited)| *excited).count(),
                }
            })
            .collect();
        let excited = solve.directions.iter().filter(|(_, e)| *e).count();
        let allowed_unexcited = (self.options.max_unexcited_fraction * solve.free as f64).floor() as usize;
        Excitation {
            samples: self.samples,
            free: solve.free,
            excited,
            needed: solve.free.saturating_sub(allowed_unexcited),
            kinds,
            unexcited: solve.unexcited.iter().take(5).cloned().collect(),
        }
    }
}
