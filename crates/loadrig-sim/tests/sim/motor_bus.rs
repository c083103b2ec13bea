//! The simulated HT04 and its CAN bus: frames, timing, quantization,
//! overload and the driver's CAN timeout.

use loadrig_device::CanFrame;
use loadrig_device::mit::{self, Command};
use loadrig_proto::{
    Decoder, DeviceMsg, DriveMode, DriveState, HostFrame, HostMsg, PROTOCOL_VERSION, SetPoint,
    encode_frame_vec, fault,
};
use loadrig_sim::can::frame_bits;
use loadrig_sim::{Direction, Ht04, Physics, SimConfig, SimRig};

fn send(rig: &mut SimRig, seq: &mut u32, msg: HostMsg) {
    *seq += 1;
    let bytes = encode_frame_vec(&HostFrame { seq: *seq, msg }).expect("frame fits");
    rig.host_write(&bytes);
}

/// Handshake, position mode, enable; then hold `angle_rad` for `ms`, one
/// set point per telemetry frame. Returns the last telemetry.
fn hold(rig: &mut SimRig, angle_rad: f32, ms: u32) -> loadrig_proto::Telemetry {
    let mut seq = 0;
    let mut rx = Decoder::<DeviceMsg>::new();
    send(
        rig,
        &mut seq,
        HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        },
    );
    // The motor answers within a tick; the device refuses Enable before.
    rig.run_until_us(rig.now_us() + 2_000);
    send(rig, &mut seq, HostMsg::SetDriveMode(DriveMode::Position));
    send(rig, &mut seq, HostMsg::Enable);
    let mut last = None;
    for _ in 0..ms {
        send(
            rig,
            &mut seq,
            HostMsg::SetPoint(SetPoint::Position {
                angle_rad,
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
                torque_ff_nm: 0.0,
            }),
        );
        assert!(rig.run_until_telemetry(5_000), "telemetry flows");
        rx.feed(&rig.take_output(), |m| {
            if let Ok(DeviceMsg::Telemetry(t)) = m {
                last = Some(t);
            }
        });
    }
    last.expect("telemetry")
}

#[test]
fn every_command_is_answered_and_the_bus_load_matches_the_frame_lengths() {
    let cfg = SimConfig::ht04();
    let mut rig = SimRig::new(&cfg, 3).expect("rig");
    rig.log_can(true);
    let t = hold(&mut rig, 0.3, 500);
    assert_eq!(t.state, DriveState::Enabled, "faults {:#x}", t.faults);
    let log: Vec<_> = rig.drain_can_log().collect();
    let to_motor: Vec<_> = log
        .iter()
        .filter(|r| r.direction == Direction::ToMotor)
        .collect();
    let from_motor: Vec<_> = log
        .iter()
        .filter(|r| r.direction == Direction::FromMotor)
        .collect();
    let ticks = rig.now_us() / rig.servo_period_us();
    assert!(
        to_motor.len() as u64 >= ticks - 2,
        "{} commands in {ticks} ticks",
        to_motor.len()
    );
    assert!(
        from_motor.len() + 2 >= to_motor.len(),
        "every command answered"
    );
    for r in &to_motor {
        assert_eq!(r.frame.id, u16::from(cfg.driver.motor_id));
        assert_eq!(r.frame.len, 8);
        assert_eq!(r.data_hex().len(), 16);
    }
    for r in &from_motor {
        assert_eq!(r.frame.id, cfg.driver.reply_id);
        assert_eq!(r.frame.len, 6);
        assert_eq!(r.frame.data[0], cfg.driver.motor_id);
    }
    // Exactly one enter frame, at the first tick after Enable.
    let enters = to_motor
        .iter()
        .filter(|r| r.frame.data[..8] == mit::ENTER_MOTOR_MODE)
        .count();
    assert_eq!(enters, 1);
    // The bus was busy exactly as long as the frames' bit lengths say.
    let bits: u32 = log.iter().map(|r| frame_bits(&r.frame)).sum();
    let busy_s = rig.bus_stats().busy_s;
    let expected_s = f64::from(bits) / f64::from(cfg.bus.bit_rate_bps);
    // Frames still on the wire at the end are counted busy but not logged.
    assert!(
        (busy_s - expected_s).abs() <= 300e-6,
        "busy {busy_s} s, frames {expected_s} s"
    );
    let load = busy_s / (rig.now_us() as f64 * 1e-6);
    println!(
        "bus load at {} Hz: {:.1} % ({} frames, max latency {:.0} µs)",
        cfg.device.servo_rate_hz,
        100.0 * load,
        log.len(),
        rig.bus_stats().max_latency_s * 1e6
    );
    assert!((0.35..0.55).contains(&load), "bus load {load}");
    assert_eq!(rig.bus_stats().tx_refused, 0);
    assert_eq!(rig.bus_stats().rx_overruns, 0);
}

#[test]
fn a_command_rate_the_bus_cannot_carry_shows_as_refused_and_late_frames() {
    let mut cfg = SimConfig::ht04();
    // 10 kHz: one exchange (~230 µs) per 100 µs period cannot fit.
    cfg.device.servo_rate_hz = 10_000;
    cfg.device.motor_reply_timeout_ticks = 50;
    let mut rig = SimRig::new(&cfg, 3).expect("rig");
    hold(&mut rig, 0.0, 50);
    let s = rig.bus_stats();
    assert!(s.tx_refused > 100, "refused {}", s.tx_refused);
    assert!(
        s.max_latency_s > 250e-6,
        "frames wait: max latency {} s",
        s.max_latency_s
    );
    assert!(rig.firmware().stats().bus_busy > 100);
}

#[test]
fn replies_are_quantized_to_the_field_widths() {
    let cfg = SimConfig::ht04();
    let lim = cfg.driver.limits();
    let mut rig = SimRig::new(&cfg, 4).expect("rig");
    rig.log_can(true);
    hold(&mut rig, 0.2, 200);
    let p_lsb = lim.p_rad.lsb(mit::POSITION_BITS);
    let mut seen = 0;
    for r in rig.drain_can_log() {
        if r.direction != Direction::FromMotor {
            continue;
        }
        let d: [u8; 6] = r.frame.data[..6].try_into().expect("6 bytes");
        let reply = mit::unpack_reply(&d, &lim);
        let codes = (reply.position_rad - lim.p_rad.min) / p_lsb;
        assert!((codes - codes.round()).abs() < 1e-2, "{reply:?}");
        seen += 1;
    }
    assert!(seen > 300);
}

fn uncoupled() -> SimConfig {
    let mut c = SimConfig::ht04();
    c.rig.clutch.mounted = false;
    c
}

#[test]
fn the_driver_pd_moves_the_motor_and_leaves_motor_mode_when_commands_stop() {
    let cfg = uncoupled();
    let lim = cfg.driver.limits();
    let mut physics = Physics::new(&cfg.rig, 1);
    let step_s = physics.step_s();
    let mut motor = Ht04::new(cfg.driver, step_s);
    let frame = |data: [u8; 8]| CanFrame::new(u16::from(cfg.driver.motor_id), &data);
    let reply = motor
        .on_frame(0.0, &frame(mit::ENTER_MOTOR_MODE), &physics)
        .expect("every frame is answered");
    assert_eq!(reply.len, 6);
    assert!(motor.in_motor_mode());
    let cmd = Command {
        p_des_rad: 0.5,
        v_des_rad_s: 0.0,
        kp_nm_per_rad: 20.0,
        kd_nm_s_per_rad: 0.5,
        t_ff_nm: 0.0,
    };
    let data = mit::pack_command(&cmd, &lim).expect("finite").data;
    let mut t_s = 0.0;
    // Commands every 0.5 ms for 1 s: the motor settles near 0.5 rad.
    for k in 0..10_000 {
        if k % 5 == 0 {
            motor.on_frame(t_s, &frame(data), &physics);
        }
        motor.control_step(t_s, &mut physics);
        physics.step();
        t_s += step_s;
    }
    let angle = physics.truth().motor_angle_rad;
    assert!((angle - 0.5).abs() < 0.03, "motor at {angle} rad");
    assert!(motor.in_motor_mode());
    // Then silence: after the CAN timeout the driver applies nothing.
    let timeout_s = f64::from(cfg.driver.can_timeout_ms) * 1e-3;
    let mut left_at = None;
    for _ in 0..((2.0 * timeout_s / step_s) as usize) {
        motor.control_step(t_s, &mut physics);
        physics.step();
        if left_at.is_none() && !motor.in_motor_mode() {
            left_at = Some(t_s);
        }
        t_s += step_s;
    }
    let left_at = left_at.expect("the driver leaves motor mode");
    let silent_s = left_at - (1.0 - 5.0 * step_s);
    assert!(
        (silent_s - timeout_s).abs() < 2.0 * step_s,
        "left after {silent_s} s of silence (timeout {timeout_s} s)"
    );
    assert_eq!(motor.torque_command_nm(), 0.0);
    assert_eq!(motor.stats().can_timeouts, 1);
}

#[test]
fn a_motor_that_stops_answering_faults_the_device() {
    // The driver answers on an id the device does not take: to the device
    // the motor is silent.
    let mut cfg = uncoupled();
    cfg.driver.reply_id = 0x55;
    let mut rig = SimRig::new(&cfg, 1).expect("rig");
    rig.run_until_us(10_000);
    assert_ne!(
        rig.device().faults() & fault::MOTOR_COMM,
        0,
        "faults {:#x}",
        rig.device().faults()
    );
    assert!(rig.firmware().stats().foreign_frames > 0);
}
