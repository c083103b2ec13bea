//! `loadrig characterize --lockstep` as a user runs it: the JSON names
//! every figure issue 12 asks for as `{value, std}`, the report folder
//! holds the page, the plots, the JSON and the rig fragment, the fragment
//! loads as a rig, and the run is recorded (the MCAP read back, the
//! results in its metadata).

use std::path::PathBuf;
use std::process::Command;

use loadrig_record::Recording;
use loadrig_sim::SimConfig;

use crate::common;

fn tmp(name: &str) -> PathBuf {
    common::tmp_dir("loadrig-characterize-cli", name)
}

#[test]
fn characterize_json_report_fragment_and_recording() {
    let _rt = crate::realtime();
    let dir = tmp("run");
    let report = dir.join("report");
    let logs = dir.join("logs");
    let fragment = dir.join("identified.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["characterize", "--lockstep", "--seed", "3", "--json"])
        .arg("--report")
        .arg(&report)
        .arg("--log-dir")
        .arg(&logs)
        .arg("--fragment")
        .arg(&fragment)
        .output()
        .expect("loadrig runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "characterize failed: {stderr}");
    assert!(stderr.contains("[8/8] torque loop"), "{stderr}");

    let json: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    for key in [
        "/stiffness_nm_per_rad",
        "/backlash_rad",
        "/motor_friction/stiction_nm",
        "/motor_friction/coulomb_nm",
        "/motor_friction/viscous_nm_s_per_rad",
        "/torsional_mode_hz",
        "/total_inertia_kg_m2",
        "/shaft_side_inertia_kg_m2",
        "/transducer/offset_nm",
        "/transducer/noise_std_nm",
        "/torque_loop/bandwidth_hz",
        "/position_loop/bandwidth_hz",
    ] {
        let v = json.pointer(key).unwrap_or_else(|| panic!("{key} missing"));
        let value = v["value"].as_f64().unwrap_or(f64::NAN);
        let std = v["std"].as_f64().unwrap_or(f64::NAN);
        assert!(
            value.is_finite() && std.is_finite() && std > 0.0,
            "{key}: {v}"
        );
    }
    assert!(json["stopped"].is_null(), "{}", json["stopped"]);
    assert!(
        json["arc_bounds"]["theta1_min_nm_per_rad"]
            .as_f64()
            .is_some()
    );

    for file in [
        "report.md",
        "characterization.json",
        "identified-rig.toml",
        "stiffness_backlash.png",
        "friction.png",
        "bode_torsional.png",
        "bode_torque_loop.png",
        "bode_position_loop.png",
    ] {
        let bytes = std::fs::read(report.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        if file.ends_with(".png") {
            assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{file} is a PNG");
        }
    }
    let page = std::fs::read_to_string(report.join("report.md")).expect("page");
    assert!(page.contains("| stiffness | N·m/rad |"), "{page}");
    assert!(page.contains("![bode_torsional.png](bode_torsional.png)"));

    // The fragment is a rig with the identified stiffness.
    let rig = SimConfig::load(&fragment).expect("the fragment loads");
    let k = json["stiffness_nm_per_rad"]["value"]
        .as_f64()
        .unwrap_or(0.0);
    assert!((rig.rig.stiffness_nm_per_rad() - k).abs() < 0.1);
    // ... and the identified shaft side's inertia (on the clutch rotor).
    let j2 = json["shaft_side_inertia_kg_m2"]["value"]
        .as_f64()
        .unwrap_or(0.0);
    assert!((rig.rig.shaft_side_inertia_kg_m2() - j2).abs() / j2 < 1e-3);
    assert!(page.contains("| shaft-side inertia | kg·m² |"), "{page}");

    // The recording: every frame, the results in the metadata.
    let files: Vec<_> = std::fs::read_dir(&logs)
        .expect("log folder")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .collect();
    assert_eq!(files.len(), 1, "{files:?}");
    let rec = Recording::open(&files[0]).expect("the recording reads");
    assert!(rec.is_complete());
    let meta = rec.session_metadata().expect("metadata");
    assert_eq!(meta.mode, "characterize");
    let recorded: serde_json::Value =
        serde_json::from_str(&meta.extra["characterization"]["json"]).expect("results JSON");
    assert_eq!(
        recorded["stiffness_nm_per_rad"],
        json["stiffness_nm_per_rad"]
    );
    let rig_time_s = json["rig_time_s"].as_f64().unwrap_or(0.0);
    let counts = rec.message_counts();
    let telemetry = counts.get("/telemetry").copied().unwrap_or(0) as f64;
    assert!(
        (telemetry - rig_time_s * 1000.0).abs() < 20.0,
        "{telemetry} frames for {rig_time_s} s"
    );
    assert!(
        counts.get("/sim/truth").copied().unwrap_or(0) > 0,
        "{counts:?}"
    );
}

#[test]
fn characterize_refuses_maxima_beyond_the_device_and_says_why() {
    let _rt = crate::realtime();
    let dir = tmp("refused");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["characterize", "--lockstep", "--max-torque-nm", "30"])
        .arg("--log-dir")
        .arg(dir.join("logs"))
        .output()
        .expect("loadrig runs");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("exceeds the device's torque limit"),
        "{stderr}"
    );
}

/// Ctrl-C during a real-time run over the simulated rig's pty (the serial
/// link path): the sequence stops with the drive off and the clutch
/// released, the partial results are printed and recorded, and the exit
/// code is 130, not a failure's 1.
#[test]
fn ctrl_c_stops_a_live_run_cleanly_with_exit_code_130() {
    let _rt = crate::realtime();
    let dir = tmp("ctrl-c");
    let logs = dir.join("logs");
    let child = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["characterize", "--sim", "--json"])
        .arg("--log-dir")
        .arg(&logs)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("loadrig starts");
    // The transducer phase takes 2.5 s of rig time; stop in the friction runs.
    std::thread::sleep(std::time::Duration::from_secs(5));
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .expect("kill -INT");
    assert!(status.success());
    let out = child.wait_with_output().expect("loadrig ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).expect("partial results");
    assert!(
        json["stopped"]
            .as_str()
            .is_some_and(|s| s.contains("aborted")),
        "{}",
        json["stopped"]
    );
    let completed: Vec<&str> = json["completed"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    assert!(completed.contains(&"transducer"), "{completed:?}");
    assert!(
        json["transducer"]["noise_std_nm"]["value"]
            .as_f64()
            .is_some()
    );
    assert!(stderr.contains("recorded to"), "{stderr}");
    let recorded = std::fs::read_dir(&logs)
        .expect("log folder")
        .filter_map(Result::ok)
        .count();
    assert_eq!(recorded, 1);
}
