//! Control requests: every `AcquisitionRequest` gets a `Reply`. Values are checked against the
//! contract's limits (`magtrack_wire::control`, the same the gateway checks) and then the
//! board's own rule (`RawConfig::validate`) before the device is touched; a refused request
//! changes nothing.

use magtrack_board::RawConfig;
use magtrack_wire::control::{
    self, AcquisitionRequest, ControlError, ErrorKind, Reply, check_new_recording_name, check_recording_name,
    segment_of,
};
use serde_json::{Value, json};
use tracing::info;

use crate::SourceConfig;
use crate::board_client::BoardError;
use crate::calibration::{Calibration, Collector};
use crate::pipeline::acquisition_config;
use crate::publish::Ports;
use crate::recorder::{self, Ended, Recorder};
use crate::refinement::{REFINEMENT_FORMAT, RefinementDoc};
use crate::service::Acquisition;

fn not_connected(what: &str) -> Reply {
    Reply::Error(ControlError::new(ErrorKind::NotConnected, format!("no device connected; cannot {what}")))
}

fn replay_refusal(what: &str) -> Reply {
    Reply::Error(ControlError::new(
        ErrorKind::NotConnected,
        format!("the source is a replay, not a device; cannot {what}"),
    ))
}

fn board_error(e: &BoardError) -> Reply {
    match e {
        BoardError::Disconnected(_) => Reply::Error(ControlError::new(ErrorKind::NotConnected, e.to_string())),
        _ => Reply::Error(ControlError::new(ErrorKind::Internal, e.to_string())),
    }
}

/// The settings `set_config` asks for, on top of `current`, checked against the contract's
/// limits and then the board's rule.
pub fn requested_config(
    current: &RawConfig,
    rate_hz: Option<u32>,
    range_ut: Option<u32>,
    filter: Option<u32>,
) -> Result<RawConfig, ControlError> {
    control::validate_config(rate_hz, range_ut, filter)?;
    let mut raw = *current;
    // Within the limits every value fits the board's field widths; the conversions cannot fail.
    if let Some(v) = rate_hz {
        raw.rate_hz = u16::try_from(v).map_err(|_| ControlError::rate_hz(v))?;
    }
    if let Some(v) = range_ut {
        raw.range_ut = u16::try_from(v).map_err(|_| ControlError::range_ut(v))?;
    }
    if let Some(v) = filter {
        raw.averaging = u8::try_from(v).map_err(|_| ControlError::filter(v))?;
    }
    // The contract and the board agree (tested below); a refusal here is a disagreement.
    raw.validate().map(|_| raw).map_err(|code| ControlError::new(ErrorKind::InvalidValue, format!("refused: {code:?}")))
}

impl Acquisition {
    /// Answers one request.
    pub(crate) fn handle(&mut self, request: AcquisitionRequest, ports: &Ports) -> Reply {
        info!(?request, "control");
        let replay = matches!(self.config.source, SourceConfig::Replay { .. });
        match request {
            AcquisitionRequest::GetConfig => {
                if replay {
                    return Reply::done(self.pipe.settings.config);
                }
                match self.with_link(ports, |b, l, rx, other| b.config_get(l, rx, other)) {
                    None => not_connected("read the configuration"),
                    Some(Ok(raw)) => Reply::done(acquisition_config(&raw)),
                    Some(Err(e)) => board_error(&e),
                }
            }
            AcquisitionRequest::SetConfig { rate_hz, range_ut, filter } => {
                let raw = match requested_config(&self.wanted.to_raw(), rate_hz, range_ut, filter) {
                    Ok(raw) => raw,
                    Err(e) => return Reply::Error(e),
                };
                if replay {
                    return replay_refusal("configure");
                }
                let Ok(next) = raw.validate() else {
                    return Reply::Error(ControlError::new(ErrorKind::Internal, "validation disagrees"));
                };
                match self.with_link(ports, |b, l, rx, other| b.reconfigure(l, rx, next, other)) {
                    None => not_connected("configure"),
                    Some(Ok(confirmed)) => {
                        self.wanted = next;
                        self.pipe.set_config(acquisition_config(&confirmed));
                        Reply::done(acquisition_config(&confirmed))
                    }
                    Some(Err(e)) => board_error(&e),
                }
            }
            AcquisitionRequest::Start | AcquisitionRequest::Stop => {
                let on = matches!(request, AcquisitionRequest::Start);
                if replay {
                    return replay_refusal(if on { "start" } else { "stop" });
                }
                let result = self.with_link(ports, |b, l, rx, other| {
                    if on {
                        b.start(l, rx, other)?
                    } else {
                        b.stop(l, rx, other)?
                    }
                    b.config_get(l, rx, other)
                });
                match result {
                    None => not_connected(if on { "start" } else { "stop" }),
                    Some(Ok(confirmed)) => {
                        self.wanted = self.wanted.with_streaming(on);
                        self.pipe.set_config(acquisition_config(&confirmed));
                        Reply::done(acquisition_config(&confirmed))
                    }
                    Some(Err(e)) => board_error(&e),
                }
            }
            AcquisitionRequest::CalibrationStart => {
                if self.pipe.collector.is_some() {
                    return conflict("a calibration session is already collecting; finish it first");
                }
                self.pipe.collector = Some(Collector::default());
                Reply::done(json!({"calibrating": true}))
            }
            AcquisitionRequest::CalibrationFinish => {
                let Some(collector) = self.pipe.collector.as_ref() else {
                    return conflict("no calibration session; send calibration_start first");
                };
                match collector.fit() {
                    Ok(doc) => {
                        self.pipe.collector = None;
                        let cal = match Calibration::from_doc(doc) {
                            Ok(c) => c,
                            Err(e) => return Reply::Error(ControlError::new(ErrorKind::Internal, e.to_string())),
                        };
                        Reply::Done { value: self.load_calibration(cal) }
                    }
                    // The session goes on collecting: turn the array some more and finish again.
                    // What the fit lacks (samples, orientations, an ellipsoid) is the session's
                    // state, not a bad request: a conflict, whichever it is.
                    Err(e) => conflict(&format!("{e}; the session continues")),
                }
            }
            AcquisitionRequest::CalibrationCancel => {
                // Only the session's samples go: the calibration in effect is not touched.
                let cancelled = self.pipe.collector.take().is_some();
                Reply::done(json!({"calibrating": false, "cancelled": cancelled}))
            }
            AcquisitionRequest::CalibrationGet => {
                Reply::done(self.pipe.settings.calibration.as_ref().map(Calibration::to_value))
            }
            AcquisitionRequest::CalibrationLoad { calibration, force } => match Calibration::from_value(calibration) {
                Ok(cal) => {
                    if let (Some(theirs), Some(ours)) = (&cal.doc.board_serial, self.board_serial())
                        && *theirs != ours
                        && !force
                    {
                        return conflict(&format!(
                            "this calibration is board {theirs}'s, and the board connected is {ours}: a calibration \
                             of another board is not applied (PUT /api/v1/calibration?force=true applies it anyway, \
                             as this board's)"
                        ));
                    }
                    Reply::Done { value: self.load_calibration(cal) }
                }
                Err(e) => Reply::Error(ControlError::invalid(
                    "calibration",
                    format!("{e}; expected a magtrack-calibration version 1 document with 8 sensors"),
                )),
            },
            AcquisitionRequest::CalibrationClear => {
                self.unclaimed_calibration = self.board_serial().is_none();
                self.pipe.calibration_fixed = true;
                self.pipe.set_calibration(None);
                Reply::Done { value: Value::Null }
            }
            AcquisitionRequest::RecordingStart { name } => self.recording_start(name),
            AcquisitionRequest::RecordingStop => self.recording_stop(),
            AcquisitionRequest::RecordingStatus => Reply::done(self.pipe.recording_state()),
            AcquisitionRequest::RecordingList => {
                let dir = &self.config.recordings;
                let mut list = Vec::new();
                if let Ok(entries) = std::fs::read_dir(dir) {
                    for e in entries.flatten() {
                        if let (Ok(meta), Some(name)) = (e.metadata(), e.file_name().to_str())
                            && meta.is_file()
                            && check_recording_name(name).is_ok()
                        {
                            let (recording, segment) = segment_of(name);
                            let entry =
                                json!({"name": name, "bytes": meta.len(), "recording": recording, "segment": segment});
                            list.push(entry);
                        }
                    }
                }
                list.sort_by(|a, b| a["name"].as_str().cmp(&b["name"].as_str()));
                Reply::done(json!({"folder": dir.display().to_string(), "recordings": list}))
            }
            AcquisitionRequest::RefineStart { recording, fixed_positions } => {
                let recording_now = self.pipe.recorder.as_ref().and_then(|r| r.state().name);
                let started = self.refiner.start(
                    &self.config.recordings,
                    &recording,
                    fixed_positions,
                    &self.geometry,
                    recording_now.as_deref(),
                );
                started.map_or_else(Reply::Error, Reply::done)
            }
            AcquisitionRequest::RefineStatus => Reply::done(self.refiner.status()),
            AcquisitionRequest::RefineCancel => self.refiner.cancel().map_or_else(Reply::Error, Reply::done),
            AcquisitionRequest::RefineInstall { refinement } => self.refine_install(refinement),
        }
    }

    /// Puts `cal` in effect (the path of every calibration: loaded, fitted, refined); returns
    /// its document.
    fn load_calibration(&mut self, mut cal: Calibration) -> Value {
        // Whose it is: the connected board's (saved as that board's calibration); with none
        // connected, the next board's to connect.
        match self.board_serial() {
            Some(serial) => cal.doc.board_serial = Some(serial),
            None => self.unclaimed_calibration = true,
        }
        let value = serde_json::to_value(&cal.doc).unwrap_or(Value::Null);
        // A replay's own calibration records no longer replace it.
        self.pipe.calibration_fixed = true;
        self.pipe.set_calibration(Some(cal));
        value
    }

    /// Installs `given` (else the finished job's document): checked against the configured
    /// array, composed with the board calibration, loaded; the positions and the structure
    /// are the tracker's, in the reply.
    fn refine_install(&mut self, given: Option<Value>) -> Reply {
        let value = match given {
            Some(v) => v,
            None => match self.refiner.finished() {
                Some(doc) => serde_json::to_value(doc).unwrap_or(Value::Null),
                None => {
                    return conflict(
                        "no finished refinement to install: give a refinement document, or install after \
                         refine_start's job is done",
                    );
                }
            },
        };
        let invalid = |e: String| Reply::Error(ControlError::invalid("refinement", e));
        let doc = match RefinementDoc::from_value(value) {
            Ok(doc) => doc,
            Err(e) => return invalid(format!("{e}; expected a {REFINEMENT_FORMAT} version 1 document")),
        };
        if let Err(e) = doc.geometry(&self.geometry) {
            return invalid(e.to_string());
        }
        let current = self.pipe.settings.calibration.as_ref().map(|c| &c.doc);
        let cal = match doc.installable(current).and_then(Calibration::from_doc) {
            Ok(cal) => cal,
            Err(e) => return invalid(e.to_string()),
        };
        let calibration = self.load_calibration(cal);
        let offsets: Vec<[f64; 3]> = doc.sensors.iter().map(|s| s.position_mm).collect();
        // ⟨R⟩ was refined jointly with the corrections (the common gain is in its scale): the
        // corrected stream fits it, not a structure identified before.
        let structure = doc.refined_structure().to_file(Some("refined"), u64::try_from(doc.quality.samples).ok());
        info!(created_utc = doc.created_utc, "refinement installed");
        Reply::done(json!({"calibration": calibration, "position_offsets_mm": offsets, "structure": structure}))
    }

    fn recording_start(&mut self, name: Option<String>) -> Reply {
        if self.pipe.recorder.is_some() {
            return conflict("already recording; stop the current recording first");
        }
        let name = name.unwrap_or_else(|| {
            let stamp = crate::calibration::rfc3339(magtrack_wire::clock::utc_ns()).replace([':', '-'], "");
            format!("rec-{}.mtrec", stamp.replace('.', "_"))
        });
        if let Err(e) = check_new_recording_name(&name) {
            return Reply::Error(e);
        }
        if !recorder::segments_in(&self.config.recordings, &name).is_empty() {
            return conflict(&format!("{name} exists; choose another name"));
        }
        let header = self.pipe.recording_header(self.source_name(), self.device_info());
        match Recorder::start(&self.config.recordings, &name, 1, header, self.config.min_free_bytes) {
            Ok(r) => {
                self.pipe.recorder = Some(r);
                self.pipe.failed = None;
                Reply::done(self.pipe.recording_state())
            }
            Err(e) => Reply::Error(e),
        }
    }

    /// Stop: the summary; after the recording stopped on its own, that error (507 for a full
    /// disk, else 409) with what it kept.
    fn recording_stop(&mut self) -> Reply {
        let ended = match self.pipe.recorder.take() {
            Some(r) => self.pipe.end_recording(r.stop()),
            None => match &self.pipe.failed {
                Some((state, error)) => Ended::Failed(state.clone(), error.clone()),
                None => return conflict("not recording"),
            },
        };
        match ended {
            Ended::Stopped(summary) => Reply::Done { value: summary },
            Ended::Failed(state, error) => {
                let kind = match error.kind {
                    ErrorKind::InsufficientStorage => ErrorKind::InsufficientStorage,
                    _ => ErrorKind::Conflict,
                };
                Reply::Error(ControlError::new(
                    kind,
                    format!(
                        "not recording: {} stopped on its own ({}); kept {} segment(s), the last {} with {} frames",
                        state.name.unwrap_or_default(),
                        error.detail,
                        state.segments,
                        state.file.unwrap_or_default(),
                        state.frames
                    ),
                ))
            }
        }
    }
}

fn conflict(detail: &str) -> Reply {
    Reply::Error(ControlError::new(ErrorKind::Conflict, detail))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_values_name_the_field_and_the_allowed_values() {
        let cur = RawConfig { rate_hz: 200, range_ut: 500, averaging: 1, streaming: true };
        for (req, field, allowed) in [
            ((Some(0), None, None), "rate_hz", "allowed 1–200 Sa/s"),
            ((Some(500), None, None), "rate_hz", "allowed 1–200 Sa/s"),
            ((Some(70_000), None, None), "rate_hz", "allowed 1–200 Sa/s"),
            ((None, Some(300), None), "range_ut", "allowed 200 or 500"),
            ((None, None, Some(3)), "filter", "allowed 1, 2, 4, 8, 16"),
        ] {
            let e = requested_config(&cur, req.0, req.1, req.2).unwrap_err();
            assert_eq!(e.kind, ErrorKind::InvalidValue);
            assert_eq!(e.field.as_deref(), Some(field));
            assert!(e.detail.contains(allowed), "{}", e.detail);
        }
        let ok = requested_config(&cur, Some(50), Some(200), Some(4)).unwrap();
        assert_eq!(ok, RawConfig { rate_hz: 50, range_ut: 200, averaging: 4, streaming: true });
    }

    #[test]
    fn the_contracts_limits_are_the_boards() {
        let good = RawConfig { rate_hz: 100, range_ut: 500, averaging: 1, streaming: false };
        for v in 0..=1000u16 {
            let contract = |rate, range, filter| control::validate_config(rate, range, filter).is_ok();
            let board = |raw: RawConfig| raw.validate().is_ok();
            assert_eq!(contract(Some(v.into()), None, None), board(RawConfig { rate_hz: v, ..good }), "rate {v}");
            assert_eq!(contract(None, Some(v.into()), None), board(RawConfig { range_ut: v, ..good }), "range {v}");
            if let Ok(a) = u8::try_from(v) {
                assert_eq!(
                    contract(None, None, Some(v.into())),
                    board(RawConfig { averaging: a, ..good }),
                    "filter {v}"
                );
            }
        }
    }
}
