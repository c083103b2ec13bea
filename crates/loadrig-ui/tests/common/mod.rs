//! Shared set-up of the UI tests: the real app in an egui_kittest harness,
//! its recordings in a temporary folder.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use egui_kittest::Harness;
use loadrig_session::ControlMode;
use loadrig_ui::{AppOptions, StationApp};

/// The live tests run the simulated rig in real time on a pty: one at a
/// time, so that two of them do not starve each other on a small machine.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

pub fn options(dir: &Path, mode: ControlMode) -> AppOptions {
    AppOptions {
        logs_dir: dir.join("logs"),
        gains_dir: Some(repo().join("configs/gains")),
        presets_dir: dir.join("presets"),
        profiles_dir: dir.join("profiles"),
        export_dir: dir.join("exports"),
        mode,
        auto_connect: false,
        history_s: 120.0,
        sync_recordings: false,
        ..AppOptions::default()
    }
}

pub fn harness(app: StationApp) -> Harness<'static, StationApp> {
    Harness::builder()
        .with_size([1800.0, 1300.0])
        .with_max_steps(200)
        .build_ui_state(|ui, app: &mut StationApp| app.ui(ui), app)
}

/// Step the UI (in real time) until `cond` holds; panics with `what` and
/// the app's messages after `timeout`.
pub fn wait_until(
    h: &mut Harness<'_, StationApp>,
    timeout: Duration,
    what: &str,
    cond: impl Fn(&StationApp) -> bool,
) {
    let start = Instant::now();
    loop {
        h.step();
        if cond(h.state()) {
            return;
        }
        if start.elapsed() > timeout {
            let messages: Vec<&str> = h.state().messages.iter().map(|m| m.text.as_str()).collect();
            panic!(
                "timed out after {timeout:?} waiting for {what}; state {:?}; messages:\n{}",
                h.state().snapshot.as_ref().map(|s| s.state),
                messages.join("\n")
            );
        }
        std::thread::sleep(Duration::from_millis(40));
    }
}

/// Step the UI in real time for `d`.
pub fn run_for(h: &mut Harness<'_, StationApp>, d: Duration) {
    let start = Instant::now();
    while start.elapsed() < d {
        h.step();
        std::thread::sleep(Duration::from_millis(40));
    }
}

/// Whether any widget's label contains `text`.
pub fn shows(h: &Harness<'_, StationApp>, text: &str) -> bool {
    use egui_kittest::kittest::Queryable;
    h.query_all_by_label_contains(text).next().is_some()
}

/// The newest live value of a column.
pub fn latest(app: &StationApp, column: usize) -> Option<f32> {
    let (_, t) = app.history.time_span()?;
    app.history.value_near(column, t).map(|(_, v)| v)
}

/// Whether image snapshots are compared (they need a wgpu adapter: Mesa's
/// llvmpipe is enough; set LOADRIG_SNAPSHOTS=1).
pub fn snapshots_enabled() -> bool {
    std::env::var_os("LOADRIG_SNAPSHOTS").is_some_and(|v| v != "0")
}
