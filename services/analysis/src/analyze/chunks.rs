//! One tracking pass on every core: the input split into chunks, each tracked by its own
//! `Tracker` on a worker thread (after a warm-up over the samples before it), then stitched.

use std::ops::Range;
use std::sync::atomic::{AtomicUsize, Ordering};

use indicatif::ProgressBar;
use magtrack_physics::structure::qr;
use magtrack_physics::uncertainty::{covariance15, std_devs};
use magtrack_physics::{Estimate, FitMode, Geometry, Status, Tracker, TrackerOptions};
use nalgebra::Rotation3;
use serde::Serialize;

use crate::samples::SampleRow;

/// Chunks shorter than this are not worth a thread of their own.
pub const MIN_CHUNK_SAMPLES: usize = 20_000;

/// How a pass is split and run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Plan {
    /// Worker threads.
    pub threads: usize,
    /// Consecutive sample ranges covering the input, one tracker each.
    pub ranges: Vec<Range<usize>>,
}

impl Plan {
    /// `chunks` chunks if given, else 2 per thread but none shorter than `MIN_CHUNK_SAMPLES`
    /// (two per thread so that a slow chunk does not leave a core idle at the end).
    pub fn new(samples: usize, threads: usize, chunks: Option<usize>) -> Self {
        let threads = threads.max(1);
        let chunks =
            chunks.unwrap_or_else(|| samples.div_ceil(MIN_CHUNK_SAMPLES).min(2 * threads)).clamp(1, samples.max(1));
        let ranges = (0..chunks).map(|c| c * samples / chunks..(c + 1) * samples / chunks).collect();
        Self { threads: threads.min(chunks), ranges }
    }
}

/// What happened where two chunks meet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Seam {
    /// Index of the later chunk's first sample.
    pub sample: usize,
    /// The later chunk's labels were swapped (twin) to continue the earlier chunk's.
    pub relabelled: bool,
    /// D continues across the seam (after any relabelling). False only for a 9-parameter pass
    /// whose chunks ended up in different minima, which no relabelling can mend.
    pub continuous: bool,
}

/// The estimates of one pass over the whole input.
#[derive(Debug, Clone)]
pub struct Pass {
    /// One per input sample, in order.
    pub estimates: Vec<Estimate>,
    /// One per chunk boundary.
    pub seams: Vec<Seam>,
}

/// Tracks every sample of `rows` in `mode` following `plan`, advancing `progress` by one per
/// sample. The result does not depend on `plan.threads`, and on the chunks only at rounding
/// level (≤ 1e-7; see docs/src/reference/analyze.md).
pub fn track(
    geometry: &Geometry,
    mode: FitMode,
    options: TrackerOptions,
    rows: &[SampleRow],
    plan: &Plan,
    progress: &ProgressBar,
) -> Pass {
    // One Locker's kernels are built once and cloned into every chunk's tracker.
    let template = Tracker::new(geometry, mode, options);
    let next = AtomicUsize::new(0);
    let mut chunks: Vec<Vec<Estimate>> = vec![Vec::new(); plan.ranges.len()];
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..plan.threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let c = next.fetch_add(1, Ordering::Relaxed);
                        let Some(range) = plan.ranges.get(c) else { break };
                        done.push((c, track_chunk(template.clone(), rows, range.clone(), options.history, progress)));
                    }
                    done
                })
            })
            .collect();
        for worker in workers {
            match worker.join() {
                Ok(done) => done.into_iter().for_each(|(c, estimates)| chunks[c] = estimates),
                Err(panic) => std::panic::resume_unwind(panic),
            }
        }
    });
    stitch(geometry, chunks, plan)
}

/// Tracks `rows[range]`, starting `warm_up` samples early (those outputs are dropped).
///
/// Why a warm-up: a chunk's own first-point lock and the single tracker's warm fit end at the
/// same minimum but not at the same point (the fits stop at a relative reduction of 1e-8, not at
/// machine precision), and the tracker's residual history would start empty. Starting `history`
/// (64) samples early, by its first own sample the warm-start differences have died out (to
/// rounding, ~1e-14) and the residual history is full, so the seams are not special.
fn track_chunk(
    mut tracker: Tracker,
    rows: &[SampleRow],
    range: Range<usize>,
    warm_up: usize,
    progress: &ProgressBar,
) -> Vec<Estimate> {
    // The progress bar takes a lock per call: report in batches.
    const BATCH: u64 = 256;
    let warm_up = warm_up.min(range.start);
    for row in &rows[range.start - warm_up..range.start] {
        tracker.update_at(&row.field_ut, row.time());
    }
    let mut out = Vec::with_capacity(range.len());
    let mut pending = 0;
    for row in &rows[range] {
        out.push(tracker.update_at(&row.field_ut, row.time()));
        pending += 1;
        if pending == BATCH {
            progress.inc(BATCH);
            pending = 0;
        }
    }
    progress.inc(pending);
    out
}

/// Joins the chunks, keeping the twin labels continuous across each seam as one tracker would.
fn stitch(geometry: &Geometry, chunks: Vec<Vec<Estimate>>, plan: &Plan) -> Pass {
    let mut estimates: Vec<Estimate> = Vec::with_capacity(plan.ranges.last().map_or(0, |r| r.end));
    let mut seams = Vec::new();
    for (c, mut chunk) in chunks.into_iter().enumerate() {
        if c > 0 {
            seams.push(join_seam(geometry, estimates.last(), &mut chunk, plan.ranges[c].start));
        }
        estimates.extend(chunk);
    }
    Pass { estimates, seams }
}

/// Relabels the start of `chunk` when its D points against the last D before it. Only the
/// chunk's warm-tracked prefix is relabelled: from its first fresh lock or gap on, a single
/// tracker would have labelled by strength too.
pub(crate) fn join_seam(geometry: &Geometry, before: Option<&Estimate>, chunk: &mut [Estimate], sample: usize) -> Seam {
    let untouched = Seam { sample, relabelled: false, continuous: true };
    let locked = |e: &&Estimate| e.status == Status::Locked;
    let (Some(before), Some(first)) = (before.filter(locked), chunk.first().filter(locked)) else {
        return untouched;
    };
    if first.acquired || !first.pose.labelled_by_continuity(&before.pose.d_mm).1 {
        return untouched;
    }
    if first.parameters != 15 {
        // A 9-parameter state is U·⟨R⟩: its labels are fixed by ⟨R⟩, there is no twin to take.
        return Seam { sample, relabelled: false, continuous: false };
    }
    let end = chunk.iter().position(|e| e.status != Status::Locked || e.acquired).unwrap_or(chunk.len());
    for e in &mut chunk[..end] {
        e.pose = e.pose.twin();
        e.rotation = qr(&e.pose.moment_matrix()).map(|d| d.q).unwrap_or_else(Rotation3::identity);
        if e.std15.is_some() {
            e.std15 = covariance15(geometry, &e.pose, geometry.noise_ut()).map(|c| std_devs(&c));
        }
    }
    Seam { sample, relabelled: true, continuous: true }
}

#[cfg(test)]
mod tests {
    use super::*;
    use magtrack_physics::Config;

    #[test]
    fn plans_cover_the_input_in_order() {
        assert_eq!(Plan::new(10, 2, None).ranges, vec![0..10]);
        let plan = Plan::new(720_000, 2, None);
        assert_eq!(plan.ranges.len(), 4);
        assert_eq!(plan.threads, 2);
        let plan = Plan::new(1001, 8, Some(3));
        assert_eq!(plan.ranges, vec![0..333, 333..667, 667..1001]);
        assert_eq!(plan.threads, 3);
        assert_eq!(Plan::new(2, 1, Some(5)).ranges, vec![0..1, 1..2]);
    }

    #[test]
    fn a_chunk_locked_on_the_twin_is_relabelled_up_to_its_first_fresh_lock() {
        let config = Config::defaults();
        let geometry = config.geometry().unwrap();
        let truth = config.reference_dual().unwrap();
        let mut tracker = Tracker::new(&geometry, FitMode::Full15, TrackerOptions::for_noise(0.025));
        let estimate = tracker.update(&geometry.predict(&truth));
        let before = estimate;
        let mut twin = estimate;
        twin.acquired = false;
        twin.pose = estimate.pose.twin();
        let mut fresh = estimate;
        fresh.acquired = true;
        let mut chunk = vec![twin, twin, fresh, twin];
        let seam = join_seam(&geometry, Some(&before), &mut chunk, 7);
        assert_eq!(seam, Seam { sample: 7, relabelled: true, continuous: true });
        for e in &chunk[..2] {
            assert!((e.pose.d_mm - truth.d_mm).norm() < 1e-6 && (e.pose.r_mm - truth.r_mm).norm() < 1e-6);
            assert!((e.rotation.matrix() - estimate.rotation.matrix()).norm() < 1e-9);
        }
        assert_eq!(chunk[3].pose.d_mm, twin.pose.d_mm, "after a fresh lock the labels are the lock's");
    }
}
