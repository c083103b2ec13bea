//! The station window driven as an operator would, by role and label,
//! against the built-in simulated rig on a real pty (in real time).

use crate::common;

use std::time::Duration;

use egui::Key;
use egui_kittest::kittest::Queryable;
use loadrig_control::LowerConfig;
use loadrig_session::{ArcLower, ControlMode, SessionState};
use loadrig_ui::StationApp;
use loadrig_ui::signals::col;

use common::*;

fn state(app: &StationApp) -> Option<SessionState> {
    app.snapshot.as_ref().map(|s| s.state)
}

fn connect_and_arm(h: &mut egui_kittest::Harness<'_, StationApp>) {
    h.get_by_label("Connect").click();
    wait_until(h, Duration::from_secs(15), "the link", |a| {
        state(a) == Some(SessionState::Connected { armed: false })
    });
    // The handshake is shown.
    h.get_by_label("Firmware");
    assert!(shows(h, "(simulated)"), "shows {}", "(simulated)");
}

/// Connect, arm, go to 100°, watch the shaft angle approach it; change a
/// gain and see the controller get it; e-stop disarms and latches; the
/// recording opens in review with its error table.
#[test]
fn position_session_from_connect_to_review() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    connect_and_arm(&mut h);

    h.get_by_label("Arm").click();
    wait_until(&mut h, Duration::from_secs(5), "armed", |a| a.armed());

    // Type a target in degrees and Go.
    h.state_mut().panels.operate.target_deg.clear();
    let field = h.get_by_label("Target angle");
    field.focus();
    field.type_text("100");
    h.run();
    h.get_by_label("Go").click();
    wait_until(
        &mut h,
        Duration::from_secs(10),
        "the shaft near 100°",
        |a| {
            latest(a, col::SHAFT_ANGLE).is_some_and(|v| (v - 100.0).abs() < 1.0)
                && latest(a, col::TARGET_ANGLE).is_some_and(|v| (v - 100.0).abs() < 1e-3)
        },
    );
    // Hold it (the report's segments need a second or more), then check
    // the plots drew it, decimated, with the paper's legends.
    run_for(&mut h, Duration::from_millis(2000));
    assert!(h.state().panels.live_plots.view.last_points > 0);
    assert!(shows(&h, "TargetAngle"), "shows {}", "TargetAngle");
    assert!(shows(&h, "RealAngle_PID"), "shows {}", "RealAngle_PID");

    // A bad number is an error in the window, not a crash.
    h.state_mut().panels.operate.target_deg = "ten".into();
    h.get_by_label("Go").click();
    h.run();
    assert!(
        shows(&h, "\"ten\" is not a number"),
        "shows {}",
        "\"ten\" is not a number"
    );

    // Raise Kp1 with its slider: applied live.
    let kp_before = match h.state().panels.gains.gains.chain.lower {
        LowerConfig::Pd(c) => c.kp_nm_per_rad,
        _ => panic!("PD gains"),
    };
    let slider = h.get_by_role_and_label(egui::accesskit::Role::SpinButton, "Kp1 (N·m/rad)");
    slider.set_value_accesskit(kp_before + 20.0);
    h.run();
    wait_until(&mut h, Duration::from_secs(3), "the gain event", |a| {
        a.messages.iter().any(|m| m.text.starts_with("gains"))
    });
    let kp_applied = match h.state().panels.gains.applied.chain.lower {
        LowerConfig::Pd(c) => c.kp_nm_per_rad,
        _ => panic!("PD gains"),
    };
    assert!(
        (kp_applied - (kp_before + 20.0)).abs() < 1e-6,
        "{kp_applied}"
    );

    // E-stop from the keyboard: disarms and latches.
    h.key_press(Key::Escape);
    // Latched at once; "LATCHED" (not "SENT, NOT CONFIRMED") once the
    // device's telemetry shows the e-stop, a frame or two later.
    wait_until(&mut h, Duration::from_secs(3), "the e-stop latch", |a| {
        a.snapshot
            .as_ref()
            .is_some_and(|s| s.estop_latched && s.estop_confirmed && !s.state.is_armed())
    });
    h.run();
    h.get_by_label("E-STOP LATCHED");
    // Arming is refused while latched.
    h.get_by_label("Arm").click();
    run_for(&mut h, Duration::from_millis(300));
    assert!(!h.state().armed());
    h.get_by_label("Clear fault / e-stop").click();
    wait_until(&mut h, Duration::from_secs(3), "cleared", |a| {
        a.snapshot.as_ref().is_some_and(|s| {
            !s.estop_latched && s.state == SessionState::Connected { armed: false }
        })
    });

    // End the session; review its recording.
    let path = h.state_mut().shutdown().expect("a recording");
    let rec = loadrig_record::Recording::open(&path).expect("recording");
    let kp_recorded = rec
        .gains
        .iter()
        .rev()
        .find_map(|g| {
            g.value
                .gains
                .pointer("/lower/pd/kp_nm_per_rad")
                .and_then(|v| v.as_f64())
        })
        .expect("a gain change with the PD's Kp1");
    assert!(
        (kp_recorded - (kp_before + 20.0)).abs() < 1e-6,
        "{kp_recorded}"
    );
    assert!(rec.events.iter().any(|e| e.value.kind == "estop"));

    h.get_by_label("Review").click();
    h.run();
    h.get_by_label("Refresh").click();
    h.run();
    let name = path
        .file_name()
        .expect("name")
        .to_string_lossy()
        .into_owned();
    h.get_by_label(&name);
    h.get_by_label("A").click();
    wait_until(
        &mut h,
        Duration::from_secs(20),
        "the recording loaded",
        |a| a.panels.review.a.is_some(),
    );
    h.run();
    assert!(shows(&h, "Error table A"), "shows {}", "Error table A");
    assert!(shows(&h, "mean error"), "shows {}", "mean error");
    let report = h
        .state()
        .panels
        .review
        .a
        .as_ref()
        .expect("loaded")
        .report
        .as_ref()
        .expect("report")
        .clone();
    assert!(
        report
            .segments
            .iter()
            .any(|s| (s.target - 100.0).abs() < 1e-6),
        "a 100° segment in {:?}",
        report.segments.iter().map(|s| s.target).collect::<Vec<_>>()
    );
    // Export the visible range.
    h.get_by_label("Export CSV").click();
    h.run();
    let exported: Vec<_> = std::fs::read_dir(dir.path().join("exports"))
        .expect("exports")
        .collect();
    assert_eq!(exported.len(), 1);
}

/// Torque loading: clutch, tare, arm, start the staircase profile and see
/// the measured torque follow it, with the ARC over the device's servo (the
/// station's default torque chain).
#[test]
fn staircase_profile_is_followed() {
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
    connect_and_arm(&mut h);
    h.get_by_label("Engage").click();
    wait_until(&mut h, Duration::from_secs(3), "the clutch", |a| {
        a.snapshot.as_ref().is_some_and(|s| s.clutch.engaged)
    });
    // The clutch's excitation lag, then tare at rest.
    run_for(&mut h, Duration::from_millis(1500));
    h.get_by_label("Tare").click();
    wait_until(&mut h, Duration::from_secs(3), "the tare", |a| {
        a.snapshot.as_ref().is_some_and(|s| s.tared)
    });
    h.get_by_label("Arm").click();
    wait_until(&mut h, Duration::from_secs(5), "armed", |a| a.armed());

    h.get_by_label("Staircase 0–10 N·m").click();
    h.run();
    h.get_by_label("Start profile").click();
    wait_until(&mut h, Duration::from_secs(3), "the profile running", |a| {
        a.snapshot.as_ref().is_some_and(|s| s.profile.is_some())
    });
    // The third level (5 N·m) holds from 3.1 s to 4.5 s of the profile.
    wait_until(&mut h, Duration::from_secs(8), "the 5 N·m level", |a| {
        a.snapshot
            .as_ref()
            .and_then(|s| s.profile.as_ref())
            .is_some_and(|p| p.elapsed_s > 4.2)
    });
    let target = latest(h.state(), col::TARGET_TORQUE).expect("target");
    let real = latest(h.state(), col::TORQUE).expect("torque");
    assert!((target - 5.0).abs() < 1e-3, "target {target}");
    assert!((real - 5.0).abs() < 0.5, "torque {real} follows 5 N·m");
    // The ARC's internals reach the plots.
    assert!(latest(h.state(), col::THETA1).is_some_and(f32::is_finite));
    assert!(shows(&h, "RealTorque"), "shows {}", "RealTorque");
    h.get_by_label("Stop").click();
    wait_until(&mut h, Duration::from_secs(3), "the profile stopped", |a| {
        a.snapshot.as_ref().is_some_and(|s| s.profile.is_none())
    });
    h.get_by_label("E-STOP").click();
    wait_until(&mut h, Duration::from_secs(3), "e-stop", |a| {
        a.snapshot.as_ref().is_some_and(|s| s.estop_latched)
    });

    // Disarmed: the run so far goes to review in a file of its own.
    let first = h
        .state()
        .snapshot
        .as_ref()
        .expect("snapshot")
        .recording
        .path
        .to_path_buf();
    h.get_by_label("New recording").click();
    wait_until(&mut h, Duration::from_secs(5), "a new recording", |a| {
        a.snapshot
            .as_ref()
            .is_some_and(|s| *s.recording.path != *first)
    });
    let done = loadrig_record::Recording::open(&first).expect("the first file opens");
    assert!(
        done.telemetry.len() > 1000,
        "{} frames",
        done.telemetry.len()
    );
    assert!(done.events.iter().any(|e| e.value.kind == "profile_start"));
}

/// A window opened only to look (review, say) writes no recording; the
/// first file begins when it connects, and arming before that is refused.
#[test]
fn the_window_records_from_its_first_connect_not_from_opening() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let logs = dir.path().join("logs");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    run_for(&mut h, Duration::from_millis(500));
    let files = |d: &std::path::Path| {
        std::fs::read_dir(d).map_or(0, |r| {
            r.flatten()
                .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
                .count()
        })
    };
    assert_eq!(files(&logs), 0, "no recording before connecting");
    assert!(shows(&h, "not recording"), "shows {}", "not recording");

    connect_and_arm(&mut h);
    wait_until(&mut h, Duration::from_secs(5), "the recording", |a| {
        a.snapshot
            .as_ref()
            .is_some_and(|s| !s.recording.path.as_os_str().is_empty())
    });
    assert_eq!(files(&logs), 1, "one recording once connected");
    assert!(shows(&h, "REC "), "shows {}", "REC ");
}

/// The window redraws at the rate its state calls for: once a second
/// disconnected, half rate connected and disarmed, full rate armed; a
/// software rasterizer lowers the full rate to 10 per second.
#[test]
fn the_redraw_rate_follows_the_state_and_the_renderer() {
    use loadrig_ui::app::{FPS_HARDWARE, FPS_SOFTWARE, is_software_renderer};
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut opts = options(dir.path(), ControlMode::PositionPd);
    opts.max_fps = None;
    let mut app = StationApp::new(opts);
    assert!(is_software_renderer("llvmpipe (LLVM 15.0.6, 256 bits)"));
    assert!(!is_software_renderer("NVIDIA GeForce RTX 3060"));
    app.set_renderer("llvmpipe (LLVM 15.0.6, 256 bits)");
    assert!(app.software_rendering);
    let mut h = harness(app);
    h.run();
    assert_eq!(h.state().redraw_rate(), Some(1.0), "disconnected");
    h.get_by_label("Connect").click();
    wait_until(&mut h, Duration::from_secs(15), "the link", |a| {
        state(a) == Some(SessionState::Connected { armed: false })
    });
    assert_eq!(h.state().redraw_rate(), Some(FPS_SOFTWARE / 2.0));
    h.get_by_label("Arm").click();
    wait_until(&mut h, Duration::from_secs(5), "armed", |a| a.armed());
    assert_eq!(h.state().redraw_rate(), Some(FPS_SOFTWARE));
    h.state_mut().set_renderer("NVIDIA GeForce RTX 3060");
    assert_eq!(h.state().redraw_rate(), Some(FPS_HARDWARE));
}

/// The XY plot: ticked in the plots' toolbar, it draws torque against the
/// twist over the followed window, live.
#[test]
fn the_xy_plot_draws_torque_against_twist_live() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    let mut h = harness(app);
    h.run();
    connect_and_arm(&mut h);
    run_for(&mut h, Duration::from_millis(500));
    assert_eq!(
        h.state().panels.live_plots.view.xy.last_points,
        0,
        "hidden at first"
    );
    h.get_by_label("XY plot").click();
    run_for(&mut h, Duration::from_millis(500));
    let drawn = h.state().panels.live_plots.view.xy.last_points;
    assert!(drawn > 100, "{drawn} points");
}

/// The window's Foxglove switch starts the bridge (here on a free port)
/// and says where; switched off, it stops and can start again.
#[test]
fn the_foxglove_switch_starts_and_stops_the_bridge() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut opts = options(dir.path(), ControlMode::PositionPd);
    opts.foxglove_addr = "127.0.0.1:0".into();
    let mut h = harness(StationApp::new(opts));
    h.run();
    h.get_by_label("Foxglove bridge").click();
    h.run();
    assert!(
        h.state().panels.foxglove.running(),
        "{:?}",
        h.state().panels.foxglove.error
    );
    let addr = h
        .state()
        .panels
        .foxglove
        .bridge
        .as_ref()
        .map(|b| b.local_addr())
        .expect("listening");
    assert!(std::net::TcpStream::connect(addr).is_ok(), "{addr} accepts");
    h.get_by_label("Foxglove bridge").click();
    h.run();
    assert!(!h.state().panels.foxglove.running());
    h.get_by_label("Foxglove bridge").click();
    h.run();
    assert!(h.state().panels.foxglove.running(), "starts again");
}

/// The window benchmark's start (`gui --sim --bench-arm`, for
/// scripts/window-stale.sh): in torque mode the transducer is tared, the
/// clutch engaged at the Operate panel's torque and the drive armed, as
/// the buttons would.
#[test]
fn bench_arm_engages_the_clutch_and_arms_in_torque_mode() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let mut o = options(
        dir.path(),
        ControlMode::TorqueArc {
            lower: ArcLower::Device,
        },
    );
    o.auto_connect = true;
    o.arm_when_connected = true;
    let mut h = harness(StationApp::new(o));
    wait_until(
        &mut h,
        Duration::from_secs(20),
        "armed by --bench-arm",
        |a| a.armed(),
    );
    let s = h.state().snapshot.as_ref().expect("a snapshot");
    assert!(s.clutch.engaged, "{:?}", s.clutch);
    assert!((s.clutch.torque_nm - 15.0).abs() < 1e-9, "{:?}", s.clutch);
    assert!(s.tared);
    let said: Vec<&str> = h.state().messages.iter().map(|m| m.text.as_str()).collect();
    assert!(
        said.iter()
            .any(|m| m.contains("armed at start (--bench-arm)")),
        "{said:?}"
    );
}
