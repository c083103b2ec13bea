//! The Test view driven by label: open a plan, see its steps and limits,
//! run it on the built-in simulated rig (virtual time), answer its prompt,
//! watch each step's verdict appear; pause between steps and press E-STOP:
//! the plan is aborted with the drive off.

use crate::common;

use std::time::Duration;

use egui_kittest::kittest::Queryable;
use loadrig_plan::run::Verdict;
use loadrig_session::ControlMode;
use loadrig_ui::StationApp;

use common::*;

const PLAN: &str = r#"
name = "window"
description = "Two position steps around a prompt."
[envelope]
angle_min_deg = -90.0
angle_max_deg = 90.0
torque_max_nm = 12.0
velocity_max_deg_s = 720.0
clutch_max_nm = 20.0

[[step]]
name = "to 20°"
kind = "target"
mode = "position-pd"
angle_deg = 20.0
duration_s = 1.0
[[step.limit]]
figure = "mean_error"
max = 0.5

[[step]]
kind = "prompt"
message = "Ready for the second step?"

[[step]]
name = "back to 0°"
kind = "target"
mode = "position-pd"
angle_deg = 0.0
duration_s = 1.0
[[step.limit]]
figure = "rms_error"
max = 0.5
"#;

#[test]
fn run_a_plan_from_the_test_view_and_abort_one_with_the_estop() {
    let dir = tempfile::tempdir().expect("temp dir");
    let plan = dir.path().join("window.toml");
    std::fs::write(&plan, PLAN).expect("write the plan");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    h.get_by_label("Test").click();
    h.run();
    assert!(shows(&h, "No plan loaded"));

    h.state_mut().panels.test.plan_path = plan.display().to_string();
    h.get_by_label("Open plan").click();
    h.run();
    assert!(shows(&h, "plan window loaded: 3 steps"));
    assert!(
        shows(&h, "encoder.mean_error_deg <= 0.5"),
        "the limits are listed"
    );

    h.get_by_label("Run plan").click();
    wait_until(&mut h, Duration::from_secs(60), "the prompt", |a| {
        a.panels
            .test
            .job
            .as_ref()
            .is_some_and(|j| j.flags.prompt.lock().map(|p| p.is_some()).unwrap_or(false))
    });
    h.run();
    assert!(shows(&h, "PROMPT: Ready for the second step?"));
    assert!(
        shows(&h, "1. to 20°"),
        "the first step's verdict shows as it ends"
    );
    h.get_by_label("Go on").click();
    wait_until(&mut h, Duration::from_secs(60), "the plan to end", |a| {
        a.panels.test.outcome.is_some()
    });
    h.run();
    let run = match h.state().panels.test.outcome.as_ref() {
        Some(Ok(run)) => run.clone(),
        other => panic!("{other:?}"),
    };
    assert_eq!(run.result.verdict, Verdict::Pass, "{:?}", run.result);
    assert_eq!(run.result.steps.len(), 3);
    assert!(shows(&h, "verdict: PASS"));
    assert!(shows(&h, "3. back to 0°"));

    // Again, pausing after the first step; E-STOP while it waits.
    h.state_mut().panels.test.pause = true;
    h.get_by_label("Run plan").click();
    wait_until(&mut h, Duration::from_secs(60), "the first step", |a| {
        !a.panels.test.results.is_empty()
    });
    h.get_by_label("E-STOP").click();
    wait_until(&mut h, Duration::from_secs(60), "the plan to end", |a| {
        a.panels.test.outcome.is_some()
    });
    h.run();
    let run = match h.state().panels.test.outcome.as_ref() {
        Some(Ok(run)) => run.clone(),
        other => panic!("{other:?}"),
    };
    assert_eq!(run.result.verdict, Verdict::Aborted, "{:?}", run.result);
    assert!(
        run.result
            .reason
            .as_deref()
            .is_some_and(|r| r.contains("E-STOP")),
        "{:?}",
        run.result.reason
    );
    assert!(shows(&h, "verdict: ABORTED"));
    let rec = loadrig_record::Recording::open(&run.recording).expect("the recording reads");
    let last = rec.telemetry.last().expect("telemetry");
    assert_ne!(last.value.state, "Enabled", "the drive is off");
    assert!(rec.events.iter().any(|e| e.value.kind == "estop"));
}
