//! Sample records and helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

use loadrig_record::{
    ArcInternals, Event, GainChange, LinkStats, LowerLoop, ObserverState, OperatorCommand, Record,
    SessionMetadata, SetPointSample, SimCan, SimTruth, TelemetrySample,
};
use serde_json::json;

/// A fresh temporary folder, removed when dropped.
pub fn temp_dir() -> tempfile::TempDir {
    tempfile::Builder::new()
        .prefix("loadrig-record-test-")
        .tempdir()
        .expect("a temporary folder")
}

pub fn path_in(dir: &tempfile::TempDir, name: &str) -> PathBuf {
    dir.path().join(name)
}

pub fn metadata() -> SessionMetadata {
    let mut m = SessionMetadata::new("test");
    m.software_version = "loadrig 0.1.0 (test)".into();
    m.rig_config_toml = "[reducer]\nratio = 6.0\n".into();
    m.gains_text = "[arc]\nk1_per_s = 40.0\n".into();
    m.gains_format = "toml".into();
    m.device_handshake_json = r#"{"protocol":1,"firmware":"sim-0.1"}"#.into();
    m.extra.insert(
        "operator".into(),
        [("name".to_string(), "test".to_string())].into(),
    );
    m
}

pub fn telemetry(i: u32) -> TelemetrySample {
    let t = f64::from(i) * 1e-3;
    TelemetrySample {
        t_s: t,
        device_time_us: 1_000_000 + u64::from(i) * 1000,
        seq: i,
        motor_angle_rad: (t * 3.0).sin() * 0.1 + 1e-17 * f64::from(i),
        shaft_angle_rad: (t * 3.0).sin() * 0.099,
        motor_velocity_rad_s: (t * 3.0).cos() * 0.3,
        shaft_velocity_rad_s: (t * 3.0).cos() * 0.297,
        torque_nm: 2.5 + 0.1 * (t * 7.0).sin(),
        current_a: 1.0 / 3.0,
        state: "Enabled".into(),
        state_code: 1,
        mode: "Position".into(),
        mode_code: 2,
        faults: 0,
        status: 0b101,
        last_setpoint_seq: i.saturating_sub(1),
    }
}

pub fn setpoint(i: u32) -> SetPointSample {
    let t = f64::from(i) * 1e-3;
    SetPointSample {
        t_s: t + 1e-4,
        seq: i,
        kind: "position".into(),
        torque_nm: None,
        angle_rad: Some(0.1 * t),
        velocity_rad_s: Some(0.1),
        accel_rad_s2: Some(0.0),
        target_angle_rad: None,
        target_torque_nm: Some(3.0),
    }
}

pub fn arc(i: u32) -> ArcInternals {
    let t = f64::from(i) * 1e-3;
    ArcInternals {
        t_s: t,
        theta1_hat_nm_per_rad: 120.0 + t,
        theta2_hat_nm: -0.2,
        e1_nm_s: 1e-3 * t,
        torque_nm: 2.9,
        torque_target_nm: 3.0,
        torque_error_nm: -0.1,
        q_ca_rad: 0.02,
        q_cs_rad: -0.001,
        q_csn_rad: -0.0004,
        h_nm: 0.7,
        feedback_gain_rad_per_nm_s: 0.35,
        q_c_rad: 0.019,
        saturated: i.is_multiple_of(7),
    }
}

pub fn observer(i: u32) -> ObserverState {
    let t = f64::from(i) * 1e-3;
    ObserverState {
        t_s: t,
        zeta1_rad: 0.019 + t,
        zeta2_rad_s: 0.5,
        zeta3_rad_s2: -3.25,
        input_rad: 0.019,
    }
}

pub fn lower_loop(i: u32) -> LowerLoop {
    let t = f64::from(i) * 1e-3;
    LowerLoop {
        t_s: t,
        controller: "vs_pid".into(),
        controller_code: 1,
        error_rad: 1e-4,
        p_term_nm: 0.4,
        i_term_nm: 0.05,
        d_term_nm: -0.01,
        command_nm: Some(0.44),
        command_angle_rad: None,
        saturated: false,
    }
}

pub fn link(i: u32) -> LinkStats {
    LinkStats {
        t_s: f64::from(i),
        frames_rx_per_s: 1000.0,
        frames_tx_per_s: 1001.5,
        bytes_rx: 48_000 * u64::from(i),
        bytes_tx: 30_000 * u64::from(i),
        crc_errors: 1,
        cobs_errors: 0,
        other_errors: 2,
        seq_gaps: 3,
        rtt_ms_p50: 0.8,
        rtt_ms_p99: 2.1,
        control_step_us_p50: 12.0,
        control_step_us_p99: 40.0,
        period_jitter_us: 35.5,
        dropped_records: 0,
    }
}

pub fn event(t_s: f64, kind: &str) -> Event {
    Event {
        t_s,
        kind: kind.into(),
        detail: format!("{kind} at {t_s} s — ünïcode ok"),
    }
}

pub fn command(t_s: f64) -> OperatorCommand {
    OperatorCommand {
        t_s,
        command: "set_target_angle".into(),
        args: json!({ "angle_rad": 0.5, "ramp_s": 2, "why": "step test", "list": [1, 2.5] }),
    }
}

pub fn gains(t_s: f64) -> GainChange {
    GainChange {
        t_s,
        controller: "arc".into(),
        gains: json!({ "k1_per_s": 40.0, "epsilon1_nm2_s": 0.01, "delta_nm": 0.5 }),
    }
}

pub fn sim_truth(i: u32) -> SimTruth {
    let t = f64::from(i) * 1e-3;
    SimTruth {
        t_s: t,
        device_time_us: 1_000_000 + u64::from(i) * 1000,
        shaft_angle_rad: 0.1 * t,
        motor_angle_rad: 0.1 * t + 0.001,
        shaft_velocity_rad_s: 0.1,
        motor_velocity_rad_s: 0.1,
        transducer_torque_nm: 2.5,
        current_a: 0.3,
        clutch_torque_nm: -2.5,
    }
}

pub fn sim_can(i: u32) -> SimCan {
    SimCan {
        t_s: f64::from(i) * 5e-4,
        id: 1,
        dir: "to_motor".into(),
        data_hex: "7fff7ff0000007ff".into(),
    }
}

/// One of every record type, all optional fields set (so that every field
/// of every schema shows in its JSON).
pub fn one_of_each() -> Vec<Record> {
    let mut setpoint_all = setpoint(1);
    setpoint_all.torque_nm = Some(1.0);
    setpoint_all.target_angle_rad = Some(0.2);
    let mut lower_all = lower_loop(1);
    lower_all.command_angle_rad = Some(0.3);
    vec![
        telemetry(1).into(),
        setpoint_all.into(),
        arc(1).into(),
        observer(1).into(),
        lower_all.into(),
        link(1).into(),
        event(0.001, "arm").into(),
        command(0.001).into(),
        gains(0.001).into(),
        sim_truth(1).into(),
        sim_can(1).into(),
        loadrig_record::TestMark {
            t_s: 0.002,
            kind: "step_end".into(),
            index: 1,
            name: "hold".into(),
            verdict: "pass".into(),
            detail: serde_json::json!({ "figures": { "rms_error": 0.1 } }),
        }
        .into(),
    ]
}
