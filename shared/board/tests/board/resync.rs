//! Resynchronisation: streams of intact frames interleaved with garbage, stray 0x00
//! bytes, truncated and bit-flipped frames. Every intact frame must come out, nothing
//! damaged may come out as a packet, and chunking must not change the output.

use crate::common;

use common::{arb_chunk_sizes, arb_packet, decode_chunked, decode_whole, packets};
use magtrack_board::{CorruptReason, Decoded, Decoder, MAX_FRAME_LEN, Packet, encode};
use proptest::prelude::*;

/// One piece of a generated stream.
#[derive(Debug, Clone)]
enum Segment {
    Intact(Packet),
    /// Line noise; may contain 0x00 bytes of its own.
    Garbage(Vec<u8>),
    /// A false delimiter between frames.
    StrayZero,
    /// A frame with a 0x00 inserted inside its COBS body (a false delimiter mid-frame).
    Split(Packet, prop::sample::Index),
    /// A frame whose tail was lost: at least one body byte and the closing 0x00 are gone.
    TailLost(Packet, prop::sample::Index),
    /// A frame whose head was lost: the leading 0x00 and at least one body byte are gone.
    HeadLost(Packet, prop::sample::Index),
    /// A frame with 1–3 distinct bits flipped anywhere, delimiters included.
    BitFlips(Packet, Vec<prop::sample::Index>),
}

impl Segment {
    fn bytes(&self) -> Vec<u8> {
        match self {
            Segment::Intact(p) => encode(p),
            Segment::Garbage(bytes) => bytes.clone(),
            Segment::StrayZero => vec![0x00],
            Segment::Split(p, at) => {
                let mut frame = encode(p);
                // Inside the body: after the leading 0x00, before the closing one.
                let pos = 2 + at.index(frame.len() - 3);
                frame.insert(pos, 0x00);
                frame
            }
            Segment::TailLost(p, keep) => {
                let frame = encode(p);
                // Keep the leading 0x00 plus 0..body_len-1 body bytes.
                let body_len = frame.len() - 2;
                frame[..1 + keep.index(body_len)].to_vec()
            }
            Segment::HeadLost(p, drop) => {
                let frame = encode(p);
                let body_len = frame.len() - 2;
                frame[2 + drop.index(body_len)..].to_vec()
            }
            Segment::BitFlips(p, flips) => {
                let mut frame = encode(p);
                let bits = frame.len() * 8;
                let mut positions: Vec<usize> = flips.iter().map(|i| i.index(bits)).collect();
                positions.sort_unstable();
                positions.dedup();
                for bit in positions {
                    frame[bit / 8] ^= 1 << (bit % 8);
                }
                frame
            }
        }
    }
}

fn arb_segment() -> impl Strategy<Value = Segment> {
    let index = any::<prop::sample::Index>();
    prop_oneof![
        6 => arb_packet().prop_map(Segment::Intact),
        1 => prop::collection::vec(any::<u8>(), 1..120).prop_map(Segment::Garbage),
        1 => Just(Segment::StrayZero),
        1 => (arb_packet(), index.clone()).prop_map(|(p, i)| Segment::Split(p, i)),
        1 => (arb_packet(), index.clone()).prop_map(|(p, i)| Segment::TailLost(p, i)),
        1 => (arb_packet(), index.clone()).prop_map(|(p, i)| Segment::HeadLost(p, i)),
        1 => (arb_packet(), prop::collection::vec(index, 1..=3))
            .prop_map(|(p, flips)| Segment::BitFlips(p, flips)),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1024))]

    #[test]
    fn intact_frames_survive_damage_around_them(
        segments in prop::collection::vec(arb_segment(), 1..40),
        sizes in arb_chunk_sizes(),
    ) {
        let stream: Vec<u8> = segments.iter().flat_map(Segment::bytes).collect();
        let intact: Vec<Packet> = segments
            .iter()
            .filter_map(|s| match s {
                Segment::Intact(p) => Some(*p),
                _ => None,
            })
            .collect();

        let (whole, stats) = decode_whole(&stream);
        // What is really on the wire: every 0x00-delimited run that is byte for byte the body
        // of a frame that was sent. Damage can reassemble one (a frame that lost its tail
        // followed by one that lost a head of the same length), and that frame is then intact:
        // accepting it is right. Anything else must be rejected.
        let bodies: Vec<(Vec<u8>, Packet)> = segments
            .iter()
            .filter_map(|s| match s {
                Segment::Intact(p)
                | Segment::Split(p, _)
                | Segment::TailLost(p, _)
                | Segment::HeadLost(p, _)
                | Segment::BitFlips(p, _) => Some(*p),
                Segment::Garbage(_) | Segment::StrayZero => None,
            })
            .map(|p| {
                let f = encode(&p);
                (f[1..f.len() - 1].to_vec(), p)
            })
            .collect();
        let on_wire: Vec<Packet> = stream
            .split(|b| *b == 0)
            .filter(|run| !run.is_empty())
            .filter_map(|run| bodies.iter().find(|(b, _)| b.as_slice() == run).map(|(_, p)| *p))
            .collect();
        // Exactly what is on the wire, in order: no intact frame lost, no damaged one accepted.
        prop_assert_eq!(packets(&whole), on_wire.clone());
        let mut rest = on_wire.iter();
        prop_assert!(intact.iter().all(|p| rest.any(|q| q == p)), "every intact frame is decoded, in order");
        prop_assert_eq!(stats.frames_ok, on_wire.len() as u64);
        let corrupt = whole.iter().filter(|d| matches!(d, Decoded::Corrupt { .. })).count();
        prop_assert_eq!(stats.frames_corrupt, corrupt as u64);
        prop_assert!(stats.crc_errors <= stats.frames_corrupt);
        prop_assert!(stats.bytes_discarded <= stream.len() as u64);

        let (chunked, chunked_stats) = decode_chunked(&stream, &sizes);
        prop_assert_eq!(&chunked, &whole);
        prop_assert_eq!(chunked_stats, stats);
        let (bytewise, bytewise_stats) = decode_chunked(&stream, &[1]);
        prop_assert_eq!(&bytewise, &whole);
        prop_assert_eq!(bytewise_stats, stats);
    }
}

#[test]
fn truncated_frame_reports_corrupt_and_spares_the_next() {
    let first = Packet::Start { request_id: 5 };
    let second = Packet::Stop { request_id: 6 };
    let mut stream = encode(&first);
    stream.truncate(stream.len() - 3);
    stream.extend(encode(&second));
    let (items, stats) = decode_whole(&stream);
    assert_eq!(items.len(), 2);
    assert!(matches!(items[0], Decoded::Corrupt { .. }));
    assert_eq!(items[1], Decoded::Packet(second));
    assert_eq!(stats.frames_ok, 1);
    assert_eq!(stats.frames_corrupt, 1);
}

#[test]
fn single_bit_flip_in_payload_is_a_crc_error() {
    let packet = Packet::Ack { request_id: 0x4242, command: 0x03 };
    let mut frame = encode(&packet);
    frame[3] ^= 0x10;
    let mut decoder = Decoder::new();
    assert_eq!(decoder.push(&frame), vec![Decoded::Corrupt { reason: CorruptReason::BadCrc }]);
    assert_eq!(decoder.stats().crc_errors, 1);
    assert_eq!(decoder.stats().bytes_discarded, frame.len() as u64 - 1);
}

#[test]
fn overlong_frame_is_dropped_with_bounded_memory() {
    let after = Packet::InfoGet { request_id: 9 };
    let babble = vec![0x55u8; 10 * MAX_FRAME_LEN + 3];
    let mut decoder = Decoder::new();
    let mut items = Vec::new();
    for chunk in babble.chunks(97) {
        items.extend(decoder.push(chunk));
        assert!(decoder.buffered_len() <= MAX_FRAME_LEN);
    }
    // Reported once, as soon as the limit was crossed, not again at the delimiter.
    assert_eq!(items, vec![Decoded::Corrupt { reason: CorruptReason::Overlong }]);
    items.extend(decoder.push(&encode(&after)));
    assert_eq!(items.last(), Some(&Decoded::Packet(after)));
    let stats = decoder.stats();
    assert_eq!(stats.overlong_frames, 1);
    assert_eq!(stats.frames_corrupt, 1);
    assert_eq!(stats.frames_ok, 1);
    // All babble plus the 0x00 (the next frame's leading one) that ended it.
    assert_eq!(stats.bytes_discarded, babble.len() as u64 + 1);
}

#[test]
fn frame_of_exactly_max_len_is_decoded_not_overlong() {
    let body = vec![0x01u8; MAX_FRAME_LEN];
    let mut stream = body.clone();
    stream.push(0x00);
    let (items, stats) = decode_whole(&stream);
    assert_eq!(stats.overlong_frames, 0);
    assert_eq!(items.len(), 1);
    // 256 × 0x01 is valid COBS for 255 zero bytes, which fail the CRC.
    assert_eq!(items[0], Decoded::Corrupt { reason: CorruptReason::BadCrc });

    stream.insert(0, 0x01);
    let (items, stats) = decode_whole(&stream);
    assert_eq!(stats.overlong_frames, 1);
    assert_eq!(items, vec![Decoded::Corrupt { reason: CorruptReason::Overlong }]);
}

#[test]
fn idle_delimiters_are_silent() {
    let (items, stats) = decode_whole(&[0x00; 64]);
    assert!(items.is_empty());
    assert_eq!(stats, Default::default());
}

#[test]
fn cobs_and_length_errors_are_named() {
    // A code byte promising 5 bytes where only 1 follows.
    assert_eq!(magtrack_board::decode_frame(&[0x06, 0x11]), Err(CorruptReason::Cobs));
    // Valid COBS for two bytes: too short to hold a type code and a CRC.
    assert_eq!(magtrack_board::decode_frame(&[0x03, 0x11, 0x22]), Err(CorruptReason::TooShort { len: 2 }));
}
