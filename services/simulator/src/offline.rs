//! The offline mode: N samples of a scenario written as the samples CSV `magtrack track` reads
//! (factory-calibrated field: no factory offsets or gains, only the scenario's residuals,
//! R·B_true + o_res + Gaussian noise), plus the truth file.

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use magtrack_wire::csv::{samples_header, write_samples_row};

use crate::sampler::Sampler;
use crate::truth::{TruthLine, TruthWriter};

/// Writes `samples` samples at `rate_hz` (no averaging) to `csv`, sample n at t = n / rate,
/// and their truth to `truth` if given; the samples of a dropout are left out (a gap in seq). The sampler should be calibrated (`Sampler::new(…, true)`).
pub fn write_samples_csv(
    sampler: &mut Sampler,
    rate_hz: u16,
    samples: u64,
    csv: &Path,
    mut truth: Option<&mut TruthWriter>,
) -> anyhow::Result<()> {
    anyhow::ensure!(rate_hz > 0, "the rate must be at least 1 Sa/s");
    let file = std::fs::File::create(csv).with_context(|| format!("cannot create {}", csv.display()))?;
    let mut out = std::io::BufWriter::new(file);
    writeln!(out, "{}", samples_header(sampler.geometry().len()).join(","))?;
    if let Some(t) = truth.as_deref_mut() {
        t.write(&TruthLine::Sensors(sampler.truth_header()))?;
    }
    let rate = u64::from(rate_hz);
    for n in 0..samples {
        let time_us = n * 1_000_000 / rate;
        let period_us = ((n + 1) * 1_000_000 / rate - time_us) as f64;
        if sampler.in_dropout(time_us as f64 * 1e-6) {
            continue; // the board sends nothing in a dropout
        }
        let m = sampler.measure(n, time_us, period_us, 1);
        write_samples_row(&mut out, n, time_us as f64 * 1e-6, m.reading_ut.iter().map(|b| [b.x, b.y, b.z]))?;
        if let Some(t) = truth.as_deref_mut() {
            // Offline samples carry no counts: the range field is 0.
            t.write(&TruthLine::Frame(m.truth(rate_hz, 0, 1, false)))?;
        }
    }
    out.flush()?;
    Ok(())
}
