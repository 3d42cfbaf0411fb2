//! Packet types of protocol v1 and their byte layouts (type code, little-endian fields),
//! without framing: `Packet::to_bytes` / `Packet::from_bytes` cover everything the CRC
//! covers; COBS, CRC and the delimiter live in `frame.rs`.

use crate::config::{Range, RawConfig};
use crate::frame::CorruptReason;
use crate::{AXES, SENSORS};

/// Bytes of CRC-32 appended to every packet inside the frame.
pub const CRC_LEN: usize = 4;

/// Longest packet of protocol v1 (DATA), CRC included, before COBS encoding.
pub const MAX_PACKET_LEN: usize = PacketType::Data.packet_len() + CRC_LEN;

/// One-byte type code at offset 0 of every packet. Host→board commands have the top bit
/// clear, board→host packets have it set (replies to a GET are the GET's code | 0x80).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PacketType {
    InfoGet,
    ConfigGet,
    ConfigSet,
    Start,
    Stop,
    Info,
    Config,
    Ack,
    Nack,
    Data,
}

impl PacketType {
    /// Every packet type, commands first.
    pub const ALL: [PacketType; 10] = [
        PacketType::InfoGet,
        PacketType::ConfigGet,
        PacketType::ConfigSet,
        PacketType::Start,
        PacketType::Stop,
        PacketType::Info,
        PacketType::Config,
        PacketType::Ack,
        PacketType::Nack,
        PacketType::Data,
    ];

    /// The type code on the wire.
    pub const fn code(self) -> u8 {
        match self {
            PacketType::InfoGet => 0x01,
            PacketType::ConfigGet => 0x02,
            PacketType::ConfigSet => 0x03,
            PacketType::Start => 0x04,
            PacketType::Stop => 0x05,
            PacketType::Info => 0x81,
            PacketType::Config => 0x82,
            PacketType::Ack => 0x90,
            PacketType::Nack => 0x91,
            PacketType::Data => 0xA0,
        }
    }

    /// The packet type with wire code `code`, if v1 defines one.
    pub fn from_code(code: u8) -> Option<PacketType> {
        PacketType::ALL.into_iter().find(|t| t.code() == code)
    }

    /// Exact packet length in bytes, type code included, CRC excluded. Every v1 packet has
    /// a fixed length; any other length is rejected as malformed.
    pub const fn packet_len(self) -> usize {
        match self {
            PacketType::InfoGet | PacketType::ConfigGet | PacketType::Start | PacketType::Stop => 3,
            PacketType::ConfigSet | PacketType::Config => 9,
            PacketType::Info => 16,
            PacketType::Ack => 4,
            PacketType::Nack => 5,
            PacketType::Data => 1 + 4 + 8 + 2 * AXES * SENSORS + SENSORS,
        }
    }

    /// True for host→board commands.
    pub const fn is_command(self) -> bool {
        self.code() & 0x80 == 0
    }

    /// Every type except DATA carries a u16 request id at offset 1.
    pub const fn has_request_id(self) -> bool {
        !matches!(self, PacketType::Data)
    }
}

/// Why the board refused a command (NACK payload). Unassigned codes decode as `Other` so
/// a v1 host still sees the NACK if a later firmware adds codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NackCode {
    /// The command frame failed its CRC check.
    BadCrc,
    /// Bad COBS, wrong length for its type, or a field byte outside its encoding (e.g. a
    /// boolean other than 0/1).
    Malformed,
    /// Type code not defined, or not a command (a board→host type sent to the board).
    UnknownType,
    /// CONFIG_SET rate outside `RATE_HZ_MIN..=RATE_HZ_MAX`.
    RateOutOfRange,
    /// CONFIG_SET range is not 200 or 500 µT.
    RangeInvalid,
    /// CONFIG_SET averaging is not 1, 2, 4, 8 or 16.
    AveragingInvalid,
    /// CONFIG_SET would change rate, range or averaging while streaming stays on.
    Busy,
    /// A valid command the board could not carry out (e.g. a chip did not take its new
    /// settings); the board rolled back to its previous state.
    Internal,
    /// A code this version does not assign (never 1..=8).
    Other(u8),
}

impl NackCode {
    /// The code on the wire.
    pub fn code(self) -> u8 {
        match self {
            NackCode::BadCrc => 0x01,
            NackCode::Malformed => 0x02,
            NackCode::UnknownType => 0x03,
            NackCode::RateOutOfRange => 0x04,
            NackCode::RangeInvalid => 0x05,
            NackCode::AveragingInvalid => 0x06,
            NackCode::Busy => 0x07,
            NackCode::Internal => 0x08,
            NackCode::Other(code) => code,
        }
    }

    /// The NACK code for wire value `code`; total, so every byte decodes.
    pub fn from_code(code: u8) -> NackCode {
        match code {
            0x01 => NackCode::BadCrc,
            0x02 => NackCode::Malformed,
            0x03 => NackCode::UnknownType,
            0x04 => NackCode::RateOutOfRange,
            0x05 => NackCode::RangeInvalid,
            0x06 => NackCode::AveragingInvalid,
            0x07 => NackCode::Busy,
            0x08 => NackCode::Internal,
            other => NackCode::Other(other),
        }
    }
}

/// Per-sensor status byte of a DATA frame. Reserved bits are kept as received so that
/// decoding and re-encoding is exact; v1 senders set them to 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct SensorStatus(u8);

impl SensorStatus {
    /// Bit 0: at least one axis of this sensor reads a saturated count.
    pub const SATURATED: u8 = 0x01;
    /// Bit 1: the I²C read failed; this sensor's counts are 0 and must be ignored.
    pub const READ_ERROR: u8 = 0x02;
    /// No flag set.
    pub const OK: SensorStatus = SensorStatus(0);

    pub fn new(saturated: bool, read_error: bool) -> SensorStatus {
        let mut bits = 0;
        if saturated {
            bits |= Self::SATURATED;
        }
        if read_error {
            bits |= Self::READ_ERROR;
        }
        SensorStatus(bits)
    }

    /// The status a board reports for a sensor that read `counts` (or failed to read).
    pub fn from_counts(counts: [i16; AXES], read_error: bool) -> SensorStatus {
        let saturated = !read_error && counts.into_iter().any(crate::units::is_saturated);
        SensorStatus::new(saturated, read_error)
    }

    pub fn from_bits(bits: u8) -> SensorStatus {
        SensorStatus(bits)
    }

    pub fn bits(self) -> u8 {
        self.0
    }

    pub fn saturated(self) -> bool {
        self.0 & Self::SATURATED != 0
    }

    pub fn read_error(self) -> bool {
        self.0 & Self::READ_ERROR != 0
    }
}

/// One output sample of all sensors (DATA payload).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct DataFrame {
    /// Sample number since power-up, +1 per sample produced (also for samples the board
    /// could not send), wrapping at 2^32; a gap means lost samples.
    pub sequence: u32,
    /// Board clock at the sample's measurement trigger, µs since power-up.
    pub time_us: u64,
    /// Raw signed 14-bit counts, `counts[sensor][axis]`, axis order x, y, z.
    pub counts: [[i16; AXES]; SENSORS],
    pub status: [SensorStatus; SENSORS],
}

impl DataFrame {
    /// The counts as µT for the range the board was configured with.
    pub fn field_ut(&self, range: Range) -> [[f64; AXES]; SENSORS] {
        self.counts.map(|axes| axes.map(|c| crate::units::counts_to_ut(c, range)))
    }
}

/// Firmware version reported in INFO.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct FirmwareVersion {
    pub major: u8,
    pub minor: u8,
    pub patch: u8,
}

/// INFO payload: what the board is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct BoardInfo {
    /// `PROTOCOL_VERSION` of the firmware; a v1 host must refuse any other value.
    pub protocol_version: u8,
    pub firmware: FirmwareVersion,
    /// Chips fitted; a v1 board always reports `SENSORS`.
    pub sensor_count: u8,
    pub serial_number: u64,
}

impl BoardInfo {
    /// The serial number as the status, the calibrations and the saved state spell it: 16
    /// upper-case hex digits (a JSON number would lose digits above 2⁵³ in JavaScript).
    pub fn serial_text(&self) -> String {
        format!("{:016X}", self.serial_number)
    }
}

/// Every packet of protocol v1. Field values are carried as on the wire, so any packet
/// that decodes also encodes back to the same bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Packet {
    /// Host→board: ask for INFO.
    InfoGet { request_id: u16 },
    /// Host→board: ask for CONFIG.
    ConfigGet { request_id: u16 },
    /// Host→board: replace all settings; answered ACK or NACK.
    ConfigSet { request_id: u16, config: RawConfig },
    /// Host→board: streaming on, other settings kept; answered ACK.
    Start { request_id: u16 },
    /// Host→board: streaming off, other settings kept; answered ACK.
    Stop { request_id: u16 },
    /// Board→host: reply to INFO_GET.
    Info { request_id: u16, info: BoardInfo },
    /// Board→host: reply to CONFIG_GET with the current settings.
    Config { request_id: u16, config: RawConfig },
    /// Board→host: command `command` (its type code) was carried out.
    Ack { request_id: u16, command: u8 },
    /// Board→host: command `command` was refused; board state unchanged.
    Nack { request_id: u16, command: u8, code: NackCode },
    /// Board→host: one sample, unsolicited while streaming.
    Data(DataFrame),
}

impl Packet {
    pub fn packet_type(&self) -> PacketType {
        match self {
            Packet::InfoGet { .. } => PacketType::InfoGet,
            Packet::ConfigGet { .. } => PacketType::ConfigGet,
            Packet::ConfigSet { .. } => PacketType::ConfigSet,
            Packet::Start { .. } => PacketType::Start,
            Packet::Stop { .. } => PacketType::Stop,
            Packet::Info { .. } => PacketType::Info,
            Packet::Config { .. } => PacketType::Config,
            Packet::Ack { .. } => PacketType::Ack,
            Packet::Nack { .. } => PacketType::Nack,
            Packet::Data(_) => PacketType::Data,
        }
    }

    pub fn type_code(&self) -> u8 {
        self.packet_type().code()
    }

    /// The request id, for every packet but DATA.
    pub fn request_id(&self) -> Option<u16> {
        match *self {
            Packet::InfoGet { request_id }
            | Packet::ConfigGet { request_id }
            | Packet::ConfigSet { request_id, .. }
            | Packet::Start { request_id }
            | Packet::Stop { request_id }
            | Packet::Info { request_id, .. }
            | Packet::Config { request_id, .. }
            | Packet::Ack { request_id, .. }
            | Packet::Nack { request_id, .. } => Some(request_id),
            Packet::Data(_) => None,
        }
    }

    /// The packet's bytes as covered by the CRC: type code then fields, little-endian.
    pub fn to_bytes(&self) -> Vec<u8> {
        let ptype = self.packet_type();
        let mut out = Vec::with_capacity(ptype.packet_len() + CRC_LEN);
        out.push(ptype.code());
        if let Some(request_id) = self.request_id() {
            out.extend_from_slice(&request_id.to_le_bytes());
        }
        match self {
            Packet::InfoGet { .. } | Packet::ConfigGet { .. } | Packet::Start { .. } | Packet::Stop { .. } => {}
            Packet::ConfigSet { config, .. } | Packet::Config { config, .. } => {
                out.extend_from_slice(&config.rate_hz.to_le_bytes());
                out.extend_from_slice(&config.range_ut.to_le_bytes());
                out.push(config.averaging);
                out.push(u8::from(config.streaming));
            }
            Packet::Info { info, .. } => {
                out.push(info.protocol_version);
                out.extend_from_slice(&[info.firmware.major, info.firmware.minor, info.firmware.patch]);
                out.push(info.sensor_count);
                out.extend_from_slice(&info.serial_number.to_le_bytes());
            }
            Packet::Ack { command, .. } => out.push(*command),
            Packet::Nack { command, code, .. } => {
                out.push(*command);
                out.push(code.code());
            }
            Packet::Data(data) => {
                out.extend_from_slice(&data.sequence.to_le_bytes());
                out.extend_from_slice(&data.time_us.to_le_bytes());
                for count in data.counts.as_flattened() {
                    out.extend_from_slice(&count.to_le_bytes());
                }
                out.extend(data.status.iter().map(|s| s.bits()));
            }
        }
        debug_assert_eq!(out.len(), ptype.packet_len());
        out
    }

    /// Parses CRC-checked packet bytes (type code onwards, CRC stripped). Checks type and
    /// exact length; field values are not judged here (see `RawConfig::validate`) except
    /// booleans, which must be 0 or 1.
    pub fn from_bytes(bytes: &[u8]) -> Result<Packet, CorruptReason> {
        let mut reader = Reader(bytes);
        let Some(type_code) = reader.u8() else {
            return Err(CorruptReason::TooShort { len: 0 });
        };
        // Offset 1 holds a request id for every type but DATA, including types defined
        // later, so an unknown or malformed command can still be NACKed by id.
        let offered_id = Reader(reader.0).u16();
        let Some(ptype) = PacketType::from_code(type_code) else {
            return Err(CorruptReason::UnknownType { type_code, request_id: offered_id });
        };
        let request_id = offered_id.filter(|_| ptype.has_request_id());
        if bytes.len() != ptype.packet_len() {
            return Err(CorruptReason::WrongLength {
                type_code,
                request_id,
                expected: ptype.packet_len(),
                actual: bytes.len(),
            });
        }
        // The length is exact, so the reader cannot run dry: `None` can only come from a
        // field byte outside its encoding.
        parse_fields(ptype, &mut reader).ok_or(CorruptReason::InvalidValue { type_code, request_id })
    }
}

fn parse_fields(ptype: PacketType, r: &mut Reader<'_>) -> Option<Packet> {
    let request_id = if ptype.has_request_id() { r.u16()? } else { 0 };
    let packet = match ptype {
        PacketType::InfoGet => Packet::InfoGet { request_id },
        PacketType::ConfigGet => Packet::ConfigGet { request_id },
        PacketType::Start => Packet::Start { request_id },
        PacketType::Stop => Packet::Stop { request_id },
        PacketType::ConfigSet => Packet::ConfigSet { request_id, config: raw_config(r)? },
        PacketType::Config => Packet::Config { request_id, config: raw_config(r)? },
        PacketType::Info => Packet::Info {
            request_id,
            info: BoardInfo {
                protocol_version: r.u8()?,
                firmware: FirmwareVersion { major: r.u8()?, minor: r.u8()?, patch: r.u8()? },
                sensor_count: r.u8()?,
                serial_number: u64::from_le_bytes(r.array()?),
            },
        },
        PacketType::Ack => Packet::Ack { request_id, command: r.u8()? },
        PacketType::Nack => Packet::Nack { request_id, command: r.u8()?, code: NackCode::from_code(r.u8()?) },
        PacketType::Data => {
            let sequence = u32::from_le_bytes(r.array()?);
            let time_us = u64::from_le_bytes(r.array()?);
            let mut counts = [[0i16; AXES]; SENSORS];
            for count in counts.as_flattened_mut() {
                *count = i16::from_le_bytes(r.array()?);
            }
            let mut status = [SensorStatus::OK; SENSORS];
            for s in &mut status {
                *s = SensorStatus::from_bits(r.u8()?);
            }
            Packet::Data(DataFrame { sequence, time_us, counts, status })
        }
    };
    Some(packet)
}

fn raw_config(r: &mut Reader<'_>) -> Option<RawConfig> {
    Some(RawConfig {
        rate_hz: r.u16()?,
        range_ut: r.u16()?,
        averaging: r.u8()?,
        streaming: match r.u8()? {
            0 => false,
            1 => true,
            _ => return None,
        },
    })
}

/// Little-endian cursor whose reads return `None` instead of panicking past the end.
struct Reader<'a>(&'a [u8]);

impl Reader<'_> {
    fn array<const N: usize>(&mut self) -> Option<[u8; N]> {
        let (head, rest) = self.0.split_first_chunk::<N>()?;
        self.0 = rest;
        Some(*head)
    }

    fn u8(&mut self) -> Option<u8> {
        self.array::<1>().map(|[b]| b)
    }

    fn u16(&mut self) -> Option<u16> {
        self.array().map(u16::from_le_bytes)
    }
}
