//! Loading profiles and gain files: good files, bad files, clear errors.
#![cfg(feature = "std")]

use loadrig_control::profile_file::{parse_profile_csv, parse_profile_toml};
use loadrig_control::{
    Chain, ChainConfig, ConfigFileError, DriveKind, LowerConfig, ProfileError, ProfileFileError,
    ProfileLimits, Quantity, Reference, Segment, load_profile_csv, load_profile_file,
    load_profile_toml,
};
use std::f64::consts::PI;

fn torque() -> ProfileLimits {
    ProfileLimits::torque(0.0, 25.0)
}

fn angle() -> ProfileLimits {
    ProfileLimits::angle(-10.0, 10.0)
}

const EXAMPLES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/examples-configs");

fn example(name: &str) -> std::path::PathBuf {
    std::path::Path::new(EXAMPLES).join(name)
}

#[test]
fn example_profiles_load() {
    let p = load_profile_file(&example("load_add_shed.toml"), &torque(), 0.0).unwrap();
    assert_eq!(p.len(), 9);
    assert_eq!(p.duration_s(), 45.0);
    assert_eq!(p.sample(22.0).value, 10.0);
    assert_eq!(p.sample(44.0).value, 0.0);
    let p = load_profile_file(&example("angle_steps.toml"), &angle(), 0.25).unwrap();
    assert_eq!(
        p.start_value(),
        0.25,
        "no start in the file: the caller's value"
    );
    assert!((p.sample(5.0).value - 100.0 * PI / 180.0).abs() < 1e-12);
    assert!((p.end_value() - 300.0 * PI / 180.0).abs() < 1e-12);
    let p = load_profile_file(&example("torque_mix.csv"), &torque(), 3.0).unwrap();
    assert_eq!(p.len(), 7);
    assert_eq!(p.start_value(), 0.0);
    assert_eq!(p.sample(1.0).value, 0.0);
    assert_eq!(p.sample(3.0).value, 5.0);
    assert_eq!(p.end_value(), 0.0);
}

#[test]
fn example_gain_files_load_and_build() {
    for (name, kind, has_arc) in [
        ("pd.toml", DriveKind::Torque, false),
        ("vs_pid.toml", DriveKind::Torque, false),
        ("arc_device.toml", DriveKind::Position, true),
        ("arc_vs_pid.toml", DriveKind::Torque, true),
    ] {
        let config =
            ChainConfig::from_toml_file(&example(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        let chain = Chain::new(&config).unwrap();
        assert_eq!(
            loadrig_control::Controller::drive_kind(&chain),
            kind,
            "{name}"
        );
        assert_eq!(config.upper.is_some(), has_arc, "{name}");
    }
}

#[test]
fn gain_file_errors_name_the_line_and_field() {
    let e = ChainConfig::from_toml_str("[lower.pd]\nkp_nm_per_rad = 1.0\n").unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.contains("kd_nm_s_per_rad") && msg.contains("line"),
        "{msg}"
    );
    let e = ChainConfig::from_toml_str(
        "[lower.pd]\nkp_nm_per_rad = 1.0\nkd_nm_s_per_rad = 0.1\ntorque_limit_nm = 5.0\nkp_typo = 3\n",
    )
    .unwrap_err();
    let ConfigFileError::Toml { line, message, .. } = &e else {
        panic!("{e:?}")
    };
    assert!(message.contains("kp_typo"), "{message}");
    assert!(*line >= 1);
    let e = ChainConfig::from_toml_str(
        "[lower.pd]\nkp_nm_per_rad = 1.0\nkd_nm_s_per_rad = 0.1\ntorque_limit_nm = -5.0\n",
    )
    .unwrap_err();
    assert!(matches!(e, ConfigFileError::Invalid(_)));
    assert!(e.to_string().contains("torque_limit_nm"), "{e}");
    let e =
        ChainConfig::from_toml_file(std::path::Path::new("/nonexistent/gains.toml")).unwrap_err();
    assert!(matches!(e, ConfigFileError::Io { .. }));
    // Integers are accepted where floats are expected.
    let c = ChainConfig::from_toml_str(
        "[lower.pd]\nkp_nm_per_rad = 1\nkd_nm_s_per_rad = 0\ntorque_limit_nm = 5\n",
    )
    .unwrap();
    assert!(matches!(c.lower, LowerConfig::Pd(_)));
}

#[test]
fn toml_profile_with_every_segment_kind() {
    let text = r#"
quantity = "torque"
start = 1

[[segment]]
kind = "hold"
duration_s = 1

[[segment]]
kind = "step"
to = 4.0
duration_s = 2.0
max_rate = 5.0
max_accel = 50.0

[[segment]]
kind = "ramp"
to = 6.0
duration_s = 2.0

[[segment]]
kind = "sine"
amplitude = 0.5
frequency_hz = 1.0
duration_s = 2.0

[[segment]]
kind = "chirp"
amplitude = 0.5
start_frequency_hz = 0.5
end_frequency_hz = 2.0
duration_s = 4.0
"#;
    let def = parse_profile_toml(text).unwrap();
    assert_eq!(def.quantity, Some(Quantity::Torque));
    assert_eq!(def.start_value, Some(1.0));
    assert_eq!(def.segment_lines, vec![5, 9, 16, 21, 27]);
    assert!(matches!(def.segments[1], Segment::Step { to: 4.0, .. }));
    let p = def.build::<16>(0.0, &torque()).unwrap();
    assert_eq!(p.duration_s(), 11.0);
    assert_eq!(p.sample(5.0).value, 6.0);
}

fn toml_error(text: &str, limits: &ProfileLimits) -> String {
    load_profile_toml(text, limits, 0.0)
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_toml_profiles_say_what_where_and_how_to_fix() {
    let l = torque();
    // Syntax error: line number.
    let msg = toml_error("[[segment]]\nkind = \"hold\"\nduration_s = = 2\n", &l);
    assert!(msg.starts_with("line 3"), "{msg}");
    // Unknown kind.
    let msg = toml_error("[[segment]]\nkind = \"jump\"\nduration_s = 2\n", &l);
    assert!(
        msg.contains("line 1")
            && msg.contains("unknown segment kind `jump`")
            && msg.contains("hold, step"),
        "{msg}"
    );
    // Missing field.
    let msg = toml_error(
        "[[segment]]\nkind = \"hold\"\nduration_s = 1\n\n[[segment]]\nkind = \"ramp\"\nduration_s = 2\n",
        &l,
    );
    assert!(
        msg.contains("line 5") && msg.contains("segment 2") && msg.contains("needs `to`"),
        "{msg}"
    );
    // A field that does not belong to the kind.
    let msg = toml_error(
        "[[segment]]\nkind = \"hold\"\nduration_s = 1\nfrequency_hz = 3\n",
        &l,
    );
    assert!(msg.contains("does not apply to a hold"), "{msg}");
    // Unknown key (typo).
    let msg = toml_error("[[segment]]\nkind = \"hold\"\nduraton_s = 1\n", &l);
    assert!(msg.contains("duraton_s"), "{msg}");
    // NaN is valid TOML but not a valid value.
    let msg = toml_error(
        "[[segment]]\nkind = \"hold\"\nduration_s = 1\n[[segment]]\nkind = \"step\"\nto = nan\nduration_s = 1\n",
        &l,
    );
    assert!(
        msg.contains("line 4") && msg.contains("segment 2") && msg.contains("not a finite number"),
        "{msg}"
    );
    // Outside the rig's limits.
    let msg = toml_error(
        "[[segment]]\nkind = \"step\"\nto = 40\nduration_s = 1\n",
        &l,
    );
    assert!(
        msg.contains("outside the rig's limits [0, 25] N·m"),
        "{msg}"
    );
    // Wrong quantity.
    let e = load_profile_toml(
        "quantity = \"angle\"\n[[segment]]\nkind = \"hold\"\nduration_s = 1\n",
        &l,
        0.0,
    )
    .unwrap_err();
    assert!(matches!(e, ProfileFileError::WrongQuantity { .. }), "{e}");
    // Unit / quantity disagreement and unknown unit.
    let msg = toml_error(
        "quantity = \"torque\"\nunit = \"deg\"\n[[segment]]\nkind = \"hold\"\nduration_s = 1\n",
        &l,
    );
    assert!(
        msg.contains("line 2") && msg.contains("does not fit"),
        "{msg}"
    );
    let msg = toml_error(
        "unit = \"furlong\"\n[[segment]]\nkind = \"hold\"\nduration_s = 1\n",
        &l,
    );
    assert!(msg.contains("unknown unit"), "{msg}");
    // No segments.
    let e = load_profile_toml("quantity = \"torque\"\n", &l, 0.0).unwrap_err();
    assert!(
        matches!(
            e,
            ProfileFileError::Invalid {
                source: ProfileError::Empty,
                ..
            }
        ),
        "{e}"
    );
    // Garbage.
    let msg = toml_error("\u{0}\u{1}binary", &l);
    assert!(msg.starts_with("line 1"), "{msg}");
}

#[test]
fn csv_profiles() {
    let text =
        "kind,duration_s,value_deg,max_rate,max_accel\n# comment\n\nstep,3,90,90,360\nhold,1\n";
    let def = parse_profile_csv(text).unwrap();
    assert_eq!(def.quantity, Some(Quantity::Angle));
    assert_eq!(def.segment_lines, vec![4, 5]);
    let p = def.build::<8>(0.0, &angle()).unwrap();
    assert!((p.end_value() - PI / 2.0).abs() < 1e-12);
    // Columns in another order, optional ones left out, CRLF line ends.
    let p = load_profile_csv(
        "duration_s,kind,value\r\n2,ramp,5\r\n1,hold\r\n",
        &torque(),
        1.0,
    )
    .unwrap();
    assert_eq!(p.start_value(), 1.0);
    assert_eq!(p.sample(1.0).value, 3.0);
}

fn csv_error(text: &str) -> String {
    load_profile_csv(text, &torque(), 0.0)
        .unwrap_err()
        .to_string()
}

#[test]
fn bad_csv_profiles_say_what_where_and_how_to_fix() {
    let header = "kind,duration_s,value,frequency_hz,end_frequency_hz\n";
    let msg = csv_error("");
    assert!(msg.contains("empty"), "{msg}");
    let msg = csv_error("kind,duration,value\nhold,1\n");
    assert!(
        msg.contains("line 1") && msg.contains("unknown column `duration`"),
        "{msg}"
    );
    let msg = csv_error("hold,1\n");
    assert!(msg.contains("line 1"), "{msg}");
    let msg = csv_error(&format!("{header}hold,1\nstep,abc,3\n"));
    assert!(
        msg.contains("line 3")
            && msg.contains("`abc`")
            && msg.contains("duration_s")
            && msg.contains("not a number"),
        "{msg}"
    );
    let msg = csv_error(&format!("{header}hold,1\nstep,1,NaN\n"));
    assert!(
        msg.contains("line 3") && msg.contains("not a finite number"),
        "{msg}"
    );
    let msg = csv_error(&format!("{header}wobble,1\n"));
    assert!(
        msg.contains("line 2") && msg.contains("unknown segment kind"),
        "{msg}"
    );
    let msg = csv_error(&format!("{header}sine,1,0.5\n"));
    assert!(msg.contains("needs `frequency_hz`"), "{msg}");
    let msg = csv_error(&format!("{header}hold,1,5\n"));
    assert!(msg.contains("`value` does not apply to a hold"), "{msg}");
    let msg = csv_error(&format!("{header}hold,1,,,,,,\n"));
    assert!(msg.contains("fields but the header names"), "{msg}");
    let msg = csv_error(&format!("{header}hold,1\nstart,,3\n"));
    assert!(msg.contains("line 3") && msg.contains("start"), "{msg}");
    let msg = csv_error(&format!("{header}hold,1\nstep,1,30\n"));
    assert!(
        msg.contains("line 3")
            && msg.contains("segment 2")
            && msg.contains("outside the rig's limits"),
        "{msg}"
    );
    let msg = csv_error(&format!("{header}\"hold\",1\n"));
    assert!(msg.contains("quoted"), "{msg}");
    let msg = csv_error("kind,kind\nhold\n");
    assert!(msg.contains("twice"), "{msg}");
}

#[test]
fn file_loading_dispatches_on_the_extension() {
    let dir = std::env::temp_dir().join(format!("loadrig-control-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("p.CSV");
    std::fs::write(&csv, "kind,duration_s,value\nstep,1,2\n").unwrap();
    assert_eq!(
        load_profile_file(&csv, &torque(), 0.0).unwrap().end_value(),
        2.0
    );
    let txt = dir.join("p.txt");
    std::fs::write(&txt, "").unwrap();
    let e = load_profile_file(&txt, &torque(), 0.0).unwrap_err();
    assert!(
        matches!(e, ProfileFileError::UnknownExtension { .. }),
        "{e}"
    );
    let e = load_profile_file(&dir.join("missing.toml"), &torque(), 0.0).unwrap_err();
    assert!(matches!(e, ProfileFileError::Io { .. }), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}
