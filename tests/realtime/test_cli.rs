//! `loadrig test`, `loadrig report --report` and `loadrig compare` end to
//! end: the binary on the built-in simulated rig over a real pty, the
//! recordings read back.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use loadrig_record::Recording;
use serde_json::Value;

const BIN: &str = env!("CARGO_BIN_EXE_loadrig");

fn smoke_text() -> String {
    std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/plans/smoke.toml"))
        .expect("the smoke plan")
}

/// `loadrig test PLAN --sim --yes --json --record FILE --report DIR`. One
/// live run at a time: each runs the simulated rig in real time on a pty,
/// and this machine has two cores; the calling test holds the binary's one
/// lock (`crate::realtime`).
fn test_plan(plan: &Path, record: &Path, report: &Path, extra: &[&str]) -> Output {
    Command::new(BIN)
        .arg("test")
        .arg(plan)
        .args(["--sim", "--yes", "--json", "--record"])
        .arg(record)
        .arg("--report")
        .arg(report)
        .args(extra)
        .output()
        .expect("loadrig runs")
}

fn json_of(out: &Output) -> Value {
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "no JSON on stdout ({e}); stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    })
}

fn write_plan(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write the plan");
    path
}

/// The smoke plan passes on the live simulated rig; its report rebuilt
/// from the recording alone is the one written at the end of the run; a
/// second run compares with it step by step and takes it as its golden.
#[test]
fn the_smoke_plan_passes_and_its_report_is_rebuilt_from_the_recording() {
    let _rt = crate::realtime();
    let dir = common::tmp_dir("test_cli", "smoke");
    let plan = write_plan(&dir, "smoke.toml", &smoke_text());
    let (a, report_a) = (dir.join("a.mcap"), dir.join("report-a"));
    let out = test_plan(&plan, &a, &report_a, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{stderr}");
    let json = json_of(&out);
    assert_eq!(json["plan"], "smoke");
    assert_eq!(json["verdict"], "pass", "{json:#}");
    let steps = json["steps"].as_array().expect("steps");
    assert_eq!(steps.len(), 7);
    for s in steps {
        assert_eq!(s["verdict"], "pass", "{s:#}");
        assert!(s["t_end_s"].as_f64() >= s["t_start_s"].as_f64());
        for l in s["limits"].as_array().expect("limits") {
            assert_eq!(l["pass"], true, "{l}");
            assert!(l["value"].as_f64().is_some(), "{l}");
        }
    }
    // The true figures are there beside the measured ones (simulated rig).
    assert!(
        steps[0]["figures"]["true.encoder.mean_error_deg"]
            .as_f64()
            .is_some()
    );
    assert!(stderr.contains("[1/7] to 30°"), "{stderr}");

    // The recording: one file, /test marks, the plan attached.
    let rec = Recording::open(&a).expect("the recording reads");
    let kinds: Vec<&str> = rec.test.iter().map(|m| m.value.kind.as_str()).collect();
    assert_eq!(kinds.first(), Some(&"plan_start"));
    assert_eq!(kinds.last(), Some(&"plan_end"));
    assert_eq!(kinds.iter().filter(|k| **k == "step_end").count(), 7);
    let attached = rec
        .attachments
        .iter()
        .find(|f| f.name == "plan smoke.toml")
        .expect("the plan attached");
    assert_eq!(attached.data, smoke_text().as_bytes());

    // Rebuilt from the recording alone: the same three files.
    let rebuilt = dir.join("rebuilt");
    let out = Command::new(BIN)
        .arg("report")
        .arg(&a)
        .arg("--report")
        .arg(&rebuilt)
        .output()
        .expect("loadrig report");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for name in ["index.html", "summary.json", "junit.xml"] {
        let written = std::fs::read(report_a.join(name)).expect("written");
        let again = std::fs::read(rebuilt.join(name)).expect("rebuilt");
        assert!(!written.is_empty());
        assert!(
            written == again,
            "{name} differs between the run and the rebuild"
        );
    }
    let html = std::fs::read_to_string(report_a.join("index.html")).expect("html");
    assert_eq!(html.matches("<svg").count(), 4, "a plot per target step");
    assert!(html.contains("<rect"), "a limit band is drawn");

    // A second run (another noise seed) with the first as its golden run,
    // then the two compared.
    let (b, report_b) = (dir.join("b.mcap"), dir.join("report-b"));
    let golden = a.to_string_lossy().into_owned();
    let out = test_plan(&plan, &b, &report_b, &["--seed", "2", "--golden", &golden]);
    assert_eq!(
        out.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json = json_of(&out);
    assert_eq!(json["golden"]["steps"].as_array().map(Vec::len), Some(7));
    let html = std::fs::read_to_string(report_b.join("index.html")).expect("html");
    assert!(
        html.contains("<th>golden</th><th>Δ</th>"),
        "the golden figures beside"
    );

    let plots = dir.join("plots");
    let out = Command::new(BIN)
        .arg("compare")
        .arg(&a)
        .arg(&b)
        .arg("--json")
        .arg("--plots")
        .arg(&plots)
        .output()
        .expect("loadrig compare");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let c = json_of(&out);
    assert_eq!(c["aligned_on"], "steps");
    let rows = c["rows"].as_array().expect("rows");
    let row = rows
        .iter()
        .find(|r| r["step"] == "5 N·m" && r["figure"] == "transducer.mean_nm")
        .expect("the 5 N·m hold's mean in both");
    let (va, vb, d) = (
        row["a"].as_f64().expect("a"),
        row["b"].as_f64().expect("b"),
        row["diff"].as_f64().expect("diff"),
    );
    assert!((d - (vb - va)).abs() < 1e-12);
    assert!(
        (va - 5.0).abs() < 0.25 && (vb - 5.0).abs() < 0.25,
        "{va} {vb}"
    );
    let svgs = std::fs::read_dir(&plots).expect("plots").count();
    assert_eq!(svgs, 4);
}

/// One limit made impossible: the plan runs to its end, fails at that step
/// (exit 3), and the JSON and the JUnit file name it.
#[test]
fn an_impossible_limit_fails_its_step_with_exit_code_3() {
    let _rt = crate::realtime();
    let dir = common::tmp_dir("test_cli", "impossible");
    let text = smoke_text().replace(
        "figure = \"rms_error\"\nmax = 0.5",
        "figure = \"rms_error\"\nmax = -1.0",
    );
    assert_ne!(text, smoke_text());
    let plan = write_plan(&dir, "impossible.toml", &text);
    let report = dir.join("report");
    let out = test_plan(&plan, &dir.join("run.mcap"), &report, &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    let json = json_of(&out);
    assert_eq!(json["verdict"], "fail");
    let steps = json["steps"].as_array().expect("steps");
    assert_eq!(steps.len(), 7, "the plan runs to its end");
    let failed: Vec<&str> = steps
        .iter()
        .filter(|s| s["verdict"] != "pass")
        .filter_map(|s| s["name"].as_str())
        .collect();
    assert_eq!(failed, ["back to 0°"]);
    assert!(
        stderr.contains("the plan failed at: back to 0°"),
        "{stderr}"
    );
    let junit = std::fs::read_to_string(report.join("junit.xml")).expect("junit");
    assert!(junit.contains("failures=\"1\""), "{junit}");
    let case = junit
        .split("<testcase ")
        .find(|c| c.starts_with("name=\"back to 0°\""))
        .expect("the step's test case");
    assert!(
        case.contains("<failure message=\"encoder.rms_error_deg"),
        "{case}"
    );
}

/// Leaving the envelope (here its velocity) aborts the plan: exit 3, the
/// verdict "aborted" with the reason, the drive off, the recording
/// readable.
#[test]
fn an_envelope_breach_aborts_with_the_drive_off_and_the_recording_readable() {
    let _rt = crate::realtime();
    let dir = common::tmp_dir("test_cli", "envelope");
    let plan = write_plan(
        &dir,
        "breach.toml",
        r#"
name = "breach"
[envelope]
angle_min_deg = -90.0
angle_max_deg = 90.0
torque_max_nm = 12.0
velocity_max_deg_s = 100.0
clutch_max_nm = 20.0

[[step]]
name = "fast move"
kind = "target"
mode = "position-pd"
angle_deg = 30.0
duration_s = 1.5

[[step]]
name = "never reached"
kind = "target"
mode = "position-pd"
angle_deg = 0.0
duration_s = 1.0
"#,
    );
    let record = dir.join("run.mcap");
    let out = test_plan(&plan, &record, &dir.join("report"), &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{stderr}");
    let json = json_of(&out);
    assert_eq!(json["verdict"], "aborted");
    assert!(
        json["reason"]
            .as_str()
            .is_some_and(|r| r.contains("envelope breached") && r.contains("velocity")),
        "{json:#}"
    );
    let steps = json["steps"].as_array().expect("steps");
    assert_eq!(steps.len(), 1, "nothing runs after the abort");
    assert_eq!(steps[0]["verdict"], "aborted");

    let rec = Recording::open(&record).expect("the recording reads");
    assert!(rec.is_complete());
    let last = rec.telemetry.last().expect("telemetry");
    assert_eq!(last.value.state, "Disabled", "the drive is off at the end");
    let end = rec.test.last().expect("marks");
    assert_eq!(
        (end.value.kind.as_str(), end.value.verdict.as_str()),
        ("plan_end", "aborted")
    );
    let disarm = rec.events.iter().find(|e| e.value.kind == "disarm");
    assert!(disarm.is_some_and(|d| d.value.t_s >= steps[0]["t_start_s"].as_f64().unwrap_or(0.0)));
}

/// A bad plan is refused before anything starts: exit 1, the file, line
/// and column, and what to write instead; nothing is recorded.
#[test]
fn a_bad_plan_is_refused_with_its_line_before_anything_starts() {
    let _rt = crate::realtime();
    let dir = common::tmp_dir("test_cli", "bad");
    let text = smoke_text().replacen("kind = \"tare\"", "kind = \"tare-it\"", 1);
    let line = text
        .lines()
        .position(|l| l.contains("tare-it"))
        .expect("the line")
        + 1;
    let plan = write_plan(&dir, "bad.toml", &text);
    let record = dir.join("run.mcap");
    let out = test_plan(&plan, &record, &dir.join("report"), &[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let want =
        format!("bad.toml:{line}:8: unknown step kind \"tare-it\": write one of target, hold");
    assert!(stderr.contains(&want), "{stderr}");
    assert!(!record.exists(), "nothing was started");
}

/// Ctrl-C mid-plan: exit 130, the drive off, the recording finished and
/// the partial results printed and written.
#[test]
fn ctrl_c_mid_plan_stops_cleanly_with_exit_code_130() {
    let dir = common::tmp_dir("test_cli", "ctrl-c");
    let plan = write_plan(&dir, "smoke.toml", &smoke_text());
    let record = dir.join("run.mcap");
    let report = dir.join("report");
    let _slot = crate::realtime();
    let child = Command::new(BIN)
        .arg("test")
        .arg(&plan)
        .args(["--sim", "--yes", "--json", "--record"])
        .arg(&record)
        .arg("--report")
        .arg(&report)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("loadrig starts");
    // The first two steps take 3 s of the plan's 8: stop after them.
    std::thread::sleep(std::time::Duration::from_millis(4500));
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill -INT");
    assert!(status.success());
    let out = child.wait_with_output().expect("loadrig ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    let json = json_of(&out);
    assert_eq!(json["verdict"], "aborted");
    assert_eq!(json["interrupted"], true);
    let steps = json["steps"].as_array().expect("steps");
    assert!((2..7).contains(&steps.len()), "{json:#}");
    assert_eq!(
        steps.last().map(|s| &s["verdict"]),
        Some(&Value::from("aborted"))
    );
    assert!(report.join("junit.xml").exists());
    let rec = Recording::open(&record).expect("the recording reads");
    assert!(rec.is_complete(), "the recording was finished");
    assert_eq!(
        rec.telemetry.last().map(|t| t.value.state.as_str()),
        Some("Disabled")
    );
}

/// The shipped acceptance and endurance plans pass on the simulated rig in
/// lockstep (virtual time: seconds for a plan of half a minute), recorded
/// like a live run; the endurance plan's drift check is its own step.
#[test]
fn the_acceptance_and_endurance_plans_pass_in_lockstep() {
    let _rt = crate::realtime();
    let dir = common::tmp_dir("test_cli", "lockstep");
    let plans = Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/plans");
    for (name, steps) in [("acceptance", 13), ("endurance", 29)] {
        let record = dir.join(format!("{name}.mcap"));
        let out = Command::new(BIN)
            .arg("test")
            .arg(plans.join(format!("{name}.toml")))
            .args(["--lockstep", "--yes", "--json", "--record"])
            .arg(&record)
            .output()
            .expect("loadrig runs");
        assert_eq!(
            out.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let json = json_of(&out);
        assert_eq!(json["verdict"], "pass", "{json:#}");
        let got = json["steps"].as_array().expect("steps");
        assert_eq!(got.len(), steps);
        if name == "endurance" {
            let drift = &got[27];
            assert_eq!(drift["kind"], "drift");
            let v = drift["figures"]["drift.transducer.mean_nm"]
                .as_f64()
                .expect("drift");
            assert!(v.abs() <= 0.1, "{v}");
        }
        let rec = Recording::open(&record).expect("the recording reads");
        assert!(rec.is_complete());
        assert!(!rec.sim_truth.is_empty(), "the truth is recorded");
        assert_eq!(
            rec.test.last().map(|m| m.value.verdict.as_str()),
            Some("pass")
        );
    }
}
