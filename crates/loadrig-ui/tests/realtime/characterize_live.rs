//! The Characterize view connected to the built-in simulated rig in real
//! time: the sequence runs within the live session, which stays connected
//! and keeps its one recording (issue 24 item 4). A real-time test (about
//! 95 s of rig time), so it lives in this binary, one test at a time.

use crate::common;

use std::time::Duration;

use egui_kittest::kittest::Queryable;
use loadrig_session::{ControlMode, SessionState};
use loadrig_ui::StationApp;

use common::*;

/// Connected to the built-in simulated rig (on its pty, in real time), the
/// sequence runs within the live session: no session end or restart, the
/// session connected all along and after, and one recording in the log
/// folder, the session's, which the panel names.
#[test]
fn characterizing_within_the_live_session_leaves_one_recording_and_stays_connected() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    let state = |a: &StationApp| a.snapshot.as_ref().map(|s| s.state);
    h.get_by_label("Connect").click();
    wait_until(&mut h, Duration::from_secs(15), "the link", |a| {
        state(a) == Some(SessionState::Connected { armed: false })
    });
    h.get_by_label("Characterize").click();
    h.run();
    h.get_by_label("Start characterization").click();
    h.run();
    assert!(h.state().panels.characterize.running());
    let mut dropped_link = false;
    let start = std::time::Instant::now();
    while h.state().panels.characterize.result.is_none() {
        h.step();
        dropped_link |= !matches!(state(h.state()), Some(SessionState::Connected { .. }));
        assert!(
            start.elapsed() < Duration::from_secs(300),
            "the sequence did not end"
        );
    }
    h.run();
    assert!(!dropped_link, "the live session left the connected state");
    let c = h
        .state()
        .panels
        .characterize
        .result
        .as_deref()
        .expect("result");
    assert!(c.stopped.is_none(), "{:?}", c.stopped);
    assert_eq!(c.completed, loadrig_lab::characterize::PHASES);
    assert!(c.fit_failures.is_empty(), "{:?}", c.fit_failures);
    assert!(shows(&h, "characterization finished"));
    assert_eq!(
        state(h.state()),
        Some(SessionState::Connected { armed: false })
    );
    let files: Vec<_> = std::fs::read_dir(dir.path().join("logs"))
        .expect("log folder")
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "one recording: {files:?}");
    let named = h.state().panels.characterize.recording.clone();
    assert_eq!(named, Some(Ok(files[0].clone())));
}
