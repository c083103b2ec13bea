//! What a new operator tripped over (issue 24), driven by role and label:
//! messages that repeat are one line with a count and a condition says
//! when it cleared; the widgets keep their place across states; review
//! draws a recording to its end; the gain fields step by what fits each
//! gain and hold a large change while armed for a confirmation; the
//! characterization panel tells the truth while it runs and after a stop.

use crate::common;

use std::time::{Duration, Instant};

use egui::accesskit::Role;
use egui_kittest::kittest::{NodeT, Queryable};
use loadrig_control::LowerConfig;
use loadrig_record::{Recorder, RecorderOptions, SessionMetadata, SetPointSample, TelemetrySample};
use loadrig_session::{ArcLower, ControlMode, SessionState};
use loadrig_ui::app::{Condition, Level};
use loadrig_ui::{StationApp, View};

use common::*;

fn state(app: &StationApp) -> Option<SessionState> {
    app.snapshot.as_ref().map(|s| s.state)
}

fn connect(h: &mut egui_kittest::Harness<'_, StationApp>) {
    h.get_by_label("Connect").click();
    wait_until(h, Duration::from_secs(15), "the link", |a| {
        state(a) == Some(SessionState::Connected { armed: false })
    });
    h.run();
}

/// Where a widget is, by label.
fn rect_of(h: &egui_kittest::Harness<'_, StationApp>, label: &str) -> egui::Rect {
    h.get_by_label(label).rect()
}

/// 29 times the same message is one line "×29"; the device holding the
/// drive on its own is a line that says when it cleared and after how long.
#[test]
fn a_repeated_message_is_one_line_with_a_count_and_a_condition_says_when_it_cleared() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let before = app.messages.len();
    let stale = "error: the device holds the drive on its own: its set points are late (SETPOINT_STALE); the controller is not in charge until they arrive again";
    for _ in 0..29 {
        app.messages.push(Level::Error, stale.to_string());
    }
    assert_eq!(app.messages.len(), before + 1, "29 repeats are one line");
    let line = app.messages.last().expect("a line").clone();
    assert_eq!(line.count, 29);
    assert_eq!(line.condition, Some(Condition::DeviceHolding));
    assert!(
        line.display().contains("still going on"),
        "{}",
        line.display()
    );

    let mut h = harness(app);
    h.run();
    // The status bar shows the newest line with its count and its time.
    assert!(shows(&h, "(×29, last at "), "the count in the status bar");
    assert!(shows(&h, " UTC  error: the device holds the drive"));
    // The window watches the condition: the device does not hold (it is
    // not even connected), so the episode ended by this frame.
    let shown = h.state().messages.last().expect("line").display();
    assert!(shown.contains("— cleared at "), "{shown}");
    assert!(shows(&h, "— cleared at "));
    // The list under "messages (N)" shows it once.
    h.get_by_label_contains("messages (").click();
    h.run();
    let lines = h
        .query_all_by_label_contains("the device holds the drive")
        .count();
    assert_eq!(lines, 2, "once in the status bar, once in the list");

    // Another message in between and the same again: still counted, and
    // the condition is open again.
    h.state_mut().messages.info("something else");
    h.state_mut().messages.push(Level::Error, stale.to_string());
    let last = h.state().messages.last().expect("line").clone();
    assert_eq!(last.count, 30);
    assert!(last.cleared.is_none());
}

/// A condition's line says how long its last occurrence lasted.
#[test]
fn a_cleared_condition_says_after_how_long() {
    let _one = serial();
    let mut m = loadrig_ui::app::Messages::default();
    let text =
        "error: the device holds the drive on its own: its set points are late (SETPOINT_STALE)";
    m.push(Level::Error, text.into());
    assert!(m.condition_open(Condition::DeviceHolding));
    std::thread::sleep(Duration::from_millis(120));
    m.clear_condition(Condition::DeviceHolding, Instant::now());
    assert!(!m.condition_open(Condition::DeviceHolding));
    let shown = m.last().expect("line").display();
    assert!(shown.contains(" after 0.1"), "{shown}");
    // It happens again: the same line, counted, open again.
    m.push(Level::Error, text.into());
    assert_eq!(m.len(), 1);
    assert_eq!(m.last().map(|l| l.count), Some(2));
    assert!(m.last().expect("line").display().contains("still going on"));
}

/// The session's words for its commands are the window's buttons.
#[test]
fn refusals_name_the_windows_buttons() {
    let _one = serial();
    let text = loadrig_ui::app::window_words(
        "arm: torque loading needs the clutch engaged (SetClutch), and about 1.5 s for it to excite",
    );
    assert!(text.contains("(the Engage button)"), "{text}");
    assert!(!text.contains("SetClutch"), "{text}");
}

/// Torque loading on the simulated rig: engage the clutch, tare, arm,
/// e-stop, clear: the E-STOP, the Arm button and the Gains block stay where
/// they were, and the left panel keeps its width.
#[test]
fn widgets_keep_their_place_across_states() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(
        dir.path(),
        ControlMode::TorqueArc {
            lower: ArcLower::Device,
        },
    ));
    let mut h = harness(app);
    h.run();
    let place = |h: &egui_kittest::Harness<'_, StationApp>| {
        (
            rect_of(h, "E-STOP"),
            rect_of(h, "Arm").min,
            rect_of(h, "Gains"),
            rect_of(h, "Target torque").min,
            h.state().layout.panel("controls", 0.0),
        )
    };
    let disconnected = place(&h);
    connect(&mut h);
    let connected = place(&h);
    assert_eq!(connected, disconnected, "connecting moves nothing");

    h.get_by_label("Engage").click();
    wait_until(&mut h, Duration::from_secs(3), "the clutch", |a| {
        a.snapshot.as_ref().is_some_and(|s| s.clutch.engaged)
    });
    run_for(&mut h, Duration::from_millis(1500));
    assert!(shows(&h, "clutch engaged 15.0 N·m for "));
    assert_eq!(place(&h), connected, "the clutch's text moves nothing");

    h.get_by_label("Tare").click();
    wait_until(&mut h, Duration::from_secs(3), "the tare", |a| {
        a.snapshot.as_ref().is_some_and(|s| s.tared)
    });
    h.get_by_label("Arm").click();
    wait_until(&mut h, Duration::from_secs(5), "armed", |a| a.armed());
    h.run();
    let armed = (
        rect_of(&h, "E-STOP"),
        rect_of(&h, "Disarm").min,
        rect_of(&h, "Gains"),
        rect_of(&h, "Target torque").min,
        h.state().layout.panel("controls", 0.0),
    );
    assert_eq!(
        armed, connected,
        "arming moves nothing (Disarm where Arm was)"
    );

    h.get_by_label("E-STOP").click();
    wait_until(&mut h, Duration::from_secs(3), "the e-stop", |a| {
        a.snapshot
            .as_ref()
            .is_some_and(|s| s.estop_latched && s.estop_confirmed && !s.state.is_armed())
    });
    h.run();
    assert_eq!(place(&h), connected, "an e-stop moves nothing");
    h.get_by_label("Clear fault / e-stop").click();
    wait_until(&mut h, Duration::from_secs(3), "cleared", |a| {
        a.snapshot.as_ref().is_some_and(|s| {
            !s.estop_latched && s.state == SessionState::Connected { armed: false }
        })
    });
    run_for(&mut h, Duration::from_millis(300));
    assert_eq!(place(&h), connected, "clearing the fault moves nothing");

    // The file being recorded is marked in the Review list.
    h.get_by_label("Review").click();
    h.run();
    h.get_by_label("Refresh").click();
    h.run();
    assert!(shows(&h, "in progress"), "the session's own file is marked");
}

/// 146.5 s at 1 kHz: the shaft angle a slow sine, its target, torque.
fn write_recording(path: &std::path::Path, seconds: f64) {
    let recorder = Recorder::create(
        path,
        RecorderOptions::default(),
        SessionMetadata::new("position-pd"),
    )
    .expect("create");
    let frames = (seconds * 1000.0).round() as u32;
    for ms in 0..=frames {
        let t_s = f64::from(ms) * 1e-3;
        let target = (t_s * 0.2).sin();
        recorder
            .record_blocking(TelemetrySample {
                t_s,
                seq: ms,
                shaft_angle_rad: target * 0.98,
                motor_angle_rad: target,
                torque_nm: 0.5 * (t_s * 0.3).cos(),
                ..TelemetrySample::default()
            })
            .expect("telemetry");
        recorder
            .record_blocking(SetPointSample {
                t_s,
                seq: ms,
                kind: "position".into(),
                angle_rad: Some(target),
                target_angle_rad: Some(target),
                ..SetPointSample::default()
            })
            .expect("setpoint");
    }
    recorder.finish().expect("finish");
}

/// Every trace of a 146.5 s recording is drawn to its end, at the
/// window's width and at a narrow one (the decimation's columns differ).
#[test]
fn review_draws_every_trace_to_the_end_of_the_file() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir
        .path()
        .join("logs")
        .join("20261223T120000Z-position-pd.mcap");
    std::fs::create_dir_all(path.parent().expect("folder")).expect("folder");
    let seconds = 146.5;
    write_recording(&path, seconds);

    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.get_by_label("Review").click();
    h.run();
    // The list gives its duration.
    assert!(
        shows(&h, "2 min 26 s"),
        "the duration (146.5 s) in the list"
    );
    h.get_by_label("A").click();
    wait_until(&mut h, Duration::from_secs(30), "the recording", |a| {
        a.panels.review.a.is_some()
    });
    h.run();
    for size in [[1800.0, 1300.0], [900.0, 900.0]] {
        h.set_size(egui::vec2(size[0], size[1]));
        h.get_by_label("Zoom to all").click();
        h.run();
        let view = &h.state().panels.review.view;
        assert!(
            (view.x_range.1 - seconds).abs() < 1e-6,
            "the axis ends at the file's end: {:?}",
            view.x_range
        );
        let ends = &view.drawn_ends;
        assert!(ends.len() >= 4, "{ends:?}");
        for (line, end) in ends {
            assert!(
                seconds - end < 0.05,
                "{line} ends at {end:.3} s of {seconds} s (window {size:?})"
            );
        }
    }
}

fn k1(app: &StationApp) -> f64 {
    app.panels
        .gains
        .gains
        .chain
        .upper
        .map(|u| u.k1_per_s)
        .expect("the ARC's k1")
}

/// Drag the value named `label` by `dx` points (with Shift if `fine`).
fn drag(h: &mut egui_kittest::Harness<'_, StationApp>, label: &str, dx: f32, fine: bool) {
    let at = h
        .get_by_role_and_label(Role::SpinButton, label)
        .rect()
        .center();
    if fine {
        h.event(egui::Event::ModifiersChanged(egui::Modifiers::SHIFT));
    }
    h.hover_at(at);
    h.run();
    h.drag_at(at);
    h.step();
    for k in 1..=6 {
        h.hover_at(at + egui::vec2(dx * k as f32 / 6.0, 0.0));
        h.step();
    }
    h.drop_at(at + egui::vec2(dx, 0.0));
    h.run();
    if fine {
        h.event(egui::Event::ModifiersChanged(egui::Modifiers::NONE));
        h.run();
    }
}

/// The ARC's k1 (0.01 to 200 1/s): a 30-point drag changes it by a
/// fraction (not from 64 to 2), Shift by a tenth of that, a typed value is
/// taken; disarmed, each is applied when the drag ends.
#[test]
fn a_gain_drag_steps_by_a_fraction_of_the_value_and_shift_is_finer() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(
        dir.path(),
        ControlMode::TorqueArc {
            lower: ArcLower::Device,
        },
    ));
    let mut h = harness(app);
    h.run();
    let start = k1(h.state());
    drag(&mut h, "k1 (1/s)", -30.0, false);
    let coarse = k1(h.state());
    let ratio = start / coarse;
    assert!(
        (1.10..1.25).contains(&ratio),
        "30 points left: k1 {start} → {coarse} (÷{ratio:.3})"
    );
    drag(&mut h, "k1 (1/s)", 30.0, true);
    let fine = k1(h.state());
    let ratio = fine / coarse;
    assert!(
        (1.005..1.03).contains(&ratio),
        "30 points right with Shift: k1 {coarse} → {fine} (×{ratio:.4})"
    );
    // Disarmed: applied when the drag ended.
    assert_eq!(h.state().panels.gains.applied, h.state().panels.gains.gains);
    // A typed value.
    h.get_by_role_and_label(Role::SpinButton, "k1 (1/s)")
        .set_value_accesskit(64.03);
    h.run();
    assert!((k1(h.state()) - 64.03).abs() < 1e-9, "{}", k1(h.state()));
    assert!(shows(
        &h,
        "drag a value (Shift: finer) or click it to type one"
    ));
}

/// Armed: a large change (Kp1 × 3) is held with a line naming it, not sent,
/// until Apply; Revert goes back. A small one is applied at once.
#[test]
fn a_large_gain_change_while_armed_waits_for_apply() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    connect(&mut h);
    h.get_by_label("Arm").click();
    wait_until(&mut h, Duration::from_secs(5), "armed", |a| a.armed());
    let kp = |g: &loadrig_ui::panels::gains::Gains| match g.chain.lower {
        LowerConfig::Pd(c) => c.kp_nm_per_rad,
        _ => panic!("PD gains"),
    };
    let before = kp(&h.state().panels.gains.applied);
    let field = h.get_by_role_and_label(Role::SpinButton, "Kp1 (N·m/rad)");
    field.set_value_accesskit(before * 3.0);
    h.run();
    assert_eq!(kp(&h.state().panels.gains.applied), before, "not sent");
    assert!(shows(&h, "a large change while armed, not applied: Kp1"));
    h.get_by_label("Revert").click();
    h.run();
    assert_eq!(kp(&h.state().panels.gains.gains), before, "reverted");

    // Small: applied at once.
    let field = h.get_by_role_and_label(Role::SpinButton, "Kp1 (N·m/rad)");
    field.set_value_accesskit(before * 1.1);
    h.run();
    assert!((kp(&h.state().panels.gains.applied) - before * 1.1).abs() < 1e-6);

    // Large again, then confirmed.
    let field = h.get_by_role_and_label(Role::SpinButton, "Kp1 (N·m/rad)");
    field.set_value_accesskit(before * 3.0);
    h.run();
    assert!(shows(&h, "a large change while armed"));
    h.get_by_label("Apply").click();
    h.run();
    assert!((kp(&h.state().panels.gains.applied) - before * 3.0).abs() < 1e-6);
    wait_until(&mut h, Duration::from_secs(3), "the gain event", |a| {
        a.messages.iter().any(|m| m.text.starts_with("gains"))
    });
}

/// While it runs, the phases before the running one are "done"; after an
/// abort the bar says it stopped (not a phase running), the list says
/// which phase it stopped in, and the plots of phases not reached say so.
#[test]
fn the_characterization_panel_tells_the_truth_while_running_and_after_a_stop() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.state_mut().view = View::Characterize;
    h.run();
    assert!(shows(&h, "not started"));
    h.get_by_label("Start characterization").click();
    // Catch it in its second phase or later (the frame drawn shows the
    // progress of that frame).
    let start = Instant::now();
    loop {
        h.step();
        let c = &h.state().panels.characterize;
        if let Some(p) = c.progress.filter(|_| c.running())
            && p.index >= 1
            && p.index < p.count
        {
            assert!(shows(&h, "transducer: done"), "phase {} running", p.index);
            // Not connected, the sequence has its own link: the status bar
            // does not show the disconnected session's figures.
            assert!(shows(
                &h,
                "not connected: the characterization runs on its own link"
            ));
            assert!(shows(&h, &format!("{}: running", p.phase)));
            assert!(!shows(&h, "transducer: to do"));
            break;
        }
        assert!(
            c.result.is_none() && start.elapsed() < Duration::from_secs(60),
            "the sequence ended before it was caught running"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    h.get_by_label("Abort").click();
    wait_until(&mut h, Duration::from_secs(30), "the stop", |a| {
        a.panels.characterize.result.is_some()
    });
    h.run();
    let c = h
        .state()
        .panels
        .characterize
        .result
        .as_deref()
        .expect("result");
    assert!(c.stopped.is_some(), "aborted");
    let done = c.completed.len();
    let bar = h
        .query_all_by_role(Role::ProgressIndicator)
        .filter_map(|n| n.accesskit_node().label())
        .collect::<Vec<_>>();
    assert_eq!(bar.len(), 1, "{bar:?}");
    assert!(
        bar[0].starts_with("stopped in phase ")
            && bar[0].contains(&format!("{done} of 8 phases done")),
        "{}",
        bar[0]
    );
    assert!(shows(&h, "stopped here"));
    assert!(shows(&h, "torque loop: not run"));
    assert!(!shows(&h, ": running"));
    assert!(shows(
        &h,
        "not measured: the sequence stopped before the stiffness phase"
    ));
}

/// Set points held back on their way to the device (20 ms stalls of the
/// host-to-device bytes, under the 50 ms watchdog): the device holds the
/// drive on its own; the state beside Disarm says so, not just ARMED; its
/// episodes are one line with a count, which says when the last cleared.
#[test]
fn the_device_holding_on_its_own_shows_in_the_state_and_is_one_line_that_clears() {
    use loadrig_link::{Corruption, CorruptionHandle, Direction};
    use loadrig_session::{Command, Opener, Port};
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    let corruption = CorruptionHandle::symmetric(Corruption::none(), 7).expect("corruption");
    let wrap = corruption.clone();
    let open: Opener = Box::new(move || {
        let t = loadrig_sim::in_process_transport(loadrig_sim::SimConfig::ht04(), 3)?;
        Ok(Box::new(wrap.wrap(t)) as Box<dyn loadrig_link::Transport>)
    });
    h.state_mut().send(Command::Connect(Port::Opener {
        name: "in-process rig with stalls".into(),
        open,
    }));
    wait_until(&mut h, Duration::from_secs(15), "the link", |a| {
        state(a) == Some(SessionState::Connected { armed: false })
    });
    h.get_by_label("Arm").click();
    wait_until(&mut h, Duration::from_secs(5), "armed", |a| a.armed());
    let start = Instant::now();
    let mut last_stall = Instant::now() - Duration::from_secs(1);
    let mut seen_holding = false;
    while start.elapsed() < Duration::from_secs(10) {
        if last_stall.elapsed() >= Duration::from_millis(100) {
            corruption
                .stall_now(Direction::ToDevice, 0.020)
                .expect("a stall");
            last_stall = Instant::now();
        }
        h.step();
        if h.state()
            .snapshot
            .as_ref()
            .is_some_and(|s| s.device_holding)
        {
            assert!(shows(&h, "ARMED, DEVICE HOLDING"), "the state says so");
            seen_holding = true;
        }
        let episodes = h
            .state()
            .messages
            .iter()
            .find(|m| m.condition == Some(Condition::DeviceHolding))
            .map_or(0, |m| m.count);
        if seen_holding && episodes >= 3 {
            break;
        }
        std::thread::sleep(Duration::from_millis(3));
    }
    assert!(seen_holding, "no frame showed the device holding");
    run_for(&mut h, Duration::from_millis(500));
    assert!(h.state().armed(), "the stalls stayed under the watchdog");
    assert!(
        !shows(&h, "ARMED, DEVICE HOLDING"),
        "over once set points arrive"
    );
    let lines: Vec<_> = h
        .state()
        .messages
        .iter()
        .filter(|m| m.condition == Some(Condition::DeviceHolding))
        .collect();
    assert_eq!(lines.len(), 1, "one line for every episode");
    assert!(lines[0].count >= 3, "{}", lines[0].display());
    assert!(lines[0].cleared.is_some(), "{}", lines[0].display());
    assert!(lines[0].display().contains("— cleared at "));
}

/// Two test plan runs in Review (issue 23): B is aligned on a step both
/// runs have (their `/test` step starts) instead of the first set points,
/// chosen in "Align B on step".
#[test]
fn two_plan_runs_align_on_a_chosen_step() {
    let _one = serial();
    use loadrig_record::TestMark;
    use loadrig_ui::panels::review::Slot;
    let dir = tempfile::tempdir().expect("temp dir");
    let write = |name: &str, step_starts_s: &[f64]| {
        let path = dir.path().join(name);
        let r = Recorder::create(
            &path,
            RecorderOptions::default(),
            SessionMetadata::new("position-vspid"),
        )
        .expect("create");
        for ms in 0..6000u32 {
            let t_s = f64::from(ms) * 1e-3;
            r.record_blocking(TelemetrySample {
                t_s,
                seq: ms,
                ..TelemetrySample::default()
            })
            .expect("telemetry");
            if ms % 10 == 0 {
                r.record_blocking(SetPointSample {
                    t_s,
                    seq: ms,
                    kind: "position".into(),
                    target_angle_rad: Some(0.5),
                    ..SetPointSample::default()
                })
                .expect("set point");
            }
        }
        for (i, &t_s) in step_starts_s.iter().enumerate() {
            r.record_blocking(TestMark {
                t_s,
                kind: "step_start".into(),
                index: i as u32,
                name: format!("step {i}"),
                verdict: String::new(),
                detail: serde_json::json!({}),
            })
            .expect("mark");
        }
        r.finish().expect("finish");
        path
    };
    let a = write("a.mcap", &[0.5, 2.0, 4.0]);
    let b = write("b.mcap", &[0.7, 2.6, 4.1]);

    let mut h = harness(StationApp::new(options(
        dir.path(),
        ControlMode::PositionPd,
    )));
    h.state_mut().view = View::Review;
    h.run();
    h.state_mut().panels.review.open(a, Slot::A);
    h.state_mut().panels.review.open(b, Slot::B);
    wait_until(&mut h, Duration::from_secs(30), "A and B to load", |a| {
        a.panels.review.a.is_some() && a.panels.review.b.is_some()
    });
    h.run();
    let r = &h.state().panels.review;
    assert_eq!(r.a.as_ref().map(|a| a.step_starts.len()), Some(3));
    // Both runs' first set points are at 0 s: no shift.
    assert!(r.b_offset().abs() < 1e-9, "{}", r.b_offset());
    // Chosen in the menu, as an operator would.
    h.get_by_label("Align B on step").click();
    h.run();
    h.get_by_label("2. step 1").click();
    h.run();
    assert_eq!(
        h.state().panels.review.align_step,
        Some((1, "step 1".to_string()))
    );
    let off = h.state().panels.review.b_offset();
    assert!((off - (2.0 - 2.6)).abs() < 1e-9, "{off}");
    // A step only one run has leaves the first set points' alignment.
    h.state_mut().panels.review.align_step = Some((7, "step 7".into()));
    assert!(h.state().panels.review.b_offset().abs() < 1e-9);
}

/// The friction-compensated position loop is a mode of the selector like
/// the others: chosen there, the station runs it and the Gains panel shows
/// its gains (issue 21 item 3).
#[test]
fn the_friction_compensated_loop_is_chosen_in_the_mode_selector() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    assert!(
        !shows(&h, "approach speed (rad/s)"),
        "PD has no approach speed"
    );
    h.get_by_label("Mode").click();
    h.run();
    h.get_by_label("Position: friction-compensated PD").click();
    h.run();
    assert_eq!(h.state().panels.operate.mode, ControlMode::PositionFc);
    assert!(shows(&h, "approach speed (rad/s)"), "its gains show");
    assert!(shows(&h, "breakaway friction (N·m)"));
    assert!(!shows(&h, "Kd1 (N·m·s/rad)"), "PD's gains do not");
}

/// A rig file whose clutch rotor lies outside the range the gains were
/// validated on (configs/gains/validated.toml) is said in the window; the
/// shipped rig is not.
#[test]
fn a_rig_outside_the_validated_range_is_said_in_the_window() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut h = harness(StationApp::new(options(
        dir.path(),
        ControlMode::PositionPd,
    )));
    h.run();
    assert!(shows(&h, "Position: PD"), "the window is drawn");
    assert!(!shows(&h, "the range the gains were validated on"));
    let mut o = options(dir.path(), ControlMode::PositionPd);
    o.sim_config.rig.clutch.rotor_inertia_kg_m2 = 1.0e-4;
    let mut h = harness(StationApp::new(o));
    h.run();
    let said = "the rig file's clutch-rotor inertia 1.000e-4 kg·m² lies outside";
    let lines: Vec<String> = h.state().messages.iter().map(|l| l.display()).collect();
    assert!(lines.iter().any(|l| l.contains(said)), "{lines:?}");
    // Shown in the window: the list under "messages (N)".
    h.get_by_label_contains("messages (").click();
    h.run();
    assert!(shows(&h, said), "the warning in the window");
}
