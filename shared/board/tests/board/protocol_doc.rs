//! Keeps the protocol page (docs/src/reference/protocol.md) honest: its type-code table,
//! layout tables, NACK codes, constants and worked example are checked against the code.

use magtrack_board::{
    AXES, CRC_LEN, DataFrame, MAX_FRAME_LEN, MAX_PACKET_LEN, NackCode, Packet, PacketType, RawConfig, SENSORS,
    SensorStatus, encode,
};

const DOC: &str = include_str!("../../../../docs/src/reference/protocol.md");

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02X}")).collect::<Vec<_>>().join(" ")
}

/// Cells of every Markdown table row in `text`.
fn rows(text: &str) -> impl Iterator<Item = Vec<&str>> {
    text.lines()
        .map(str::trim)
        .filter(|l| l.starts_with('|'))
        .map(|l| l.trim_matches('|').split('|').map(str::trim).collect())
}

fn doc_name(ptype: PacketType) -> &'static str {
    match ptype {
        PacketType::InfoGet => "INFO_GET",
        PacketType::ConfigGet => "CONFIG_GET",
        PacketType::ConfigSet => "CONFIG_SET",
        PacketType::Start => "START",
        PacketType::Stop => "STOP",
        PacketType::Info => "INFO",
        PacketType::Config => "CONFIG",
        PacketType::Ack => "ACK",
        PacketType::Nack => "NACK",
        PacketType::Data => "DATA",
    }
}

fn code_cell(ptype: PacketType) -> String {
    format!("0x{:02X}", ptype.code())
}

#[test]
fn type_table_matches_code() {
    for ptype in PacketType::ALL {
        let row = rows(DOC)
            .find(|r| r.len() == 5 && r[0] == code_cell(ptype) && r[1] == doc_name(ptype))
            .unwrap_or_else(|| panic!("no type-table row for {ptype:?}"));
        let direction = if ptype.is_command() { "host → board" } else { "board → host" };
        assert_eq!(row[2], direction, "{ptype:?}");
        assert_eq!(row[3], ptype.packet_len().to_string(), "{ptype:?}");
    }
}

#[test]
fn layout_tables_add_up_to_packet_lengths() {
    for ptype in PacketType::ALL {
        let heading = format!("### {} {}\n", code_cell(ptype), doc_name(ptype));
        let start = DOC.find(&heading).unwrap_or_else(|| panic!("no layout section {heading:?}"));
        let section = &DOC[start + heading.len()..];
        let section = &section[..section.find("\n### ").unwrap_or(section.len())];
        let mut next_offset = 0;
        let mut fields = 0;
        for row in rows(section) {
            let (Ok(offset), Ok(size)) = (row[0].parse::<usize>(), row[1].parse::<usize>()) else {
                continue;
            };
            assert_eq!(offset, next_offset, "{ptype:?} field {}", row[2]);
            next_offset = offset + size;
            fields += 1;
        }
        assert!(fields > 0, "{ptype:?} has no layout rows");
        assert_eq!(next_offset, ptype.packet_len(), "{ptype:?} layout total");
        let has_id_row = rows(section).any(|r| r.len() > 2 && r[0] == "1" && r[2] == "request_id");
        assert_eq!(has_id_row, ptype.has_request_id(), "{ptype:?} request_id");
    }
}

#[test]
fn data_offsets_match_the_doc_formula() {
    let mut counts = [[0i16; AXES]; SENSORS];
    for (s, axes) in counts.iter_mut().enumerate() {
        for (a, c) in axes.iter_mut().enumerate() {
            *c = -((s * 10 + a + 1) as i16);
        }
    }
    let status = std::array::from_fn(|s| SensorStatus::from_bits(s as u8 + 0x40));
    let bytes =
        Packet::Data(DataFrame { sequence: 0x0403_0201, time_us: 0x0C0B_0A09_0807_0605, counts, status }).to_bytes();
    assert_eq!(bytes[1..5], [1, 2, 3, 4]);
    assert_eq!(bytes[5..13], [5, 6, 7, 8, 9, 10, 11, 12]);
    for (s, axes) in counts.iter().enumerate() {
        for (a, &count) in axes.iter().enumerate() {
            let at = 13 + 6 * s + 2 * a;
            assert_eq!(i16::from_le_bytes([bytes[at], bytes[at + 1]]), count);
        }
        assert_eq!(bytes[61 + s], status[s].bits());
    }
}

#[test]
fn nack_table_matches_code() {
    for code in 1..=8u8 {
        let nack = NackCode::from_code(code);
        let name = format!("{nack:?}");
        assert!(
            rows(DOC).any(|r| r.len() == 3 && r[0] == format!("0x{code:02X}") && r[1] == name),
            "no NACK row for {name}"
        );
    }
    assert_eq!(NackCode::from_code(9), NackCode::Other(9));
}

#[test]
fn constants_in_the_doc_match_code() {
    assert!(DOC.contains(&format!("**{MAX_FRAME_LEN} bytes** (`MAX_FRAME_LEN`)")));
    assert!(DOC.contains(&format!("Packet + CRC is at most {MAX_PACKET_LEN} bytes")));
    assert_eq!(CRC_LEN, 4);
    assert_eq!(crc32fast::hash(b"123456789"), 0xCBF4_3926);
    assert!(DOC.contains("= 0xCBF43926"));
    // 200 Sa/s of DATA frames on the wire, as the link section says.
    let data_frame_len = encode(&Packet::Data(DataFrame {
        sequence: 1,
        time_us: 1,
        counts: [[1; AXES]; SENSORS],
        status: [SensorStatus::OK; SENSORS],
    }))
    .len();
    assert_eq!(data_frame_len, 76);
    assert!(DOC.contains(&format!("about {:.1} kB/s", (data_frame_len * 200) as f64 / 1000.0)));
}

#[test]
fn worked_example_is_what_the_code_sends() {
    let packet = Packet::ConfigSet {
        request_id: 0x0102,
        config: RawConfig { rate_hz: 200, range_ut: 500, averaging: 4, streaming: true },
    };
    let bytes = packet.to_bytes();
    let crc = crc32fast::hash(&bytes);
    let mut with_crc = bytes.clone();
    with_crc.extend_from_slice(&crc.to_le_bytes());
    let frame = encode(&packet);

    assert!(DOC.contains(&format!("| packet | `{}` |", hex(&bytes))));
    assert!(DOC.contains(&format!("| CRC-32 of the packet | 0x{crc:08X}, sent as `{}` |", hex(&crc.to_le_bytes()))));
    assert!(DOC.contains(&format!("| packet + CRC | `{}` |", hex(&with_crc))));
    assert!(DOC.contains(&format!("| on the wire | `{}` |", hex(&frame))));

    let ack = Packet::Ack { request_id: 0x0102, command: PacketType::ConfigSet.code() };
    assert!(DOC.contains(&format!("| packet | `{}` |", hex(&ack.to_bytes()))));
    assert!(DOC.contains(&format!("| on the wire | `{}` |", hex(&encode(&ack)))));
}
