//! `loadrig reproduce --json` as a user runs it: the whole section-5
//! reproduction in lockstep, its JSON parsed back and checked.

use std::process::Command;

fn num(v: &serde_json::Value, path: &[&str]) -> f64 {
    let mut cur = v;
    for p in path {
        cur = &cur[*p];
    }
    cur.as_f64()
        .unwrap_or_else(|| panic!("{} is a number, got {cur}", path.join(".")))
}

#[test]
fn reproduce_json_has_every_experiment_and_plots_are_written() {
    let plots = std::env::temp_dir().join(format!("loadrig-plots-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["reproduce", "--json", "--plots"])
        .arg(&plots)
        .output()
        .expect("loadrig reproduce runs");
    assert!(
        out.status.success(),
        "reproduce failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");

    for ctrl in ["pd", "vs_pid"] {
        let per = v["position"][ctrl]["per_target"]
            .as_array()
            .expect("per_target");
        let targets: Vec<f64> = per.iter().map(|t| num(t, &["target_deg"])).collect();
        assert_eq!(targets, [100.0, 200.0, 300.0]);
        for t in per {
            for f in ["abs_error_deg", "abs_error_true_deg", "overshoot_pct"] {
                assert!(num(t, &[f]) >= 0.0, "{ctrl}.{f}");
            }
        }
        let mean = num(&v, &["position", ctrl, "mean_error_deg"]);
        let rel = num(&v, &["position", ctrl, "relative_error_pct"]);
        assert!(
            (rel - 100.0 * mean / 360.0).abs() < 1e-9,
            "relative error is mean / 360°"
        );
        // Every controller actually brought the shaft near its targets.
        assert!(mean < 2.0, "{ctrl} mean error {mean}°");
    }
    let sweep = v["position"]["friction_sweep"]
        .as_array()
        .expect("friction_sweep");
    let scales: Vec<f64> = sweep.iter().map(|r| num(r, &["stiction_scale"])).collect();
    assert_eq!(scales, [1.0, 3.0, 10.0]);

    let runs = v["torque_constant"]["runs"].as_array().expect("runs");
    assert_eq!(runs.len(), 3);
    for r in runs {
        assert_eq!(num(r, &["target_nm"]), 10.0);
        assert!((num(r, &["real_nm"]) - 10.0).abs() < 0.1);
        // The device's dither keeps the motor side off its stiction: no
        // hunting between stick-slip steps (0.075 N·m apart; true RMS
        // 0.040-0.042 N·m without the dither, shipped device.toml).
        let rms = num(r, &["rms_error_true_nm"]);
        assert!((0.0..0.02).contains(&rms), "true RMS {rms} N·m: {r}");
    }
    assert!(
        v["torque_staircase"]["max_settling_time_s"].is_f64(),
        "every staircase step settles into ±2 % (with the dither): {}",
        v["torque_staircase"]
    );
    assert!(
        v["precision"]["staircase_max_settling_time_band_s"].is_f64(),
        "every staircase step settles into ±0.05 N·m: {}",
        v["precision"]
    );
    let steps = v["torque_staircase"]["steps"].as_array().expect("steps");
    let levels: Vec<f64> = steps.iter().map(|s| num(s, &["target_nm"])).collect();
    assert_eq!(levels, [0.0, 2.5, 5.0, 7.5, 10.0, 7.5, 5.0, 2.5, 0.0]);
    for lower in ["device", "pd", "vs_pid"] {
        assert!(num(&v, &["torque_lower_loop", lower, "rms_error_true_nm"]) >= 0.0);
    }
    assert_eq!(num(&v, &["physics_step_check", "fine_factor"]), 10.0);
    assert!(num(&v, &["physics_step_check", "max_angle_diff_deg"]) >= 0.0);
    // With a prompt host the shipped gains stop the drive in none of the
    // held-out runs (torque: three lower loops × two experiments; position:
    // PD and VS-PID, clutch off and on; 40 seeds each); with the measured
    // host stalls the count is reported, not asserted.
    let rows = v["robustness"]["rows"].as_array().expect("robustness rows");
    assert_eq!(rows.len(), 24);
    for r in rows {
        assert_eq!(num(r, &["runs"]), 40.0, "{r}");
        if r["host_stalls"] == false {
            assert_eq!(num(r, &["trips"]), 0.0, "the drive tripped: {r}");
        }
    }
    assert_eq!(rows.iter().filter(|r| r["host_stalls"] == true).count(), 12);

    // The faithful rig: which lower loop the device ran, the floors its
    // fields imply, both strategies, and the hold ripple per configuration.
    assert_eq!(v["lower_loop_strategy"], "motor_pd");
    let lsb = num(&v, &["floors", "position_command_lsb_deg"]);
    assert!((lsb - 191.0 / 65535.0 * 180.0 / std::f64::consts::PI).abs() < 1e-6);
    assert!(num(&v, &["floors", "position_command_lsb_twist_nm"]) > 1.0);
    let strategies: Vec<&str> = v["device_servo_strategies"]
        .as_array()
        .expect("strategies")
        .iter()
        .map(|s| s["lower_loop_strategy"].as_str().expect("name"))
        .collect();
    assert_eq!(strategies, ["cascade", "motor_pd"]);
    let ripple = v["hold_ripple"].as_array().expect("hold_ripple");
    assert_eq!(ripple.len(), 6, "PD, VS-PID and FC, clutch off and on");
    for h in ripple {
        assert!(num(h, &["torque_rms_true_nm"]) >= 0.0);
        assert!(num(h, &["shaft_max_dev_counts"]) >= 0.0);
    }
    // The hold over the spread of targets, per controller and clutch
    // configuration; its dead zone is the rig's stiction over the shipped
    // gains' proportional stiffness, in counts of the shaft encoder.
    let gains = |file: &str| -> toml::Table {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/gains/");
        toml::from_str(&std::fs::read_to_string(format!("{path}{file}")).expect("gain file"))
            .expect("gain file parses")
    };
    let field = |t: &toml::Table, table: &str, key: &str| -> f64 {
        t["lower"][table][key].as_float().expect("a number")
    };
    let pd = gains("pd.toml");
    let vs = gains("vs_pid.toml");
    let fc = gains("fc.toml");
    let fc_field = |key: &str| field(&fc, "friction_comp", key);
    let stiffness = [
        ("PD", field(&pd, "pd", "kp_nm_per_rad")),
        (
            "VS-PID",
            field(&vs, "vs_pid", "outer_kp_per_s") * field(&vs, "vs_pid", "inner_kp_nm_s_per_rad"),
        ),
        ("FC", fc_field("kp_per_s") * fc_field("kv_nm_s_per_rad")),
    ];
    let rig: toml::Table = toml::from_str(
        &std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/configs/rig/ht04.toml"
        ))
        .expect("rig file"),
    )
    .expect("rig file parses");
    let friction = &rig["friction"];
    let stiction_nm = friction["motor"]["stiction_nm"].as_float().expect("number")
        * friction["stiction_scale"].as_float().expect("number")
        + friction["shaft"]["stiction_nm"].as_float().expect("number");
    let counts = rig["shaft"]["encoder_counts_per_rev"]
        .as_integer()
        .expect("integer");
    let count_rad = 2.0 * std::f64::consts::PI / counts as f64;
    let spread = v["hold_spread"].as_array().expect("hold_spread");
    // Per controller: not mounted, then mounted with the rig's rotor inertia
    // and with each end of the catalogue range.
    let rig_inertia = rig["clutch"]["rotor_inertia_kg_m2"]
        .as_float()
        .expect("number");
    let cases = [None, Some(rig_inertia), Some(1.0e-3), Some(1.3e-2)];
    assert_eq!(spread.len(), 12);
    for (i, h) in spread.iter().enumerate() {
        let name = ["PD", "VS-PID", "FC"][i / 4];
        assert_eq!(h["controller"], name);
        let inertia = cases[i % 4];
        assert_eq!(h["clutch_mounted"], inertia.is_some(), "{h}");
        assert_eq!(h["clutch_rotor_inertia_kg_m2"].as_f64(), inertia, "{h}");
        assert_eq!(num(h, &["targets"]), 35.0);
        let over = num(h, &["targets_over_one_count"]);
        let runs = 35.0 - num(h, &["trips"]);
        assert!(over <= runs, "{h}");
        let (median, max) = (
            num(h, &["shaft_median_dev_counts"]),
            num(h, &["shaft_max_dev_counts"]),
        );
        assert!(0.0 <= median && median <= max, "{h}");
        // At least one target beyond one count means the largest is too.
        assert_eq!(over > 0.0, max > 1.0, "{h}");
        let worst = num(h, &["worst_target_deg"]);
        let index = (worst - 5.0) / 10.0;
        assert!(
            (0.0..=34.0).contains(&index.round()) && (index - index.round()).abs() < 1e-9,
            "{h}"
        );
        let k = stiffness
            .iter()
            .find(|(n, _)| *n == name)
            .expect("a position controller")
            .1;
        // The friction-compensated loop's dead zone is what its
        // feed-forward leaves of the breakaway.
        let left_nm = if name == "FC" {
            (stiction_nm - fc_field("compensation") * fc_field("stiction_nm")).max(0.0)
        } else {
            stiction_nm
        };
        let dead_zone = num(h, &["dead_zone_counts"]);
        assert!((dead_zone - left_nm / k / count_rad).abs() < 1e-9, "{h}");
        if name == "FC" {
            // Its goal (issue 21 item 3): within one count at 34 of the 35
            // targets or more, quiet, no stopped run.
            assert!(over <= 1.0, "{h}");
            assert_eq!(num(h, &["trips"]), 0.0, "{h}");
            assert!(num(h, &["torque_rms_true_max_nm"]) <= 0.05, "{h}");
        }
    }
    // Its Table 2 error (the encoder's, as the paper's Table 2 is) is no
    // worse than VS-PID's, and the shipped rig lies in the range the gains
    // were validated on. (The true errors, 0.0292° and 0.0291° with the
    // gains of session 12, differ by a thousandth of a count: not compared.)
    let mean = |c: &str| num(&v["position"][c], &["mean_error_deg"]);
    assert!(
        mean("fc") <= mean("vs_pid"),
        "{} vs {}",
        mean("fc"),
        mean("vs_pid")
    );
    assert_eq!(v["rig_warnings"], serde_json::json!([]));

    // Tables 3 and 4 at the ends of the ARC's stiffness box and of the
    // clutch-rotor range: the rigs are the ones named, every run finished,
    // and the stick-slip step is (stiction − Coulomb)·k/(k + Kv·Kp).
    let arc = gains("arc.toml");
    let device = gains("device.toml");
    let theta1 = |key: &str| arc["upper"][key].as_float().expect("a number");
    let servo = |key: &str| device["servo"][key].as_float().expect("a number");
    let kp = servo("pos_kp_per_s") * servo("vel_kp_nm_s_per_rad");
    let k_rig = 1500.0;
    let ends = [
        (theta1("theta1_min_nm_per_rad"), rig_inertia),
        (theta1("theta1_max_nm_per_rad"), rig_inertia),
        (k_rig, 1.0e-3),
        (k_rig, 1.3e-2),
    ];
    let precision = &v["precision"];
    assert_eq!(num(precision, &["settling_band_abs_nm"]), 0.05);
    let rows = precision["rows"].as_array().expect("precision rows");
    assert_eq!(rows.len(), ends.len());
    let gap_nm = friction["motor"]["stiction_nm"].as_float().expect("number")
        - friction["motor"]["coulomb_nm"].as_float().expect("number");
    for (row, (k, inertia)) in rows.iter().zip(ends) {
        assert!(
            (num(row, &["stiffness_nm_per_rad"]) - k).abs() < 1e-6,
            "{row}"
        );
        assert_eq!(num(row, &["clutch_rotor_inertia_kg_m2"]), inertia, "{row}");
        assert!(row["trip"].is_null(), "a run stopped: {row}");
        for f in [
            "constant_mean_error_nm",
            "constant_mean_error_true_nm",
            "staircase_max_abs_error_nm",
            "staircase_max_abs_error_true_nm",
        ] {
            let e = num(row, &[f]);
            assert!((0.0..0.1).contains(&e), "{f} {e}: {row}");
        }
        let step = num(row, &["stick_slip_step_nm"]);
        assert!((step - gap_nm * k / (k + kp)).abs() < 1e-6, "{row}");
    }

    let pngs = std::fs::read_dir(&plots)
        .expect("the plot folder exists")
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "png"))
        .count();
    assert!(pngs >= 8, "{pngs} figures written");
    let _ = std::fs::remove_dir_all(&plots);
}

#[test]
fn reproduce_refuses_a_broken_gain_folder_with_a_clear_message() {
    let dir = std::env::temp_dir().join(format!("loadrig-badgains-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    for f in [
        "pd",
        "vs_pid",
        "fc",
        "arc",
        "device",
        "arc_pd",
        "arc_vs_pid",
    ] {
        let text =
            std::fs::read_to_string(format!("configs/gains/{f}.toml")).expect("shipped gains");
        std::fs::write(dir.join(format!("{f}.toml")), text).expect("copy");
    }
    std::fs::write(
        dir.join("pd.toml"),
        "[lower.pd]\nkp_nm_per_rad = \"fast\"\n",
    )
    .expect("write");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["reproduce", "--gains"])
        .arg(&dir)
        .output()
        .expect("loadrig reproduce runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("pd.toml"), "names the file: {err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `reproduce --inertia-sweep` on a rig file whose clutch rotor lies
/// outside the range the gains were validated on: the warning on stderr,
/// and the sweep's rows (clutch not mounted, then each rotor of
/// `INERTIA_SWEEP_KG_M2`) for the controller asked.
#[test]
fn the_inertia_sweep_runs_and_warns_of_a_rig_outside_the_validated_range() {
    let dir = tempfile::tempdir().expect("temp dir");
    let shipped = std::fs::read_to_string("configs/rig/ht04.toml").expect("rig file");
    let light = shipped.replace(
        "rotor_inertia_kg_m2 = 2.0e-3",
        "rotor_inertia_kg_m2 = 1.0e-4",
    );
    assert_ne!(light, shipped, "the clutch rotor line was found");
    let rig = dir.path().join("light.toml");
    std::fs::write(&rig, light).expect("written");
    let out = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args([
            "reproduce",
            "--json",
            "--inertia-sweep",
            "--controllers",
            "FC",
            "--rig",
        ])
        .arg(&rig)
        .output()
        .expect("loadrig reproduce runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(
        err.lines().any(|l| l.starts_with("warning: ")
            && l.contains("clutch-rotor inertia 1.000e-4 kg·m² lies outside")),
        "{err}"
    );
    let rows: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let rows = rows.as_array().expect("rows");
    let inertias: Vec<Option<f64>> = rows
        .iter()
        .map(|r| r["clutch_rotor_inertia_kg_m2"].as_f64())
        .collect();
    let mut expected = vec![None];
    expected.extend(loadrig_lab::experiments::paper::reproduce::INERTIA_SWEEP_KG_M2.map(Some));
    assert_eq!(inertias, expected);
    for r in rows {
        assert_eq!(r["controller"], "FC", "{r}");
        assert_eq!(num(r, &["targets"]), 35.0, "{r}");
    }
}
