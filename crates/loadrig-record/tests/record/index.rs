//! The indexed, memory-mapped reader against the whole-file reader: the
//! same metadata, attachments and counts, an overview that holds every
//! extreme, range reads that return what the scan returns for that range,
//! and damage that is an error or a skipped chunk, never a panic.

use crate::common;

use common::*;
use loadrig_record::overview::OverviewSignal;
use loadrig_record::{
    ChannelKind, Damage, IndexedRecording, RecordError, Recorder, RecorderOptions, Recording,
};

/// `seconds` of a session at 1 kHz (telemetry, set points, ARC, observer)
/// and 2 kHz of CAN frames, in small chunks so that there are many.
fn write_session(path: &std::path::Path, seconds: u32) {
    let options = RecorderOptions {
        chunk_size: 16 * 1024,
        ..RecorderOptions::default()
    };
    let recorder = Recorder::create(path, options, metadata()).expect("create");
    for i in 0..seconds * 1000 {
        recorder.record_blocking(telemetry(i)).expect("telemetry");
        let mut sp = setpoint(i);
        sp.target_angle_rad = Some(f64::from(i % 700) * 1e-3);
        recorder.record_blocking(sp).expect("setpoint");
        recorder.record_blocking(arc(i)).expect("arc");
        recorder.record_blocking(observer(i)).expect("observer");
        recorder.record_blocking(sim_can(2 * i)).expect("can");
        recorder.record_blocking(sim_can(2 * i + 1)).expect("can");
    }
    recorder.record_blocking(event(1.0, "arm")).expect("event");
    recorder.finish().expect("finish");
}

#[test]
fn the_index_gives_what_the_scan_gives() {
    let dir = temp_dir();
    let path = path_in(&dir, "indexed.mcap");
    write_session(&path, 6);
    let full = Recording::open(&path).expect("scan");
    assert!(full.is_complete(), "{:?}", full.status);
    let indexed = IndexedRecording::open(&path).expect("index");

    let head = indexed.head();
    assert!(head.telemetry.is_empty(), "the head holds no messages");
    assert_eq!(head.metadata, full.metadata);
    assert_eq!(head.attachments, full.attachments);
    assert_eq!(head.message_counts(), full.message_counts());
    assert_eq!(indexed.message_count(ChannelKind::Telemetry), 6000);
    let (t0, t1) = indexed.time_span_s().expect("messages");
    assert!(t0.abs() < 1e-3 && (t1 - 6.0).abs() < 0.01, "{t0} … {t1}");

    // A range: every telemetry frame inside it, the same as the scan's, and
    // the channels not asked for counted but not decoded.
    let part = indexed.read_range(2.0, 3.5, &[ChannelKind::Telemetry, ChannelKind::Arc]);
    assert!(part.status.damage.is_none(), "{:?}", part.status);
    let inside = |t: f64| (2.0..=3.5).contains(&t);
    let want: Vec<_> = full
        .telemetry
        .iter()
        .filter(|s| inside(s.value.t_s))
        .collect();
    let got: Vec<_> = part
        .telemetry
        .iter()
        .filter(|s| inside(s.value.t_s))
        .collect();
    assert_eq!(got, want);
    assert!(
        part.telemetry.len() < full.telemetry.len() / 2,
        "only the chunks of the range"
    );
    assert!(part.arc.len() >= 1500);
    assert!(part.setpoints.is_empty() && part.sim_can.is_empty());
    let counted = part.message_counts();
    assert!(counted["/setpoint"] >= 1500, "{counted:?}");
    assert!(indexed.range_bytes(2.0, 3.5) < indexed.file_bytes() / 2);
}

#[test]
fn the_overview_holds_every_bucket_extreme_of_the_scan() {
    let dir = temp_dir();
    let path = path_in(&dir, "overview.mcap");
    write_session(&path, 3);
    let full = Recording::open(&path).expect("scan");
    let overview = IndexedRecording::open(&path)
        .expect("index")
        .overview()
        .expect("readable")
        .expect("attached");
    assert!(
        full.attachments
            .iter()
            .all(|a| a.name != "loadrig-overview.json"),
        "the overview is the recorder's, not listed with the user's files"
    );
    let b = overview.bucket_s;
    let mut checked = 0;
    for i in 0..overview.buckets() {
        let in_bucket = |t: f64| (t / b) as usize == i;
        let torques: Vec<f32> = full
            .telemetry
            .iter()
            .filter(|s| in_bucket(s.value.t_s))
            .map(|s| s.value.torque_nm as f32)
            .collect();
        let targets: Vec<f32> = full
            .setpoints
            .iter()
            .filter(|s| in_bucket(s.value.t_s))
            .filter_map(|s| s.value.target_angle_rad.map(|v| v as f32))
            .collect();
        for (signal, values) in [
            (OverviewSignal::Torque, torques),
            (OverviewSignal::TargetAngle, targets),
        ] {
            let expect = values
                .iter()
                .copied()
                .fold(None, |m: Option<(f32, f32)>, v| {
                    Some(m.map_or((v, v), |(lo, hi)| (lo.min(v), hi.max(v))))
                });
            assert_eq!(overview.get(signal, i), expect, "{signal:?} bucket {i}");
            checked += 1;
        }
    }
    assert!(
        checked >= 2 * (2.9 / b) as usize,
        "{checked} buckets checked"
    );
    assert_eq!(
        overview.get(OverviewSignal::TargetTorque, 5),
        Some((3.0, 3.0))
    );
}

#[test]
fn a_file_cut_short_has_no_index_and_still_reads_whole() {
    let dir = temp_dir();
    let path = path_in(&dir, "whole.mcap");
    write_session(&path, 2);
    let bytes = std::fs::read(&path).expect("read");
    let cut = path_in(&dir, "cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).expect("write");
    match IndexedRecording::open(&cut) {
        Err(RecordError::NoIndex { reason, .. }) => assert!(reason.contains("not finished")),
        other => panic!("expected NoIndex, got {other:?}"),
    }
    let scanned = Recording::open(&cut).expect("the scan reads what was flushed");
    assert!(!scanned.status.summary_present);
    assert!(scanned.telemetry.len() > 500);
}

/// The chunk indexes of a finished file, from mcap's own summary reader.
fn chunk_offsets(bytes: &[u8]) -> Vec<(u64, u64)> {
    let summary = mcap::Summary::read(bytes)
        .expect("summary")
        .expect("present");
    summary
        .chunk_indexes
        .iter()
        .filter(|c| c.message_end_time > 0)
        .map(|c| (c.chunk_start_offset, c.chunk_length))
        .collect()
}

#[test]
fn a_damaged_chunk_is_skipped_and_named_and_the_rest_is_read() {
    let dir = temp_dir();
    let path = path_in(&dir, "clean.mcap");
    write_session(&path, 3);
    let mut bytes = std::fs::read(&path).expect("read");
    let chunks = chunk_offsets(&bytes);
    assert!(chunks.len() > 10, "{} chunks", chunks.len());
    // Flip a byte in the middle of the compressed data of the fifth chunk.
    let (at, len) = chunks[4];
    bytes[(at + len / 2) as usize] ^= 0x40;
    let bad = path_in(&dir, "bad.mcap");
    std::fs::write(&bad, &bytes).expect("write");

    let indexed = IndexedRecording::open(&bad).expect("the summary is intact");
    let all = indexed.read_range(0.0, 10.0, ChannelKind::ALL);
    let clean = Recording::open(&path).expect("scan");
    match &all.status.damage {
        Some(Damage::BadCrc { at_byte, .. } | Damage::Malformed { at_byte, .. }) => {
            assert_eq!(*at_byte, at)
        }
        other => panic!("expected the fifth chunk named, got {other:?}"),
    }
    assert!(
        all.status
            .stopped_early
            .as_deref()
            .is_some_and(|w| w.contains("skipped"))
    );
    assert!(all.telemetry.len() < clean.telemetry.len());
    assert!(all.telemetry.len() > clean.telemetry.len() * 3 / 4);
}

#[test]
fn an_index_pointing_anywhere_is_an_error_not_a_panic() {
    let dir = temp_dir();
    let path = path_in(&dir, "clean.mcap");
    write_session(&path, 1);
    let bytes = std::fs::read(&path).expect("read");
    let summary = mcap::Summary::read(&bytes[..])
        .expect("summary")
        .expect("present");
    let last = summary.chunk_indexes.last().expect("a chunk");
    let (chunk, data_end) = (
        last.chunk_start_offset,
        last.chunk_start_offset + last.chunk_length,
    );
    // Every 8-byte field of the summary that holds this chunk's offset
    // rewritten to point elsewhere: past the end, at the header, at byte 1.
    let needle = chunk.to_le_bytes();
    let positions: Vec<usize> = bytes
        .windows(8)
        .enumerate()
        .filter(|(_, w)| *w == needle)
        .map(|(i, _)| i)
        .filter(|&i| i as u64 >= data_end)
        .collect();
    assert!(!positions.is_empty());
    for target in [u64::MAX, bytes.len() as u64 + 5, 8, 1] {
        let mut b = bytes.clone();
        for &p in &positions {
            b[p..p + 8].copy_from_slice(&target.to_le_bytes());
        }
        let bad = path_in(&dir, &format!("points-{target}.mcap"));
        std::fs::write(&bad, &b).expect("write");
        match IndexedRecording::open(&bad) {
            Ok(indexed) => {
                let r = indexed.read_range(0.0, 10.0, ChannelKind::ALL);
                assert!(r.status.damage.is_some(), "target {target}: {:?}", r.status);
            }
            Err(e) => assert!(!e.to_string().is_empty()),
        }
    }
}

#[test]
fn a_damaged_overview_is_an_error_and_the_rest_opens() {
    let dir = temp_dir();
    let path = path_in(&dir, "clean.mcap");
    write_session(&path, 1);
    let mut bytes = std::fs::read(&path).expect("read");
    let key = b"\"bucket_s\":";
    let at = bytes
        .windows(key.len())
        .position(|w| w == key)
        .expect("the overview's JSON is in the file");
    bytes[at + 1] = b'X';
    let bad = path_in(&dir, "bad-overview.mcap");
    std::fs::write(&bad, &bytes).expect("write");
    let indexed = IndexedRecording::open(&bad).expect("opens");
    let err = indexed.overview().expect_err("the overview does not parse");
    assert!(err.to_string().contains("overview"), "{err}");
    assert!(!indexed.head().metadata.is_empty());
}
