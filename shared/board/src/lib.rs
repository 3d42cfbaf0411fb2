//! Protocol v1 codec for the magnetometer board's serial link: packets, COBS + CRC-32
//! framing, a chunking-independent streaming decoder, and the board's command rules.
//! Pure library (no I/O, no threads) shared by the acquisition service and the simulator.
//!
//! The wire format is specified in the guide's `docs/src/reference/protocol.md`; the
//! byte layouts there are checked against this code by the crate's tests.
//!
//! ```
//! use magtrack_board::{Decoded, Decoder, Packet, encode};
//!
//! let frame = encode(&Packet::InfoGet { request_id: 7 });
//! let mut decoder = Decoder::new();
//! let items = decoder.push(&frame);
//! assert_eq!(items, vec![Decoded::Packet(Packet::InfoGet { request_id: 7 })]);
//! ```

mod config;
mod device;
mod frame;
mod packet;
mod units;

pub use config::{Averaging, BoardConfig, RATE_HZ_MAX, RATE_HZ_MIN, Range, RawConfig};
pub use device::{BoardState, check_config_set, nack_for_corrupt};
pub use frame::{CorruptReason, Decoded, Decoder, DecoderStats, MAX_FRAME_LEN, decode_frame, encode};
pub use packet::{
    BoardInfo, CRC_LEN, DataFrame, FirmwareVersion, MAX_PACKET_LEN, NackCode, Packet, PacketType, SensorStatus,
};
pub use units::{COUNT_MAX, COUNT_MIN, FULL_SCALE_COUNTS, counts_to_ut, is_saturated, ut_to_counts};

/// Number of magnetometer chips on the board; fixes the DATA layout for protocol v1.
pub const SENSORS: usize = 8;

/// Axes per magnetometer chip (x, y, z).
pub const AXES: usize = 3;

/// Protocol version reported in INFO; bumped on any incompatible wire change.
pub const PROTOCOL_VERSION: u8 = 1;
