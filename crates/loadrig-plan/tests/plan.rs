//! The plan crate: bad plans refused with their line, the figures of known
//! signals, and a plan run to its end on the live session over the
//! simulated rig's pty.

use std::path::Path;

use loadrig_plan::model::{self, PlanError, RigContext};
use loadrig_session::RigLimits;

fn rig(has_truth: bool) -> RigContext {
    RigContext {
        limits: RigLimits {
            torque_limit_nm: 18.0,
            torque_trip_nm: 19.5,
            angle_min_rad: -12.566371,
            angle_max_rad: 12.566371,
            velocity_limit_rad_s: 25.0,
            clutch_max_nm: 25.0,
        },
        has_truth,
    }
}

const HEAD: &str = r#"name = "t"
[envelope]
angle_min_deg = -90.0
angle_max_deg = 90.0
torque_max_nm = 12.0
velocity_max_deg_s = 720.0
clutch_max_nm = 20.0
"#;

/// The 1-based line of the first line of `text` holding `needle`.
fn line_of(text: &str, needle: &str) -> usize {
    text.lines()
        .position(|l| l.contains(needle))
        .unwrap_or_else(|| panic!("{needle:?} not in the plan"))
        + 1
}

fn refuse(body: &str, dir: &Path, has_truth: bool) -> (String, PlanError) {
    let text = format!("{HEAD}{body}");
    let e =
        model::parse(&text, &dir.join("p.toml"), &rig(has_truth)).expect_err("the plan is refused");
    (text, e)
}

mod bad_plans {
    use super::*;

    #[test]
    fn an_unknown_step_kind_is_refused_at_its_kind() {
        let dir = tempfile::tempdir().expect("dir");
        let (text, e) = refuse("\n[[step]]\nkind = \"wiggle\"\n", dir.path(), true);
        assert_eq!(e.line, line_of(&text, "wiggle"));
        assert_eq!(e.column, 8);
        assert!(e.message.contains("unknown step kind \"wiggle\""), "{e}");
        assert!(e.message.contains("target, hold, profile"), "{e}");
        assert!(e.to_string().starts_with(&format!(
            "{}:{}:8: ",
            dir.path().join("p.toml").display(),
            e.line
        )));
    }

    #[test]
    fn a_limit_on_a_figure_the_step_does_not_produce_is_refused() {
        let dir = tempfile::tempdir().expect("dir");
        // A hold has no step into it: no settling time.
        let body = r#"
[[step]]
kind = "target"
mode = "position-pd"
angle_deg = 10.0
duration_s = 1.0

[[step]]
kind = "hold"
duration_s = 1.0
[[step.limit]]
figure = "settling_time"
max = 0.5
"#;
        let (text, e) = refuse(body, dir.path(), true);
        assert_eq!(e.line, line_of(&text, "settling_time"));
        assert!(
            e.message
                .contains("a hold step does not produce settling_time on the encoder"),
            "{e}"
        );
        assert!(
            e.message.contains("it produces mean_error (encoder)"),
            "{e}"
        );
        // And a clutch step produces nothing at all.
        let body = "\n[[step]]\nkind = \"clutch\"\ntorque_nm = 10.0\n[[step.limit]]\nfigure = \"mean\"\nmax = 1.0\n";
        let (text, e) = refuse(body, dir.path(), true);
        assert_eq!(e.line, line_of(&text, "figure = \"mean\""));
        assert!(e.message.contains("it produces no figures"), "{e}");
        // An error figure needs the target: not on the other sensor.
        let body = "\n[[step]]\nkind = \"target\"\nmode = \"position-pd\"\nangle_deg = 5.0\nduration_s = 1.0\n[[step.limit]]\nfigure = \"rms_error\"\nsignal = \"transducer\"\nmax = 1.0\n";
        let (_, e) = refuse(body, dir.path(), true);
        assert!(
            e.message
                .contains("does not produce rms_error on the transducer"),
            "{e}"
        );
    }

    #[test]
    fn a_target_outside_the_rigs_limits_or_the_envelope_is_refused() {
        let dir = tempfile::tempdir().expect("dir");
        let body = "\n[[step]]\nkind = \"target\"\nmode = \"position-pd\"\nangle_deg = 120.0\nduration_s = 1.0\n";
        let (text, e) = refuse(body, dir.path(), true);
        assert_eq!(e.line, line_of(&text, "angle_deg = 120"));
        assert_eq!(e.column, 13);
        assert!(
            e.message.contains("120.00° is outside [-90.00°, 90.00°]"),
            "{e}"
        );
        // An envelope wider than the rig.
        let text = HEAD.replace("angle_max_deg = 90.0", "angle_max_deg = 900.0")
            + "\n[[step]]\nkind = \"tare\"\n";
        let e = model::parse(&text, &dir.path().join("p.toml"), &rig(true)).expect_err("refused");
        assert_eq!(e.line, line_of(&text, "[envelope]"));
        assert!(e.message.contains("beyond the rig's limits"), "{e}");
        // Torque beyond the envelope.
        let body = "\n[[step]]\nkind = \"clutch\"\ntorque_nm = 15.0\n[[step]]\nkind = \"tare\"\n[[step]]\nkind = \"target\"\nmode = \"torque-arc\"\ntorque_nm = 14.0\nduration_s = 1.0\n";
        let (text, e) = refuse(body, dir.path(), true);
        assert_eq!(e.line, line_of(&text, "torque_nm = 14.0"));
        assert!(e.message.contains("outside ±12.00 N·m"), "{e}");
    }

    #[test]
    fn torque_loading_without_clutch_and_tare_is_refused() {
        let dir = tempfile::tempdir().expect("dir");
        let body = "\n[[step]]\nkind = \"target\"\nmode = \"torque-arc\"\ntorque_nm = 4.0\nduration_s = 1.0\n";
        let (text, e) = refuse(body, dir.path(), true);
        assert_eq!(e.line, line_of(&text, "torque_nm = 4.0"));
        assert!(e.message.contains("put a clutch step"), "{e}");
    }

    #[test]
    fn a_profile_that_does_not_load_is_refused() {
        let dir = tempfile::tempdir().expect("dir");
        let body =
            "\n[[step]]\nkind = \"profile\"\nmode = \"position-pd\"\nfile = \"missing.toml\"\n";
        let (text, e) = refuse(body, dir.path(), true);
        assert_eq!(e.line, line_of(&text, "missing.toml"));
        assert!(e.message.contains("cannot read the profile file"), "{e}");
        std::fs::write(
            dir.path().join("bad.toml"),
            "quantity = \"angle\"\nunit = \"deg\"\n[[segment]]\nkind = \"leap\"\nduration_s = 1.0\n",
        )
        .expect("write");
        let body = "\n[[step]]\nkind = \"profile\"\nmode = \"position-pd\"\nfile = \"bad.toml\"\n";
        let (text, e) = refuse(body, dir.path(), true);
        assert_eq!(e.line, line_of(&text, "bad.toml"));
        assert!(
            e.message.contains("the profile file") && e.message.contains("does not load"),
            "{e}"
        );
        // A torque profile in a position mode.
        let body = "\n[[step]]\nkind = \"profile\"\nmode = \"position-pd\"\n[step.profile]\nquantity = \"torque\"\nunit = \"N·m\"\n[[step.profile.segment]]\nkind = \"hold\"\nduration_s = 1.0\n";
        let (_, e) = refuse(body, dir.path(), true);
        assert!(
            e.message
                .contains("the profile is of torque but position-pd loads angle"),
            "{e}"
        );
    }

    #[test]
    fn syntax_unknown_keys_and_true_figures_on_a_bench_are_refused_with_their_line() {
        let dir = tempfile::tempdir().expect("dir");
        let (text, e) = refuse("\n[[step]]\nkind = \"tare\"\nspeed = 3\n", dir.path(), true);
        assert_eq!(e.line, line_of(&text, "speed"));
        assert!(e.message.contains("unknown field `speed`"), "{e}");
        let (text, e) = refuse("\n[[step]]\nkind = \"tare\n", dir.path(), true);
        assert_eq!(e.line, line_of(&text, "kind = \"tare"));
        let body = "\n[[step]]\nkind = \"target\"\nmode = \"position-pd\"\nangle_deg = 5.0\nduration_s = 1.0\n[[step.limit]]\nfigure = \"rms_error\"\nsource = \"true\"\nmax = 1.0\n";
        let (text, e) = refuse(body, dir.path(), false);
        assert_eq!(e.line, line_of(&text, "source = \"true\""));
        assert!(e.message.contains("needs a simulated rig"), "{e}");
        assert!(
            model::parse(
                &format!("{HEAD}{body}"),
                &dir.path().join("p.toml"),
                &rig(true)
            )
            .is_ok()
        );
    }

    #[test]
    fn the_shipped_plans_load() {
        let plans = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/plans");
        let mut n = 0;
        for entry in std::fs::read_dir(&plans).expect("configs/plans") {
            let path = entry.expect("entry").path();
            let plan = model::load(&path, &rig(true)).unwrap_or_else(|e| panic!("{e}"));
            assert!(!plan.steps.is_empty());
            n += 1;
        }
        assert!(n >= 3, "{n} plans");
    }
}

mod figures {
    use loadrig_plan::judge::{self, Measure, Sample, StepData};
    use loadrig_plan::model::Signal;

    fn close(a: Option<&f64>, b: f64) {
        let a = *a.expect("the figure");
        assert!((a - b).abs() < 1e-9, "{a} vs {b}");
    }

    /// A torque hold at 10 N·m, 1 kHz over 2 s: 9 N·m for the first half
    /// of the last second, 11 N·m for the second. Over the last second:
    /// mean 10, mean error 0, RMS error and max error 1, ripple 1, drift
    /// +2; the angle constant at 0.1 rad (5.7296°) has no ripple or drift.
    #[test]
    fn the_figures_of_a_known_hold() {
        let samples: Vec<Sample> = (0..2000)
            .map(|k| {
                let t_s = k as f64 * 1e-3;
                Sample {
                    t_s,
                    armed: true,
                    angle_rad: 0.1,
                    velocity_rad_s: 0.0,
                    torque_nm: match k {
                        ..1000 => 0.0,
                        1000..1500 => 9.0,
                        _ => 11.0,
                    },
                    target: Some(10.0),
                }
            })
            .collect();
        let data = StepData {
            samples,
            truth: Vec::new(),
        };
        let f = judge::figures(
            &data,
            &Measure::Window {
                window_s: 1.0,
                end_s: 2.0,
            },
            Signal::Transducer,
        );
        close(f.get("transducer.mean_nm"), 10.0);
        close(f.get("transducer.mean_error_nm"), 0.0);
        close(f.get("transducer.rms_error_nm"), 1.0);
        close(f.get("transducer.max_error_nm"), 1.0);
        close(f.get("transducer.ripple_nm"), 1.0);
        close(f.get("transducer.drift_nm"), 2.0);
        close(f.get("encoder.mean_deg"), 0.1f64.to_degrees());
        close(f.get("encoder.ripple_deg"), 0.0);
        assert!(
            !f.contains_key("encoder.rms_error_deg"),
            "no target for the encoder"
        );
        assert!(!f.keys().any(|k| k.starts_with("true.")), "no truth given");
    }
}

mod live {
    use std::sync::Arc;
    use std::sync::atomic::AtomicBool;
    use std::time::Duration;

    use loadrig_plan::live::LiveBench;
    use loadrig_plan::model;
    use loadrig_plan::run::{self, Verdict};
    use loadrig_session::gains::GainSets;
    use loadrig_session::{Command, ControlMode, Session, SessionConfig};
    use loadrig_sim::SimConfig;

    /// A position step, a repeated hold with a drift check, then a prompt
    /// the operator declines: the steps before it pass, the plan is aborted
    /// with the reason, and the drive is left off.
    #[test]
    fn a_plan_runs_on_the_live_session_over_the_pty_until_the_operator_declines() {
        let dir = tempfile::tempdir().expect("dir");
        let text = format!(
            "{}{}",
            super::HEAD,
            r#"
[[step]]
name = "to 10°"
kind = "target"
mode = "position-pd"
angle_deg = 10.0
duration_s = 1.0
window_s = 0.4
[[step.limit]]
figure = "mean_error"
max = 0.5
[[step.limit]]
figure = "rms_error"
source = "true"
max = 0.5

[[step]]
name = "twice"
kind = "repeat"
count = 2
drift = { step = "hold", figure = "mean", max = 0.5 }
[[step.step]]
name = "hold"
kind = "hold"
duration_s = 0.3
[[step.step.limit]]
figure = "max_error"
max = 0.5

[[step]]
kind = "prompt"
message = "Is the specimen mounted?"
"#
        );
        let plan = model::parse(&text, &dir.path().join("live.toml"), &super::rig(true))
            .unwrap_or_else(|e| panic!("{e}"));
        let mut config =
            SessionConfig::new(ControlMode::PositionPd, GainSets::shipped().expect("gains"));
        let file = dir.path().join("live.mcap");
        config.recording.path = Some(file.clone());
        config.recording.options.sync_to_disk = false;
        config.live_capacity = 1 << 16;
        let (mirror, rx) = loadrig_record::Mirror::new(1 << 16);
        config.recording.options.mirror = Some(mirror.clone());
        let mut session = Session::start(config).expect("session");
        let events = session.take_events().expect("events");
        let live = session.take_live().expect("live");
        session
            .request(
                Command::Connect(loadrig_lab::builtin::simulated_port(SimConfig::ht04(), 3)),
                Duration::from_secs(10),
            )
            .expect("connect");
        let mut prompts = Vec::new();
        let result = {
            let mut bench = LiveBench::new(
                &session,
                live,
                events,
                Some((mirror, rx)),
                Arc::new(AtomicBool::new(false)),
                Box::new(|m: &str| {
                    prompts.push(m.to_string());
                    false
                }),
                Box::new(|_| {}),
            );
            run::run(&plan, &mut bench, &mut |_| {})
        };
        let snapshot = session.snapshot();
        session.shutdown().expect("shutdown");
        assert_eq!(prompts, ["Is the specimen mounted?"]);
        let names: Vec<&str> = result.steps.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "to 10°",
                "hold [1/2]",
                "hold [2/2]",
                "twice: drift of hold between the first and last of 2",
                "3 prompt"
            ]
        );
        for s in &result.steps[..4] {
            assert_eq!(s.verdict, Verdict::Pass, "{s:?}");
        }
        assert!(
            result.steps[0]
                .figures
                .contains_key("true.encoder.rms_error_deg")
        );
        assert!(
            result.steps[3]
                .figures
                .contains_key("drift.encoder.mean_deg")
        );
        assert_eq!(result.verdict, Verdict::Aborted);
        assert!(result.interrupted);
        assert!(
            result
                .reason
                .as_deref()
                .is_some_and(|r| r.contains("declined")),
            "{result:?}"
        );
        assert!(!snapshot.state.is_armed(), "the drive is off");
        assert!(!snapshot.clutch.engaged);
        // Everything is in the recording, and reads back the same.
        let back = loadrig_plan::report::read(&file).expect("read back");
        assert_eq!(back.result, result);
    }
}
