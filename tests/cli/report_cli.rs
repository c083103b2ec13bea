//! `loadrig report` as a user runs it: a lockstep ARC staircase recorded
//! with `experiments::record_trace`, reported on through the binary, as
//! JSON and as tables; a file that is not a recording fails naming it.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use loadrig_lab::experiments::record_trace;

use crate::common;

const LEVELS_NM: [f64; 3] = [0.0, 2.5, 5.0];

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("loadrig-report-cli");
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let path = dir.join(format!("{}-{name}", std::process::id()));
    let _ = std::fs::remove_file(&path);
    path
}

fn loadrig(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .arg("report")
        .args(args)
        .output()
        .expect("loadrig runs")
}

fn staircase_recording(path: &Path) {
    record_trace(&common::arc_staircase(&LEVELS_NM), path, "torque-arc").expect("recorded");
}

#[test]
fn report_json_and_tables_through_the_binary() {
    let path = tmp("staircase.mcap");
    staircase_recording(&path);

    let out = loadrig(&[path.as_os_str(), "--json".as_ref()]);
    assert!(
        out.status.success(),
        "report failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    assert_eq!(v["mode"], "torque");
    let segments = v["segments"].as_array().expect("segments");
    let targets: Vec<f64> = segments
        .iter()
        .map(|s| s["target"].as_f64().expect("target"))
        .collect();
    assert_eq!(targets, LEVELS_NM);
    for s in segments {
        assert_eq!(s["unit"], "N·m");
        for key in [
            "start_s",
            "end_s",
            "mean_measured",
            "abs_error",
            "rms_error",
            "abs_error_true",
        ] {
            assert!(s[key].is_f64(), "segment `{key}` is a number: {s}");
        }
        for key in ["settling_time_s", "overshoot", "rise_time_s"] {
            assert!(s.get(key).is_some(), "segment has `{key}`");
        }
        assert!(s["abs_error"].as_f64().is_some_and(|e| e < 0.02), "{s}");
    }
    assert!(segments[1]["overshoot"].is_f64() && segments[1]["rise_time_s"].is_f64());
    let mean = v["mean_abs_error"].as_f64().expect("mean_abs_error");
    let rel = v["relative_error_pct"]
        .as_f64()
        .expect("relative_error_pct");
    assert!((rel - mean / 25.0 * 100.0).abs() < 1e-12);
    assert_eq!(v["telemetry"]["count"], 4500);
    assert!(
        v["telemetry"]["duration_s"]
            .as_f64()
            .is_some_and(|d| (d - 4.499).abs() < 1e-6)
    );
    assert!(
        v["telemetry"]["rate_hz"]
            .as_f64()
            .is_some_and(|r| (r - 1000.0).abs() < 1.0)
    );
    assert!(v["link"]["records"].as_u64().is_some_and(|n| n >= 4));
    assert!(v["link"]["last"].is_object() && v["link"]["worst"].is_object());
    let kinds: Vec<&str> = v["events"]
        .as_array()
        .expect("events")
        .iter()
        .filter_map(|e| e["kind"].as_str())
        .collect();
    assert_eq!(kinds, ["connect", "arm", "disarm"]);
    assert_eq!(
        v["warnings"].as_array().map(Vec::len),
        Some(0),
        "{}",
        v["warnings"]
    );

    let out = loadrig(&[path.as_os_str()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    for needle in [
        "Constant-target segments",
        "mean error",
        "relative",
        "Step metrics",
        "Link (/link",
        "Telemetry: 4500 samples",
        "Events (3)",
    ] {
        assert!(text.contains(needle), "no {needle:?} in\n{text}");
    }

    // Cut short as by a crash: still a report, with the warning first.
    let bytes = std::fs::read(&path).expect("read back");
    let cut = tmp("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).expect("write");
    let out = loadrig(&[cut.as_os_str()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("warning: the recording is truncated"),
        "{text}"
    );

    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&cut);
}

#[test]
fn a_file_that_is_not_a_recording_fails_naming_it() {
    let path = tmp("notes.mcap");
    std::fs::write(&path, "not a recording\n").expect("write");
    let out = loadrig(&[path.as_os_str(), "--json".as_ref()]);
    assert!(!out.status.success());
    assert!(out.stdout.is_empty());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&path.display().to_string()), "{err}");
    assert!(err.contains("not an MCAP recording"), "{err}");
    let _ = std::fs::remove_file(&path);
}

fn compare(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .arg("compare")
        .args(args)
        .output()
        .expect("loadrig runs")
}

fn report_json(path: &Path) -> serde_json::Value {
    let out = loadrig(&[path.as_os_str(), "--json".as_ref()]);
    assert!(out.status.success());
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

/// `loadrig compare` on two staircases, B with a level A does not have:
/// the levels align on their targets, each figure of both is the one
/// `loadrig report` gives for that run, the difference is B − A, and one
/// overlay per shared level is drawn.
#[test]
fn compare_aligns_two_runs_level_by_level() {
    let a = tmp("cmp-a.mcap");
    let b = tmp("cmp-b.mcap");
    record_trace(&common::arc_staircase(&[0.0, 2.5, 5.0]), &a, "torque-arc").expect("A");
    record_trace(
        &common::arc_staircase(&[0.0, 2.5, 7.5, 5.0]),
        &b,
        "torque-arc",
    )
    .expect("B");
    let plots = common::tmp_dir("loadrig-compare-cli", "plots");

    let out = compare(&[
        a.as_os_str(),
        b.as_os_str(),
        "--json".as_ref(),
        "--plots".as_ref(),
        plots.as_os_str(),
    ]);
    assert!(
        out.status.success(),
        "compare failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["unit"], "N·m");
    assert_eq!(v["unmatched"], 1);
    let levels = v["levels"].as_array().expect("levels");
    let targets: Vec<f64> = levels.iter().filter_map(|l| l["target"].as_f64()).collect();
    assert_eq!(targets, [0.0, 2.5, 7.5, 5.0]);
    assert!(levels[2]["a_index"].is_null() && levels[2]["b_index"] == 3);
    assert_eq!(levels[3]["a_index"], 3);
    assert_eq!(levels[3]["b_index"], 4);
    let names: Vec<&str> = v["figures"]
        .as_array()
        .expect("figure names")
        .iter()
        .filter_map(|n| n.as_str())
        .collect();
    let abs = names
        .iter()
        .position(|n| *n == "abs error")
        .expect("abs error");
    let (ra, rb) = (report_json(&a), report_json(&b));
    for l in levels {
        let fig = &l["figures"][abs];
        let of = |r: &serde_json::Value, i: &serde_json::Value| {
            i.as_u64()
                .and_then(|i| r["segments"][i as usize - 1]["abs_error"].as_f64())
        };
        assert_eq!(fig["a"].as_f64(), of(&ra, &l["a_index"]), "{l}");
        assert_eq!(fig["b"].as_f64(), of(&rb, &l["b_index"]), "{l}");
        match (fig["a"].as_f64(), fig["b"].as_f64()) {
            (Some(x), Some(y)) => {
                let d = fig["diff"].as_f64().expect("diff");
                assert!((d - (y - x)).abs() < 1e-12, "{l}");
            }
            _ => assert!(fig["diff"].is_null(), "{l}"),
        }
    }
    assert_eq!(v["mean_abs_error"]["a"], ra["mean_abs_error"]);
    assert_eq!(v["mean_abs_error"]["b"], rb["mean_abs_error"]);
    let written = v["plots"].as_array().expect("plots");
    assert_eq!(written.len(), 3, "one per shared level: {written:?}");
    for p in written {
        let bytes = std::fs::read(p.as_str().expect("a path")).expect("the plot is written");
        assert!(bytes.starts_with(b"\x89PNG"), "{p}");
    }

    let out = compare(&[a.as_os_str(), b.as_os_str()]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("level 3: target 7.5000 N·m (A none, B #3)"),
        "{text}"
    );
    assert!(
        text.contains("4 levels, 1 of them in one run only"),
        "{text}"
    );

    // Not a recording: the file is named.
    let junk = tmp("cmp-junk.mcap");
    std::fs::write(&junk, "no").expect("write");
    let out = compare(&[a.as_os_str(), junk.as_os_str()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&junk.display().to_string()), "{err}");
    for p in [a, b, junk] {
        let _ = std::fs::remove_file(p);
    }
}
