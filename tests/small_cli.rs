//! Small subcommands through the binary: `ports --json` lists the
//! simulated rig first as JSON; `tune` prints its start cost before the
//! sweep and writes a gain set that loads back.

use std::process::Command;

use loadrig_station::experiments::gains::GainSets;

#[test]
fn ports_json_lists_the_simulated_rig_first() {
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["ports", "--json"])
        .output()
        .expect("loadrig runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let list: serde_json::Value = serde_json::from_slice(&out.stdout).expect("a JSON array");
    let first = &list[0];
    assert_eq!(first["kind"], "simulated");
    assert_eq!(first["path"], "--sim");
    for p in list.as_array().expect("array") {
        assert!(p["kind"] == "simulated" || p["kind"] == "serial", "{p}");
        assert!(p["path"].is_string() && p["description"].is_string(), "{p}");
    }
}

#[test]
fn tune_reports_its_start_and_writes_a_gain_set() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out_dir = dir.path().join("gains");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["tune", "pd", "--passes", "0", "--write"])
        .arg(&out_dir)
        .output()
        .expect("loadrig runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("start cost"), "{stdout}");
    assert!(stdout.contains("gain files written to"), "{stdout}");
    let written = GainSets::load_dir(&out_dir).expect("the written set loads");
    assert_eq!(written, GainSets::shipped().expect("shipped"));
}
