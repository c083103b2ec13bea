//! Every message round-trips through `encode_frame` -> `Decoder`, with
//! arbitrary field values; COBS round-trips arbitrary bytes.

use crate::common;

use std::collections::BTreeSet;

use common::*;
use loadrig_proto::{
    Decoder, DeviceMsg, EncodeError, HostFrame, HostMsg, MAX_FRAME_LEN, MAX_PAYLOAD_LEN,
    WireMessage, cobs, encode_frame,
};
use proptest::prelude::*;
use proptest::strategy::ValueTree;
use proptest::test_runner::TestRunner;

/// Checks the frame invariants, decodes `msg`'s frame split at `split`, and
/// returns the decoded message.
fn encode_decode<M: WireMessage + std::fmt::Debug>(msg: &M, split: usize) -> M {
    let bytes = frame(msg);
    assert!(
        bytes.len() <= MAX_FRAME_LEN,
        "frame longer than MAX_FRAME_LEN"
    );
    assert_eq!(
        bytes.last(),
        Some(&0),
        "frame does not end with its delimiter"
    );
    assert!(
        !bytes[..bytes.len() - 1].contains(&0),
        "0x00 inside the frame"
    );
    let split = split % (bytes.len() + 1);
    let mut dec = Decoder::<M>::new();
    let mut got = Vec::new();
    dec.feed(&bytes[..split], |r| got.push(r));
    dec.feed(&bytes[split..], |r| got.push(r));
    assert_eq!(got.len(), 1, "one frame in, one result out: {got:?}");
    let stats = *dec.stats();
    assert_eq!(stats.frames_ok, 1);
    assert_eq!(stats.errors(), 0);
    assert_eq!(stats.bytes, bytes.len() as u64);
    match got.pop() {
        Some(Ok(m)) => m,
        other => panic!("{msg:?} did not decode: {other:?}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    /// Any float bit pattern, NaN included: compared bit for bit.
    #[test]
    fn host_frames_round_trip(msg in any_host_frame(), split in any::<usize>()) {
        let back = encode_decode(&msg, split);
        prop_assert!(same_bits(&back, &msg), "{back:?} != {msg:?}");
        // NaN-free messages compare equal by value too.
        let copy = msg;
        if copy == msg {
            prop_assert_eq!(back, msg);
        }
    }

    #[test]
    fn device_msgs_round_trip(msg in any_device_msg(), split in any::<usize>()) {
        let back = encode_decode(&msg, split);
        prop_assert!(same_bits(&back, &msg), "{back:?} != {msg:?}");
        let copy = msg;
        if copy == msg {
            prop_assert_eq!(back, msg);
        }
    }

    /// NaN-free floats: plain equality.
    #[test]
    fn finite_host_frames_round_trip(msg in host_frame(finite_f32()), split in any::<usize>()) {
        prop_assert_eq!(encode_decode(&msg, split), msg);
    }

    #[test]
    fn finite_device_msgs_round_trip(msg in device_msg(finite_f32()), split in any::<usize>()) {
        prop_assert_eq!(encode_decode(&msg, split), msg);
    }

    /// Back-to-back frames in one stream, cut into arbitrary chunks.
    #[test]
    fn streams_of_frames_round_trip(
        msgs in proptest::collection::vec(any_device_msg(), 1..20),
        cuts in proptest::collection::vec(any::<usize>(), 0..30),
    ) {
        let stream: Vec<u8> = msgs.iter().flat_map(frame).collect();
        let mut cuts: Vec<usize> = cuts.into_iter().map(|c| c % (stream.len() + 1)).collect();
        cuts.push(0);
        cuts.push(stream.len());
        cuts.sort_unstable();
        let mut dec = Decoder::<DeviceMsg>::new();
        let mut got = Vec::new();
        for w in cuts.windows(2) {
            dec.feed(&stream[w[0]..w[1]], |r| got.push(r));
        }
        prop_assert_eq!(got.len(), msgs.len());
        for (g, m) in got.iter().zip(&msgs) {
            match g {
                Ok(g) => prop_assert!(same_bits(g, m)),
                Err(e) => prop_assert!(false, "{m:?} rejected: {e:?}"),
            }
        }
    }

    #[test]
    fn cobs_round_trips(data in prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..1200),
        // Mostly zeros and long zero-free runs, to hit the 0xFF code paths.
        proptest::collection::vec(prop_oneof![Just(0u8), Just(1u8), any::<u8>()], 0..1200),
        (1usize..800).prop_map(|n| vec![0xAB; n]),
    ]) {
        let mut enc = vec![0u8; cobs::max_encoded_len(data.len())];
        let n = cobs::encode(&data, &mut enc).expect("max_encoded_len is enough");
        prop_assert!(n <= cobs::max_encoded_len(data.len()));
        prop_assert!(!enc[..n].contains(&0));
        let m = cobs::decode_in_place(&mut enc[..n]).expect("own encoding decodes");
        prop_assert_eq!(&enc[..m], &data[..]);
        // A destination one byte short of the worst case is refused.
        if !enc.is_empty() {
            let mut short = vec![0u8; cobs::max_encoded_len(data.len()) - 1];
            prop_assert_eq!(cobs::encode(&data, &mut short), None);
        }
    }

    #[test]
    fn cobs_decode_never_panics(mut block in proptest::collection::vec(any::<u8>(), 0..600)) {
        let len = block.len();
        if let Ok(n) = cobs::decode_in_place(&mut block) {
            prop_assert!(n <= len);
        }
    }
}

/// The strategies above generate every variant (so a new variant cannot be
/// silently left out of the round-trip tests).
#[test]
fn strategies_cover_every_variant() {
    let mut runner = TestRunner::deterministic();
    let host = any_host_frame();
    let device = any_device_msg();
    let (mut host_tags, mut device_tags) = (BTreeSet::new(), BTreeSet::new());
    for _ in 0..5000 {
        host_tags.insert(tag_of(&host.new_tree(&mut runner).unwrap().current()));
        device_tags.insert(tag_of(&device.new_tree(&mut runner).unwrap().current()));
    }
    assert_eq!(
        host_tags,
        (0..variant_count::<HostMsg>()).collect(),
        "host_msg() misses a variant: add it to tests/common/mod.rs"
    );
    assert_eq!(
        device_tags,
        (0..variant_count::<DeviceMsg>()).collect(),
        "device_msg() misses a variant: add it to tests/common/mod.rs"
    );
}

#[test]
fn representative_messages_round_trip() {
    for m in representative_host() {
        assert_eq!(encode_decode(&m, 3), m);
    }
    for m in representative_device() {
        assert_eq!(encode_decode(&m, 7), m);
    }
}

#[test]
fn buffer_too_small_is_reported() {
    let msg = DeviceMsg::Telemetry(telemetry_example());
    let len = frame(&msg).len();
    let mut exact = vec![0u8; len];
    assert_eq!(encode_frame(&msg, &mut exact).map(<[u8]>::len), Ok(len));
    let mut short = vec![0u8; len - 1];
    assert_eq!(
        encode_frame(&msg, &mut short),
        Err(EncodeError::BufferTooSmall)
    );
    assert_eq!(
        encode_frame(&msg, &mut []),
        Err(EncodeError::BufferTooSmall)
    );
}

#[test]
fn too_long_is_reported() {
    /// A message type larger than any the protocol allows.
    #[derive(serde::Serialize, serde::Deserialize)]
    struct Huge {
        a: [u8; 32],
        b: [u8; 32],
        c: [u8; 32],
        d: [u8; 32],
    }
    impl WireMessage for Huge {
        const VARIANTS: u32 = 1;
        const VARINTS_BEFORE_TAG: usize = 0;
    }
    let huge = Huge {
        a: [1; 32],
        b: [2; 32],
        c: [3; 32],
        d: [4; 32],
    };
    assert!(payload(&huge).len() > MAX_PAYLOAD_LEN);
    let mut buf = [0u8; 4 * MAX_FRAME_LEN];
    assert_eq!(
        encode_frame(&huge, &mut buf).err(),
        Some(EncodeError::TooLong)
    );
}

#[cfg(feature = "std")]
#[test]
fn encode_frame_vec_is_encode_frame() {
    for m in representative_host() {
        assert_eq!(loadrig_proto::encode_frame_vec(&m), Ok(frame(&m)));
    }
    let e: Box<dyn std::error::Error> = Box::new(EncodeError::TooLong);
    assert!(e.to_string().contains("payload limit"));
}

#[test]
fn host_frame_seq_precedes_the_tag() {
    let f = HostFrame {
        seq: u32::MAX,
        msg: HostMsg::Enable,
    };
    assert_eq!(payload(&f), [0xFF, 0xFF, 0xFF, 0xFF, 0x0F, 0x01]);
    assert_eq!(tag_of(&f), 1);
}
