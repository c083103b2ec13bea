//! The channels' schemas, and the files as a plain MCAP reader sees them.

use crate::common;

use std::collections::{BTreeMap, BTreeSet};

use common::*;
use loadrig_record::{ChannelKind, Recorder, RecorderOptions, Recording};
use serde_json::Value;

/// Types a property may have so that Foxglove's JSON Schema reader accepts
/// it (one `type` string, no `$ref`, no type arrays).
const VIEWER_TYPES: &[&str] = &["boolean", "string", "number", "integer", "object", "array"];

fn check_viewer_compatible(schema: &Value, at: &str) {
    assert_eq!(schema["type"], "object", "{at}: not an object schema");
    let properties = schema["properties"]
        .as_object()
        .unwrap_or_else(|| panic!("{at}: no properties"));
    for (name, property) in properties {
        let ty = property["type"].as_str().unwrap_or_else(|| {
            panic!("{at}.{name}: type {:?} is not one string", property["type"])
        });
        assert!(VIEWER_TYPES.contains(&ty), "{at}.{name}: type {ty}");
        assert!(property.get("$ref").is_none(), "{at}.{name}: $ref");
        if ty == "object" {
            check_viewer_compatible(property, &format!("{at}.{name}"));
        }
        if ty == "array" {
            assert!(property["items"]["type"].is_string(), "{at}.{name}: items");
        }
    }
}

#[test]
fn every_channel_has_a_json_schema_naming_its_fields() {
    let dir = temp_dir();
    let path = path_in(&dir, "schemas.mcap");
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
    let samples = one_of_each();
    for r in samples.clone() {
        recorder.record(r);
    }
    recorder.finish().expect("finish");

    let recording = Recording::open(&path).expect("open");
    let topics: BTreeSet<&str> = recording
        .channels
        .iter()
        .map(|c| c.topic.as_str())
        .collect();
    let want: BTreeSet<&str> = ChannelKind::ALL.iter().map(|c| c.topic()).collect();
    assert_eq!(topics, want);

    // Field names as written, from one sample of each record type (all
    // options set) and the recorder's own stats.
    let mut written: BTreeMap<&str, BTreeSet<String>> = BTreeMap::new();
    for record in &samples {
        let value = match record {
            loadrig_record::Record::Telemetry(r) => serde_json::to_value(r),
            loadrig_record::Record::SetPoint(r) => serde_json::to_value(r),
            loadrig_record::Record::Arc(r) => serde_json::to_value(r),
            loadrig_record::Record::Observer(r) => serde_json::to_value(r),
            loadrig_record::Record::LowerLoop(r) => serde_json::to_value(r),
            loadrig_record::Record::Link(r) => serde_json::to_value(r),
            loadrig_record::Record::Event(r) => serde_json::to_value(r),
            loadrig_record::Record::Command(r) => serde_json::to_value(r),
            loadrig_record::Record::Gains(r) => serde_json::to_value(r),
            loadrig_record::Record::SimTruth(r) => serde_json::to_value(r),
            loadrig_record::Record::SimCan(r) => serde_json::to_value(r),
            loadrig_record::Record::Test(r) => serde_json::to_value(r),
            other => panic!("a new record type: add it to one_of_each ({other:?})"),
        }
        .expect("json");
        let keys = value.as_object().expect("object").keys().cloned().collect();
        written.insert(record.channel().topic(), keys);
    }
    let stats = serde_json::to_value(loadrig_record::RecorderStats::default()).expect("json");
    written.insert(
        "/recorder",
        stats.as_object().expect("object").keys().cloned().collect(),
    );
    let log = serde_json::to_value(loadrig_record::LogMessage::default()).expect("json");
    written.insert(
        "/log",
        log.as_object().expect("object").keys().cloned().collect(),
    );

    for channel in &recording.channels {
        let kind = ChannelKind::from_topic(&channel.topic).expect("a loadrig topic");
        assert_eq!(channel.schema_encoding, "jsonschema", "{}", channel.topic);
        assert_eq!(channel.message_encoding, "json", "{}", channel.topic);
        assert_eq!(channel.schema_name, kind.schema_name());
        let schema: Value = serde_json::from_str(&channel.schema)
            .unwrap_or_else(|e| panic!("{}: schema is not JSON: {e}", channel.topic));
        assert_eq!(schema, kind.json_schema(), "{}", channel.topic);
        check_viewer_compatible(&schema, &channel.topic);
        let named: BTreeSet<String> = schema["properties"]
            .as_object()
            .expect("properties")
            .keys()
            .cloned()
            .collect();
        assert_eq!(named, written[channel.topic.as_str()], "{}", channel.topic);
        if channel.topic == "/log" {
            // Foxglove's own schema: its fields, no session time.
            for field in ["timestamp", "level", "message", "name", "file", "line"] {
                assert!(named.contains(field), "/log lacks {field}");
            }
            assert_eq!(channel.schema_name, "foxglove.Log");
            continue;
        }
        assert!(named.contains("t_s"), "{}", channel.topic);
        // Doc comments become descriptions (with units).
        assert!(
            schema["properties"]["t_s"]["description"]
                .as_str()
                .is_some_and(|d| d.contains('s')),
            "{}",
            channel.topic
        );
    }
    // Spot checks of types.
    let telemetry = ChannelKind::Telemetry.json_schema();
    assert_eq!(telemetry["properties"]["torque_nm"]["type"], "number");
    assert_eq!(telemetry["properties"]["seq"]["type"], "integer");
    assert_eq!(telemetry["properties"]["state"]["type"], "string");
    let setpoint = ChannelKind::SetPoint.json_schema();
    assert_eq!(setpoint["properties"]["torque_nm"]["type"], "number");
    let commands = ChannelKind::Command.json_schema();
    assert_eq!(commands["properties"]["args"]["type"], "object");
}

#[test]
fn a_plain_mcap_reader_sees_every_channel() {
    let dir = temp_dir();
    let path = path_in(&dir, "plain.mcap");
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
    for _ in 0..3 {
        for r in one_of_each() {
            recorder.record(r);
        }
    }
    let summary = recorder.finish().expect("finish");
    let bytes = std::fs::read(&path).expect("read");

    let mut seen: BTreeMap<String, (String, String, String, u64)> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("stream") {
        let message = message.expect("message");
        let schema = message.channel.schema.as_ref().expect("a schema");
        let entry = seen.entry(message.channel.topic.clone()).or_insert((
            schema.name.clone(),
            schema.encoding.clone(),
            message.channel.message_encoding.clone(),
            0,
        ));
        entry.3 += 1;
        let _: Value = serde_json::from_slice(&message.data).expect("JSON payload");
    }
    for kind in ChannelKind::ALL {
        let (schema, encoding, message_encoding, n) = &seen[kind.topic()];
        assert_eq!(schema, kind.schema_name());
        assert_eq!(encoding, "jsonschema");
        assert_eq!(message_encoding, "json");
        assert_eq!(
            *n,
            summary.messages_per_topic[kind.topic()],
            "{}",
            kind.topic()
        );
    }

    // The summary section is there and agrees.
    let mcap_summary = mcap::Summary::read(&bytes)
        .expect("summary readable")
        .expect("summary present");
    let stats = mcap_summary.stats.expect("statistics");
    assert_eq!(stats.message_count, summary.messages_written);
    assert_eq!(mcap_summary.channels.len(), ChannelKind::ALL.len());
    assert!(
        mcap_summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression == "zstd"),
        "chunks are zstd-compressed"
    );
    let names: BTreeSet<&str> = mcap_summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.as_str())
        .collect();
    for name in [
        "session",
        "rig_config",
        "gains",
        "device",
        "operator",
        "recorder",
    ] {
        assert!(names.contains(name), "metadata record {name}");
    }
}
