//! The Characterize view driven by label: start the sequence on the
//! built-in simulated rig (virtual time), watch it finish, read the
//! identified values in the window, save the report; a bad number is an
//! error in the window and nothing starts.

mod common;

use std::time::Duration;

use egui_kittest::kittest::Queryable;
use loadrig_station::session::ControlMode;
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
    h.state_mut().characterize.max_torque_nm = "lots".into();
    h.get_by_label("Start characterization").click();
    h.run();
    assert!(shows(&h, "\"lots\" is not a number"));
    assert!(!h.state().characterize.running());

    h.state_mut().characterize.max_torque_nm = "15".into();
    h.get_by_label("Start characterization").click();
    wait_until(
        &mut h,
        Duration::from_secs(120),
        "the sequence to end",
        |a| a.characterize.result.is_some(),
    );
    h.run();
    let c = h.state().characterize.result.as_deref().expect("result");
    assert!(c.stopped.is_none(), "{:?}", c.stopped);
    assert_eq!(c.completed.len(), 7);
    assert!(shows(&h, "characterization finished"));
    assert!(shows(&h, "stiffness"));
    assert!(shows(&h, "N·m/rad"));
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
    h.state_mut().characterize.report_dir = report.display().to_string();
    h.get_by_label("Save report").click();
    h.run();
    assert!(shows(&h, "report written to"));
    for f in ["report.md", "stiffness_backlash.png", "identified-rig.toml"] {
        assert!(report.join(f).exists(), "{f}");
    }
}
