//! A recording read back as the samples the live stream published from it: the frames go
//! through the same conversion (`sample`), with the settings, epochs, calibration and
//! sequence widening the recording carries; a recording's segments are read as one.

use std::path::{Path, PathBuf};

use anyhow::{Context, anyhow, bail};
use magtrack_wire::Sample;
use magtrack_wire::control::AcquisitionConfig;
use serde_json::Value;

use crate::calibration::Calibration;
use crate::recorder::segment_files;
use crate::recording::{Header, REPLAY_SOURCE_PREFIX, Reader, Record};
use crate::sample::{SampleSettings, range_of};
use crate::sequence::SeqTracker;

/// A recording's samples.
#[derive(Debug, Clone)]
pub struct RecordedSamples {
    /// The recording's header (its first segment's).
    pub header: Header,
    /// Every sample as it was published (`published_monotonic_ns` is 0: it is not recorded).
    pub samples: Vec<Sample>,
    /// Bytes of torn last records the reader ignored (every segment's).
    pub ignored_bytes: u64,
    /// The segments read, in order.
    pub segments: Vec<PathBuf>,
}

/// Every DATA frame of the recording at `path` (any of its segments: all are read, in order)
/// converted as the live stream converted it. Each segment starts with the settings its
/// header holds; the sequence widening carries on from the previous segment's end (the
/// board's sequence runs on across the acquisition's restarts), so the samples come out in
/// order and without duplicates.
pub fn recorded_samples(path: &Path) -> anyhow::Result<RecordedSamples> {
    let files = segment_files(path);
    let mut first_header = None;
    let mut seq = None;
    let mut samples = Vec::new();
    let mut ignored_bytes = 0;
    for (file, segment) in &files {
        let reader = Reader::open(file)?;
        let at = |what: &str| format!("{}: {what}", file.display());
        let header = reader.header.clone();
        let name = first_header.as_ref().map_or(header.recording.as_deref(), |h: &Header| h.recording.as_deref());
        if header.segment.unwrap_or(1) != *segment || (*segment > 1 && header.recording.as_deref() != name) {
            bail!(at(&format!(
                "its header says segment {} of {:?}; its name says segment {segment} of {:?}",
                header.segment.unwrap_or(1),
                header.recording,
                name
            )));
        }
        let tracker = seq.get_or_insert(header.sequence.unwrap_or_default());
        ignored_bytes += read_segment(reader, tracker, &mut samples, &at)?;
        first_header.get_or_insert(header);
    }
    let header = first_header.ok_or_else(|| anyhow!("{}: no recording", path.display()))?;
    Ok(RecordedSamples { header, samples, ignored_bytes, segments: files.into_iter().map(|(f, _)| f).collect() })
}

/// One segment's samples onto `samples`, widened by `seq`; returns the bytes of its torn tail.
fn read_segment(
    mut reader: Reader,
    seq: &mut SeqTracker,
    samples: &mut Vec<Sample>,
    at: &dyn Fn(&str) -> String,
) -> anyhow::Result<u64> {
    let header = &reader.header;
    let config: AcquisitionConfig = serde_json::from_value(header.config.clone())
        .with_context(|| at("the header's config is not an acquisition configuration"))?;
    let range =
        range_of(&config).ok_or_else(|| anyhow!(at(&format!("range_ut {} is not a board range", config.range_ut))))?;
    let mut settings = SampleSettings::new(config, range);
    settings.epoch = header.config_epoch;
    settings.replay = header.source.starts_with(REPLAY_SOURCE_PREFIX);
    settings.calibration = calibration(header.calibration.clone().unwrap_or(Value::Null), at)?;
    for record in reader.by_ref() {
        match record {
            Record::Data { host_monotonic_ns, host_utc_ns, frame } => {
                if let Some((wide, _lost)) = seq.next(frame.sequence) {
                    samples.push(settings.sample(&frame, wide, host_monotonic_ns, host_utc_ns));
                }
            }
            Record::Config(v) => {
                let config: AcquisitionConfig = serde_json::from_value(v["config"].clone())
                    .with_context(|| at("a config record is not an acquisition configuration"))?;
                settings.set_config(config);
                settings.epoch = epoch(&v, at)?;
            }
            Record::Calibration(v) => {
                settings.calibration = calibration(v["calibration"].clone(), at)?;
                settings.epoch = epoch(&v, at)?;
            }
            Record::Note(_) | Record::Unknown { .. } => {}
        }
    }
    Ok(reader.ignored_bytes())
}

fn calibration(value: Value, at: &dyn Fn(&str) -> String) -> anyhow::Result<Option<Calibration>> {
    Calibration::from_recorded(value).map_err(|e| anyhow!(at(&format!("a recorded calibration is invalid: {e}"))))
}

fn epoch(record: &Value, at: &dyn Fn(&str) -> String) -> anyhow::Result<u32> {
    record["epoch"]
        .as_u64()
        .and_then(|e| u32::try_from(e).ok())
        .ok_or_else(|| anyhow!(at("a config or calibration record has no epoch")))
}
