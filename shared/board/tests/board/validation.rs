//! The board's command rules: which reply and which NACK code each command earns, through
//! the same `BoardState` the simulator uses, and that a NACK leaves the state unchanged.

use magtrack_board::{
    Averaging, BoardConfig, BoardInfo, BoardState, CorruptReason, Decoded, Decoder, FirmwareVersion, NackCode, Packet,
    PacketType, Range, RawConfig, SENSORS, check_config_set, encode, nack_for_corrupt,
};

const INFO: BoardInfo = BoardInfo {
    protocol_version: magtrack_board::PROTOCOL_VERSION,
    firmware: FirmwareVersion { major: 1, minor: 0, patch: 0 },
    sensor_count: SENSORS as u8,
    serial_number: 42,
};

fn raw(rate_hz: u16, range_ut: u16, averaging: u8) -> RawConfig {
    RawConfig { rate_hz, range_ut, averaging, streaming: false }
}

fn config_set(config: RawConfig) -> Packet {
    Packet::ConfigSet { request_id: 77, config }
}

fn nack(command: u8, request_id: u16, code: NackCode) -> Packet {
    Packet::Nack { request_id, command, code }
}

/// Sends `command` to a fresh board as bytes on the wire and returns its reply.
fn reply_over_wire(board: &mut BoardState, frame: &[u8]) -> Vec<Packet> {
    let mut decoder = Decoder::new();
    decoder.push(frame).iter().map(|item| board.handle_decoded(item)).collect()
}

#[test]
fn config_field_rules() {
    let cases = [
        (raw(0, 200, 1), Err(NackCode::RateOutOfRange)),
        (raw(500, 200, 1), Err(NackCode::RateOutOfRange)),
        (raw(201, 200, 1), Err(NackCode::RateOutOfRange)),
        (raw(300, 300, 3), Err(NackCode::RateOutOfRange)),
        (raw(100, 300, 1), Err(NackCode::RangeInvalid)),
        (raw(100, 0, 1), Err(NackCode::RangeInvalid)),
        (raw(100, 300, 3), Err(NackCode::RangeInvalid)),
        (raw(100, 200, 0), Err(NackCode::AveragingInvalid)),
        (raw(100, 200, 3), Err(NackCode::AveragingInvalid)),
        (raw(100, 200, 32), Err(NackCode::AveragingInvalid)),
    ];
    for (config, expected) in cases {
        assert_eq!(config.validate().map(|_| ()), expected, "{config:?}");
    }
    for (rate_hz, range, averaging) in
        [(1, Range::Ut200, Averaging::X1), (200, Range::Ut500, Averaging::X16), (50, Range::Ut200, Averaging::X4)]
    {
        let config = raw(rate_hz, range.range_ut(), averaging.samples()).validate().unwrap();
        assert_eq!((config.rate_hz(), config.range(), config.averaging()), (rate_hz, range, averaging));
    }
}

#[test]
fn bad_config_set_is_nacked_and_changes_nothing() {
    for (config, code) in [
        (raw(0, 200, 1), NackCode::RateOutOfRange),
        (raw(500, 200, 1), NackCode::RateOutOfRange),
        (raw(100, 300, 1), NackCode::RangeInvalid),
        (raw(100, 200, 5), NackCode::AveragingInvalid),
    ] {
        let mut board = BoardState::new(INFO);
        let before = board;
        let replies = reply_over_wire(&mut board, &encode(&config_set(config)));
        assert_eq!(replies, vec![nack(0x03, 77, code)]);
        assert_eq!(board, before);
    }
}

#[test]
fn good_commands_get_their_replies() {
    let mut board = BoardState::new(INFO);
    assert_eq!(board.config, BoardConfig::DEFAULT);
    assert_eq!(board.handle(&Packet::InfoGet { request_id: 1 }), Packet::Info { request_id: 1, info: INFO });
    let wanted = RawConfig { rate_hz: 200, range_ut: 200, averaging: 8, streaming: false };
    assert_eq!(board.handle(&config_set(wanted)), Packet::Ack { request_id: 77, command: 0x03 });
    assert_eq!(board.handle(&Packet::ConfigGet { request_id: 2 }), Packet::Config { request_id: 2, config: wanted });
    assert_eq!(board.handle(&Packet::Start { request_id: 3 }), Packet::Ack { request_id: 3, command: 0x04 });
    assert!(board.config.streaming());
    // START while streaming is a no-op that still gets its ACK.
    assert_eq!(board.handle(&Packet::Start { request_id: 4 }), Packet::Ack { request_id: 4, command: 0x04 });
    assert_eq!(board.handle(&Packet::Stop { request_id: 5 }), Packet::Ack { request_id: 5, command: 0x05 });
    assert!(!board.config.streaming());
    assert_eq!(board.config.to_raw(), wanted);
}

#[test]
fn reconfiguring_while_streaming_is_busy_unless_it_stops() {
    let streaming = RawConfig { streaming: true, ..BoardConfig::DEFAULT.to_raw() }.validate().unwrap();
    let faster = RawConfig { rate_hz: 200, ..streaming.to_raw() };
    assert_eq!(check_config_set(&streaming, &faster), Err(NackCode::Busy));
    // Field errors are reported before Busy.
    let bad = RawConfig { rate_hz: 0, ..faster };
    assert_eq!(check_config_set(&streaming, &bad), Err(NackCode::RateOutOfRange));
    // Same acquisition settings, or stopping in the same command: accepted.
    assert_eq!(check_config_set(&streaming, &streaming.to_raw()), Ok(streaming));
    let stop_and_change = RawConfig { streaming: false, ..faster };
    assert_eq!(check_config_set(&streaming, &stop_and_change).map(|c| c.to_raw()), Ok(stop_and_change));

    let mut board = BoardState { config: streaming, info: INFO };
    assert_eq!(board.handle(&config_set(faster)), nack(0x03, 77, NackCode::Busy));
    assert_eq!(board.config, streaming);
}

#[test]
fn truncated_command_is_malformed_and_echoes_its_id() {
    // A CONFIG_SET one byte short, with a CRC that matches what was sent: wrong length.
    let mut bytes = config_set(raw(100, 200, 1)).to_bytes();
    bytes.pop();
    bytes.extend_from_slice(&crc32fast::hash(&bytes).to_le_bytes());
    let mut frame = vec![0x00];
    frame.extend(cobs::encode_vec(&bytes));
    frame.push(0x00);

    let mut decoder = Decoder::new();
    let items = decoder.push(&frame);
    assert_eq!(
        items,
        vec![Decoded::Corrupt {
            reason: CorruptReason::WrongLength { type_code: 0x03, request_id: Some(77), expected: 9, actual: 8 }
        }]
    );
    let mut board = BoardState::new(INFO);
    assert_eq!(board.handle_decoded(&items[0]), nack(0x03, 77, NackCode::Malformed));
    assert_eq!(board.config, BoardConfig::DEFAULT);
}

#[test]
fn frame_cut_short_in_transit_is_a_crc_nack_with_no_id() {
    let mut frame = encode(&config_set(raw(100, 200, 1)));
    frame.remove(frame.len() - 2); // lose one byte of the body
    let mut board = BoardState::new(INFO);
    let replies = reply_over_wire(&mut board, &frame);
    assert_eq!(replies.len(), 1);
    // Which check trips depends on where the byte went; either way nothing is trusted.
    assert!(
        matches!(replies[0], Packet::Nack { request_id: 0, command: 0, code: NackCode::BadCrc | NackCode::Malformed }),
        "{:?}",
        replies[0]
    );
    assert_eq!(board.config, BoardConfig::DEFAULT);
}

#[test]
fn unknown_and_board_side_types_are_unknown_to_the_board() {
    // Type 0x42 with request id 0x0102 and a good CRC.
    let bytes = [0x42, 0x02, 0x01];
    let mut packet = bytes.to_vec();
    packet.extend_from_slice(&crc32fast::hash(&bytes).to_le_bytes());
    let mut frame = cobs::encode_vec(&packet);
    frame.push(0x00);
    let mut board = BoardState::new(INFO);
    assert_eq!(reply_over_wire(&mut board, &frame), vec![nack(0x42, 0x0102, NackCode::UnknownType)]);

    let ack = Packet::Ack { request_id: 9, command: 0x01 };
    assert_eq!(board.handle(&ack), nack(PacketType::Ack.code(), 9, NackCode::UnknownType));
}

#[test]
fn boolean_byte_other_than_0_or_1_is_malformed() {
    let mut bytes = config_set(raw(100, 200, 1)).to_bytes();
    *bytes.last_mut().unwrap() = 2;
    assert_eq!(Packet::from_bytes(&bytes), Err(CorruptReason::InvalidValue { type_code: 0x03, request_id: Some(77) }));
    assert_eq!(
        nack_for_corrupt(&CorruptReason::InvalidValue { type_code: 0x03, request_id: Some(77) }),
        nack(0x03, 77, NackCode::Malformed)
    );
}

#[test]
fn nack_codes_round_trip_and_unknown_codes_survive() {
    for code in 0..=u8::MAX {
        assert_eq!(NackCode::from_code(code).code(), code);
    }
    assert_eq!(NackCode::from_code(0x01), NackCode::BadCrc);
    assert_eq!(NackCode::from_code(0x08), NackCode::Internal);
    assert_eq!(NackCode::from_code(0x09), NackCode::Other(0x09));
}
