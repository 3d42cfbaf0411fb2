//! magtrack-analysis: the offline half of magtrack, behind the `magtrack` command's `track`,
//! `analyze`, `export` and `calibrate`. It converts and fits exactly as the live services do
//! (acquisition's frame → Sample conversion, the tracker's Estimate → Pose projection).

/// `magtrack analyze`: both fits of a whole input, tables, figures and a report.
pub mod analyze;
/// `magtrack export` and `magtrack calibrate`: recordings → samples CSV, calibration document.
pub mod recordings;
/// `magtrack calibrate --refine` (self-calibration) and the `--correction` of track and analyze.
pub mod refine;
/// The samples CSV reader and files written whole or not at all.
pub mod samples;
/// `magtrack track`: samples → poses CSV.
pub mod track;
