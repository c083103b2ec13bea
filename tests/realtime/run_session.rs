//! End to end, in real time, over real pseudo-terminals: `loadrig run` and
//! the session runtime against the simulated rig, as an operator drives
//! them. One pty at a time (each simulated rig keeps a core busy).

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command as Process, ExitStatus, Stdio};
use std::sync::MutexGuard;
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use loadrig_analysis::report::Report;
use loadrig_link::{ConnectOptions, Link, LinkError, SerialTransport};
use loadrig_proto::{DeviceMsg, DriveState, PROTOCOL_VERSION, fault};
use loadrig_record::Recording;
use loadrig_session::gains::GainSets;
use loadrig_session::{
    Command, ControlMode, CoreCommand, EventKind, Port, Session, SessionConfig, SessionEvent,
    SessionState,
};
use loadrig_sim::{SimConfig, start_simulated_pty};

/// One pty at a time: the binary's one lock (`crate::realtime`).
fn one_pty_at_a_time() -> MutexGuard<'static, ()> {
    crate::realtime()
}

const BIN: &str = env!("CARGO_BIN_EXE_loadrig");
/// The bound on noticing a lost link.
const LINK_LOSS_BOUND: Duration = Duration::from_millis(100);

/// Kills a child process when the test ends, however it ends.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Guard {
    /// Wait for the exit, at most `limit`.
    fn wait(&mut self, limit: Duration) -> ExitStatus {
        let end = Instant::now() + limit;
        loop {
            if let Some(status) = self.0.try_wait().expect("child status") {
                return status;
            }
            assert!(
                Instant::now() < end,
                "the process did not end within {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Lines of a child's stream, each with the instant it was read.
fn lines_of(stream: impl std::io::Read + Send + 'static) -> Receiver<(Instant, String)> {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stream).lines() {
            let Ok(line) = line else { break };
            if tx.send((Instant::now(), line)).is_err() {
                break;
            }
        }
    });
    rx
}

/// Wait for a line containing `needle`; every line read goes to `seen`.
fn wait_for_line(
    rx: &Receiver<(Instant, String)>,
    needle: &str,
    limit: Duration,
    seen: &mut Vec<String>,
) -> Option<Instant> {
    let end = Instant::now() + limit;
    while let Some(left) = end.checked_duration_since(Instant::now()) {
        match rx.recv_timeout(left) {
            Ok((at, line)) => {
                let hit = line.contains(needle);
                seen.push(line);
                if hit {
                    return Some(at);
                }
            }
            Err(_) => break,
        }
    }
    None
}

fn start_sim_process(extra: &[&str]) -> (Guard, String) {
    let mut child = Process::new(BIN)
        .arg("sim")
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("loadrig sim starts");
    let stdout = child.stdout.take().expect("stdout is piped");
    let guard = Guard(child);
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .expect("the simulator prints its pty path");
    let path = line.trim().to_string();
    assert!(path.starts_with("/dev/"), "a device path, got {path:?}");
    (guard, path)
}

/// The staircase of the issue: 0, 2.5, 5, 7.5, 5, 2.5 N·m, 0.8 s each,
/// the steps slewed at 50 N·m/s as in the paper's experiments (see
/// docs/reproduction.md).
const STAIRCASE_CSV: &str = "\
# load adding and shedding, N·m
kind,duration_s,value,max_rate
start,,0
hold,0.8
step,0.8,2.5,50
step,0.8,5,50
step,0.8,7.5,50
step,0.8,5,50
step,0.8,2.5,50
";

/// (a) A 5 s torque staircase with `--sim` through the binary: every
/// channel with its JSON schema, telemetry at the device's rate, and the
/// measured errors as the simulator's ground truth says.
#[test]
fn torque_staircase_on_the_simulated_rig() {
    let _pty = one_pty_at_a_time();
    let dir = tempfile::tempdir().expect("temp dir");
    let profile = dir.path().join("stairs.csv");
    std::fs::write(&profile, STAIRCASE_CSV).expect("profile written");
    let duration_s = 5.0;
    // This machine is a VM whose vCPUs stall for tens of milliseconds now
    // and then: a run whose link was lost or whose device's watchdog fired
    // says nothing about the recording, so it is run again (at most twice
    // more), loudly. Any other fault (an over-torque trip) fails the test.
    let mut attempt = 0;
    let (record, summary) = loop {
        attempt += 1;
        let record = dir.path().join(format!("stairs-{attempt}.mcap"));
        let child = Process::new(BIN)
            .args(["run", "--sim", "--mode", "torque-arc", "--lower", "device"])
            .arg("--profile")
            .arg(&profile)
            .args(["--duration", "5", "--json"])
            .arg("--record")
            .arg(&record)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("loadrig run starts");
        let mut run = Guard(child);
        let stdout = run.0.stdout.take().expect("stdout");
        let stderr = lines_of(run.0.stderr.take().expect("stderr"));
        let status = run.wait(Duration::from_secs(40));
        let stderr: Vec<String> = stderr.try_iter().map(|(_, l)| l).collect();
        let mut summary = String::new();
        std::io::Read::read_to_string(&mut BufReader::new(stdout), &mut summary).expect("stdout");
        if status.success() {
            break (record, summary);
        }
        let environment = |l: &String| {
            l.contains("] link_loss:") || (l.contains("] fault:") && l.contains("watchdog"))
        };
        let other_fault = stderr
            .iter()
            .any(|l| l.contains("] fault:") && !l.contains("watchdog"));
        let environment = !other_fault && stderr.iter().any(environment);
        assert!(
            environment && attempt < 3,
            "the run failed ({status}, attempt {attempt}):\n{}\n{summary}",
            stderr.join("\n")
        );
        eprintln!(
            "attempt {attempt} stopped by the device or the link; again:\n{}",
            stderr
                .iter()
                .filter(|l| l.contains("] fault:") || l.contains("] link_loss:"))
                .cloned()
                .collect::<Vec<_>>()
                .join("\n")
        );
    };
    let summary: serde_json::Value = serde_json::from_str(&summary).expect("JSON summary");

    // A plain MCAP reader sees every channel with its JSON schema.
    let bytes = std::fs::read(&record).expect("the recording exists");
    let mcap_summary = mcap::Summary::read(&bytes)
        .expect("readable")
        .expect("the file has its summary: the recording was finished");
    let mut channels: BTreeMap<String, (String, String)> = BTreeMap::new();
    for c in mcap_summary.channels.values() {
        let schema = c.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "jsonschema", "{}", c.topic);
        assert_eq!(c.message_encoding, "json", "{}", c.topic);
        let parsed: serde_json::Value =
            serde_json::from_slice(&schema.data).expect("the schema is JSON");
        if c.topic == "/log" {
            // Foxglove's log schema, for its Log panel.
            assert_eq!(schema.name, "foxglove.Log");
            assert!(parsed["properties"]["level"].is_object(), "{parsed}");
        } else {
            assert!(
                parsed["properties"]["t_s"].is_object(),
                "{}: {parsed}",
                c.topic
            );
        }
        channels.insert(
            c.topic.clone(),
            (schema.name.clone(), schema.encoding.clone()),
        );
    }
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for message in mcap::MessageStream::new(&bytes).expect("messages") {
        let message = message.expect("a valid message");
        *counts.entry(message.channel.topic.clone()).or_default() += 1;
    }
    for topic in [
        "/telemetry",
        "/setpoint",
        "/arc",
        "/observer",
        "/lower_loop",
        "/link",
        "/events",
        "/commands",
        "/gains",
        "/sim/truth",
        "/sim/can",
        "/recorder",
        "/log",
    ] {
        assert!(
            channels.contains_key(topic),
            "channel {topic} in {channels:?}"
        );
        assert!(
            counts.get(topic).copied().unwrap_or(0) > 0,
            "messages on {topic}: {counts:?}"
        );
    }

    let r = Recording::open(&record).expect("the recording opens");
    assert!(r.is_complete(), "{:?}", r.status);
    assert_eq!(r.dropped_records(), Some(0));
    let meta = r.session_metadata().expect("session metadata");
    assert_eq!(meta.mode, "torque-arc");
    assert!(meta.software_version.contains(env!("CARGO_PKG_VERSION")));
    assert!(meta.rig_config_toml.contains("[torque_sensor]"));
    assert!(
        meta.gains_text.contains("[chain.upper]"),
        "{}",
        meta.gains_text
    );
    let handshake: serde_json::Value =
        serde_json::from_str(&meta.device_handshake_json).expect("handshake JSON");
    assert_eq!(handshake["protocol_version"], u64::from(PROTOCOL_VERSION));
    let rate_hz = handshake["capabilities"]["telemetry_rate_hz"]
        .as_f64()
        .expect("rate");
    let kinds: BTreeSet<&str> = r.events.iter().map(|e| e.value.kind.as_str()).collect();
    for k in [
        "connect",
        "clutch",
        "tare",
        "arm",
        "profile_start",
        "profile_stop",
        "disarm",
    ] {
        assert!(kinds.contains(k), "event {k} in {kinds:?}");
    }
    assert!(
        !kinds.contains("link_loss") && !kinds.contains("fault"),
        "{kinds:?}"
    );
    // Every event again on /log; the drive state as a number beside its
    // name; the rig, gain and profile files attached.
    assert_eq!(r.log.len(), r.events.len());
    for t in &r.telemetry {
        let want = loadrig_record::codes::drive_state(&t.value.state);
        assert!(want >= 0 && t.value.state_code == want, "{:?}", t.value);
        assert!(t.value.mode_code >= 0, "{:?}", t.value);
    }
    let attached: Vec<&str> = r.attachments.iter().map(|a| a.name.as_str()).collect();
    assert_eq!(attached, ["rig.toml", "gains.toml", "profile stairs.csv"]);
    assert_eq!(r.attachments[0].data, meta.rig_config_toml.as_bytes());
    assert_eq!(r.attachments[2].data, STAIRCASE_CSV.as_bytes());
    assert_eq!(r.attachments[2].media_type, "text/csv");

    // The simulated rig's CAN traffic, checkable against the MIT protocol on
    // its own: commands of 8 bytes to the motor, replies of 6 from it
    // carrying the motor id, the enter frame once at arming, the exit frame
    // at disarming.
    assert!(r.sim_can.len() > 1000, "{} CAN frames", r.sim_can.len());
    for f in &r.sim_can {
        let f = &f.value;
        match f.dir.as_str() {
            "to_motor" => assert_eq!(f.data_hex.len(), 16, "{f:?}"),
            "from_motor" => {
                assert_eq!(f.data_hex.len(), 12, "{f:?}");
                assert!(f.data_hex.starts_with("01"), "motor id 1: {f:?}");
            }
            other => panic!("direction {other}"),
        }
        assert!(
            f.data_hex
                .chars()
                .all(|c| c.is_ascii_digit() || ('a'..='f').contains(&c)),
            "{f:?}"
        );
    }
    let count_of = |hex: &str| r.sim_can.iter().filter(|f| f.value.data_hex == hex).count();
    assert_eq!(
        count_of("fffffffffffffffc"),
        1,
        "one enter-motor-mode frame"
    );
    // (The exit frame at disarming may come after the recording's last
    // telemetry frame, so it is not asserted here; device tests cover it.)

    // Telemetry: every frame of the armed window, at the device's rate.
    let arm_t = r
        .events
        .iter()
        .find(|e| e.value.kind == "arm")
        .expect("arm")
        .value
        .t_s;
    let armed: Vec<&loadrig_record::TelemetrySample> = r
        .telemetry
        .iter()
        .map(|s| &s.value)
        .filter(|t| t.t_s >= arm_t && t.t_s <= arm_t + duration_s)
        .collect();
    let count = armed.len() as f64;
    let (first, last) = (armed[0], armed[armed.len() - 1]);
    let device_span_s = (last.device_time_us - first.device_time_us) as f64 * 1e-6;
    let by_device_clock = device_span_s * rate_hz + 1.0;
    assert!(
        (count - by_device_clock).abs() <= 0.01 * by_device_clock,
        "{count} frames in the armed window, {by_device_clock} by the device's clock"
    );
    // Against the wall clock: the simulated rig's clock slips when a loaded
    // machine starves it of CPU (it says by how much); allow for that only.
    let slipped_s = r.metadata["simulator"]["slipped_us"]
        .parse::<f64>()
        .expect("slipped_us")
        * 1e-6;
    let nominal = rate_hz * duration_s;
    eprintln!(
        "telemetry: {count} frames armed for {duration_s} s at {rate_hz} Hz (nominal {nominal}; device clock {by_device_clock:.0}; the simulator slipped {slipped_s:.3} s)"
    );
    assert!(
        count <= nominal * 1.01 && count >= (nominal - rate_hz * slipped_s) * 0.99,
        "{count} frames, nominal {nominal}, slipped {slipped_s} s"
    );

    // The errors the station measured agree with the ground truth within
    // the transducer's resolution (one ADC code, 0.0098 N·m, and its noise
    // averaged over the hold).
    let report = Report::from_recording(&r).expect("a report");
    // The report from the channels it reads alone (what `loadrig report`
    // and the end of `loadrig run` do) is the report from the whole file,
    // which also holds /arc, /observer, /lower_loop and /sim/can.
    let some = Report::read(&record).expect("the report's channels read");
    assert!(some.sim_can.is_empty() && some.arc.is_empty() && !r.sim_can.is_empty());
    assert_eq!(Report::from_recording(&some).expect("a report"), report);
    let holds: Vec<_> = report.segments.iter().collect();
    assert!(holds.len() >= 5, "{:#?}", report.segments);
    let lsb_nm = 40.0 / 4096.0;
    for h in &holds {
        let mean_true = h.mean_true.expect("ground truth over every hold");
        let (error, true_error) = (h.target - h.mean_measured, h.target - mean_true);
        let tolerance = lsb_nm + 3.0 * 0.01 / (h.hold.samples as f64).sqrt();
        eprintln!(
            "hold {:.2} N·m: measured error {error:+.5}, true error {true_error:+.5} N·m ({} samples)",
            h.target, h.hold.samples
        );
        assert!(
            (error - true_error).abs() <= tolerance,
            "hold at {} N·m: measured error {error} vs true {true_error} (tolerance {tolerance})",
            h.target
        );
        assert!(h.abs_error < 0.25, "the ARC holds each level: {h:?}");
    }
    let measured_mean = report.mean_abs_error.expect("mean error");
    let true_mean = report.mean_abs_error_true.expect("true mean error");
    assert!(
        (measured_mean - true_mean).abs() <= lsb_nm,
        "{measured_mean} vs {true_mean}"
    );
    // The summary printed by the run says the same.
    let printed = summary["report"]["mean_abs_error"]
        .as_f64()
        .expect("printed mean");
    assert!((printed - measured_mean).abs() < 1e-12);
    assert!(summary["cpu"]["process_pct"].as_f64().is_some());
}

/// (b) Killing the simulator (a separate `loadrig sim`) mid-run: the run
/// reports the lost link within 100 ms of the kill, goes on disarmed, and
/// its recording is finished and readable.
#[test]
fn killing_the_simulator_is_reported_within_100_ms() {
    let _pty = one_pty_at_a_time();
    let dir = tempfile::tempdir().expect("temp dir");
    let record = dir.path().join("killed.mcap");
    let (mut sim, path) = start_sim_process(&["--seed", "2"]);
    let child = Process::new(BIN)
        .args([
            "run",
            "--port",
            &path,
            "--mode",
            "position-vspid",
            "--target-deg",
            "20",
        ])
        .args(["--duration", "3"])
        .arg("--record")
        .arg(&record)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("loadrig run starts");
    let mut run = Guard(child);
    let stderr = lines_of(run.0.stderr.take().expect("stderr"));
    let mut seen = Vec::new();
    assert!(
        wait_for_line(&stderr, "] arm:", Duration::from_secs(10), &mut seen).is_some(),
        "the run arms:\n{}",
        seen.join("\n")
    );
    std::thread::sleep(Duration::from_millis(500));
    let killed_at = Instant::now();
    sim.0.kill().expect("kill the simulator");
    let noticed = wait_for_line(&stderr, "] link_loss:", Duration::from_secs(3), &mut seen)
        .unwrap_or_else(|| panic!("no link loss reported:\n{}", seen.join("\n")));
    let after = noticed.saturating_duration_since(killed_at);
    eprintln!(
        "link loss reported {:.1} ms after the kill",
        after.as_secs_f64() * 1e3
    );
    assert!(
        after < LINK_LOSS_BOUND,
        "link loss reported {after:?} after the kill:\n{}",
        seen.join("\n")
    );
    let status = run.wait(Duration::from_secs(20));
    seen.extend(stderr.try_iter().map(|(_, l)| l));
    assert!(!status.success(), "a run that lost its link fails");
    assert!(
        seen.iter().any(|l| l.contains("the link was lost")),
        "{}",
        seen.join("\n")
    );
    let r = Recording::open(&record).expect("the recording opens");
    assert!(r.is_complete(), "finished and readable: {:?}", r.status);
    let kinds: Vec<&str> = r.events.iter().map(|e| e.value.kind.as_str()).collect();
    let loss = kinds
        .iter()
        .position(|k| *k == "link_loss")
        .expect("link_loss recorded");
    assert!(
        kinds[loss..].contains(&"disarm"),
        "disarmed after the loss: {kinds:?}"
    );
    assert!(
        r.telemetry.len() > 300,
        "{} frames; events {kinds:?}; stderr:\n{}",
        r.telemetry.len(),
        seen.join("\n")
    );
}

/// Connect, arm a position hold; None when the (loaded) machine made the
/// link look lost meanwhile (the caller tries again).
fn armed_position_session(dir: &Path, path: &str) -> Option<(Session, Receiver<SessionEvent>)> {
    let gains = GainSets::shipped().expect("gains");
    let mut config = SessionConfig::new(ControlMode::PositionVsPid, gains);
    config.recording.log_dir = dir.to_path_buf();
    config.recording.options.sync_to_disk = false;
    config.auto_reconnect = false;
    let mut session = Session::start(config).expect("session");
    let events = session.take_events().expect("events");
    let wait = Duration::from_secs(5);
    session
        .request(Command::Connect(Port::serial(path)), wait)
        .expect("connect");
    let deadline = Instant::now() + Duration::from_secs(2);
    loop {
        match session.request(CoreCommand::Arm, wait) {
            Ok(()) => break,
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => panic!("cannot arm: {e}"),
        }
    }
    std::thread::sleep(Duration::from_millis(200));
    let lost = events.try_iter().any(|e| e.kind == EventKind::LinkLoss);
    if lost || session.snapshot().state != (SessionState::Connected { armed: true }) {
        return None;
    }
    Some((session, events))
}

/// (b) The device goes silent (the simulated rig stops serving, the pty
/// stays open): the runtime reports the loss within 100 ms, disarms, and
/// finishes a readable recording.
#[test]
fn a_silent_device_is_a_link_loss_within_100_ms() {
    let _pty = one_pty_at_a_time();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut late = Vec::new();
    for attempt in 1..=3 {
        let pty = start_simulated_pty(SimConfig::ht04(), 5).expect("simulated rig");
        let Some((session, events)) = armed_position_session(dir.path(), &pty.path_str()) else {
            eprintln!("attempt {attempt}: the loaded machine starved the simulator; again");
            continue;
        };
        let stopped_at = Instant::now();
        pty.stop_serving();
        let loss = loop {
            let e = events
                .recv_timeout(Duration::from_secs(2))
                .expect("a link loss event");
            if e.kind == EventKind::LinkLoss {
                break e;
            }
        };
        let after = loss.at.saturating_duration_since(stopped_at);
        eprintln!(
            "silence noticed {:.1} ms after the device stopped ({})",
            after.as_secs_f64() * 1e3,
            loss.detail
        );
        if after >= LINK_LOSS_BOUND {
            // This VM stalls threads for 60-90 ms now and then; a detector
            // that is slow by design fails all three attempts.
            eprintln!("attempt {attempt}: {after:?} is over the 100 ms bound; again");
            late.push(after);
            session.shutdown().expect("shutdown");
            continue;
        }
        std::thread::sleep(Duration::from_millis(20));
        let s = session.snapshot();
        assert!(!s.state.is_armed(), "disarmed: {:?}", s.state);
        let report = session.shutdown().expect("shutdown");
        let summary = report.recording.expect("recorded").expect("finished");
        let r = Recording::open(&summary.path).expect("opens");
        assert!(r.is_complete(), "{:?}", r.status);
        assert!(r.events.iter().any(|e| e.value.kind == "link_loss"));
        return;
    }
    panic!(
        "no attempt of three detected the silence within 100 ms (late: {late:?}); the others lost the link before the test cut it"
    );
}

/// (b) The host goes silent while the device keeps running (the station
/// drops its link without disabling the drive): the simulated device's
/// watchdog disables the drive; reconnecting, the session finds the trip
/// and shows it until the operator clears it; the drive stays disarmed.
#[test]
fn the_device_watchdog_disables_the_drive_of_a_silent_host() {
    let _pty = one_pty_at_a_time();
    let dir = tempfile::tempdir().expect("temp dir");
    for attempt in 1..=3 {
        let pty = start_simulated_pty(SimConfig::ht04(), 6).expect("simulated rig");
        let path = pty.path_str();
        let Some((session, events)) = armed_position_session(dir.path(), &path) else {
            eprintln!("attempt {attempt}: the loaded machine starved the simulator; again");
            continue;
        };
        session.send(Command::AbandonLink).expect("abandon");
        std::thread::sleep(Duration::from_millis(300));

        // Look at the device with a link of our own.
        let patient = ConnectOptions {
            min_loss_timeout: Duration::from_secs(2),
            ..ConnectOptions::default()
        };
        let transport = SerialTransport::open(&path, 921_600).expect("the pty opens");
        let (mut link, _) = Link::connect(transport, patient).expect("handshake");
        let telemetry = loop {
            match link.recv_timeout(Duration::from_secs(1)) {
                Ok(Some(DeviceMsg::Telemetry(t))) => break t,
                Ok(Some(_)) | Err(LinkError::Lost { .. }) => {}
                Ok(None) => panic!("no telemetry"),
                Err(e) => panic!("{e}"),
            }
        };
        assert_eq!(telemetry.state, DriveState::Fault, "{telemetry:?}");
        assert_ne!(telemetry.faults & fault::WATCHDOG, 0, "{telemetry:?}");
        assert!(telemetry.current_a.abs() < 0.5, "no current: {telemetry:?}");
        drop(link);

        // The session reconnects and finds the trip: it stays faulted until
        // the operator clears it (ARCHITECTURE.md, Safety), then stays off.
        session
            .request(Command::Reconnect, Duration::from_secs(5))
            .expect("reconnect");
        let mut kinds: Vec<EventKind> = Vec::new();
        let found = Instant::now() + Duration::from_secs(3);
        while !kinds.contains(&EventKind::Fault) {
            let left = found
                .checked_duration_since(Instant::now())
                .unwrap_or_else(|| panic!("the watchdog trip is not reported: {kinds:?}"));
            if let Ok(e) = events.recv_timeout(left) {
                kinds.push(e.kind);
            }
        }
        std::thread::sleep(Duration::from_millis(100));
        assert_eq!(session.snapshot().state, SessionState::Faulted);
        assert!(
            !kinds.contains(&EventKind::FaultCleared),
            "cleared without the operator: {kinds:?}"
        );
        session
            .request(CoreCommand::ClearFault, Duration::from_secs(5))
            .expect("the operator clears the trip");
        let cleared = Instant::now() + Duration::from_secs(3);
        while !kinds.contains(&EventKind::FaultCleared) {
            let left = cleared
                .checked_duration_since(Instant::now())
                .unwrap_or_else(|| panic!("the watchdog trip is not cleared: {kinds:?}"));
            if let Ok(e) = events.recv_timeout(left) {
                kinds.push(e.kind);
            }
        }
        let settled = Instant::now() + Duration::from_secs(1);
        let mut s = session.snapshot();
        while Instant::now() < settled
            && s.latest
                .is_none_or(|l| l.telemetry.state != DriveState::Disabled)
        {
            std::thread::sleep(Duration::from_millis(10));
            s = session.snapshot();
        }
        assert_eq!(s.state, SessionState::Connected { armed: false });
        let latest = s.latest.expect("telemetry");
        assert_eq!(latest.telemetry.state, DriveState::Disabled, "{latest:?}");
        kinds.extend(events.try_iter().map(|e| e.kind));
        assert!(kinds.contains(&EventKind::FaultCleared), "{kinds:?}");
        assert!(!kinds.contains(&EventKind::Arm), "not re-armed: {kinds:?}");
        session.shutdown().expect("shutdown");
        return;
    }
    panic!(
        "three attempts in a row lost the link before the test cut it: the machine is overloaded"
    );
}

/// (c) A device that speaks another protocol version is refused, and the
/// message names both versions.
#[test]
fn a_device_of_another_protocol_version_is_refused() {
    let _pty = one_pty_at_a_time();
    let dir = tempfile::tempdir().expect("temp dir");
    let (_sim, path) = start_sim_process(&["--protocol-version", "99"]);
    let child = Process::new(BIN)
        .args([
            "run",
            "--port",
            &path,
            "--mode",
            "position-pd",
            "--target-deg",
            "10",
        ])
        .args(["--duration", "1", "--log-dir"])
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("loadrig run starts");
    let mut run = Guard(child);
    let stderr = lines_of(run.0.stderr.take().expect("stderr"));
    let status = run.wait(Duration::from_secs(15));
    let text: Vec<String> = stderr.iter().map(|(_, l)| l).collect();
    let text = text.join("\n");
    assert!(!status.success(), "refused:\n{text}");
    assert!(
        text.contains(&format!(
            "this station speaks protocol version {PROTOCOL_VERSION}"
        )) && text.contains("the device speaks version 99"),
        "both versions named:\n{text}"
    );
    assert!(
        text.contains("update the device firmware or the station"),
        "{text}"
    );
}

/// The friction-compensated position loop (`position-fc`, issue 21 item
/// 3) end to end on the live path: `loadrig run --sim` over the pty holds
/// a target within one count of the shaft's encoder (true angle, from the
/// recording), its recording and summary name the mode, and the shipped
/// rig raises no range warning.
#[test]
fn friction_compensated_position_run_holds_within_one_count() {
    let _pty = one_pty_at_a_time();
    let dir = tempfile::tempdir().expect("temp dir");
    let record = dir.path().join("fc.mcap");
    let out = Process::new(BIN)
        .args([
            "run",
            "--sim",
            "--mode",
            "position-fc",
            "--target-deg",
            "55",
        ])
        .args(["--duration", "3", "--json"])
        .arg("--record")
        .arg(&record)
        .output()
        .expect("loadrig run runs");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON summary");
    assert_eq!(summary["mode"], "position-fc", "{summary}");
    assert_eq!(summary["rig_warnings"], serde_json::json!([]), "{summary}");
    let count_deg = 360.0 / f64::from(SimConfig::ht04().rig.shaft.encoder_counts_per_rev);
    let true_error = summary["report"]["mean_abs_error_true"]
        .as_f64()
        .expect("true mean error");
    assert!(
        true_error < count_deg,
        "held {true_error}° from the target, one count is {count_deg}°\n{stderr}"
    );
    let r = Recording::open(&record).expect("the recording opens");
    assert!(r.is_complete(), "{:?}", r.status);
    let report = Report::from_recording(&r).expect("report");
    assert!(report.mean_abs_error_true.is_some_and(|e| e < count_deg));
    let lower: Vec<&str> = r
        .lower_loop
        .iter()
        .map(|l| l.value.controller.as_str())
        .collect();
    assert!(
        !lower.is_empty() && lower.iter().all(|c| *c == "friction_comp"),
        "{:?}",
        &lower[..lower.len().min(3)]
    );
}
