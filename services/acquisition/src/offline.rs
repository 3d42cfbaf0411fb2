//! A recording read back as the samples the live stream published from it: the frames go
//! through the same conversion (`sample`), with the settings, epochs, calibration and
//! sequence widening the recording carries.

use std::path::Path;

use anyhow::{Context, anyhow};
use magtrack_wire::Sample;
use magtrack_wire::control::AcquisitionConfig;
use serde_json::Value;

use crate::calibration::Calibration;
use crate::recording::{Header, REPLAY_SOURCE_PREFIX, Reader, Record};
use crate::sample::{SampleSettings, range_of};

/// A recording's samples.
#[derive(Debug, Clone)]
pub struct RecordedSamples {
    /// The recording's header.
    pub header: Header,
    /// Every sample as it was published (`published_monotonic_ns` is 0: it is not recorded).
    pub samples: Vec<Sample>,
    /// Bytes of a torn last record the reader ignored.
    pub ignored_bytes: u64,
}

/// Every DATA frame of the recording at `path` converted as the live stream converted it.
pub fn recorded_samples(path: &Path) -> anyhow::Result<RecordedSamples> {
    let at = |what: &str| format!("{}: {what}", path.display());
    let mut reader = Reader::open(path)?;
    let header = reader.header.clone();
    let config: AcquisitionConfig = serde_json::from_value(header.config.clone())
        .with_context(|| at("the header's config is not an acquisition configuration"))?;
    let range =
        range_of(&config).ok_or_else(|| anyhow!(at(&format!("range_ut {} is not a board range", config.range_ut))))?;
    let mut settings = SampleSettings::new(config, range);
    settings.epoch = header.config_epoch;
    settings.replay = header.source.starts_with(REPLAY_SOURCE_PREFIX);
    settings.calibration = calibration(header.calibration.clone().unwrap_or(Value::Null), &at)?;
    let mut seq = header.sequence.unwrap_or_default();
    let mut samples = Vec::new();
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
                settings.epoch = epoch(&v, &at)?;
            }
            Record::Calibration(v) => {
                settings.calibration = calibration(v["calibration"].clone(), &at)?;
                settings.epoch = epoch(&v, &at)?;
            }
            Record::Note(_) | Record::Unknown { .. } => {}
        }
    }
    Ok(RecordedSamples { header, samples, ignored_bytes: reader.ignored_bytes() })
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
