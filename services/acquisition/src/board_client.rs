//! Commands to the board and their replies: one command outstanding, a fresh request id per
//! command, replies matched by id, a 250 ms timeout and up to two resends of the same command
//! with the same id (every command is idempotent, docs/src/reference/protocol.md §7). Everything else that
//! arrives meanwhile (DATA, stray replies, corrupt frames) goes to a callback, so no frame is
//! lost while a command is in flight.

use std::sync::mpsc::{Receiver, RecvTimeoutError};
use std::time::{Duration, Instant};

use magtrack_board::{BoardConfig, BoardInfo, NackCode, PROTOCOL_VERSION, Packet, RawConfig, SENSORS, encode};

use crate::source::{DeviceLink, Event};

/// How long to wait for a reply before resending.
pub const REPLY_TIMEOUT: Duration = Duration::from_millis(250);
/// Resends after the first attempt.
pub const RETRIES: u32 = 2;

/// Why a command failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoardError {
    /// No reply after all attempts.
    #[error("the board did not answer {command} ({attempts} attempts, {timeout_ms} ms each)")]
    Timeout { command: &'static str, attempts: u32, timeout_ms: u64 },
    /// The board refused.
    #[error("the board refused {command}: {code:?}")]
    Nack { command: &'static str, code: NackCode },
    /// The link went away.
    #[error("device lost: {0}")]
    Disconnected(String),
    /// A reply of the wrong kind.
    #[error("unexpected reply to {command}: {reply:?}")]
    Unexpected { command: &'static str, reply: Packet },
    /// A board this host cannot drive.
    #[error("unsupported board: {0}")]
    Unsupported(String),
}

/// The host side of the command protocol.
#[derive(Debug, Default)]
pub struct BoardClient {
    last_id: u16,
}

fn name(p: &Packet) -> &'static str {
    match p {
        Packet::InfoGet { .. } => "INFO_GET",
        Packet::ConfigGet { .. } => "CONFIG_GET",
        Packet::ConfigSet { .. } => "CONFIG_SET",
        Packet::Start { .. } => "START",
        Packet::Stop { .. } => "STOP",
        _ => "?",
    }
}

impl BoardClient {
    fn next_id(&mut self) -> u16 {
        self.last_id = if self.last_id == u16::MAX { 1 } else { self.last_id + 1 };
        self.last_id
    }

    /// Sends the command `make(id)` and returns its reply; other events go to `other`.
    pub fn command(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        make: impl Fn(u16) -> Packet,
        other: &mut dyn FnMut(Event),
    ) -> Result<Packet, BoardError> {
        let id = self.next_id();
        let packet = make(id);
        let command = name(&packet);
        let frame = encode(&packet);
        for _attempt in 0..=RETRIES {
            link.send(&frame).map_err(|e| BoardError::Disconnected(e.to_string()))?;
            let deadline = Instant::now() + REPLY_TIMEOUT;
            loop {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                match events.recv_timeout(left) {
                    Ok(Event::Packet { link: l, packet: reply, .. })
                        if l == link.id
                            && reply.request_id() == Some(id)
                            && matches!(
                                reply,
                                Packet::Info { .. } | Packet::Config { .. } | Packet::Ack { .. } | Packet::Nack { .. }
                            ) =>
                    {
                        return match reply {
                            Packet::Nack { code, .. } => Err(BoardError::Nack { command, code }),
                            reply => Ok(reply),
                        };
                    }
                    Ok(Event::Closed { link: l, why }) if l == link.id => {
                        other(Event::Closed { link: l, why: why.clone() });
                        return Err(BoardError::Disconnected(why));
                    }
                    Ok(event) => other(event),
                    Err(RecvTimeoutError::Timeout) => break,
                    Err(RecvTimeoutError::Disconnected) => {
                        return Err(BoardError::Disconnected("channel closed".into()));
                    }
                }
            }
        }
        Err(BoardError::Timeout { command, attempts: RETRIES + 1, timeout_ms: REPLY_TIMEOUT.as_millis() as u64 })
    }

    fn ack(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        make: impl Fn(u16) -> Packet,
        other: &mut dyn FnMut(Event),
    ) -> Result<(), BoardError> {
        let command = name(&make(0));
        match self.command(link, events, make, other)? {
            Packet::Ack { .. } => Ok(()),
            reply => Err(BoardError::Unexpected { command, reply }),
        }
    }

    /// STOP.
    pub fn stop(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        other: &mut dyn FnMut(Event),
    ) -> Result<(), BoardError> {
        self.ack(link, events, |request_id| Packet::Stop { request_id }, other)
    }

    /// START.
    pub fn start(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        other: &mut dyn FnMut(Event),
    ) -> Result<(), BoardError> {
        self.ack(link, events, |request_id| Packet::Start { request_id }, other)
    }

    /// CONFIG_SET.
    pub fn config_set(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        config: RawConfig,
        other: &mut dyn FnMut(Event),
    ) -> Result<(), BoardError> {
        self.ack(link, events, |request_id| Packet::ConfigSet { request_id, config }, other)
    }

    /// CONFIG_GET.
    pub fn config_get(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        other: &mut dyn FnMut(Event),
    ) -> Result<RawConfig, BoardError> {
        match self.command(link, events, |request_id| Packet::ConfigGet { request_id }, other)? {
            Packet::Config { config, .. } => Ok(config),
            reply => Err(BoardError::Unexpected { command: "CONFIG_GET", reply }),
        }
    }

    /// INFO_GET; refuses a board that is not protocol v1 with 8 sensors.
    pub fn info(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        other: &mut dyn FnMut(Event),
    ) -> Result<BoardInfo, BoardError> {
        match self.command(link, events, |request_id| Packet::InfoGet { request_id }, other)? {
            Packet::Info { info, .. } => {
                if info.protocol_version != PROTOCOL_VERSION || usize::from(info.sensor_count) != SENSORS {
                    return Err(BoardError::Unsupported(format!(
                        "protocol {} with {} sensors; this host drives protocol {PROTOCOL_VERSION} with {SENSORS}",
                        info.protocol_version, info.sensor_count
                    )));
                }
                Ok(info)
            }
            reply => Err(BoardError::Unexpected { command: "INFO_GET", reply }),
        }
    }

    /// The connection sequence of docs/src/reference/protocol.md §7: 0x00, STOP, INFO_GET, CONFIG_SET (streaming
    /// off), CONFIG_GET to confirm, then START if `config` streams.
    pub fn connect(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        config: BoardConfig,
        other: &mut dyn FnMut(Event),
    ) -> Result<(BoardInfo, RawConfig), BoardError> {
        link.send(&[0x00]).map_err(|e| BoardError::Disconnected(e.to_string()))?;
        self.stop(link, events, other)?;
        let info = self.info(link, events, other)?;
        self.config_set(link, events, config.with_streaming(false).to_raw(), other)?;
        if config.streaming() {
            self.start(link, events, other)?;
        }
        let confirmed = self.config_get(link, events, other)?;
        Ok((info, confirmed))
    }

    /// Changes rate, range and averaging: STOP, CONFIG_SET, START when streaming (the board
    /// refuses such a change while streaming), else one CONFIG_SET. Returns CONFIG_GET's answer.
    pub fn reconfigure(
        &mut self,
        link: &mut DeviceLink,
        events: &Receiver<Event>,
        config: BoardConfig,
        other: &mut dyn FnMut(Event),
    ) -> Result<RawConfig, BoardError> {
        if config.streaming() {
            self.stop(link, events, other)?;
            self.config_set(link, events, config.with_streaming(false).to_raw(), other)?;
            self.start(link, events, other)?;
        } else {
            self.config_set(link, events, config.to_raw(), other)?;
        }
        self.config_get(link, events, other)
    }
}
