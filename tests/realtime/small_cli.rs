//! Small subcommands through the binary: `ports --json` lists the
//! simulated rig first as JSON; `tune` prints its start cost before the
//! sweep and writes a gain set that loads back.

use std::process::Command;

use loadrig_session::gains::GainSets;

#[test]
fn ports_json_lists_the_simulated_rig_first() {
    let _rt = crate::realtime();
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
    let _rt = crate::realtime();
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

/// `-v` shows the program's info log on stderr (here the simulated rig's
/// thread starting under `relay --sim`); `-q` leaves only errors.
#[test]
fn verbose_shows_info_logs_and_quiet_hides_them() {
    let _rt = crate::realtime();
    use std::io::Read;
    fn stderr_of(flag: &str) -> String {
        let mut child = Command::new(env!("CARGO_BIN_EXE_loadrig"))
            .args([flag, "relay", "--sim"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("loadrig starts");
        std::thread::sleep(std::time::Duration::from_millis(1500));
        let _ = Command::new("kill")
            .args(["-INT", &child.id().to_string()])
            .status();
        let _ = child.wait();
        let mut s = String::new();
        if let Some(mut e) = child.stderr.take() {
            let _ = e.read_to_string(&mut s);
        }
        s
    }
    let verbose = stderr_of("-v");
    assert!(verbose.contains("simulated rig thread"), "{verbose}");
    assert!(verbose.contains("INFO"), "{verbose}");
    let quiet = stderr_of("-q");
    assert!(
        !quiet.contains("INFO") && !quiet.contains("simulated rig thread"),
        "{quiet}"
    );
}

/// `gui`'s flags are checked before any window opens: two devices at once
/// is a usage error (exit 2), and its help names the folder flag.
#[test]
fn gui_refuses_two_devices_and_documents_its_flags() {
    let _rt = crate::realtime();
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["gui", "--sim", "--port", "/dev/ttyUSB0"])
        .output()
        .expect("loadrig runs");
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let help = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["gui", "--help"])
        .output()
        .expect("loadrig runs");
    let text = String::from_utf8_lossy(&help.stdout);
    for flag in ["--no-connect", "--log-dir", "--port", "LOADRIG_LOG_DIR"] {
        assert!(text.contains(flag), "{flag} missing from: {text}");
    }
}

/// Without --log-dir, `run` records where LOADRIG_LOG_DIR says (and so
/// not into whatever folder it was started from).
#[test]
fn run_records_into_the_folder_the_environment_names() {
    let _rt = crate::realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let logs = dir.path().join("from-env");
    let cwd = dir.path().join("cwd");
    std::fs::create_dir_all(&cwd).expect("mkdir");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .current_dir(&cwd)
        .env("LOADRIG_LOG_DIR", &logs)
        .args(["run", "--sim", "--mode", "position-pd", "--target-deg", "5"])
        .args(["--duration", "0.5"])
        .output()
        .expect("loadrig runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let recorded: Vec<_> = std::fs::read_dir(&logs)
        .expect("the folder was made")
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(recorded.len(), 1, "{recorded:?}");
    assert!(
        std::fs::read_dir(&cwd).expect("cwd").next().is_none(),
        "nothing written where it was started"
    );
}

/// A failed run prints its message and causes, and no backtrace even with
/// RUST_BACKTRACE set (an operator's error is a message).
#[test]
fn a_failed_run_prints_a_message_not_a_backtrace() {
    let _rt = crate::realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let missing = dir.path().join("no-such-recording.mcap");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .arg("report")
        .arg(&missing)
        .env("RUST_BACKTRACE", "1")
        .env("RUST_LIB_BACKTRACE", "1")
        .output()
        .expect("runs");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.starts_with("Error: "), "{err}");
    assert!(err.contains("no-such-recording.mcap"), "{err}");
    assert!(!err.to_lowercase().contains("backtrace"), "{err}");
    assert!(
        !err.contains("rust_begin_unwind") && !err.contains(" at /"),
        "{err}"
    );
}

/// Output into a pipe whose reader has gone (`loadrig ports --json | head
/// -0`) ends quietly with 141, as a Unix tool killed by SIGPIPE would: no
/// panic message, no backtrace, even with RUST_BACKTRACE set.
#[test]
fn a_closed_stdout_ends_quietly() {
    let _rt = crate::realtime();
    let (reader, writer) = std::io::pipe().expect("a pipe");
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["ports", "--json"])
        .env("RUST_BACKTRACE", "1")
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(141), "{err}");
    assert!(err.is_empty(), "{err}");
}

/// A rig file whose clutch rotor lies outside the range the gains were
/// validated on (configs/gains/validated.toml): `run` says so on stderr
/// and in its JSON summary, and runs.
#[test]
fn run_warns_of_a_rig_outside_the_validated_range() {
    let _rt = crate::realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let shipped = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("configs/rig/ht04.toml"),
    )
    .expect("the rig file");
    let light = shipped.replace(
        "rotor_inertia_kg_m2 = 2.0e-3",
        "rotor_inertia_kg_m2 = 1.0e-4",
    );
    assert_ne!(light, shipped, "the clutch rotor line was found");
    let rig = dir.path().join("light-clutch.toml");
    std::fs::write(&rig, light).expect("written");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["run", "--sim", "--mode", "position-pd", "--target-deg", "5"])
        .args(["--duration", "0.3", "--json", "--log-dir"])
        .arg(dir.path())
        .arg("--rig")
        .arg(&rig)
        .output()
        .expect("loadrig runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let said = "the rig file's clutch-rotor inertia 1.000e-4 kg·m² lies outside";
    assert!(
        err.lines()
            .any(|l| l.starts_with("warning: ") && l.contains(said)),
        "{err}"
    );
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let warnings = summary["rig_warnings"].as_array().expect("a list");
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].as_str().is_some_and(|w| w.contains(said)),
        "{warnings:?}"
    );
}
