//! Framing: packet bytes + CRC-32, COBS-encoded, between 0x00 delimiters; and the
//! streaming `Decoder` that splits a byte stream at 0x00 and turns each frame into a
//! `Decoded` value, whatever the chunking of its input.
//!
//! COBS comes from the `cobs` crate (jamesmunns/cobs.rs, MIT/Apache like this workspace,
//! no_std, maintained): only its slice functions are used, because this decoder does its
//! own delimiter scan to bound memory and to count discarded bytes. `corncobs` would
//! fit too but is MPL-2.0.

use crate::packet::{CRC_LEN, MAX_PACKET_LEN, Packet};
use std::fmt;

/// Longest COBS body (delimiters excluded) the decoder buffers before it gives up on a
/// frame as over-long: over three times the longest v1 frame (74 bytes), so only garbage
/// ever hits it, and garbage never costs more memory than this.
pub const MAX_FRAME_LEN: usize = 256;

const _: () = assert!(cobs::max_encoding_length(MAX_PACKET_LEN) <= MAX_FRAME_LEN);

/// The bytes to send for `packet`: 0x00, COBS(packet bytes ‖ CRC-32 LE), 0x00.
///
/// The trailing 0x00 ends the frame. The leading one costs a byte but closes whatever
/// damaged fragment the receiver may be holding (a frame whose tail was lost, line noise,
/// the middle of a frame at port open), so the fragment cannot swallow this frame's start:
/// one damaged frame never costs the intact frame after it.
pub fn encode(packet: &Packet) -> Vec<u8> {
    let mut bytes = packet.to_bytes();
    let crc = crc32fast::hash(&bytes);
    bytes.extend_from_slice(&crc.to_le_bytes());
    let mut frame = Vec::with_capacity(cobs::max_encoding_length(bytes.len()) + 2);
    frame.push(0x00);
    frame.extend_from_slice(&cobs::encode_vec(&bytes));
    frame.push(0x00);
    frame
}

/// Decodes one frame: the COBS body between two delimiters, with or without the 0x00
/// around it (so `decode_frame(&encode(p))` works). Any other 0x00 makes it invalid COBS.
pub fn decode_frame(body: &[u8]) -> Result<Packet, CorruptReason> {
    let body = body.strip_prefix(&[0x00]).unwrap_or(body);
    let body = body.strip_suffix(&[0x00]).unwrap_or(body);
    if body.contains(&0x00) {
        return Err(CorruptReason::Cobs);
    }
    if body.len() > MAX_FRAME_LEN {
        return Err(CorruptReason::Overlong);
    }
    // COBS never expands on decoding, so a body-sized scratch buffer always suffices.
    let mut scratch = [0u8; MAX_FRAME_LEN];
    let dest = scratch.get_mut(..body.len()).ok_or(CorruptReason::Overlong)?;
    let decoded_len = match cobs::decode(body, dest) {
        Ok(report) => report.frame_size(),
        Err(_) => return Err(CorruptReason::Cobs),
    };
    let bytes = dest.get(..decoded_len).ok_or(CorruptReason::Cobs)?;
    let Some((packet, crc)) = bytes.split_last_chunk::<CRC_LEN>() else {
        return Err(CorruptReason::TooShort { len: bytes.len() });
    };
    if packet.is_empty() {
        return Err(CorruptReason::TooShort { len: bytes.len() });
    }
    if crc32fast::hash(packet) != u32::from_le_bytes(*crc) {
        return Err(CorruptReason::BadCrc);
    }
    Packet::from_bytes(packet)
}

/// Why a frame was dropped. Fields that identify the packet are only filled in once its
/// CRC has checked out, so they can be trusted enough to address a NACK.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CorruptReason {
    /// The COBS stuffing is inconsistent (a code byte points past the frame's end).
    Cobs,
    /// Fewer bytes than a type code plus CRC after COBS decoding.
    TooShort { len: usize },
    /// CRC-32 mismatch: damaged, truncated, or two frames merged by a lost delimiter.
    BadCrc,
    /// CRC good, type code not in protocol v1. `request_id` is bytes 1–2, if present.
    UnknownType { type_code: u8, request_id: Option<u16> },
    /// CRC good, length not the fixed length of its type (CRC excluded in both counts).
    WrongLength { type_code: u8, request_id: Option<u16>, expected: usize, actual: usize },
    /// CRC and length good, a boolean field byte is neither 0 nor 1.
    InvalidValue { type_code: u8, request_id: Option<u16> },
    /// More than `MAX_FRAME_LEN` bytes without a delimiter; dropped up to the next 0x00.
    Overlong,
}

impl fmt::Display for CorruptReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CorruptReason::Cobs => write!(f, "invalid COBS encoding"),
            CorruptReason::TooShort { len } => write!(f, "frame too short ({len} bytes)"),
            CorruptReason::BadCrc => write!(f, "CRC mismatch"),
            CorruptReason::UnknownType { type_code, .. } => {
                write!(f, "unknown packet type 0x{type_code:02X}")
            }
            CorruptReason::WrongLength { type_code, expected, actual, .. } => {
                write!(f, "packet type 0x{type_code:02X} has {actual} bytes, expected {expected}")
            }
            CorruptReason::InvalidValue { type_code, .. } => {
                write!(f, "packet type 0x{type_code:02X} has an invalid field value")
            }
            CorruptReason::Overlong => {
                write!(f, "frame longer than {MAX_FRAME_LEN} bytes without delimiter")
            }
        }
    }
}

/// One item out of the decoder: a good packet, or a frame that was dropped and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Decoded {
    Packet(Packet),
    Corrupt { reason: CorruptReason },
}

/// Running totals since the decoder was made. `bytes_discarded` counts every byte of a
/// corrupt or over-long frame, its closing delimiter included; a 0x00 that closes no
/// bytes (the one leading every frame, idle fill) is not counted anywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub struct DecoderStats {
    pub frames_ok: u64,
    /// Every `Decoded::Corrupt` emitted, whatever its reason.
    pub frames_corrupt: u64,
    pub crc_errors: u64,
    pub overlong_frames: u64,
    pub bytes_discarded: u64,
}

/// Streaming decoder: feed it bytes as they arrive, in chunks of any size; the sequence
/// of items (and the stats) depends only on the concatenated bytes. Memory is bounded by
/// `MAX_FRAME_LEN`.
#[derive(Debug, Clone)]
pub struct Decoder {
    body: Vec<u8>,
    /// Inside an over-long frame: drop everything up to the next delimiter.
    skipping: bool,
    stats: DecoderStats,
}

impl Default for Decoder {
    fn default() -> Self {
        Decoder::new()
    }
}

impl Decoder {
    pub fn new() -> Decoder {
        Decoder { body: Vec::with_capacity(MAX_FRAME_LEN), skipping: false, stats: DecoderStats::default() }
    }

    /// Feeds `bytes` and returns the items completed by them, in stream order.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Decoded> {
        let mut items = Vec::new();
        self.push_each(bytes, |item| items.push(item));
        items
    }

    /// Feeds `bytes` and hands each completed item to `on_item`, in stream order, without
    /// allocating a result vector.
    pub fn push_each(&mut self, bytes: &[u8], mut on_item: impl FnMut(Decoded)) {
        let mut rest = bytes;
        while !rest.is_empty() {
            match rest.iter().position(|&b| b == 0x00) {
                Some(at) => {
                    let (chunk, after) = rest.split_at(at);
                    self.absorb(chunk, &mut on_item);
                    self.end_frame(&mut on_item);
                    rest = after.get(1..).unwrap_or_default();
                }
                None => {
                    self.absorb(rest, &mut on_item);
                    rest = &[];
                }
            }
        }
    }

    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes of an unfinished frame held while waiting for its delimiter.
    pub fn buffered_len(&self) -> usize {
        self.body.len()
    }

    /// Adds delimiter-free bytes to the current frame.
    fn absorb(&mut self, chunk: &[u8], on_item: &mut impl FnMut(Decoded)) {
        if self.skipping {
            self.stats.bytes_discarded += chunk.len() as u64;
        } else if self.body.len() + chunk.len() <= MAX_FRAME_LEN {
            self.body.extend_from_slice(chunk);
        } else {
            // Report as soon as the limit is crossed, not at the far-away delimiter, so a
            // host sees a stuck or babbling line promptly.
            self.stats.bytes_discarded += (self.body.len() + chunk.len()) as u64;
            self.stats.overlong_frames += 1;
            self.body.clear();
            self.skipping = true;
            self.corrupt(CorruptReason::Overlong, on_item);
        }
    }

    /// Handles a delimiter: decode the frame it ends, if any.
    fn end_frame(&mut self, on_item: &mut impl FnMut(Decoded)) {
        if self.skipping {
            self.skipping = false;
            self.stats.bytes_discarded += 1;
            return;
        }
        if self.body.is_empty() {
            return;
        }
        match decode_frame(&self.body) {
            Ok(packet) => {
                self.stats.frames_ok += 1;
                on_item(Decoded::Packet(packet));
            }
            Err(reason) => {
                self.stats.bytes_discarded += self.body.len() as u64 + 1;
                if reason == CorruptReason::BadCrc {
                    self.stats.crc_errors += 1;
                }
                self.corrupt(reason, on_item);
            }
        }
        self.body.clear();
    }

    fn corrupt(&mut self, reason: CorruptReason, on_item: &mut impl FnMut(Decoded)) {
        self.stats.frames_corrupt += 1;
        on_item(Decoded::Corrupt { reason });
    }
}
