//! The Characterize view driven by label: start the sequence on the
//! built-in simulated rig (virtual time), watch it finish, read the
//! identified values in the window, save the report; a bad number is an
//! error in the window and nothing starts. And review's what-if: a
//! recording replayed with other gains opens as B. (Within a live session,
//! in real time: `tests/realtime/characterize_live.rs`.)

use crate::common;

use std::time::Duration;

use egui_kittest::kittest::Queryable;
use loadrig_session::ControlMode;
use loadrig_ui::StationApp;

use common::*;

#[test]
fn characterize_from_the_window_and_save_the_report() {
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    h.get_by_label("Characterize").click();
    h.run();
    assert!(shows(&h, "No characterization yet"));

    // A typed value that is not a number: refused, nothing runs.
    h.state_mut().panels.characterize.max_torque_nm = "lots".into();
    h.get_by_label("Start characterization").click();
    h.run();
    assert!(shows(&h, "\"lots\" is not a number"));
    assert!(!h.state().panels.characterize.running());

    h.state_mut().panels.characterize.max_torque_nm = "15".into();
    h.get_by_label("Start characterization").click();
    wait_until(
        &mut h,
        Duration::from_secs(120),
        "the sequence to end",
        |a| a.panels.characterize.result.is_some(),
    );
    h.run();
    let c = h
        .state()
        .panels
        .characterize
        .result
        .as_deref()
        .expect("result");
    assert!(c.stopped.is_none(), "{:?}", c.stopped);
    assert_eq!(c.completed, loadrig_lab::characterize::PHASES);
    assert!(shows(&h, "characterization finished"));
    assert!(shows(&h, "stiffness"));
    assert!(shows(&h, "N·m/rad"));
    assert!(shows(&h, "shaft-side inertia"));
    assert!(shows(&h, "inertia: done"));
    assert!(shows(&h, "torque loop: done"));
    // Recorded in the log folder.
    let recorded = std::fs::read_dir(dir.path().join("logs"))
        .expect("log folder")
        .filter_map(Result::ok)
        .any(|e| {
            e.file_name()
                .to_string_lossy()
                .ends_with("-characterize.mcap")
        });
    assert!(recorded);
    // The user guide's screenshot, on request (rendered through wgpu).
    if let Some(out) = std::env::var_os("LOADRIG_DOCS_SCREENSHOTS") {
        let image = h.render().expect("the window renders");
        image
            .save(std::path::Path::new(&out).join("characterize.png"))
            .expect("the screenshot is written");
    }

    let report = dir.path().join("report");
    h.state_mut().panels.characterize.report_dir = report.display().to_string();
    h.get_by_label("Save report").click();
    h.run();
    assert!(shows(&h, "report written to"));
    for f in ["report.md", "stiffness_backlash.png", "identified-rig.toml"] {
        assert!(report.join(f).exists(), "{f}");
    }
}

/// Review's what-if: a simulated torque staircase open as A, replayed with
/// a much softer ARC; the replay opens as B with its own error table and
/// the notes say what the replay could not take from the recording.
#[test]
fn what_if_replays_a_with_other_gains_as_b() {
    use loadrig_lab::experiments::paper::{self, TargetSpec};
    use loadrig_record::{RecorderOptions, SessionMetadata};
    use loadrig_session::gains::GainSets;
    use loadrig_ui::View;
    use loadrig_ui::panels::review::Slot;

    let dir = tempfile::tempdir().expect("temp dir");
    let g = GainSets::shipped().expect("gains");
    let sim = loadrig_sim::SimConfig::ht04();
    let job = paper::torque_job(
        &sim,
        &g,
        &g.arc,
        1,
        TargetSpec::TorqueLevels {
            levels_nm: vec![0.0, 4.0],
            step_s: 1.5,
        },
        3.0,
    );
    let trace = paper::run_jobs(std::slice::from_ref(&job), 1)
        .pop()
        .expect("one")
        .expect("runs");
    let rec = dir.path().join("a.mcap");
    let mut meta = SessionMetadata::new("torque-arc");
    meta.rig_config_toml = loadrig_sim::RigParams::ht04_toml().to_string();
    loadrig_lab::experiments::record_trace_with(&trace, &rec, meta, RecorderOptions::default())
        .expect("recorded");
    let mut soft = g;
    if let Some(u) = soft.arc.upper.as_mut() {
        u.k1_per_s *= 0.05;
    }
    let soft_dir = dir.path().join("soft");
    soft.write_dir(&soft_dir, "soft").expect("written");

    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.state_mut().view = View::Review;
    h.run();
    h.state_mut().panels.review.open(rec.clone(), Slot::A);
    wait_until(&mut h, Duration::from_secs(30), "A to load", |a| {
        a.panels.review.a.is_some()
    });
    h.state_mut().panels.review.whatif_gains = soft_dir.display().to_string();
    h.get_by_label("Replay A with these gains").click();
    wait_until(&mut h, Duration::from_secs(60), "the replay as B", |a| {
        a.panels.review.b.is_some()
    });
    h.run();
    assert!(shows(
        &h,
        "replay: replayed on the rig file recorded with the session"
    ));
    assert!(dir.path().join("a-replay.mcap").exists());
    // Under both error tables, B against A level by level.
    assert!(shows(
        &h,
        "B − A, level by level — 2 levels, 0 in one run only"
    ));
    let b = h.state().panels.review.b.as_ref().expect("B");
    assert!(b.name.contains("a-replay"), "{}", b.name);
}
