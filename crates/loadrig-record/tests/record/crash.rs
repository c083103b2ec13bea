//! Crash safety: what is on disk while the recorder runs, and files cut short.

use crate::common;

use std::time::{Duration, Instant};

use common::*;
use loadrig_record::{Recorder, RecorderOptions, Recording};

const FLUSH: Duration = Duration::from_millis(100);

#[test]
fn a_copy_taken_while_recording_has_everything_older_than_a_flush_interval() {
    let dir = temp_dir();
    let path = path_in(&dir, "live.mcap");
    let options = RecorderOptions {
        flush_interval: FLUSH,
        ..RecorderOptions::default()
    };
    let recorder = Recorder::create(&path, options, metadata()).expect("create");

    // 1.2 s of telemetry at about 1 kHz, noting when each sample was recorded.
    let start = Instant::now();
    let mut sent_at = Vec::new();
    let mut i = 0u32;
    while start.elapsed() < Duration::from_millis(1_200) {
        recorder.record(telemetry(i));
        sent_at.push(Instant::now());
        i += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
    // The crash: copy the file as it is now, the recorder still open.
    let copied_at = Instant::now();
    let copy = path_in(&dir, "copy.mcap");
    std::fs::copy(&path, &copy).expect("copy");

    let r = Recording::open(&copy).expect("a copy of a live recording opens");
    assert!(!r.status.summary_present, "a live file has no summary yet");
    assert!(r.status.stopped_early.is_some());
    assert!(!r.is_complete());
    assert_eq!(r.status.undecodable_messages, 0);
    assert_eq!(r.session_metadata().expect("metadata").mode, "test");
    assert_eq!(r.channels.len(), loadrig_record::ChannelKind::ALL.len());

    // Everything recorded more than a flush interval (plus scheduling
    // slack on a busy machine) before the copy is in it, in order.
    let old_enough = sent_at
        .iter()
        .filter(|&&t| copied_at.duration_since(t) > FLUSH * 3)
        .count();
    assert!(old_enough > 200, "the test ran too slowly to say anything");
    assert!(
        r.telemetry.len() >= old_enough,
        "{} of {old_enough} samples older than {:?} are in the copy",
        r.telemetry.len(),
        FLUSH * 3
    );
    for (k, s) in r.telemetry.iter().enumerate() {
        assert_eq!(s.value, telemetry(k as u32));
    }
    // Recorder stats made it too (one a second at most).
    assert!(!r.recorder.is_empty());
    assert_eq!(r.dropped_records(), Some(0));

    let summary = recorder.finish().expect("finish");
    assert_eq!(summary.messages_per_topic["/telemetry"], u64::from(i));
}

#[test]
fn a_finished_file_cut_anywhere_still_opens() {
    let dir = temp_dir();
    let path = path_in(&dir, "full.mcap");
    let options = RecorderOptions {
        // Small chunks: many of them to cut through.
        chunk_size: 16 * 1024,
        ..RecorderOptions::default()
    };
    let recorder = Recorder::create(&path, options, metadata()).expect("create");
    for i in 0..5_000 {
        recorder.record_blocking(telemetry(i)).expect("queued");
        recorder.record_blocking(arc(i)).expect("queued");
    }
    recorder.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");
    let full = Recording::open(&path).expect("open");
    assert!(full.is_complete());
    assert_eq!(full.telemetry.len(), 5_000);

    let mut last_len = 0;
    for percent in [5, 20, 37, 50, 63, 80, 95, 99] {
        let cut = bytes.len() * percent / 100;
        let name = format!("cut{percent}.mcap");
        let cut_path = path_in(&dir, &name);
        std::fs::write(&cut_path, &bytes[..cut]).expect("write");
        let r = Recording::open(&cut_path).expect("a cut file opens");
        assert!(!r.status.summary_present, "{percent}%");
        if r.telemetry.len() < full.telemetry.len() {
            assert!(r.status.stopped_early.is_some(), "{percent}%");
        }
        assert_eq!(r.status.undecodable_messages, 0, "{percent}%");
        assert_eq!(r.session_metadata().expect("metadata").mode, "test");
        // A prefix of the full recording, growing with the cut.
        assert!(r.telemetry.len() >= last_len, "{percent}%");
        assert_eq!(r.telemetry[..], full.telemetry[..r.telemetry.len()]);
        assert_eq!(r.arc[..], full.arc[..r.arc.len()]);
        last_len = r.telemetry.len();
    }
    assert!(last_len > 4_500, "99% of the file holds most of it");

    // Cut inside the summary: all the data is there.
    let data_end = bytes.len() - 200;
    let cut_path = path_in(&dir, "cut_summary.mcap");
    std::fs::write(&cut_path, &bytes[..data_end]).expect("write");
    let r = Recording::open(&cut_path).expect("open");
    assert!(!r.status.summary_present);
    assert_eq!(r.telemetry.len(), 5_000);
}

#[test]
fn an_explicit_flush_puts_everything_on_disk_now() {
    let dir = temp_dir();
    let path = path_in(&dir, "flush.mcap");
    // A flush interval far longer than the test: only flush() can do it.
    let options = RecorderOptions {
        flush_interval: Duration::from_secs(3600),
        ..RecorderOptions::default()
    };
    let recorder = Recorder::create(&path, options, metadata()).expect("create");
    for k in 0..10 {
        recorder.record(event(f64::from(k), "note"));
    }
    recorder.flush().expect("flush");
    let copy = path_in(&dir, "flush-copy.mcap");
    std::fs::copy(&path, &copy).expect("copy");
    let r = Recording::open(&copy).expect("open");
    assert_eq!(r.events.len(), 10);
    assert!(!r.status.summary_present);
    recorder.finish().expect("finish");
}
