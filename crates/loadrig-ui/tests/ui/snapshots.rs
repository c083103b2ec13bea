//! A few key screens as image snapshots (tests/snapshots/*.png), on
//! deterministic data: the operate view before connecting, and the review
//! of two lockstep recordings (PD against VS-PID, the paper's 100° step).
//!
//! The screens are always built and checked by label; the images are
//! compared only with LOADRIG_SNAPSHOTS=1 (they render with wgpu, which
//! needs an adapter: Mesa's llvmpipe/lavapipe is enough, no GPU).
//! Refresh them with `UPDATE_SNAPSHOTS=1 LOADRIG_SNAPSHOTS=1`.

use crate::common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use egui_kittest::SnapshotOptions;
use egui_kittest::kittest::Queryable;
use loadrig_lab::experiments::paper::{self, run_jobs};
use loadrig_lab::experiments::record_trace;
use loadrig_session::ControlMode;
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;
use loadrig_ui::panels::review::Slot;
use loadrig_ui::{StationApp, View};

use common::*;

fn snapshot(h: &mut egui_kittest::Harness<'_, StationApp>, name: &str) {
    if snapshots_enabled() {
        // llvmpipe and GPUs antialias a little differently.
        let opts = SnapshotOptions::new()
            .threshold(2.0)
            .max_failed_pixels(2000);
        h.snapshot_options(name, &opts);
    }
}

/// Mask what changes from run to run (the recording's name and clock).
fn mask_status(h: &mut egui_kittest::Harness<'_, StationApp>) {
    let r = h.ctx.content_rect();
    h.mask(egui::Rect::from_min_max(
        egui::pos2(r.min.x, r.max.y - 70.0),
        r.max,
    ));
}

#[test]
fn operate_before_connecting() {
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionVsPid));
    let mut h = harness(app);
    h.run();
    assert!(shows(&h, "Connection"));
    assert!(shows(&h, "E-STOP"));
    assert!(shows(&h, "Kp (outer) (1/s)"));
    assert!(shows(&h, "cannot start: connect to a rig"));
    mask_status(&mut h);
    snapshot(&mut h, "operate_disconnected");
}

fn lockstep(dir: &Path) -> (PathBuf, PathBuf) {
    let gains = GainSets::shipped().expect("gains");
    let sim = SimConfig::ht04();
    let mut out = Vec::new();
    for (name, chain) in [("position-pd", gains.pd), ("position-vspid", gains.vs_pid)] {
        let job = paper::position_jobs(&sim, &chain).remove(0);
        let trace = run_jobs(std::slice::from_ref(&job), 1)
            .pop()
            .expect("one")
            .expect("run");
        let path = dir.join(format!("lockstep-{name}.mcap"));
        record_trace(&trace, &path, name).expect("record");
        out.push(path);
    }
    let b = out.pop().expect("b");
    (out.pop().expect("a"), b)
}

#[test]
fn review_pd_against_vs_pid() {
    let dir = tempfile::tempdir().expect("temp dir");
    let logs = dir.path().join("logs");
    std::fs::create_dir_all(&logs).expect("logs");
    let (a, b) = lockstep(&logs);
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.state_mut().view = View::Review;
    h.run();
    assert!(shows(&h, "lockstep-position-pd.mcap"));
    h.state_mut().panels.review.open(a, Slot::A);
    h.state_mut().panels.review.open(b, Slot::B);
    wait_until(&mut h, Duration::from_secs(30), "both loaded", |app| {
        app.panels.review.a.is_some() && app.panels.review.b.is_some()
    });
    h.run();
    assert!(shows(&h, "Error table A"));
    assert!(shows(&h, "Error table B"));
    let a = h.state().panels.review.a.as_ref().expect("a");
    let report = a.report.as_ref().expect("report");
    assert_eq!(report.segments.len(), 1, "{:?}", report.segments);
    assert!((report.segments[0].target - 100.0).abs() < 1e-6);
    assert!(report.mean_abs_error.is_some_and(|e| e < 0.5));
    // Export both ways.
    h.get_by_label("Export PNG").click();
    h.run();
    let png = std::fs::read_dir(dir.path().join("exports"))
        .expect("exports")
        .filter_map(Result::ok)
        .find(|e| e.path().extension().is_some_and(|x| x == "png"))
        .expect("a PNG");
    assert!(png.metadata().expect("meta").len() > 10_000);
    // The metadata (start time) and the status bar change from run to run.
    mask_status(&mut h);
    let r = h.ctx.content_rect();
    h.mask(egui::Rect::from_min_max(
        r.min,
        egui::pos2(r.min.x + 390.0, r.max.y),
    ));
    snapshot(&mut h, "review_pd_vs_vspid");
}
