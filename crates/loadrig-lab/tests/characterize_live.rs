//! `characterize` on the live path a bench uses: a live session on the
//! serial link to the simulated rig served in real time on a pty, the
//! sequence its frame client, the whole sequence to its end, its results
//! against the rig file with the lockstep test's tolerances
//! (`tests/lab/characterize.rs`; the 3 σ coverage is printed), and the
//! session's one recording with the phase markers. A real-time test of about 95 s:
//! alone in its test binary, so that nothing else of the suite runs beside
//! it (cargo runs the binaries one after another).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use std::time::Duration;

use loadrig_lab::characterize::Options;
use loadrig_lab::characterize::live::characterize_on;
use loadrig_proto::{DriveState, status};
use loadrig_record::Recording;
use loadrig_session::gains::GainSets;
use loadrig_session::{Command, ControlMode, Port, Session, SessionConfig, SessionState};
use loadrig_sim::{SimConfig, start_simulated_pty};

mod common;

#[test]
fn the_whole_sequence_runs_live_over_the_pty_and_finds_the_rig() {
    let sim = SimConfig::ht04();
    let pty = start_simulated_pty(sim.clone(), 1).expect("the simulated rig starts on a pty");
    let logs = tempfile::tempdir().expect("a log folder");
    let gains = GainSets::shipped().expect("shipped gains");
    let mut config = SessionConfig::new(ControlMode::PositionPd, gains);
    config.recording.log_dir = logs.path().to_path_buf();
    let session = Session::start(config).expect("the session starts");
    session
        .request(
            Command::Connect(Port::serial(pty.path_str())),
            Duration::from_secs(5),
        )
        .expect("the session connects over the pty");
    let options = Options::for_rig(&sim.rig, gains);
    let c = characterize_on(
        &session,
        &options,
        &Arc::new(AtomicBool::new(false)),
        &mut |_| {},
    );
    // The session is still connected, disarmed, after the sequence.
    assert_eq!(
        session.snapshot().state,
        SessionState::Connected { armed: false }
    );
    let report = session.shutdown().expect("the session ends");
    let stats = pty.close().expect("the rig stops");
    assert!(c.stopped.is_none(), "stopped: {:?}", c.stopped);
    assert_eq!(
        c.completed,
        loadrig_lab::characterize::PHASES,
        "every phase completed"
    );
    assert!(c.fit_failures.is_empty(), "{:?}", c.fit_failures);
    // It ran in real time on the device's clock, and ended as it must:
    // the drive off, the clutch released.
    assert!(
        c.rig_time_s > 60.0 && c.rig_time_s < 180.0,
        "{} s",
        c.rig_time_s
    );
    let last = c.frames.last().expect("frames").telemetry;
    assert_ne!(last.state, DriveState::Enabled);
    assert_eq!(last.status & status::CLUTCH_ENGAGED, 0);
    // The tolerances as in lockstep. The 3 σ coverage is reported, not
    // asserted: in real time the link's timing adds scatter that the fits'
    // uncertainties do not include (seen once: the torsional mode +0.7 %
    // off, 3.07 σ).
    // The session's one recording holds the run with a marker per phase.
    let recording = report
        .recording
        .expect("recorded")
        .expect("the recording finished");
    let files: Vec<_> = std::fs::read_dir(logs.path())
        .expect("log folder")
        .filter_map(Result::ok)
        .collect();
    assert_eq!(files.len(), 1, "one recording: {files:?}");
    let rec = Recording::open(&recording.path).expect("the recording reads");
    for phase in loadrig_lab::characterize::PHASES {
        let marker = format!("characterize: {phase}");
        assert!(
            rec.events
                .iter()
                .any(|e| e.value.kind == "note" && e.value.detail == marker),
            "no marker {marker:?}"
        );
    }
    assert!(
        rec.events
            .iter()
            .any(|e| e.value.detail == "characterize: finished")
    );
    let telemetry = rec.message_counts().get("/telemetry").copied().unwrap_or(0) as f64;
    assert!(
        telemetry > c.rig_time_s * 1000.0 * 0.98,
        "{telemetry} frames"
    );
    let (failures, uncovered) = common::against_rig_split(&c, &sim);
    for u in &uncovered {
        eprintln!("live characterization, not covered within 3 σ: {u}");
    }
    assert!(
        failures.is_empty(),
        "{}\n(the pty: {} clock slips, {} frames dropped)",
        failures.join("\n"),
        stats.slips,
        stats.frames_dropped
    );
}
