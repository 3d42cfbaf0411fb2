//! Fuzzes the streaming decoder with arbitrary bytes and checks invariants, not just the
//! absence of panics: chunking independence, bounded memory, consistent counters,
//! exact re-encoding of every accepted packet, resync, and one reply per item on the
//! board side.

#![no_main]

use libfuzzer_sys::fuzz_target;
use magtrack_board::{
    BoardInfo, BoardState, Decoded, Decoder, FirmwareVersion, MAX_FRAME_LEN, Packet, SENSORS, decode_frame, encode,
};

fuzz_target!(|data: &[u8]| {
    // The first byte picks a chunk size, so one input also tests one way of cutting it.
    let Some((&seed, stream)) = data.split_first() else {
        return;
    };
    let chunk_len = usize::from(seed % 64) + 1;

    let mut whole = Decoder::new();
    let items = whole.push(stream);
    let stats = whole.stats();
    assert!(whole.buffered_len() <= MAX_FRAME_LEN);

    let mut pieces = Decoder::new();
    let mut chunked = Vec::new();
    for chunk in stream.chunks(chunk_len) {
        pieces.push_each(chunk, |item| chunked.push(item));
        assert!(pieces.buffered_len() <= MAX_FRAME_LEN);
    }
    assert_eq!(chunked, items, "output depends on chunking");
    assert_eq!(pieces.stats(), stats, "stats depend on chunking");

    let ok = items.iter().filter(|d| matches!(d, Decoded::Packet(_))).count() as u64;
    assert_eq!(stats.frames_ok, ok);
    assert_eq!(stats.frames_corrupt, items.len() as u64 - ok);
    assert!(stats.crc_errors + stats.overlong_frames <= stats.frames_corrupt);
    assert!(stats.bytes_discarded <= stream.len() as u64);

    for item in &items {
        if let Decoded::Packet(packet) = item {
            let frame = encode(packet);
            assert_eq!(decode_frame(&frame), Ok(*packet), "re-encoding changed {packet:?}");
            assert_eq!(Decoder::new().push(&frame), vec![Decoded::Packet(*packet)]);
            assert_eq!(Packet::from_bytes(&packet.to_bytes()), Ok(*packet));
        }
    }

    // Whatever came before, an intact frame sent next must come out, preceded at most by
    // the item for the unfinished fragment its leading 0x00 closes (which may even be a
    // good packet that only lacked its terminator).
    let probe = Packet::Ack { request_id: 0xBEEF, command: 0x04 };
    let had_fragment = pieces.buffered_len() > 0;
    let after = pieces.push(&encode(&probe));
    assert_eq!(after.last(), Some(&Decoded::Packet(probe)), "no resync: {after:?}");
    match after.as_slice() {
        [_] => {}
        [_, _] => assert!(had_fragment),
        _ => panic!("unexpected items before the probe: {after:?}"),
    }

    // A board fed the same stream answers each item once, with a reply that round-trips,
    // and a NACK never changes its state.
    let mut board = BoardState::new(BoardInfo {
        protocol_version: magtrack_board::PROTOCOL_VERSION,
        firmware: FirmwareVersion::default(),
        sensor_count: SENSORS as u8,
        serial_number: 1,
    });
    for item in &items {
        let before = board;
        let reply = board.handle_decoded(item);
        assert_eq!(decode_frame(&encode(&reply)), Ok(reply));
        if matches!(reply, Packet::Nack { .. }) {
            assert_eq!(board, before, "NACK changed state");
        }
        if let Decoded::Packet(cmd) = item {
            assert_eq!(reply.request_id(), Some(cmd.request_id().unwrap_or(0)));
        }
    }
});
