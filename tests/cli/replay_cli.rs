//! `loadrig replay` as a user runs it: a simulated session's recording
//! (here a lockstep torque staircase, recorded with its rig file and mode
//! like a live session) replayed with the same gains comes out close to
//! the recording, with other gains differently, both error tables printed
//! and the replay recorded; a recording without the simulator's truth (a
//! real bench) needs --rig and says so.

use std::path::{Path, PathBuf};
use std::process::Command;

use loadrig_lab::experiments::record_trace_with;
use loadrig_record::{RecorderOptions, SessionMetadata};
use loadrig_session::gains::GainSets;
use loadrig_sim::RigParams;

use crate::common;

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("loadrig-replay-cli", name)
}

fn staircase(path: &Path, with_truth: bool) {
    let mut trace = common::arc_staircase(&[0.0, 3.0, 6.0]);
    let mut meta = SessionMetadata::new("torque-arc");
    meta.rig_config_toml = RigParams::ht04_toml().to_string();
    meta.extra.insert(
        "controller".into(),
        [("mode".to_string(), "torque-arc (lower: device)".to_string())].into(),
    );
    if !with_truth {
        // As a real bench's recording: no simulator behind it.
        meta.rig_config_toml.clear();
        for s in &mut trace.samples {
            s.truth.time_s = f64::NAN;
        }
    }
    record_trace_with(&trace, path, meta, RecorderOptions::default()).expect("recorded");
}

fn replay(args: &[&std::ffi::OsStr]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .arg("replay")
        .args(args)
        .output()
        .expect("loadrig runs")
}

fn mean_abs_error(report: &serde_json::Value) -> f64 {
    report["mean_abs_error"].as_f64().unwrap_or(f64::NAN)
}

#[test]
fn replay_with_the_same_and_with_other_gains() {
    let dir = tmp("gains");
    let rec = dir.join("staircase.mcap");
    staircase(&rec, true);

    let shipped = dir.join("shipped");
    GainSets::shipped()
        .expect("gains")
        .write_dir(&shipped, "shipped")
        .expect("written");
    let out = replay(&[
        rec.as_os_str(),
        "--gains".as_ref(),
        shipped.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let (orig, same) = (mean_abs_error(&j["original"]), mean_abs_error(&j["replay"]));
    assert!(orig.is_finite() && same.is_finite(), "{orig} {same}");
    // Same gains, same rig, same seed, the recorded targets: close to the
    // recording (the replay's only differences are the notes' own).
    assert!(
        (orig - same).abs() < 0.01,
        "recorded {orig} N·m, replayed {same} N·m"
    );
    // A lockstep trace records no clutch command, only the engaged flag.
    assert_eq!(j["scenario"]["clutch_nm"].as_f64(), Some(15.0));
    let replay_file = PathBuf::from(j["replay_file"].as_str().expect("path"));
    assert!(replay_file.exists());

    // A much softer ARC: a different, worse result.
    let mut soft = GainSets::shipped().expect("gains");
    if let Some(u) = soft.arc.upper.as_mut() {
        u.k1_per_s *= 0.05;
    }
    let soft_dir = dir.join("soft");
    soft.write_dir(&soft_dir, "soft").expect("written");
    let out = replay(&[
        rec.as_os_str(),
        "--gains".as_ref(),
        soft_dir.as_os_str(),
        "--out".as_ref(),
        dir.join("soft.mcap").as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("== recorded") && text.contains("== replayed"),
        "{text}"
    );
    assert!(dir.join("soft.mcap").exists());
}

#[test]
fn a_real_bench_recording_needs_the_rig() {
    let dir = tmp("bench");
    let rec = dir.join("bench.mcap");
    staircase(&rec, false);
    let shipped = dir.join("shipped");
    GainSets::shipped()
        .expect("gains")
        .write_dir(&shipped, "shipped")
        .expect("written");
    let out = replay(&[rec.as_os_str(), "--gains".as_ref(), shipped.as_os_str()]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--rig"), "{stderr}");
}
