//! Round trips: every packet type through encode → decode, whole and randomly chunked,
//! alone and as a back-to-back stream.

use crate::common;

use common::{arb_chunk_sizes, arb_packet, decode_chunked, decode_whole};
use magtrack_board::{Decoded, Decoder, DecoderStats, MAX_FRAME_LEN, Packet, PacketType, decode_frame, encode};
use proptest::prelude::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn packet_round_trips(packet in arb_packet()) {
        let frame = encode(&packet);
        // Delimiters only at both ends: a 0x00 inside a payload must have been stuffed.
        prop_assert_eq!(frame.first(), Some(&0x00));
        prop_assert_eq!(frame.last(), Some(&0x00));
        prop_assert!(!frame[1..frame.len() - 1].contains(&0x00));
        prop_assert!(frame.len() - 2 <= MAX_FRAME_LEN);

        prop_assert_eq!(decode_frame(&frame), Ok(packet));
        prop_assert_eq!(Packet::from_bytes(&packet.to_bytes()), Ok(packet));
        prop_assert_eq!(packet.to_bytes().len(), packet.packet_type().packet_len());

        let mut decoder = Decoder::new();
        prop_assert_eq!(decoder.push(&frame), vec![Decoded::Packet(packet)]);
        prop_assert_eq!(decoder.stats(), DecoderStats { frames_ok: 1, ..DecoderStats::default() });
        prop_assert_eq!(decoder.buffered_len(), 0);
    }

    #[test]
    fn stream_round_trips_through_any_chunking(
        sent in prop::collection::vec(arb_packet(), 0..30),
        sizes in arb_chunk_sizes(),
    ) {
        let stream: Vec<u8> = sent.iter().flat_map(encode).collect();
        let expected: Vec<Decoded> = sent.iter().copied().map(Decoded::Packet).collect();
        let (whole, whole_stats) = decode_whole(&stream);
        prop_assert_eq!(&whole, &expected);
        prop_assert_eq!(whole_stats.frames_ok, sent.len() as u64);
        prop_assert_eq!(whole_stats.bytes_discarded, 0);

        let (chunked, chunked_stats) = decode_chunked(&stream, &sizes);
        prop_assert_eq!(chunked, expected);
        prop_assert_eq!(chunked_stats, whole_stats);

        let (bytewise, bytewise_stats) = decode_chunked(&stream, &[1]);
        prop_assert_eq!(bytewise, whole);
        prop_assert_eq!(bytewise_stats, whole_stats);
    }
}

#[test]
fn every_packet_type_has_its_code_and_length() {
    // Codes are distinct and round-trip; commands are exactly those with the top bit clear.
    for ptype in PacketType::ALL {
        assert_eq!(PacketType::from_code(ptype.code()), Some(ptype));
        assert_eq!(ptype.is_command(), ptype.code() < 0x80);
    }
    let mut codes: Vec<u8> = PacketType::ALL.iter().map(|t| t.code()).collect();
    codes.sort_unstable();
    codes.dedup();
    assert_eq!(codes.len(), PacketType::ALL.len());
    assert_eq!(PacketType::Data.packet_len(), 69);
    assert_eq!(magtrack_board::MAX_PACKET_LEN, 73);
}

#[test]
fn frames_without_leading_delimiter_still_decode() {
    // A sender that only terminates frames (no leading 0x00) is still understood.
    let packets = [Packet::Start { request_id: 1 }, Packet::Stop { request_id: 2 }];
    let stream: Vec<u8> = packets.iter().flat_map(|p| encode(p)[1..].to_vec()).collect();
    let (items, _) = decode_whole(&stream);
    assert_eq!(items, packets.map(Decoded::Packet).to_vec());
}
