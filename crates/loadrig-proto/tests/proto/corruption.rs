//! Corrupted and noisy streams: single-bit flips are always rejected,
//! garbage costs no valid frame after a delimiter, and nothing panics.

use crate::common;

use common::*;
use loadrig_proto::{DecodeError, Decoder, DeviceMsg, HostFrame, WireMessage};
use proptest::prelude::*;

/// Flip every bit of every representative frame (delimiter included) and
/// feed the corrupted bytes followed by a 0x00 to a fresh decoder: no flip
/// may produce a message. A flip that makes a 0x00 splits the frame in two
/// pieces; both must be rejected. Afterwards the decoder must still decode
/// the next valid frame.
fn single_bit_flips_rejected<M: WireMessage + std::fmt::Debug + PartialEq>(
    samples: &[M],
) -> (usize, [u64; 5]) {
    let mut flips = 0;
    let mut kinds = [0u64; 5];
    let probe = &samples[0];
    for msg in samples {
        let good = frame(msg);
        for bit in 0..good.len() * 8 {
            let mut bad = good.clone();
            bad[bit / 8] ^= 1 << (bit % 8);
            bad.push(0);
            let mut dec = Decoder::<M>::new();
            let mut got = Vec::new();
            dec.feed(&bad, |r| got.push(r));
            let oks: Vec<_> = got.iter().filter(|r| r.is_ok()).collect();
            assert!(
                oks.is_empty(),
                "flipping bit {bit} of {msg:?} ({}) was accepted: {oks:?}",
                layout::hex(&good)
            );
            assert!(
                !got.is_empty(),
                "flip of bit {bit} of {msg:?} went unnoticed"
            );
            let s = dec.stats();
            for (k, v) in kinds
                .iter_mut()
                .zip([s.oversize, s.cobs, s.crc, s.unknown, s.malformed])
            {
                *k += v;
            }
            // Resynchronised: the next frame decodes.
            let mut next = Vec::new();
            dec.feed(&frame(probe), |r| next.push(r));
            assert!(
                matches!(next.as_slice(), [Ok(m)] if m == probe),
                "no resync after flipping bit {bit} of {msg:?}: {next:?}"
            );
            flips += 1;
        }
    }
    let bits: usize = samples.iter().map(|m| frame(m).len() * 8).sum();
    assert_eq!(flips, bits);
    (flips, kinds)
}

#[test]
fn every_single_bit_flip_of_a_host_frame_is_rejected() {
    let (flips, [oversize, cobs, crc, unknown, malformed]) =
        single_bit_flips_rejected(&representative_host());
    eprintln!(
        "host frames: {flips} flips, rejected as oversize {oversize}, cobs {cobs}, crc {crc}, unknown {unknown}, malformed {malformed}"
    );
}

#[test]
fn every_single_bit_flip_of_a_device_frame_is_rejected() {
    let (flips, [oversize, cobs, crc, unknown, malformed]) =
        single_bit_flips_rejected(&representative_device());
    eprintln!(
        "device frames: {flips} flips, rejected as oversize {oversize}, cobs {cobs}, crc {crc}, unknown {unknown}, malformed {malformed}"
    );
}

/// A flip of the trailing delimiter merges the frame with the one after it:
/// the merged block is rejected (both frames are lost, one error is
/// counted) and the frame after the next delimiter decodes.
#[test]
fn a_flipped_delimiter_costs_the_frame_and_the_next_one_only() {
    let samples = representative_device();
    let b = DeviceMsg::Ack { seq: 11 };
    let c = DeviceMsg::Telemetry(telemetry_example());
    for a in &samples {
        for bit in 0..8 {
            let mut stream = frame(a);
            let last = stream.len() - 1;
            stream[last] ^= 1 << bit;
            stream.extend(frame(&b));
            stream.extend(frame(&c));
            let (got, dec) = decode_all::<DeviceMsg>(&stream);
            assert_eq!(got.len(), 2, "{a:?}, bit {bit}: {got:?}");
            assert!(got[0].is_err(), "merged frame accepted: {a:?}, bit {bit}");
            assert_eq!(got[1], Ok(c));
            assert_eq!(dec.stats().errors(), 1);
        }
    }
}

/// Where 0x00 bytes fall, each non-empty block between them gives exactly
/// one result.
fn expected_results(bytes: &[u8]) -> usize {
    let mut n = 0;
    let mut in_block = false;
    for &b in bytes {
        if b == 0 {
            n += usize::from(in_block);
            in_block = false;
        } else {
            in_block = true;
        }
    }
    n
}

fn check_arbitrary_bytes<M: WireMessage>(bytes: &[u8]) -> Result<(), TestCaseError> {
    let (got, dec) = decode_all::<M>(bytes);
    let s = *dec.stats();
    prop_assert_eq!(s.bytes, bytes.len() as u64);
    prop_assert_eq!(got.len(), expected_results(bytes));
    prop_assert_eq!(s.frames_ok + s.errors(), got.len() as u64);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    /// Valid frames with garbage between them; each garbage run is followed
    /// by a 0x00, so every valid frame starts right after a delimiter: all
    /// of them decode, in order, whatever the chunking.
    #[test]
    fn garbage_followed_by_a_delimiter_loses_no_frame(
        items in proptest::collection::vec(
            (any_device_msg(), proptest::collection::vec(any::<u8>(), 0..300)),
            1..12,
        ),
        cuts in proptest::collection::vec(any::<usize>(), 0..40),
    ) {
        let mut stream = Vec::new();
        for (msg, garbage) in &items {
            stream.extend_from_slice(garbage);
            stream.push(0);
            stream.extend(frame(msg));
        }
        let oks = decode_chunked::<DeviceMsg>(&stream, &cuts);
        prop_assert_eq!(oks.len(), items.len());
        for (got, (sent, _)) in oks.iter().zip(&items) {
            prop_assert!(same_bits(got, sent), "{got:?} != {sent:?}");
        }
    }

    /// The same for the device's decoder of host frames, and garbage that
    /// does not always end in 0x00: a frame right after garbage without a
    /// delimiter merges with it and is lost, every other one decodes.
    #[test]
    fn garbage_costs_at_most_the_frame_it_touches(
        items in proptest::collection::vec(
            (any_host_frame(), proptest::collection::vec(
                prop_oneof![4 => 1u8..=255, 1 => Just(0u8)], 0..300)),
            1..12,
        ),
        cuts in proptest::collection::vec(any::<usize>(), 0..40),
    ) {
        let mut stream = Vec::new();
        let mut expected = Vec::new();
        for (msg, garbage) in &items {
            stream.extend_from_slice(garbage);
            stream.extend(frame(msg));
            if garbage.last().is_none_or(|&b| b == 0) {
                expected.push(*msg);
            }
        }
        let oks = decode_chunked::<HostFrame>(&stream, &cuts);
        prop_assert_eq!(oks.len(), expected.len());
        for (got, sent) in oks.iter().zip(&expected) {
            prop_assert!(same_bits(got, sent), "{got:?} != {sent:?}");
        }
    }

    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..4000),
        // Small codes and zeros: exercises COBS and short blocks.
        proptest::collection::vec(prop_oneof![Just(0u8), 1u8..8, any::<u8>()], 0..4000),
        // Long runs without a delimiter.
        proptest::collection::vec(1u8..=255, 0..1000),
    ]) {
        check_arbitrary_bytes::<HostFrame>(&bytes)?;
        check_arbitrary_bytes::<DeviceMsg>(&bytes)?;
    }

    /// Arbitrary payloads with a valid CRC reach the message decoder: it
    /// never panics, and a payload it accepts re-encodes to the same message.
    #[test]
    fn arbitrary_payloads_with_a_valid_crc(payload in proptest::collection::vec(any::<u8>(), 0..120)) {
        check_payload::<HostFrame>(&payload)?;
        check_payload::<DeviceMsg>(&payload)?;
    }
}

fn check_payload<M: WireMessage + std::fmt::Debug>(payload: &[u8]) -> Result<(), TestCaseError> {
    let (got, _) = decode_all::<M>(&frame_raw(payload));
    prop_assert_eq!(got.len(), 1);
    match &got[0] {
        Ok(m) => {
            let (again, _) = decode_all::<M>(&frame(m));
            prop_assert!(matches!(&again[..], [Ok(a)] if same_bits(a, m)));
        }
        Err(DecodeError::Crc) => prop_assert!(payload.is_empty(), "CRC was valid"),
        Err(DecodeError::Oversize) => {
            prop_assert!(payload.len() > loadrig_proto::MAX_PAYLOAD_LEN)
        }
        Err(DecodeError::UnknownMessage | DecodeError::Malformed) => {}
        Err(DecodeError::Cobs) => prop_assert!(false, "valid COBS rejected"),
    }
    Ok(())
}

fn decode_chunked<M: WireMessage>(stream: &[u8], cuts: &[usize]) -> Vec<M> {
    let mut cuts: Vec<usize> = cuts.iter().map(|c| c % (stream.len() + 1)).collect();
    cuts.push(0);
    cuts.push(stream.len());
    cuts.sort_unstable();
    let mut dec = Decoder::<M>::new();
    let mut oks = Vec::new();
    for w in cuts.windows(2) {
        dec.feed(&stream[w[0]..w[1]], |r| {
            if let Ok(m) = r {
                oks.push(m);
            }
        });
    }
    oks
}

proptest! {
    /// `feed` (which copies runs between delimiters in one go through
    /// `pull`) gives exactly what `push` gives byte by byte, for any stream
    /// cut into any chunks: valid frames, garbage, and runs longer than a
    /// frame (oversize) alike, with the same counters.
    #[test]
    fn chunked_feed_equals_bytewise_push(
        pieces in proptest::collection::vec(
            prop_oneof![
                device_msg(finite_f32()).prop_map(|m| frame(&m)),
                proptest::collection::vec(any::<u8>(), 0..40),
                proptest::collection::vec(1u8..=255, 150..400),
            ],
            0..12,
        ),
        cuts in proptest::collection::vec(0usize..64, 0..20),
    ) {
        let stream: Vec<u8> = pieces.concat();
        let mut bytewise = Decoder::<DeviceMsg>::new();
        let mut want = Vec::new();
        for &b in &stream {
            if let Some(r) = bytewise.push(b) {
                want.push(r);
            }
        }
        let mut chunked = Decoder::<DeviceMsg>::new();
        let mut got = Vec::new();
        let mut rest = stream.as_slice();
        for &c in &cuts {
            let (chunk, r) = rest.split_at(c.min(rest.len()));
            chunked.feed(chunk, |m| got.push(m));
            rest = r;
        }
        chunked.feed(rest, |m| got.push(m));
        prop_assert_eq!(got, want);
        prop_assert_eq!(chunked.stats(), bytewise.stats());
    }
}
