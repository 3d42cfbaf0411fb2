//! Proptest strategies shared by the integration tests: any packet of protocol v1, and
//! random ways to cut a byte stream into chunks.

#![allow(dead_code)]

use magtrack_board::{
    AXES, BoardInfo, DataFrame, Decoded, Decoder, DecoderStats, FirmwareVersion, NackCode, Packet, RawConfig, SENSORS,
    SensorStatus,
};
use proptest::prelude::*;

pub fn arb_raw_config() -> impl Strategy<Value = RawConfig> {
    (any::<u16>(), any::<u16>(), any::<u8>(), any::<bool>())
        .prop_map(|(rate_hz, range_ut, averaging, streaming)| RawConfig { rate_hz, range_ut, averaging, streaming })
}

pub fn arb_data() -> impl Strategy<Value = DataFrame> {
    (
        any::<u32>(),
        any::<u64>(),
        prop::array::uniform::<_, SENSORS>(prop::array::uniform::<_, AXES>(any::<i16>())),
        prop::array::uniform::<_, SENSORS>(any::<u8>()),
    )
        .prop_map(|(sequence, time_us, counts, status)| DataFrame {
            sequence,
            time_us,
            counts,
            status: status.map(SensorStatus::from_bits),
        })
}

pub fn arb_info() -> impl Strategy<Value = BoardInfo> {
    (any::<u8>(), any::<[u8; 3]>(), any::<u8>(), any::<u64>()).prop_map(
        |(protocol_version, [major, minor, patch], sensor_count, serial_number)| BoardInfo {
            protocol_version,
            firmware: FirmwareVersion { major, minor, patch },
            sensor_count,
            serial_number,
        },
    )
}

/// Every packet type, every field over its full wire range.
pub fn arb_packet() -> impl Strategy<Value = Packet> {
    let id = any::<u16>();
    prop_oneof![
        id.prop_map(|request_id| Packet::InfoGet { request_id }),
        id.prop_map(|request_id| Packet::ConfigGet { request_id }),
        (id, arb_raw_config()).prop_map(|(request_id, config)| Packet::ConfigSet { request_id, config }),
        id.prop_map(|request_id| Packet::Start { request_id }),
        id.prop_map(|request_id| Packet::Stop { request_id }),
        (id, arb_info()).prop_map(|(request_id, info)| Packet::Info { request_id, info }),
        (id, arb_raw_config()).prop_map(|(request_id, config)| Packet::Config { request_id, config }),
        (id, any::<u8>()).prop_map(|(request_id, command)| Packet::Ack { request_id, command }),
        (id, any::<u8>(), any::<u8>()).prop_map(|(request_id, command, code)| Packet::Nack {
            request_id,
            command,
            code: NackCode::from_code(code),
        }),
        arb_data().prop_map(Packet::Data),
    ]
}

/// Chunk sizes to cut a stream with; 0-sized chunks are legal input too.
pub fn arb_chunk_sizes() -> impl Strategy<Value = Vec<usize>> {
    prop::collection::vec(0usize..=80, 1..40)
}

/// Feeds `stream` to a fresh decoder in chunks of the given sizes (cycled until the
/// stream is used up) and returns everything it produced.
pub fn decode_chunked(stream: &[u8], sizes: &[usize]) -> (Vec<Decoded>, DecoderStats) {
    let mut decoder = Decoder::new();
    let mut items = Vec::new();
    let mut rest = stream;
    let mut i = 0;
    while !rest.is_empty() {
        let n = sizes[i % sizes.len()].min(rest.len());
        let (chunk, tail) = rest.split_at(n);
        items.extend(decoder.push(chunk));
        rest = tail;
        i += 1;
        // All-zero sizes would never finish; fall back to one byte.
        if i > sizes.len() && sizes.iter().all(|&s| s == 0) {
            items.extend(decoder.push(rest));
            break;
        }
    }
    (items, decoder.stats())
}

pub fn decode_whole(stream: &[u8]) -> (Vec<Decoded>, DecoderStats) {
    let mut decoder = Decoder::new();
    let items = decoder.push(stream);
    (items, decoder.stats())
}

pub fn packets(items: &[Decoded]) -> Vec<Packet> {
    items
        .iter()
        .filter_map(|item| match item {
            Decoded::Packet(p) => Some(*p),
            Decoded::Corrupt { .. } => None,
        })
        .collect()
}
