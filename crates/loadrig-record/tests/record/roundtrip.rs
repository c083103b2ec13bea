//! A whole session written to a real file and read back.

use crate::common;

use std::collections::BTreeMap;
use std::time::Duration;

use common::*;
use loadrig_record::{
    ChannelKind, Record, RecordError, Recorder, RecorderOptions, Recording, SessionMetadata,
    TelemetrySample,
};

const STEPS: u32 = 2_000;

/// The values each typed vector of a recording should hold.
#[derive(Default)]
struct Expected {
    telemetry: Vec<loadrig_record::TelemetrySample>,
    setpoints: Vec<loadrig_record::SetPointSample>,
    arc: Vec<loadrig_record::ArcInternals>,
    observer: Vec<loadrig_record::ObserverState>,
    lower_loop: Vec<loadrig_record::LowerLoop>,
    link: Vec<loadrig_record::LinkStats>,
    events: Vec<loadrig_record::Event>,
    commands: Vec<loadrig_record::OperatorCommand>,
    gains: Vec<loadrig_record::GainChange>,
}

fn session() -> (Vec<Record>, Expected) {
    let mut records: Vec<Record> = Vec::new();
    let mut e = Expected::default();
    e.events.push(event(0.0, "connect"));
    e.gains.push(gains(0.0));
    e.commands.push(command(0.0));
    e.events.push(event(0.0005, "arm"));
    records.push(e.events[0].clone().into());
    records.push(e.gains[0].clone().into());
    records.push(e.commands[0].clone().into());
    records.push(e.events[1].clone().into());
    for i in 0..STEPS {
        e.telemetry.push(telemetry(i));
        e.arc.push(arc(i));
        e.observer.push(observer(i));
        e.lower_loop.push(lower_loop(i));
        e.setpoints.push(setpoint(i));
        records.push(telemetry(i).into());
        records.push(arc(i).into());
        records.push(observer(i).into());
        records.push(lower_loop(i).into());
        records.push(setpoint(i).into());
        if i % 500 == 0 {
            let mut report = link(i / 500);
            report.t_s = f64::from(i) * 1e-3;
            e.link.push(report.clone());
            records.push(report.into());
        }
    }
    e.events.push(event(2.0, "disarm"));
    records.push(e.events[2].clone().into());
    (records, e)
}

#[test]
fn every_record_type_round_trips_through_a_file() {
    let dir = temp_dir();
    let path = path_in(&dir, "logs/session.mcap");
    let metadata = metadata();
    let start_ns = metadata.start_time_unix_ns();
    let recorder =
        Recorder::create(&path, RecorderOptions::default(), metadata.clone()).expect("create");
    let (records, expected) = session();
    let n = records.len() as u64;
    for record in records {
        recorder.record_blocking(record).expect("queued");
    }
    let summary = recorder.finish().expect("finish");

    assert_eq!(summary.path, path);
    assert_eq!(summary.dropped_records, 0);
    // Every channel listed; the recorder's stats, and each event again on
    // /log, come on top of the records.
    assert_eq!(summary.messages_per_topic.len(), ChannelKind::ALL.len());
    assert_eq!(summary.messages_per_topic["/telemetry"], u64::from(STEPS));
    assert_eq!(summary.messages_per_topic["/events"], 3);
    assert_eq!(summary.messages_per_topic["/log"], 3);
    assert!(summary.messages_per_topic["/recorder"] >= 1);
    assert_eq!(
        summary.messages_written
            - summary.messages_per_topic["/recorder"]
            - summary.messages_per_topic["/log"],
        n
    );
    assert_eq!(
        summary.file_size_bytes,
        std::fs::metadata(&path).expect("file").len()
    );
    assert_eq!(
        summary.duration,
        Duration::from_nanos(2_000_000_000),
        "from the first record (t = 0) to the last (t = 2 s)"
    );

    let r = Recording::open(&path).expect("open");
    assert!(r.is_complete(), "{:?}", r.status);
    assert!(r.status.summary_present);
    assert_eq!(r.status.unknown_messages, 0);

    fn values<T: Clone>(v: &[loadrig_record::Stamped<T>]) -> Vec<T> {
        v.iter().map(|s| s.value.clone()).collect()
    }
    assert_eq!(values(&r.telemetry), expected.telemetry);
    assert_eq!(values(&r.setpoints), expected.setpoints);
    assert_eq!(values(&r.arc), expected.arc);
    assert_eq!(values(&r.observer), expected.observer);
    assert_eq!(values(&r.lower_loop), expected.lower_loop);
    assert_eq!(values(&r.link), expected.link);
    assert_eq!(values(&r.events), expected.events);
    assert_eq!(values(&r.commands), expected.commands);
    assert_eq!(values(&r.gains), expected.gains);
    // /log: each event as a foxglove.Log line at the event's log time.
    assert_eq!(r.log.len(), r.events.len());
    for (line, event) in r.log.iter().zip(&r.events) {
        assert_eq!(line.log_time_ns, event.log_time_ns);
        let t = &line.value.timestamp;
        assert_eq!(
            u64::from(t.sec) * 1_000_000_000 + u64::from(t.nsec),
            event.log_time_ns
        );
        assert_eq!(
            line.value.message,
            format!("{}: {}", event.value.kind, event.value.detail)
        );
        assert_eq!(
            line.value.level,
            loadrig_record::log_level(&event.value.kind)
        );
    }
    let log_channel = r
        .channels
        .iter()
        .find(|c| c.topic == "/log")
        .expect("a /log channel");
    assert_eq!(log_channel.schema_name, "foxglove.Log");

    // Log time = session start + t_s.
    for s in &r.telemetry {
        let want = start_ns + (s.value.t_s * 1e9).round() as u64;
        assert_eq!(s.log_time_ns, want);
    }
    for s in &r.setpoints {
        assert_eq!(s.log_time_ns, start_ns + (s.value.t_s * 1e9).round() as u64);
    }

    // The metadata comes back whole, plus the recorder's own record.
    assert_eq!(r.session_metadata().expect("session metadata"), metadata);
    let recorder_meta = &r.metadata["recorder"];
    assert_eq!(recorder_meta["dropped_records"], "0");
    assert_eq!(recorder_meta["messages./telemetry"], STEPS.to_string());
    assert_eq!(r.dropped_records(), Some(0));
    assert_eq!(r.metadata["rig_config"]["text"], metadata.rig_config_toml);
    assert_eq!(r.metadata["gains"]["format"], "toml");
    assert_eq!(
        r.metadata["device"]["handshake"],
        metadata.device_handshake_json
    );

    // The final recorder stats message says what the summary says.
    let last = r.recorder.last().expect("recorder stats");
    assert!(last.value.is_final);
    assert_eq!(last.value.dropped_records, 0);
    // (Its count includes the /log lines, not the stats themselves.)
    assert_eq!(
        last.value.messages_written,
        n + summary.messages_per_topic["/log"]
    );
    assert_eq!(last.value.t_s, 2.0);

    // Channel list: every loadrig channel, counts as read.
    let counts = r.message_counts();
    assert_eq!(counts, summary.messages_per_topic);
}

#[test]
fn opening_some_channels_decodes_those_and_counts_the_rest() {
    let dir = temp_dir();
    let path = path_in(&dir, "logs/some.mcap");
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
    let (records, expected) = session();
    for record in records {
        recorder.record_blocking(record).expect("queued");
    }
    recorder.finish().expect("finish");

    let whole = Recording::open(&path).expect("open");
    let some = Recording::open_channels(&path, &[ChannelKind::Telemetry, ChannelKind::Event])
        .expect("open some channels");
    fn values<T: Clone>(v: &[loadrig_record::Stamped<T>]) -> Vec<T> {
        v.iter().map(|s| s.value.clone()).collect()
    }
    assert_eq!(values(&some.telemetry), expected.telemetry);
    assert_eq!(values(&some.events), expected.events);
    assert_eq!(some.telemetry.len(), whole.telemetry.len());
    // The others are not kept...
    assert!(some.setpoints.is_empty() && some.arc.is_empty() && some.observer.is_empty());
    assert!(some.lower_loop.is_empty() && some.link.is_empty() && some.commands.is_empty());
    assert!(some.gains.is_empty() && some.recorder.is_empty() && some.log.is_empty());
    assert!(!whole.arc.is_empty() && !whole.recorder.is_empty());
    // ...but counted, and the file's metadata and status are the whole read's.
    assert_eq!(some.message_counts(), whole.message_counts());
    assert_eq!(some.metadata, whole.metadata);
    assert_eq!(some.status, whole.status);
    assert!(some.is_complete());
}

#[test]
fn the_handle_can_be_shared_between_threads() {
    fn send_sync<T: Send + Sync + Clone>() {}
    send_sync::<loadrig_record::RecorderHandle>();
    let dir = temp_dir();
    let path = path_in(&dir, "threads.mcap");
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
    let threads: Vec<_> = (0..2)
        .map(|k| {
            let handle = recorder.clone();
            std::thread::spawn(move || {
                for i in 0..500 {
                    handle
                        .record_blocking(event(f64::from(i), &format!("note{k}")))
                        .expect("queued");
                }
            })
        })
        .collect();
    for t in threads {
        t.join().expect("producer");
    }
    let summary = recorder.finish().expect("finish");
    assert_eq!(summary.messages_per_topic["/events"], 1000);
}

#[test]
fn non_finite_numbers_come_back_as_nan() {
    let dir = temp_dir();
    let path = path_in(&dir, "nan.mcap");
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
    let mut sample = telemetry(1);
    sample.torque_nm = f64::NAN;
    sample.current_a = f64::INFINITY;
    let mut link = link(1);
    link.rtt_ms_p50 = f64::NAN;
    let mut sp = setpoint(1);
    sp.angle_rad = Some(f64::NAN);
    recorder.record(sample);
    recorder.record(link);
    recorder.record(sp);
    recorder.finish().expect("finish");

    let r = Recording::open(&path).expect("open");
    assert!(r.is_complete(), "{:?}", r.status);
    let t = &r.telemetry[0].value;
    assert!(t.torque_nm.is_nan());
    assert!(t.current_a.is_nan(), "infinity is written as null too");
    assert_eq!(t.motor_angle_rad, telemetry(1).motor_angle_rad);
    assert!(r.link[0].value.rtt_ms_p50.is_nan());
    assert_eq!(
        r.setpoints[0].value.angle_rad, None,
        "Some(NaN) reads as None"
    );
}

#[test]
fn dropping_the_last_handle_finishes_the_file() {
    let dir = temp_dir();
    let path = path_in(&dir, "dropped.mcap");
    {
        let recorder =
            Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
        let clone = recorder.clone();
        for i in 0..100 {
            clone.record(telemetry(i));
        }
        drop(recorder);
        clone.record(event(0.2, "note"));
        // The last clone goes here.
    }
    let r = Recording::open(&path).expect("open");
    assert!(r.is_complete(), "{:?}", r.status);
    assert_eq!(r.telemetry.len(), 100);
    assert_eq!(r.events.len(), 1);
    assert_eq!(r.dropped_records(), Some(0));
}

#[test]
fn records_after_finish_are_refused_and_counted() {
    let dir = temp_dir();
    let path = path_in(&dir, "after.mcap");
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
    let other = recorder.clone();
    recorder.record(telemetry(0));
    let summary = recorder.finish().expect("finish");
    assert_eq!(summary.messages_per_topic["/telemetry"], 1);
    assert!(matches!(
        other.try_record(telemetry(1)),
        Err(RecordError::Closed)
    ));
    assert_eq!(other.dropped(), 1);
    assert!(matches!(other.flush(), Err(RecordError::Closed)));
    assert!(matches!(other.finish(), Err(RecordError::Closed)));
}

#[test]
fn a_full_queue_drops_and_counts_instead_of_blocking() {
    let dir = temp_dir();
    let path = path_in(&dir, "full.mcap");
    let options = RecorderOptions {
        queue_capacity: 4,
        ..RecorderOptions::default()
    };
    let recorder = Recorder::create(&path, options, metadata()).expect("create");
    let mut refused = 0u64;
    for i in 0..20_000 {
        match recorder.try_record(telemetry(i)) {
            Ok(()) => {}
            Err(RecordError::QueueFull { capacity: 4 }) => refused += 1,
            Err(e) => panic!("unexpected {e}"),
        }
    }
    assert!(refused > 0, "a queue of 4 cannot keep up with a tight loop");
    assert_eq!(recorder.dropped(), refused);
    let summary = recorder.finish().expect("finish");
    assert_eq!(summary.dropped_records, refused);
    assert_eq!(summary.messages_per_topic["/telemetry"], 20_000 - refused);

    let r = Recording::open(&path).expect("open");
    assert_eq!(r.dropped_records(), Some(refused));
    assert_eq!(
        r.recorder.last().expect("stats").value.dropped_records,
        refused
    );
    assert_eq!(r.telemetry.len() as u64, 20_000 - refused);
}

#[test]
fn a_realistic_rate_drops_nothing() {
    // 1 kHz control steps, five records each, a link report every 100 ms,
    // for one second of real time, with the default options.
    let dir = temp_dir();
    let path = path_in(&dir, "rate.mcap");
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
    let start = std::time::Instant::now();
    for i in 0..1_000u32 {
        recorder.record(telemetry(i));
        recorder.record(setpoint(i));
        recorder.record(arc(i));
        recorder.record(observer(i));
        recorder.record(lower_loop(i));
        if i % 100 == 0 {
            recorder.record(link(i));
        }
        let due = start + Duration::from_micros(u64::from(i + 1) * 1000);
        if let Some(wait) = due.checked_duration_since(std::time::Instant::now()) {
            std::thread::sleep(wait);
        }
    }
    assert_eq!(recorder.dropped(), 0);
    let summary = recorder.finish().expect("finish");
    assert_eq!(summary.dropped_records, 0);
    let r = Recording::open(&path).expect("open");
    assert_eq!(r.telemetry.len(), 1_000);
    assert_eq!(r.lower_loop.len(), 1_000);
    assert_eq!(r.link.len(), 10);
    assert_eq!(r.dropped_records(), Some(0));
}

#[test]
fn create_never_overwrites_and_checks_its_options() {
    let dir = temp_dir();
    let path = path_in(&dir, "exists.mcap");
    std::fs::write(&path, b"keep me").expect("write");
    let err = Recorder::create(&path, RecorderOptions::default(), metadata()).unwrap_err();
    assert!(matches!(err, RecordError::Create { .. }), "{err}");
    assert!(err.to_string().contains("never overwritten"), "{err}");
    assert_eq!(std::fs::read(&path).expect("read"), b"keep me");

    let zero = RecorderOptions {
        flush_interval: Duration::ZERO,
        ..RecorderOptions::default()
    };
    let err = Recorder::create(path_in(&dir, "new.mcap"), zero, metadata()).unwrap_err();
    assert!(matches!(err, RecordError::InvalidOptions { .. }), "{err}");

    let mut reserved = SessionMetadata::new("x");
    reserved
        .extra
        .insert("session".into(), BTreeMap::from([("a".into(), "b".into())]));
    let err = Recorder::create(
        path_in(&dir, "new2.mcap"),
        RecorderOptions::default(),
        reserved,
    )
    .unwrap_err();
    assert!(
        matches!(err, RecordError::ReservedMetadataName { .. }),
        "{err}"
    );
}

#[test]
fn opening_something_else_says_so() {
    let dir = temp_dir();
    let path = path_in(&dir, "not.mcap");
    std::fs::write(&path, b"hello, this is not an mcap file").expect("write");
    let err = Recording::open(&path).unwrap_err();
    assert!(matches!(err, RecordError::NotMcap { .. }), "{err}");
    let err = Recording::open(path_in(&dir, "missing.mcap")).unwrap_err();
    assert!(matches!(err, RecordError::Open { .. }), "{err}");
}

#[test]
fn metadata_written_later_supersedes() {
    let dir = temp_dir();
    let path = path_in(&dir, "later.mcap");
    let mut m = metadata();
    m.device_handshake_json.clear();
    let recorder = Recorder::create(&path, RecorderOptions::default(), m).expect("create");
    recorder.record(TelemetrySample::default());
    recorder
        .write_metadata(
            "device",
            BTreeMap::from([
                ("format".into(), "json".into()),
                ("handshake".into(), "{\"fw\":\"2\"}".into()),
            ]),
        )
        .expect("metadata");
    assert!(matches!(
        recorder.write_metadata("recorder", BTreeMap::new()),
        Err(RecordError::ReservedMetadataName { .. })
    ));
    recorder.flush().expect("flush");
    recorder.finish().expect("finish");
    let r = Recording::open(&path).expect("open");
    assert_eq!(
        r.session_metadata().expect("meta").device_handshake_json,
        "{\"fw\":\"2\"}"
    );
}

/// The rig and gain files are attached when the file is made, a profile
/// when it is attached later; all come back whole with their log times, and
/// a short attachment record is counted and skipped, not parsed.
#[test]
fn the_rig_gain_and_profile_files_are_attached() {
    let dir = temp_dir();
    let path = path_in(&dir, "attached.mcap");
    let meta = metadata();
    let recorder =
        Recorder::create(&path, RecorderOptions::default(), meta.clone()).expect("create");
    recorder.record(telemetry(0));
    let profile = "kind = \"torque\"\n[[segment]]\nkind = \"hold\"\nduration_s = 1.0\n";
    recorder
        .try_attach(loadrig_record::FileAttachment {
            name: "profile staircase.toml".into(),
            media_type: loadrig_record::TOML_MEDIA_TYPE.into(),
            t_s: 1.5,
            data: profile.as_bytes().to_vec(),
        })
        .expect("queued");
    recorder.record(telemetry(1));
    recorder.finish().expect("finish");

    let r = Recording::open(&path).expect("open");
    assert!(r.is_complete(), "{:?}", r.status);
    let names: Vec<_> = r.attachments.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(names, ["rig.toml", "gains.toml", "profile staircase.toml"]);
    assert_eq!(r.attachments[0].data, meta.rig_config_toml.as_bytes());
    assert_eq!(r.attachments[1].data, meta.gains_text.as_bytes());
    assert_eq!(r.attachments[2].data, profile.as_bytes());
    assert!(
        r.attachments
            .iter()
            .all(|a| a.media_type == "application/toml")
    );
    let start_ns = r.attachments[0].log_time_ns;
    assert_eq!(r.attachments[2].log_time_ns, start_ns + 1_500_000_000);
    assert_eq!(r.status.malformed_attachments, 0);
}
