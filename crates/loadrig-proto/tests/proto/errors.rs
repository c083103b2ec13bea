//! Each kind of rejection is reported and counted on its own.

use crate::common;

use common::*;
use loadrig_proto::{
    DecodeError, DecodeStats, Decoder, DeviceMsg, HostFrame, HostMsg, MAX_FRAME_LEN, WireMessage,
    framing::read_varint_u32,
};

/// A frame of `msg` whose CRC is wrong (one bit of the CRC flipped before
/// COBS, so the COBS layer is intact).
fn bad_crc_frame<M: WireMessage>(msg: &M) -> Vec<u8> {
    let p = payload(msg);
    let mut raw = p.clone();
    raw.extend_from_slice(&(loadrig_proto::CRC.checksum(&p) ^ 0x0000_0100).to_le_bytes());
    let mut out = vec![0u8; loadrig_proto::cobs::max_encoded_len(raw.len()) + 1];
    let n = loadrig_proto::cobs::encode(&raw, &mut out).unwrap();
    out.truncate(n);
    out.push(0);
    out
}

struct Case {
    name: &'static str,
    bytes: Vec<u8>,
    error: DecodeError,
    counter: fn(&DecodeStats) -> u64,
}

fn host_cases() -> Vec<Case> {
    let seq7 = [0x07];
    vec![
        Case {
            name: "bad CRC",
            bytes: bad_crc_frame(&HostFrame {
                seq: 3,
                msg: HostMsg::Enable,
            }),
            error: DecodeError::Crc,
            counter: |s| s.crc,
        },
        Case {
            name: "block too short to hold a CRC",
            bytes: vec![0x05, 0x01, 0x02, 0x03, 0x04, 0x00],
            error: DecodeError::Crc,
            counter: |s| s.crc,
        },
        Case {
            // A code byte that points past the end of the block.
            name: "truncated COBS block",
            bytes: vec![0x09, 0x11, 0x22, 0x00],
            error: DecodeError::Cobs,
            counter: |s| s.cobs,
        },
        Case {
            name: "oversize run",
            bytes: [vec![0x42; 3 * MAX_FRAME_LEN], vec![0x00]].concat(),
            error: DecodeError::Oversize,
            counter: |s| s.oversize,
        },
        Case {
            name: "unknown message tag, valid CRC",
            bytes: frame_raw(&[&seq7[..], &[HostFrame::VARIANTS as u8]].concat()),
            error: DecodeError::UnknownMessage,
            counter: |s| s.unknown,
        },
        Case {
            name: "unknown tag as a long varint, valid CRC",
            bytes: frame_raw(&[0x07, 0xFF, 0xFF, 0x03]),
            error: DecodeError::UnknownMessage,
            counter: |s| s.unknown,
        },
        Case {
            name: "truncated message, valid CRC",
            // Hello without its protocol_version.
            bytes: frame_raw(&[0x07, 0x00]),
            error: DecodeError::Malformed,
            counter: |s| s.malformed,
        },
        Case {
            name: "trailing bytes, valid CRC",
            bytes: frame_raw(&[0x07, 0x01, 0x00]),
            error: DecodeError::Malformed,
            counter: |s| s.malformed,
        },
        Case {
            name: "bool neither 0 nor 1, valid CRC",
            // SetClutch { engaged: 2, torque_nm: 0.0 }
            bytes: frame_raw(&[0x07, 10, 0x02, 0, 0, 0, 0]),
            error: DecodeError::Malformed,
            counter: |s| s.malformed,
        },
        Case {
            name: "nested enum tag out of range, valid CRC",
            // SetDriveMode(3): DriveMode has three variants.
            bytes: frame_raw(&[0x07, 5, 3]),
            error: DecodeError::Malformed,
            counter: |s| s.malformed,
        },
        Case {
            // Not an unknown message: the tag cannot even be found.
            name: "seq varint longer than a u32, valid CRC",
            bytes: frame_raw(&[0xFF, 0xFF, 0xFF, 0xFF, 0x1F, 0x20]),
            error: DecodeError::Malformed,
            counter: |s| s.malformed,
        },
    ]
}

#[test]
fn each_error_kind_is_reported_and_counted_alone() {
    let all = |s: &DecodeStats| [s.oversize, s.cobs, s.crc, s.unknown, s.malformed];
    for case in host_cases() {
        let (got, dec) = decode_all::<HostFrame>(&case.bytes);
        assert_eq!(got, vec![Err(case.error)], "{}", case.name);
        let s = dec.stats();
        assert_eq!((case.counter)(s), 1, "{}: {s:?}", case.name);
        assert_eq!(all(s).iter().sum::<u64>(), 1, "{}: {s:?}", case.name);
        assert_eq!(s.errors(), 1);
        assert_eq!(s.frames_ok, 0);
        assert_eq!(s.bytes, case.bytes.len() as u64);
    }
}

#[test]
fn errors_in_one_stream_are_counted_apart_and_valid_frames_survive() {
    let cases = host_cases();
    let good = HostFrame {
        seq: 99,
        msg: HostMsg::Heartbeat { host_time_us: 5 },
    };
    let mut stream = Vec::new();
    for c in &cases {
        stream.extend(&c.bytes);
        stream.extend(frame(&good));
    }
    let (got, dec) = decode_all::<HostFrame>(&stream);
    let expected: Vec<_> = cases
        .iter()
        .flat_map(|c| [Err(c.error), Ok(good)])
        .collect();
    assert_eq!(got, expected);
    let s = *dec.stats();
    let count = |e: DecodeError| cases.iter().filter(|c| c.error == e).count() as u64;
    assert_eq!(
        s,
        DecodeStats {
            frames_ok: cases.len() as u64,
            bytes: stream.len() as u64,
            oversize: count(DecodeError::Oversize),
            cobs: count(DecodeError::Cobs),
            crc: count(DecodeError::Crc),
            unknown: count(DecodeError::UnknownMessage),
            malformed: count(DecodeError::Malformed),
        }
    );
    assert_eq!(s.errors(), cases.len() as u64);
}

#[test]
fn device_side_unknown_and_malformed() {
    let (got, _) = decode_all::<DeviceMsg>(&frame_raw(&[DeviceMsg::VARIANTS as u8]));
    assert_eq!(got, vec![Err(DecodeError::UnknownMessage)]);
    // Reject with a reason index past the last RejectReason.
    let reasons = variant_count::<loadrig_proto::RejectReason>() as u8;
    let (got, _) = decode_all::<DeviceMsg>(&frame_raw(&[3, 1, reasons]));
    assert_eq!(got, vec![Err(DecodeError::Malformed)]);
    // The last variant, with zero fields, is known.
    let last = DeviceMsg::VARIANTS as u8 - 1;
    let (got, _) = decode_all::<DeviceMsg>(&frame_raw(&[last, 0, 0]));
    assert!(
        matches!(got[..], [Ok(DeviceMsg::HeartbeatEcho { .. })]),
        "{got:?}"
    );
}

#[test]
fn oversize_boundary_is_max_frame_len() {
    // A block of MAX_FRAME_LEN - 1 bytes (the longest a frame can carry)
    // is decoded; one byte more is oversize.
    let mut dec = Decoder::<HostFrame>::new();
    let block = vec![0xFFu8; MAX_FRAME_LEN - 1];
    let mut got = Vec::new();
    dec.feed(&block, |r| got.push(r));
    got.extend(dec.push(0));
    assert_ne!(got, vec![Err(DecodeError::Oversize)]);
    let mut got = Vec::new();
    dec.feed(&[0xFF; MAX_FRAME_LEN], |r| got.push(r));
    got.extend(dec.push(0));
    assert_eq!(got, vec![Err(DecodeError::Oversize)]);
}

#[test]
fn empty_blocks_are_ignored() {
    let good = HostFrame {
        seq: 1,
        msg: HostMsg::Disable,
    };
    let stream = [vec![0, 0, 0], frame(&good), vec![0, 0]].concat();
    let (got, dec) = decode_all::<HostFrame>(&stream);
    assert_eq!(got, vec![Ok(good)]);
    assert_eq!(dec.stats().errors(), 0);
}

#[test]
fn error_messages_say_what_to_do() {
    for e in [
        DecodeError::Oversize,
        DecodeError::Cobs,
        DecodeError::Crc,
        DecodeError::UnknownMessage,
        DecodeError::Malformed,
    ] {
        assert!(e.to_string().len() > 20, "{e:?}: {e}");
    }
    assert!(
        DecodeError::Oversize
            .to_string()
            .contains(&MAX_FRAME_LEN.to_string())
    );
}

#[test]
fn read_varint_u32_is_strict() {
    assert_eq!(read_varint_u32(&[0x00]), Some((0, &[][..])));
    assert_eq!(
        read_varint_u32(&[0xAC, 0x02, 0x09]),
        Some((300, &[0x09][..]))
    );
    assert_eq!(
        read_varint_u32(&[0xFF, 0xFF, 0xFF, 0xFF, 0x0F]),
        Some((u32::MAX, &[][..]))
    );
    // Bits beyond 32, a sixth byte, or a missing end: not a u32.
    assert_eq!(read_varint_u32(&[0xFF, 0xFF, 0xFF, 0xFF, 0x10]), None);
    assert_eq!(read_varint_u32(&[0x80, 0x80, 0x80, 0x80, 0x80, 0x00]), None);
    assert_eq!(read_varint_u32(&[0x80]), None);
    assert_eq!(read_varint_u32(&[]), None);
}
