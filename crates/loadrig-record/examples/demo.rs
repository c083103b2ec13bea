//! Writes a short synthetic session with every channel, for looking at in
//! MCAP tools: `cargo run -p loadrig-record --example demo -- [path.mcap]`
//! (default: `logs/<timestamp>-demo.mcap`).

use std::path::PathBuf;

use loadrig_record::{
    ArcInternals, Event, GainChange, LinkStats, LowerLoop, ObserverState, OperatorCommand,
    Recorder, RecorderOptions, Recording, SessionMetadata, SetPointSample, TelemetrySample,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args_os()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| loadrig_record::default_path("logs".as_ref(), "demo"));
    let mut metadata = SessionMetadata::new("demo");
    metadata.software_version = concat!("loadrig-record ", env!("CARGO_PKG_VERSION")).into();
    metadata.rig_config_toml = "[reducer]\nratio = 6.0\n".into();
    metadata.gains_text = "[arc]\nk1_per_s = 40.0\n".into();
    metadata.device_handshake_json = r#"{"protocol":1,"firmware":"demo"}"#.into();
    let recorder = Recorder::create(&path, RecorderOptions::default(), metadata)?;

    let event = |t_s: f64, kind: &str, detail: &str| Event {
        t_s,
        kind: kind.into(),
        detail: detail.into(),
    };
    recorder.record_blocking(event(0.0, "connect", "demo device"))?;
    recorder.record_blocking(GainChange {
        t_s: 0.0,
        controller: "arc".into(),
        gains: serde_json::json!({ "k1_per_s": 40.0, "delta_nm": 0.5 }),
    })?;
    recorder.record_blocking(OperatorCommand {
        t_s: 0.0,
        command: "start_profile".into(),
        args: serde_json::json!({ "profile": "sine", "amplitude_nm": 2.0, "frequency_hz": 0.5 }),
    })?;
    recorder.record_blocking(event(0.001, "arm", ""))?;
    let dt = 1e-3;
    for i in 0..5_000u32 {
        let t = f64::from(i) * dt;
        let target = 2.0 * (std::f64::consts::PI * t).sin();
        let torque = 2.0 * (std::f64::consts::PI * (t - 0.01)).sin();
        let q_c = torque / 120.0;
        recorder.record_blocking(TelemetrySample {
            t_s: t,
            device_time_us: 10_000_000 + u64::from(i) * 1000,
            seq: i,
            motor_angle_rad: q_c,
            shaft_angle_rad: 0.0,
            motor_velocity_rad_s: 0.0,
            shaft_velocity_rad_s: 0.0,
            torque_nm: torque,
            current_a: torque / 0.9,
            state: "Enabled".into(),
            state_code: 1,
            mode: "Position".into(),
            mode_code: 2,
            faults: 0,
            status: 1,
            last_setpoint_seq: i.saturating_sub(1),
        })?;
        recorder.record_blocking(ArcInternals {
            t_s: t,
            theta1_hat_nm_per_rad: 120.0,
            theta2_hat_nm: 0.0,
            e1_nm_s: (torque - target) * dt,
            torque_nm: torque,
            torque_target_nm: target,
            torque_error_nm: torque - target,
            q_ca_rad: target / 120.0,
            q_cs_rad: 0.0,
            q_csn_rad: 0.0,
            h_nm: 0.5,
            feedback_gain_rad_per_nm_s: 0.3,
            q_c_rad: q_c,
            saturated: false,
        })?;
        recorder.record_blocking(ObserverState {
            t_s: t,
            zeta1_rad: q_c,
            zeta2_rad_s: 0.0,
            zeta3_rad_s2: 0.0,
            input_rad: q_c,
        })?;
        recorder.record_blocking(LowerLoop {
            t_s: t,
            controller: "device".into(),
            controller_code: 2,
            error_rad: 0.0,
            p_term_nm: 0.0,
            i_term_nm: 0.0,
            d_term_nm: 0.0,
            command_nm: None,
            command_angle_rad: Some(q_c),
            saturated: false,
        })?;
        recorder.record_blocking(SetPointSample {
            t_s: t,
            seq: i,
            kind: "position".into(),
            angle_rad: Some(q_c),
            velocity_rad_s: Some(0.0),
            accel_rad_s2: Some(0.0),
            target_torque_nm: Some(target),
            ..SetPointSample::default()
        })?;
        if i % 1000 == 999 {
            recorder.record_blocking(LinkStats {
                t_s: t,
                frames_rx_per_s: 1000.0,
                frames_tx_per_s: 1000.0,
                rtt_ms_p50: 0.8,
                rtt_ms_p99: f64::NAN, // not measured yet: written as null
                ..LinkStats::default()
            })?;
        }
    }
    recorder.record_blocking(event(5.0, "disarm", ""))?;
    let summary = recorder.finish()?;
    println!("{}", path.display());
    println!("{summary:#?}");
    let recording = Recording::open(&path)?;
    println!("read back: complete {}", recording.is_complete());
    Ok(())
}
