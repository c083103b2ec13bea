//! Hostile and damaged files, built by hand: huge declared lengths, a bad
//! CRC, a record cut short. Each gives a typed error (never a panic or an
//! abort), and reading one allocates a bounded amount, measured by a
//! counting allocator in this test binary.
// Unsafe here only for a counting global allocator.
#![allow(unsafe_code)]

use crate::common;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::time::{Duration, Instant};

use loadrig_record::{ChannelKind, Damage, MAX_RECORD_BYTES, RecordError, Recording};
use mcap::records::op;

// ------------------------------------------------------- counting allocator

/// Counts the bytes live on each thread, so tests running in parallel do
/// not see each other's allocations.
struct Counting;

thread_local! {
    static LIVE_BYTES: Cell<usize> = const { Cell::new(0) };
    static PEAK_BYTES: Cell<usize> = const { Cell::new(0) };
}

fn note_alloc(bytes: usize) {
    let _ = LIVE_BYTES.try_with(|live| {
        let now = live.get().saturating_add(bytes);
        live.set(now);
        let _ = PEAK_BYTES.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

fn note_free(bytes: usize) {
    let _ = LIVE_BYTES.try_with(|live| live.set(live.get().saturating_sub(bytes)));
}

// SAFETY: every call goes to `System` unchanged; the counters only observe.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract is passed on unchanged.
        let ptr = unsafe { System.alloc(layout) };
        if !ptr.is_null() {
            note_alloc(layout.size());
        }
        ptr
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for alloc.
        let ptr = unsafe { System.alloc_zeroed(layout) };
        if !ptr.is_null() {
            note_alloc(layout.size());
        }
        ptr
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as for alloc.
        unsafe { System.dealloc(ptr, layout) };
        note_free(layout.size());
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as for alloc.
        let new = unsafe { System.realloc(ptr, layout, new_size) };
        if !new.is_null() {
            note_free(layout.size());
            note_alloc(new_size);
        }
        new
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// What reading `bytes` gave, the most bytes it had allocated at once
/// (beyond what was live before) and how long it took.
fn read_measured(bytes: &[u8]) -> (Result<Recording, RecordError>, usize, Duration) {
    let before = LIVE_BYTES.with(Cell::get);
    PEAK_BYTES.with(|peak| peak.set(before));
    let start = Instant::now();
    let result = Recording::from_bytes("hostile.mcap", bytes);
    let elapsed = start.elapsed();
    let peak_bytes = PEAK_BYTES.with(Cell::get) - before;
    (result, peak_bytes, elapsed)
}

/// Far more than any of these tiny files needs, far less than any declared length.
const ALLOCATION_BOUND_BYTES: usize = 1024 * 1024;

/// Reads a hostile file: it must fail with `RecordError::Damaged`, quickly
/// and within [`ALLOCATION_BOUND_BYTES`].
fn refused(name: &str, bytes: &[u8]) -> Damage {
    let (result, peak_bytes, elapsed) = read_measured(bytes);
    eprintln!("{name}: peak allocation {peak_bytes} bytes, {elapsed:?}");
    assert!(
        peak_bytes < ALLOCATION_BOUND_BYTES,
        "{name}: {peak_bytes} bytes allocated at once"
    );
    assert!(elapsed < Duration::from_secs(5), "{name}: took {elapsed:?}");
    match result {
        Err(RecordError::Damaged { path, damage }) => {
            assert_eq!(path.to_str(), Some("hostile.mcap"));
            eprintln!("{name}: {damage}");
            damage
        }
        Err(e) => panic!("{name}: not a damage error: {e}"),
        Ok(r) => panic!(
            "{name}: opened ({} telemetry samples, status {:?})",
            r.telemetry.len(),
            r.status
        ),
    }
}

// ------------------------------------------------------------ file builders

fn string(s: &str) -> Vec<u8> {
    let mut out = u32::try_from(s.len())
        .expect("short")
        .to_le_bytes()
        .to_vec();
    out.extend_from_slice(s.as_bytes());
    out
}

/// A record whose length field says `declared_bytes`, followed by `body`
/// (which may be shorter: a hostile length).
fn declaring(opcode: u8, declared_bytes: u64, body: &[u8]) -> Vec<u8> {
    let mut out = vec![opcode];
    out.extend_from_slice(&declared_bytes.to_le_bytes());
    out.extend_from_slice(body);
    out
}

/// An honest record.
fn record(opcode: u8, body: &[u8]) -> Vec<u8> {
    declaring(opcode, body.len() as u64, body)
}

/// The MCAP magic and a header record: what every hostile file starts with.
fn start() -> Vec<u8> {
    let mut out = mcap::MAGIC.to_vec();
    out.extend(record(
        op::HEADER,
        &[string(""), string("hostile-test")].concat(),
    ));
    out
}

fn data_end() -> Vec<u8> {
    record(op::DATA_END, &0u32.to_le_bytes())
}

/// A schema, a channel and one message on loadrig's `/telemetry` channel.
fn telemetry_records(seq: u32, with_channel: bool) -> Vec<u8> {
    let kind = ChannelKind::Telemetry;
    let mut out = Vec::new();
    if with_channel {
        let mut schema = 1u16.to_le_bytes().to_vec();
        schema.extend(string(kind.schema_name()));
        schema.extend(string("jsonschema"));
        schema.extend(string("{}"));
        out.extend(record(op::SCHEMA, &schema));
        let mut channel = 7u16.to_le_bytes().to_vec();
        channel.extend_from_slice(&1u16.to_le_bytes());
        channel.extend(string(kind.topic()));
        channel.extend(string("json"));
        channel.extend_from_slice(&0u32.to_le_bytes()); // no channel metadata
        out.extend(record(op::CHANNEL, &channel));
    }
    out.extend(record(op::MESSAGE, &message_body(seq)));
    out
}

fn message_body(seq: u32) -> Vec<u8> {
    let mut message = 7u16.to_le_bytes().to_vec();
    message.extend_from_slice(&seq.to_le_bytes());
    let log_time_ns = 1_000_000 * u64::from(seq);
    message.extend_from_slice(&log_time_ns.to_le_bytes());
    message.extend_from_slice(&log_time_ns.to_le_bytes());
    message.extend(serde_json::to_vec(&common::telemetry(seq)).expect("json"));
    message
}

/// CRC-32 (IEEE, reflected), as MCAP stores it.
fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &byte in data {
        crc ^= u32::from(byte);
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// A zstd frame holding `content` (256 bytes to 128 KiB) in one raw
/// (stored) block.
fn zstd_frame(content: &[u8]) -> Vec<u8> {
    let size = u32::try_from(content.len()).expect("small");
    assert!((256..128 * 1024).contains(&size), "{size} bytes");
    let mut out = vec![0x28, 0xB5, 0x2F, 0xFD]; // zstd magic
    // Frame header: single segment, 2-byte content size (stored minus 256).
    out.push(0b0110_0000);
    out.extend_from_slice(&u16::try_from(size - 256).expect("fits").to_le_bytes());
    // Block header: last block, raw, `size` bytes.
    let block = (size << 3) | 1;
    out.extend_from_slice(&block.to_le_bytes()[..3]);
    out.extend_from_slice(content);
    out
}

/// A chunk record's body.
fn chunk_body(compression: &str, uncompressed_size: u64, crc: u32, data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    out.extend_from_slice(&0u64.to_le_bytes()); // message start time
    out.extend_from_slice(&0u64.to_le_bytes()); // message end time
    out.extend_from_slice(&uncompressed_size.to_le_bytes());
    out.extend_from_slice(&crc.to_le_bytes());
    out.extend(string(compression));
    out.extend_from_slice(&(data.len() as u64).to_le_bytes());
    out.extend_from_slice(data);
    out
}

/// An honest chunk of `records`, zstd-compressed or not.
fn chunk(records: &[u8], zstd: bool) -> Vec<u8> {
    let size = records.len() as u64;
    let body = if zstd {
        chunk_body("zstd", size, crc32(records), &zstd_frame(records))
    } else {
        chunk_body("", size, crc32(records), records)
    };
    record(op::CHUNK, &body)
}

// -------------------------------------------------------------------- tests

#[test]
fn the_hand_built_files_read_back_when_honest() {
    // The builders are right: an honest file of the same records reads back,
    // so the hostile files below differ from good ones only where they lie.
    let bytes = [
        start(),
        chunk(&telemetry_records(0, true), true),
        chunk(&telemetry_records(1, false), false),
        data_end(),
    ]
    .concat();
    let r = Recording::from_bytes("honest.mcap", &bytes).expect("an honest file opens");
    assert_eq!(r.telemetry.len(), 2, "{:?}", r.status);
    assert_eq!(r.telemetry[1].value, common::telemetry(1));
    assert_eq!(r.status.stopped_early, None);
    assert_eq!(r.status.damage, None);
    assert_eq!(r.status.undecodable_messages, 0);

    // Chunks smaller than their own header: an empty one, one tiny message.
    let mut tiny = 9u16.to_le_bytes().to_vec(); // a channel never declared
    tiny.extend_from_slice(&[0; 20]);
    tiny.push(b'x');
    let bytes = [
        start(),
        chunk(&[], false),
        chunk(&record(op::MESSAGE, &tiny), false),
        data_end(),
    ]
    .concat();
    let r = Recording::from_bytes("tiny.mcap", &bytes).expect("tiny chunks open");
    assert_eq!(r.status.damage, None);
    assert_eq!(r.status.unknown_messages, 1);
}

#[test]
fn a_chunk_declaring_2_pow_62_bytes_is_refused_unallocated() {
    let body = chunk_body("", 1 << 62, 0, &telemetry_records(0, true));
    let bytes = [start(), declaring(op::CHUNK, 1 << 62, &body)].concat();
    let damage = refused("chunk of 2^62 bytes", &bytes);
    assert!(
        matches!(&damage, Damage::TooLarge { declared_bytes, limit_bytes, .. }
            if *declared_bytes == 1 << 62 && *limit_bytes == MAX_RECORD_BYTES),
        "{damage:?}"
    );
    let text = damage.to_string();
    assert!(
        text.contains("chunk record of 4611686018427387904 bytes"),
        "{text}"
    );
    assert!(
        text.contains("corrupt or not a loadrig recording"),
        "{text}"
    );
}

#[test]
fn a_zstd_chunk_declaring_2_pow_34_bytes_uncompressed_is_refused_before_decompressing() {
    let records = telemetry_records(0, true);
    let body = chunk_body("zstd", 1 << 34, crc32(&records), &zstd_frame(&records));
    let bytes = [start(), record(op::CHUNK, &body), data_end()].concat();
    let damage = refused("zstd chunk of 2^34 bytes uncompressed", &bytes);
    assert!(
        matches!(&damage, Damage::TooLarge { what, declared_bytes, .. }
            if *declared_bytes == 1 << 34 && what.contains("zstd")),
        "{damage:?}"
    );
}

#[test]
fn a_message_declaring_2_pow_40_bytes_is_refused() {
    let bytes = [start(), declaring(op::MESSAGE, 1 << 40, &message_body(0))].concat();
    let damage = refused("message of 2^40 bytes", &bytes);
    assert!(
        matches!(&damage, Damage::TooLarge { what, declared_bytes, .. }
            if *declared_bytes == 1 << 40 && what.contains("message")),
        "{damage:?}"
    );
}

#[test]
fn a_message_declaring_2_pow_40_bytes_inside_a_zstd_chunk_is_refused() {
    // The chunk itself is honest (sizes and CRC match); the message inside
    // lies. mcap's chunk reader sets no limit of its own: it would reserve
    // the declared 2^40 bytes for the decompressed message.
    let inner = declaring(op::MESSAGE, 1 << 40, &message_body(0));
    let bytes = [start(), chunk(&inner, true), data_end()].concat();
    let damage = refused("message of 2^40 bytes in a zstd chunk", &bytes);
    assert!(
        matches!(&damage, Damage::TooLarge { what, declared_bytes, .. }
            if *declared_bytes == 1 << 40 && what.contains("inside a chunk")),
        "{damage:?}"
    );
}

#[test]
fn a_chunk_with_a_bad_crc_is_an_error_and_none_of_it_is_used() {
    for zstd in [false, true] {
        let records = telemetry_records(0, true);
        let wrong_crc = crc32(&records) ^ 0x0400_0000;
        let body = if zstd {
            chunk_body(
                "zstd",
                records.len() as u64,
                wrong_crc,
                &zstd_frame(&records),
            )
        } else {
            chunk_body("", records.len() as u64, wrong_crc, &records)
        };
        let bad = record(op::CHUNK, &body);

        let damage = refused("bad CRC", &[start(), bad.clone(), data_end()].concat());
        assert!(
            matches!(damage, Damage::BadCrc { stored, computed, .. }
                if stored == wrong_crc && computed == crc32(&records)),
            "zstd {zstd}: {damage:?}"
        );

        // After a good chunk: the good one is kept, nothing of the bad one.
        let bytes = [
            start(),
            chunk(&telemetry_records(1, true), zstd),
            bad,
            data_end(),
        ]
        .concat();
        let r = Recording::from_bytes("bad-crc.mcap", &bytes).expect("the good chunk opens");
        assert_eq!(r.telemetry.len(), 1, "zstd {zstd}: the bad chunk was used");
        assert_eq!(r.telemetry[0].value, common::telemetry(1));
        assert!(
            matches!(r.status.damage, Some(Damage::BadCrc { .. })),
            "{:?}",
            r.status
        );
        let why = r.status.stopped_early.as_deref().unwrap_or_default();
        assert!(why.contains("CRC"), "{why}");
    }
}

#[test]
fn a_truncated_record_is_an_error_when_nothing_precedes_it() {
    let whole = chunk(&telemetry_records(0, true), true);
    // Cut inside the chunk's body, then inside its opcode and length.
    for (keep, what, left_bytes) in [
        (whole.len() / 2, "chunk record", whole.len() / 2 - 9),
        (5, "record header", 5),
    ] {
        let bytes = [start(), whole[..keep].to_vec()].concat();
        let damage = refused("truncated record", &bytes);
        assert!(damage.is_truncation(), "{damage:?}");
        assert!(
            matches!(&damage, Damage::Truncated { what: w, left_bytes: l, .. }
                if w == what && *l == left_bytes as u64),
            "{damage:?}"
        );
        assert!(damage.to_string().contains("cut short"), "{damage}");
    }
}

#[test]
fn damage_after_telemetry_keeps_what_came_before() {
    // A file with telemetry, then a hostile length: what came before opens,
    // the damage is typed and named.
    let body = chunk_body("", 1 << 62, 0, &[]);
    let bytes = [
        start(),
        chunk(&telemetry_records(0, true), true),
        declaring(op::CHUNK, 1 << 62, &body),
    ]
    .concat();
    let (result, peak_bytes, _) = read_measured(&bytes);
    assert!(peak_bytes < ALLOCATION_BOUND_BYTES, "{peak_bytes} bytes");
    let r = result.expect("the chunk before the damage opens");
    assert_eq!(r.telemetry.len(), 1);
    assert!(
        matches!(r.status.damage, Some(Damage::TooLarge { declared_bytes, .. }) if declared_bytes == 1 << 62),
        "{:?}",
        r.status
    );
    assert!(!r.is_complete());

    // A file cut short after telemetry is no error either (what a crash leaves).
    let whole = chunk(&telemetry_records(1, false), false);
    let bytes = [
        start(),
        chunk(&telemetry_records(0, true), false),
        whole[..whole.len() - 3].to_vec(),
    ]
    .concat();
    let r = Recording::from_bytes("cut.mcap", &bytes).expect("a cut file opens");
    assert_eq!(r.telemetry.len(), 1);
    assert!(
        r.status.damage.as_ref().is_some_and(Damage::is_truncation),
        "{:?}",
        r.status
    );
}

#[test]
fn open_names_the_file_of_a_hostile_recording() {
    let dir = common::temp_dir();
    let path = common::path_in(&dir, "hostile.mcap");
    let body = chunk_body("", 1 << 62, 0, &[]);
    std::fs::write(
        &path,
        [start(), declaring(op::CHUNK, 1 << 62, &body)].concat(),
    )
    .expect("write");
    let e = Recording::open(&path).expect_err("hostile");
    let text = e.to_string();
    assert!(text.contains(&path.display().to_string()), "{text}");
    assert!(text.contains("more than the 335544320 bytes"), "{text}");
}

/// An attachment record two bytes short of its CRC: mcap's record parser
/// slices out of bounds on it (a panic).
fn panicking_attachment() -> Vec<u8> {
    let mut body = Vec::new();
    body.extend_from_slice(&0u64.to_le_bytes()); // log time
    body.extend_from_slice(&0u64.to_le_bytes()); // create time
    body.extend(string("a"));
    body.extend(string("text/plain"));
    body.extend_from_slice(&0u64.to_le_bytes()); // data length
    body.extend_from_slice(&[0, 0]); // half a CRC
    record(op::ATTACHMENT, &body)
}

#[test]
fn a_malformed_attachment_in_the_data_or_the_summary_is_no_panic() {
    let data = [
        start(),
        panicking_attachment(),
        chunk(&telemetry_records(0, true), true),
        data_end(),
    ]
    .concat();
    let r = Recording::from_bytes("attachment.mcap", &data).expect("opens");
    assert_eq!(r.telemetry.len(), 1);
    assert_eq!(r.status.damage, None);
    assert!(!r.status.summary_present);

    // The same attachment as the summary section of a finished file.
    let summary_start = data.len() as u64;
    let mut footer = summary_start.to_le_bytes().to_vec();
    footer.extend_from_slice(&0u64.to_le_bytes()); // no summary offsets
    footer.extend_from_slice(&0u32.to_le_bytes()); // no summary CRC
    let bytes = [
        data,
        panicking_attachment(),
        record(op::FOOTER, &footer),
        mcap::MAGIC.to_vec(),
    ]
    .concat();
    let (result, peak_bytes, _) = read_measured(&bytes);
    assert!(peak_bytes < ALLOCATION_BOUND_BYTES, "{peak_bytes} bytes");
    let r = result.expect("opens");
    assert_eq!(r.telemetry.len(), 1);
    assert!(r.status.summary_present);
    assert!(r.is_complete(), "{:?}", r.status);
}
