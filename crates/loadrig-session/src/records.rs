//! The session's data as recording records (`loadrig-record` types).

use loadrig_control::{ChainMode, Internals, LowerConfig, Target};
use loadrig_proto::{SetPoint, Telemetry};
use loadrig_record as rec;

/// A telemetry frame received at session time `t_s`.
pub fn telemetry(t_s: f64, t: &Telemetry) -> rec::TelemetrySample {
    let state = format!("{:?}", t.state);
    let mode = format!("{:?}", t.mode);
    rec::TelemetrySample {
        t_s,
        device_time_us: t.time_us,
        seq: t.seq,
        motor_angle_rad: f64::from(t.motor_angle_rad),
        shaft_angle_rad: f64::from(t.shaft_angle_rad),
        motor_velocity_rad_s: f64::from(t.motor_velocity_rad_s),
        shaft_velocity_rad_s: f64::from(t.shaft_velocity_rad_s),
        torque_nm: f64::from(t.torque_nm),
        current_a: f64::from(t.current_a),
        state_code: rec::codes::drive_state(&state),
        state,
        mode_code: rec::codes::drive_mode(&mode),
        mode,
        faults: t.faults,
        status: t.status,
        last_setpoint_seq: t.last_setpoint_seq,
    }
}

/// A set point sent at `t_s` with sequence number `seq`, tracking `target`.
pub(crate) fn setpoint(t_s: f64, seq: u32, sp: &SetPoint, target: &Target) -> rec::SetPointSample {
    let mut s = bare_setpoint(t_s, seq, sp);
    with_target(&mut s, target);
    s
}

/// A set point sent at `t_s` with sequence number `seq`, tracking no
/// controller target (a procedure's own command).
pub fn bare_setpoint(t_s: f64, seq: u32, sp: &SetPoint) -> rec::SetPointSample {
    let mut s = rec::SetPointSample {
        t_s,
        seq,
        ..rec::SetPointSample::default()
    };
    match *sp {
        SetPoint::Torque { torque_nm } => {
            s.kind = "torque".into();
            s.torque_nm = Some(f64::from(torque_nm));
        }
        SetPoint::Velocity { velocity_rad_s } => {
            s.kind = "velocity".into();
            s.velocity_rad_s = Some(f64::from(velocity_rad_s));
        }
        SetPoint::Position {
            angle_rad,
            velocity_rad_s,
            accel_rad_s2,
            torque_ff_nm,
        } => {
            s.kind = "position".into();
            s.angle_rad = Some(f64::from(angle_rad));
            s.velocity_rad_s = Some(f64::from(velocity_rad_s));
            s.accel_rad_s2 = Some(f64::from(accel_rad_s2));
            s.torque_nm = Some(f64::from(torque_ff_nm));
        }
    }
    s
}

/// The target a set point was computed for, in the `/setpoint` record.
pub fn with_target(s: &mut rec::SetPointSample, target: &Target) {
    match *target {
        Target::Angle { angle_rad, .. } => s.target_angle_rad = Some(angle_rad),
        Target::Torque { torque_nm } => s.target_torque_nm = Some(torque_nm),
    }
}

/// The ARC's terms after a step (torque mode only).
pub(crate) fn arc(t_s: f64, i: &Internals) -> Option<rec::ArcInternals> {
    let a = i.arc?;
    Some(rec::ArcInternals {
        t_s,
        theta1_hat_nm_per_rad: a.theta1_hat_nm_per_rad,
        theta2_hat_nm: a.theta2_hat_nm,
        e1_nm_s: a.e1_nm_s,
        torque_nm: a.torque_nm,
        torque_target_nm: a.torque_target_nm,
        torque_error_nm: a.torque_error_nm,
        q_ca_rad: a.q_ca_rad,
        q_cs_rad: a.q_cs_rad,
        q_csn_rad: a.q_csn_rad,
        h_nm: a.h_nm,
        feedback_gain_rad_per_nm_s: a.feedback_gain_rad_per_nm_s,
        q_c_rad: a.q_c_rad,
        saturated: a.saturated,
    })
}

/// The observer's state after a step (torque mode only: it follows q_c).
pub(crate) fn observer(t_s: f64, i: &Internals) -> Option<rec::ObserverState> {
    if i.mode != ChainMode::Torque {
        return None;
    }
    Some(rec::ObserverState {
        t_s,
        zeta1_rad: i.observer.angle_rad,
        zeta2_rad_s: i.observer.velocity_rad_s,
        zeta3_rad_s2: i.observer.accel_rad_s2,
        input_rad: i.arc.map_or(f64::NAN, |a| a.q_c_rad),
    })
}

/// The lower loop's terms after a step.
pub(crate) fn lower_loop(t_s: f64, lower: &LowerConfig, i: &Internals) -> rec::LowerLoop {
    let l = &i.lower;
    let (controller, command_nm, command_angle_rad) = match (lower, i.command) {
        (LowerConfig::Pd(_), _) => ("pd", Some(l.output_nm), None),
        (LowerConfig::VsPid(_), _) => ("vs_pid", Some(l.output_nm), None),
        (LowerConfig::FrictionComp(_), _) => ("friction_comp", Some(l.output_nm), None),
        (LowerConfig::Device(_), loadrig_control::DriveCommand::Position { angle_rad, .. }) => {
            ("device", None, Some(angle_rad))
        }
        (LowerConfig::Device(_), _) => ("device", None, None),
    };
    rec::LowerLoop {
        t_s,
        controller: controller.into(),
        controller_code: rec::codes::lower_loop(controller),
        error_rad: l.position_error_rad,
        p_term_nm: l.p_term_nm,
        i_term_nm: l.i_term_nm,
        d_term_nm: l.d_term_nm,
        command_nm,
        command_angle_rad,
        saturated: l.saturated,
    }
}

/// Link statistics at `t_s` (ms and µs as the record names them).
pub(crate) fn link(t_s: f64, s: &loadrig_link::LinkStats, dropped: u64) -> rec::LinkStats {
    let p = |x: Option<loadrig_link::SampleSummary>, f: fn(&loadrig_link::SampleSummary) -> f64| {
        x.as_ref().map_or(f64::NAN, f)
    };
    rec::LinkStats {
        t_s,
        frames_rx_per_s: s.rx_frames_per_s,
        frames_tx_per_s: s.tx_frames_per_s,
        bytes_rx: s.rx_bytes,
        bytes_tx: s.tx_bytes,
        crc_errors: s.crc_errors,
        cobs_errors: s.cobs_errors,
        other_errors: s.other_decode_errors,
        seq_gaps: s.telemetry_missing,
        rtt_ms_p50: p(s.rtt_ms, |x| x.p50),
        rtt_ms_p99: p(s.rtt_ms, |x| x.p99),
        control_step_us_p50: p(s.control_step_ms, |x| x.p50 * 1000.0),
        control_step_us_p99: p(s.control_step_ms, |x| x.p99 * 1000.0),
        period_jitter_us: p(s.telemetry_jitter_host_ms, |x| x.std_dev * 1000.0),
        dropped_records: dropped,
    }
}

/// Fault bits in words: `watchdog, over-torque`.
pub fn fault_names(bits: u16) -> String {
    use loadrig_proto::fault;
    let names = [
        (fault::WATCHDOG, "watchdog"),
        (fault::OVER_TORQUE, "over-torque"),
        (fault::ANGLE_LIMIT, "angle limit"),
        (fault::OVER_VELOCITY, "over-velocity"),
        (fault::ESTOP, "e-stop"),
        (fault::MOTOR_COMM, "motor not answering on CAN"),
        (fault::NOT_FINITE, "non-finite motor command"),
    ];
    let words: Vec<&str> = names
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, n)| *n)
        .collect();
    if words.is_empty() {
        format!("{bits:#06x}")
    } else {
        words.join(", ")
    }
}

#[cfg(test)]
mod code_tests {
    use loadrig_proto::{DriveMode, DriveState};
    use loadrig_record::codes;

    /// Every drive state and mode the device can report has its number
    /// (the protocol's own order), so a plot of `state_code` never shows −1.
    #[test]
    fn every_state_and_mode_has_its_code() {
        for s in [
            DriveState::Disabled,
            DriveState::Enabled,
            DriveState::Fault,
            DriveState::EStop,
        ] {
            assert_eq!(codes::drive_state(&format!("{s:?}")), s as i8, "{s:?}");
        }
        for m in [DriveMode::Torque, DriveMode::Velocity, DriveMode::Position] {
            assert_eq!(codes::drive_mode(&format!("{m:?}")), m as i8, "{m:?}");
        }
        assert_eq!(codes::lower_loop("vs_pid"), 1);
        assert_eq!(codes::drive_state("Sleeping"), -1);
    }
}
