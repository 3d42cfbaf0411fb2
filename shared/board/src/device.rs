//! The board's side of the command/response rules as a pure state machine, so the
//! simulator, the tests and docs/src/reference/protocol.md share one rule for every reply and NACK code.

use crate::config::{BoardConfig, RawConfig};
use crate::frame::{CorruptReason, Decoded};
use crate::packet::{BoardInfo, NackCode, Packet};

/// The NACK code a board answers a CONFIG_SET with, or the settings it switches to.
/// Fields are judged first (`RawConfig::validate`); then a change of rate, range or
/// averaging while streaming is and stays on is `Busy`, because DATA frames do not say
/// which settings produced them: the host must STOP, reconfigure, START.
pub fn check_config_set(current: &BoardConfig, requested: &RawConfig) -> Result<BoardConfig, NackCode> {
    let next = requested.validate()?;
    if current.streaming() && next.streaming() && !current.same_acquisition(&next) {
        return Err(NackCode::Busy);
    }
    Ok(next)
}

/// The NACK a board sends for a command frame it could not decode. The type code and
/// request id are echoed when the CRC vouched for them, else sent as 0.
pub fn nack_for_corrupt(reason: &CorruptReason) -> Packet {
    let (code, command, request_id) = match *reason {
        CorruptReason::BadCrc => (NackCode::BadCrc, 0, None),
        CorruptReason::Cobs | CorruptReason::TooShort { .. } | CorruptReason::Overlong => {
            (NackCode::Malformed, 0, None)
        }
        CorruptReason::UnknownType { type_code, request_id } => (NackCode::UnknownType, type_code, request_id),
        CorruptReason::WrongLength { type_code, request_id, .. }
        | CorruptReason::InvalidValue { type_code, request_id } => (NackCode::Malformed, type_code, request_id),
    };
    Packet::Nack { request_id: request_id.unwrap_or(0), command, code }
}

/// What a board remembers between commands. Producing DATA frames (timing, sequence
/// numbers) is left to the caller; it streams while `config.streaming()` is true.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardState {
    pub config: BoardConfig,
    pub info: BoardInfo,
}

impl BoardState {
    /// A board just powered up: `BoardConfig::DEFAULT`, not streaming.
    pub fn new(info: BoardInfo) -> BoardState {
        BoardState { config: BoardConfig::DEFAULT, info }
    }

    /// Carries out one received packet and returns the reply the board must send. Every
    /// packet gets exactly one reply; a NACK leaves the state unchanged.
    pub fn handle(&mut self, packet: &Packet) -> Packet {
        let command = packet.type_code();
        let request_id = packet.request_id().unwrap_or(0);
        let ack = Packet::Ack { request_id, command };
        match packet {
            Packet::InfoGet { request_id } => Packet::Info { request_id: *request_id, info: self.info },
            Packet::ConfigGet { request_id } => {
                Packet::Config { request_id: *request_id, config: self.config.to_raw() }
            }
            Packet::ConfigSet { config, .. } => match check_config_set(&self.config, config) {
                Ok(next) => {
                    self.config = next;
                    ack
                }
                Err(code) => Packet::Nack { request_id, command, code },
            },
            Packet::Start { .. } => {
                self.config = self.config.with_streaming(true);
                ack
            }
            Packet::Stop { .. } => {
                self.config = self.config.with_streaming(false);
                ack
            }
            // Board→host packets are not commands: to the board they are unknown types.
            Packet::Info { .. }
            | Packet::Config { .. }
            | Packet::Ack { .. }
            | Packet::Nack { .. }
            | Packet::Data(_) => Packet::Nack { request_id, command, code: NackCode::UnknownType },
        }
    }

    /// `handle` for anything out of the decoder, corrupt frames included.
    pub fn handle_decoded(&mut self, item: &Decoded) -> Packet {
        match item {
            Decoded::Packet(packet) => self.handle(packet),
            Decoded::Corrupt { reason } => nack_for_corrupt(reason),
        }
    }
}
