//! The size limits and the variant counts in the library match the types.

use crate::common;

use common::*;
use loadrig_proto::{
    CRC_LEN, DeviceMsg, HostFrame, HostMsg, MAX_FRAME_LEN, MAX_PAYLOAD_LEN, WireMessage, cobs,
};

#[test]
fn variants_constants_match_the_enums() {
    assert_eq!(
        HostFrame::VARIANTS,
        variant_count::<HostMsg>(),
        "update WireMessage::VARIANTS for HostFrame"
    );
    assert_eq!(
        DeviceMsg::VARIANTS,
        variant_count::<DeviceMsg>(),
        "update WireMessage::VARIANTS for DeviceMsg"
    );
    // The last variant encodes with tag VARIANTS - 1.
    let last = HostFrame {
        seq: 1_000_000,
        msg: HostMsg::ZeroMotor,
    };
    assert_eq!(tag_of(&last), HostFrame::VARIANTS - 1);
    let last = DeviceMsg::HeartbeatEcho {
        seq: 1,
        host_time_us: 7,
    };
    assert_eq!(tag_of(&last), DeviceMsg::VARIANTS - 1);
    // And so does the last variant found by decoding.
    let last = all_variants::<HostMsg>().pop().unwrap();
    assert_eq!(
        tag_of(&HostFrame {
            seq: 300,
            msg: last
        }),
        HostFrame::VARIANTS - 1
    );
    let last = all_variants::<DeviceMsg>().pop().unwrap();
    assert_eq!(tag_of(&last), DeviceMsg::VARIANTS - 1);
}

#[test]
fn worst_case_samples_cover_every_variant() {
    let host: Vec<u32> = worst_case_host().iter().map(tag_of).collect();
    assert_eq!(host, (0..HostFrame::VARIANTS).collect::<Vec<_>>());
    let device: Vec<u32> = worst_case_device().iter().map(tag_of).collect();
    assert_eq!(device, (0..DeviceMsg::VARIANTS).collect::<Vec<_>>());
}

/// Every message, with worst-case varints, fits `MAX_PAYLOAD_LEN`; the
/// worst-case samples are as large as the type layout allows.
#[test]
fn every_message_fits_max_payload_len() {
    let reg = protocol_registry();
    let host_variants = match reg.get("HostMsg") {
        Some(layout::TypeDef::Enum(v)) => v.clone(),
        other => panic!("{other:?}"),
    };
    let device_variants = match reg.get("DeviceMsg") {
        Some(layout::TypeDef::Enum(v)) => v.clone(),
        other => panic!("{other:?}"),
    };
    let mut largest = 0;
    for m in worst_case_host() {
        let n = payload(&m).len();
        let (name, v) = &host_variants[&tag_of(&m)];
        let expected = 5 + reg.variant_size(tag_of(&m), v).1;
        assert_eq!(
            n, expected,
            "worst-case HostMsg::{name} is not the worst case"
        );
        assert!(
            n <= MAX_PAYLOAD_LEN,
            "HostMsg::{name}: {n} > MAX_PAYLOAD_LEN"
        );
        assert!(frame(&m).len() <= MAX_FRAME_LEN);
        eprintln!("HostFrame {{ HostMsg::{name} }}: at most {n} payload bytes");
        largest = largest.max(n);
    }
    assert_eq!(largest, reg.size("HostFrame").1);
    let mut largest = 0;
    for m in worst_case_device() {
        let n = payload(&m).len();
        let (name, v) = &device_variants[&tag_of(&m)];
        assert_eq!(
            n,
            reg.variant_size(tag_of(&m), v).1,
            "worst-case DeviceMsg::{name} is not the worst case"
        );
        assert!(
            n <= MAX_PAYLOAD_LEN,
            "DeviceMsg::{name}: {n} > MAX_PAYLOAD_LEN"
        );
        assert!(frame(&m).len() <= MAX_FRAME_LEN);
        eprintln!("DeviceMsg::{name}: at most {n} payload bytes");
        largest = largest.max(n);
    }
    assert_eq!(largest, reg.size("DeviceMsg").1);
    // The figure quoted in the MAX_PAYLOAD_LEN doc comment.
    assert_eq!(
        largest, 84,
        "the largest message changed size: update the MAX_PAYLOAD_LEN comment in framing.rs"
    );
}

#[test]
fn frame_len_constants_agree() {
    // Payloads and CRC below 254 bytes: COBS adds exactly one byte.
    const { assert!(MAX_PAYLOAD_LEN + CRC_LEN < 254) };
    assert_eq!(
        cobs::max_encoded_len(MAX_PAYLOAD_LEN + CRC_LEN),
        MAX_PAYLOAD_LEN + CRC_LEN + 1
    );
    assert_eq!(MAX_FRAME_LEN, MAX_PAYLOAD_LEN + CRC_LEN + 2);
    for m in representative_device() {
        assert_eq!(frame(&m).len(), payload(&m).len() + CRC_LEN + 2);
    }
}

#[test]
fn crc_is_the_catalogue_crc32() {
    assert_eq!(loadrig_proto::CRC.checksum(b"123456789"), 0xCBF4_3926);
    assert_eq!(loadrig_proto::CRC_LEN, 4);
}
