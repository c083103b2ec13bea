//! The device core driven through real frames with a clock advanced by hand.

use crate::common;

use common::{config, motor_config};
use loadrig_device::mit;
use loadrig_device::{Device, DeviceConfig, Inputs, LowerLoop, MotorFeedback, MotorRequest};
use loadrig_proto::{
    Decoder, DeviceMsg, DriveMode, DriveState, HostFrame, HostMsg, MAX_FRAME_LEN, PROTOCOL_VERSION,
    RejectReason, SetPoint, capability, encode_frame_vec, fault, status,
};

/// One LSB of the feed-forward torque field, as a current (A).
const T_LSB_A: f32 = 36.0 / 4095.0 / 0.6;

/// A device with a host that counts its own sequence numbers and a motor
/// that answers every tick (unless `motor_silent`).
struct Bench {
    dev: Device,
    now_us: u64,
    seq: u32,
    rx: Decoder<DeviceMsg>,
    inputs: Inputs,
    motor: MotorFeedback,
    motor_silent: bool,
    /// The torque the last motor frame makes the motor apply, as a current
    /// (torque / 0.6 N·m/A): zero out of motor mode.
    last_current_a: f32,
    /// `last_current_a` after every tick, in order.
    currents_a: Vec<f32>,
    in_motor_mode: bool,
    requests: Vec<MotorRequest>,
}

impl Bench {
    fn new() -> Self {
        Self::with(config())
    }

    fn with(cfg: DeviceConfig) -> Self {
        Self {
            dev: Device::new(cfg, motor_config()).expect("a valid configuration"),
            now_us: 0,
            seq: 0,
            rx: Decoder::new(),
            inputs: Inputs::default(),
            motor: MotorFeedback::default(),
            motor_silent: false,
            last_current_a: 0.0,
            currents_a: Vec::new(),
            in_motor_mode: false,
            requests: Vec::new(),
        }
    }

    fn send(&mut self, msg: HostMsg) -> u32 {
        self.seq += 1;
        let bytes = encode_frame_vec(&HostFrame { seq: self.seq, msg }).expect("frame fits");
        self.dev.receive(self.now_us, &bytes);
        self.seq
    }

    /// Run servo ticks for `ms` milliseconds; returns every message sent.
    fn run_ms(&mut self, ms: u64) -> Vec<DeviceMsg> {
        let mut out = Vec::new();
        let ticks = ms * 2;
        for _ in 0..ticks {
            self.now_us += 500;
            self.inputs.motor = (!self.motor_silent).then_some(self.motor);
            let o = self.dev.tick(self.now_us, &self.inputs);
            // What the motor's driver makes of the frame.
            let lim = motor_config().limits;
            match mit::parse_to_motor(&o.motor_frame, &lim).expect("8-byte frame") {
                mit::MotorFrame::EnterMotorMode => self.in_motor_mode = true,
                mit::MotorFrame::ExitMotorMode => self.in_motor_mode = false,
                mit::MotorFrame::SetZero => {}
                mit::MotorFrame::Command(c) => {
                    let m = self.motor;
                    let t = c.kp_nm_per_rad * (c.p_des_rad - m.angle_rad)
                        + c.kd_nm_s_per_rad * (c.v_des_rad_s - m.velocity_rad_s)
                        + c.t_ff_nm;
                    self.last_current_a = if self.in_motor_mode { t / 0.6 } else { 0.0 };
                }
            }
            if !matches!(o.motor, MotorRequest::Command(_)) {
                self.last_current_a = 0.0;
            }
            self.currents_a.push(self.last_current_a);
            self.requests.push(o.motor);
            let mut buf = [0u8; MAX_FRAME_LEN];
            while let Some(frame) = self.dev.poll_transmit(&mut buf) {
                let frame = frame.to_vec();
                self.rx
                    .feed(&frame, |m| out.push(m.expect("device frames decode")));
            }
        }
        out
    }

    fn reply_to(&mut self, seq: u32) -> DeviceMsg {
        let msgs = self.run_ms(1);
        msgs.into_iter()
            .find(|m| matches!(m, DeviceMsg::Ack { seq: s } | DeviceMsg::Reject { seq: s, .. } if *s == seq))
            .expect("the device answers every command")
    }

    fn handshake(&mut self) {
        self.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        let msgs = self.run_ms(1);
        assert!(msgs.iter().any(|m| matches!(m, DeviceMsg::HelloReply(_))));
    }

    fn latest_telemetry(&mut self) -> loadrig_proto::Telemetry {
        self.send(HostMsg::Heartbeat { host_time_us: 0 });
        let msgs = self.run_ms(2);
        msgs.into_iter()
            .rev()
            .find_map(|m| match m {
                DeviceMsg::Telemetry(t) => Some(t),
                _ => None,
            })
            .expect("telemetry flows after the handshake")
    }
}

#[test]
fn silent_until_hello_then_streams_at_the_configured_rate() {
    let mut b = Bench::new();
    assert!(b.run_ms(20).is_empty(), "no telemetry before the handshake");
    b.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION,
    });
    let msgs = b.run_ms(100);
    let DeviceMsg::HelloReply(reply) = msgs[0] else {
        panic!("first answer is the handshake reply, got {:?}", msgs[0]);
    };
    assert_eq!(reply.protocol_version, PROTOCOL_VERSION);
    assert_eq!(reply.device_id, 7);
    assert_eq!(reply.capabilities.telemetry_rate_hz, 1000);
    assert_eq!(reply.capabilities.watchdog_ms, 50);
    let telemetry: Vec<_> = msgs
        .iter()
        .filter_map(|m| match m {
            DeviceMsg::Telemetry(t) => Some(*t),
            _ => None,
        })
        .collect();
    assert!(
        (99..=101).contains(&telemetry.len()),
        "{} frames in 100 ms",
        telemetry.len()
    );
    for w in telemetry.windows(2) {
        assert_eq!(w[1].seq, w[0].seq + 1);
        assert_eq!(w[1].time_us - w[0].time_us, 1000);
    }
}

#[test]
fn commands_before_the_handshake_are_refused() {
    let mut b = Bench::new();
    let seq = b.send(HostMsg::Enable);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NoHandshake
        }
    );
    assert_eq!(b.dev.state(), DriveState::Disabled);
}

#[test]
fn torque_set_points_are_applied_and_clamped_to_the_limit() {
    let mut b = Bench::new();
    b.handshake();
    let seq = b.send(HostMsg::Enable);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });
    let seq = b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 3.0 }));
    b.run_ms(1);
    assert!((b.last_current_a - 3.0 / 0.6).abs() < T_LSB_A);
    let t = b.latest_telemetry();
    assert!(t.last_setpoint_seq >= seq);
    assert_eq!(t.status & status::LIMIT_CLAMPED, 0);

    b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 100.0 }));
    b.run_ms(1);
    assert!(
        (b.last_current_a - 12.0 / 0.6).abs() < T_LSB_A,
        "clamped to 12 N·m"
    );
    let t = b.latest_telemetry();
    assert_ne!(t.status & status::LIMIT_CLAMPED, 0);
}

#[test]
fn bad_set_points_are_refused_with_a_reason() {
    let mut b = Bench::new();
    b.handshake();
    let seq = b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 1.0 }));
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NotEnabled
        }
    );
    b.send(HostMsg::Enable);
    let seq = b.send(HostMsg::SetPoint(SetPoint::Torque {
        torque_nm: f32::NAN,
    }));
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NotFinite
        }
    );
    let seq = b.send(HostMsg::SetPoint(SetPoint::Velocity {
        velocity_rad_s: 1.0,
    }));
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::WrongMode
        }
    );
    let seq = b.send(HostMsg::SetDriveMode(DriveMode::Position));
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NotDisabled
        }
    );
    assert!(
        b.last_current_a.abs() < T_LSB_A,
        "nothing bad was applied (zero torque is half an LSB off zero on the MIT field)"
    );
}

#[test]
fn watchdog_disables_the_drive_and_latches_a_fault() {
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::Enable);
    b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 2.0 }));
    b.run_ms(40);
    assert_eq!(
        b.dev.state(),
        DriveState::Enabled,
        "40 ms of silence is within 50 ms"
    );
    assert!(b.last_current_a > 0.0);
    let msgs = b.run_ms(12);
    assert_eq!(b.dev.state(), DriveState::Fault);
    assert_eq!(b.last_current_a, 0.0);
    assert!(
        msgs.iter()
            .any(|m| matches!(m, DeviceMsg::Fault { faults, .. } if faults & fault::WATCHDOG != 0))
    );

    // The host is presumed gone: every command needs a new handshake, while
    // telemetry keeps flowing.
    let seq = b.send(HostMsg::Enable);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NoHandshake
        }
    );
    assert!(
        b.run_ms(5)
            .iter()
            .any(|m| matches!(m, DeviceMsg::Telemetry(_)))
    );
    b.handshake();
    let seq = b.send(HostMsg::Enable);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::FaultLatched
        }
    );
    let seq = b.send(HostMsg::ClearFault);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });
    assert_eq!(
        b.dev.state(),
        DriveState::Disabled,
        "clearing never re-enables"
    );
    assert_eq!(b.dev.faults(), 0);
}

#[test]
fn heartbeats_keep_the_watchdog_fed_and_are_echoed() {
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::Enable);
    for _ in 0..20 {
        let seq = b.send(HostMsg::Heartbeat { host_time_us: 1234 });
        let msgs = b.run_ms(20);
        assert!(msgs.contains(&DeviceMsg::HeartbeatEcho {
            seq,
            host_time_us: 1234
        }));
    }
    assert_eq!(b.dev.state(), DriveState::Enabled);
}

#[test]
fn estop_latches_from_any_state_until_cleared() {
    for enable_first in [false, true] {
        let mut b = Bench::new();
        b.handshake();
        if enable_first {
            b.send(HostMsg::Enable);
            b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 2.0 }));
            b.run_ms(1);
        }
        b.send(HostMsg::EStop);
        b.run_ms(1);
        assert_eq!(b.dev.state(), DriveState::EStop);
        assert_eq!(b.last_current_a, 0.0);
        let seq = b.send(HostMsg::Enable);
        assert!(matches!(
            b.reply_to(seq),
            DeviceMsg::Reject {
                reason: RejectReason::FaultLatched,
                ..
            }
        ));
        b.send(HostMsg::ClearFault);
        b.run_ms(1);
        assert_eq!(b.dev.state(), DriveState::Disabled);
    }
}

#[test]
fn over_torque_trips_the_drive() {
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::Enable);
    b.inputs.torque_raw_nm = 23.0;
    b.send(HostMsg::Heartbeat { host_time_us: 0 });
    b.run_ms(1);
    assert_eq!(b.dev.state(), DriveState::Fault);
    assert_ne!(b.dev.faults() & fault::OVER_TORQUE, 0);
}

#[test]
fn tare_zeroes_the_torque_reading() {
    let mut b = Bench::new();
    b.handshake();
    b.inputs.torque_raw_nm = 0.37;
    b.run_ms(100);
    let seq = b.send(HostMsg::TareTorque);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });
    let t = b.latest_telemetry();
    assert!(t.torque_nm.abs() < 1e-3, "tared reading {}", t.torque_nm);
}

#[test]
fn garbage_is_counted_and_the_next_valid_frame_is_answered() {
    let mut b = Bench::new();
    b.dev
        .receive(0, &[0x13, 0x37, 0xFF, 0x00, 0x42, 0x00, 0x01, 0x02]);
    b.dev.receive(0, &[0x00]);
    assert!(b.dev.stats().rx.errors() >= 2);
    b.handshake();
}

#[test]
fn position_mode_servo_pushes_towards_the_target() {
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::SetDriveMode(DriveMode::Position));
    b.send(HostMsg::Enable);
    b.send(HostMsg::SetPoint(SetPoint::Position {
        angle_rad: 1.0,
        velocity_rad_s: 0.0,
        accel_rad_s2: 0.0,
        torque_ff_nm: 0.0,
    }));
    b.run_ms(1);
    assert!(b.last_current_a > 0.0, "a target ahead drives forwards");
    b.send(HostMsg::SetPoint(SetPoint::Position {
        angle_rad: -1.0,
        velocity_rad_s: 0.0,
        accel_rad_s2: 0.0,
        torque_ff_nm: 0.0,
    }));
    b.run_ms(1);
    assert!(b.last_current_a < 0.0, "a target behind drives backwards");
    // Angle limits clamp the target.
    b.send(HostMsg::SetPoint(SetPoint::Position {
        angle_rad: 100.0,
        velocity_rad_s: 0.0,
        accel_rad_s2: 0.0,
        torque_ff_nm: 0.0,
    }));
    let t = b.latest_telemetry();
    assert_ne!(t.status & status::LIMIT_CLAMPED, 0);
}

#[test]
fn a_second_estop_raises_no_second_fault_message() {
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::EStop);
    let first = b.run_ms(1);
    b.send(HostMsg::EStop);
    let second = b.run_ms(1);
    let faults = |m: &[DeviceMsg]| {
        m.iter()
            .filter(|m| matches!(m, DeviceMsg::Fault { .. }))
            .count()
    };
    assert_eq!(faults(&first), 1);
    assert_eq!(faults(&second), 0);
}

#[test]
fn commands_for_missing_hardware_are_unsupported() {
    let mut cfg = config();
    cfg.flags = capability::SIMULATED;
    let mut b = Bench::new();
    b.dev = Device::new(cfg, motor_config()).expect("a valid configuration");
    b.handshake();
    for msg in [
        HostMsg::SetDriveMode(DriveMode::Position),
        HostMsg::TareTorque,
        HostMsg::SetClutch {
            engaged: true,
            torque_nm: 5.0,
        },
        HostMsg::SetServoGains(config().default_gains),
    ] {
        let seq = b.send(msg);
        assert_eq!(
            b.reply_to(seq),
            DeviceMsg::Reject {
                seq,
                reason: RejectReason::Unsupported
            },
            "{msg:?}"
        );
    }
}

/// A torque set point is kept for the set-point timeout (5 ms here), then
/// the device holds the motor where it is, starting from the last torque
/// (no jump), says so in the status, and lets go as soon as a new set
/// point arrives. The watchdog still disables the drive at 50 ms.
#[test]
fn a_stale_torque_set_point_becomes_a_position_hold() {
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::Enable);
    b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 3.0 }));
    b.run_ms(4);
    assert!(
        (b.last_current_a - 3.0 / 0.6).abs() < T_LSB_A,
        "fresh: applied"
    );
    // The host goes quiet; a heartbeat feeds the watchdog but is no set point.
    b.send(HostMsg::Heartbeat { host_time_us: 0 });
    b.run_ms(2);
    let held_a = b.last_current_a;
    assert!(
        (held_a - 3.0 / 0.6).abs() < 0.05,
        "taken over without a jump: {held_a} A"
    );
    let t = b.latest_telemetry();
    assert_ne!(t.status & status::SETPOINT_STALE, 0, "stale is reported");
    assert_eq!(b.dev.stats().setpoint_timeouts, 1);
    // Held: the motor pushed past its hold angle is pushed back.
    b.motor.angle_rad += 0.05;
    b.run_ms(2);
    assert!(
        b.last_current_a < held_a - 1.0,
        "the hold pushes back: {} A",
        b.last_current_a
    );
    // A new set point is applied at once and clears the flag.
    b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: -2.0 }));
    b.run_ms(1);
    assert!((b.last_current_a + 2.0 / 0.6).abs() < T_LSB_A);
    let t = b.latest_telemetry();
    assert_eq!(t.status & status::SETPOINT_STALE, 0);
    assert_eq!(t.state, DriveState::Enabled);
}

#[test]
fn motor_mode_is_entered_on_enable_and_left_on_disable_fault_and_estop() {
    let mut b = Bench::new();
    b.handshake();
    assert!(!b.in_motor_mode);
    b.requests.clear();
    b.send(HostMsg::Enable);
    b.run_ms(2);
    assert_eq!(b.requests[0], MotorRequest::EnterMotorMode);
    assert!(b.in_motor_mode);
    assert_ne!(b.latest_telemetry().status & status::MOTOR_MODE, 0);

    b.send(HostMsg::Disable);
    b.run_ms(1);
    assert!(!b.in_motor_mode, "Disable sends the exit frame");
    assert_eq!(b.latest_telemetry().status & status::MOTOR_MODE, 0);

    b.send(HostMsg::Enable);
    b.run_ms(1);
    assert!(b.in_motor_mode);
    b.send(HostMsg::EStop);
    b.run_ms(1);
    assert!(!b.in_motor_mode, "e-stop sends the exit frame");

    b.send(HostMsg::ClearFault);
    b.send(HostMsg::Enable);
    b.run_ms(1);
    assert!(b.in_motor_mode);
    b.inputs.torque_raw_nm = 23.0;
    b.run_ms(1);
    assert_eq!(b.dev.state(), DriveState::Fault);
    assert!(!b.in_motor_mode, "a fault sends the exit frame");
    // Out of motor mode the device polls with zero-gain, zero-torque commands.
    let last = *b.requests.last().expect("a frame every tick");
    match last {
        MotorRequest::Command(c) => {
            assert_eq!(c.kp_nm_per_rad, 0.0);
            assert_eq!(c.kd_nm_s_per_rad, 0.0);
            assert!(c.t_ff_nm.abs() <= 0.5 * T_LSB_A * 0.6 + 1e-6, "{c:?}");
        }
        other => panic!("expected a zero-torque poll, got {other:?}"),
    }
}

#[test]
fn a_motor_that_stops_replying_is_a_fault_within_a_few_ticks() {
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::Enable);
    b.run_ms(5);
    assert_eq!(b.dev.state(), DriveState::Enabled);
    b.motor_silent = true;
    // reply_timeout_ticks = 3: the fourth silent tick raises the fault.
    b.requests.clear();
    for _ in 0..3 {
        b.now_us += 500;
        b.dev.tick(
            b.now_us,
            &Inputs {
                motor: None,
                ..b.inputs
            },
        );
    }
    assert_eq!(
        b.dev.state(),
        DriveState::Enabled,
        "three misses are tolerated"
    );
    b.now_us += 500;
    let o = b.dev.tick(
        b.now_us,
        &Inputs {
            motor: None,
            ..b.inputs
        },
    );
    assert_eq!(b.dev.state(), DriveState::Fault);
    assert_ne!(b.dev.faults() & fault::MOTOR_COMM, 0);
    assert_eq!(o.motor, MotorRequest::ExitMotorMode);
    // While the motor stays silent, Enable is refused.
    b.send(HostMsg::ClearFault);
    let seq = b.send(HostMsg::Enable);
    match b.reply_to(seq) {
        DeviceMsg::Reject { reason, .. } => assert_eq!(reason, RejectReason::MotorOffline),
        DeviceMsg::Ack { .. } => assert_ne!(
            b.dev.state(),
            DriveState::Enabled,
            "a silent motor must not stay enabled"
        ),
        other => panic!("unexpected {other:?}"),
    }
}

#[test]
fn enable_is_refused_before_the_motor_has_answered() {
    let mut b = Bench::new();
    b.motor_silent = true;
    b.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION,
    });
    let seq = b.send(HostMsg::Enable);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::MotorOffline
        }
    );
}

#[test]
fn motor_pd_strategy_sends_the_target_and_gains_and_carries_the_residual() {
    // (The motor sits at the target, so the velocity-limited approach is
    // already there.)
    let mut cfg = config();
    cfg.lower_loop = LowerLoop::MotorPd;
    let mut b = Bench::with(cfg);
    b.handshake();
    let target_rad = 0.123_456;
    b.motor.angle_rad = target_rad;
    b.run_ms(1);
    b.send(HostMsg::SetDriveMode(DriveMode::Position));
    b.send(HostMsg::Enable);
    b.run_ms(1);
    b.send(HostMsg::SetPoint(SetPoint::Position {
        angle_rad: target_rad,
        velocity_rad_s: 0.0,
        accel_rad_s2: 0.0,
        torque_ff_nm: 0.0,
    }));
    b.run_ms(1);
    let c = match *b.requests.last().expect("frames") {
        MotorRequest::Command(c) => c,
        other => panic!("expected a command, got {other:?}"),
    };
    let g = config().default_gains;
    assert!((c.kp_nm_per_rad - g.vel_kp_nm_s_per_rad * g.pos_kp_per_s).abs() < 1e-4);
    assert!((c.kd_nm_s_per_rad - g.vel_kp_nm_s_per_rad).abs() < 1e-6);
    assert_eq!(c.p_des_rad, target_rad);
    // Packed and decoded as the driver does, the command applies ~0 at the
    // target although p_des alone is 2.9 mrad coarse: the residual rides in
    // t_ff.
    let lim = motor_config().limits;
    let p_lsb_rad = lim.p_rad.lsb(mit::POSITION_BITS);
    let (pu, _) = mit::float_to_uint(target_rad, lim.p_rad, mit::POSITION_BITS);
    let p_q = mit::uint_to_float(pu, lim.p_rad, mit::POSITION_BITS);
    assert!(
        (p_q - target_rad).abs() > 0.05 * p_lsb_rad,
        "test target sits between codes"
    );
    let applied_nm = b.last_current_a * 0.6;
    let t_lsb_nm = lim.t_nm.lsb(mit::TORQUE_BITS);
    let kp_lsb = lim.kp_nm_per_rad.lsb(mit::KP_BITS);
    assert!(
        applied_nm.abs() <= 0.5 * t_lsb_nm + kp_lsb * p_lsb_rad,
        "at the target the motor applies {applied_nm} N·m (without the residual: {})",
        c.kp_nm_per_rad * (p_q - target_rad)
    );
}

#[test]
fn motor_pd_strategy_approaches_a_far_target_at_the_velocity_limit() {
    let mut cfg = config();
    cfg.lower_loop = LowerLoop::MotorPd;
    let mut b = Bench::with(cfg);
    b.handshake();
    b.send(HostMsg::SetDriveMode(DriveMode::Position));
    b.send(HostMsg::Enable);
    b.run_ms(1);
    b.send(HostMsg::SetPoint(SetPoint::Position {
        angle_rad: 5.0,
        velocity_rad_s: 0.0,
        accel_rad_s2: 0.0,
        torque_ff_nm: 0.0,
    }));
    b.requests.clear();
    b.run_ms(10);
    let dt_s = 1.0 / cfg.servo_rate_hz as f32;
    let mut prev = 0.0f32;
    for r in &b.requests {
        let MotorRequest::Command(c) = r else {
            panic!("commands while enabled, got {r:?}")
        };
        assert!(
            c.p_des_rad - prev <= cfg.velocity_limit_rad_s * dt_s * 1.0001,
            "p_des moves {} per tick",
            c.p_des_rad - prev
        );
        assert!(
            (c.v_des_rad_s - cfg.velocity_limit_rad_s).abs() < 1e-3,
            "{c:?}"
        );
        prev = c.p_des_rad;
    }
    assert!(
        (prev - 20.0 * 0.01).abs() < 1e-3,
        "10 ms at 20 rad/s: {prev}"
    );
}

#[test]
fn zero_motor_sends_the_set_zero_frame_only_while_disabled() {
    let mut b = Bench::new();
    b.handshake();
    b.requests.clear();
    let seq = b.send(HostMsg::ZeroMotor);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });
    assert_eq!(
        b.requests
            .iter()
            .filter(|r| **r == MotorRequest::SetZero)
            .count(),
        1,
        "one set-zero frame"
    );
    b.send(HostMsg::Enable);
    b.run_ms(1);
    let seq = b.send(HostMsg::ZeroMotor);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NotDisabled
        }
    );
}

// ---------------------------------------------------------------------------
// Safety rules (ARCHITECTURE.md, "Safety"). Each of these failed before its
// fix.

#[test]
fn a_tare_under_load_is_refused_and_the_trip_acts_on_the_raw_reading() {
    let mut b = Bench::new();
    b.handshake();
    // 10 N·m held on the shaft is not a zero offset.
    b.inputs.torque_raw_nm = 10.0;
    b.run_ms(100);
    let seq = b.send(HostMsg::TareTorque);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::OutOfRange
        }
    );
    assert!((b.latest_telemetry().torque_nm - 10.0).abs() < 1e-3);
    // A real offset (0.8 N·m, under tare_max_nm = 1) is taken.
    b.inputs.torque_raw_nm = 0.8;
    b.run_ms(100);
    let seq = b.send(HostMsg::TareTorque);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });
    // 22.5 N·m raw is 21.7 tared, under the 22 N·m trip; the raw reading
    // still trips.
    b.send(HostMsg::Enable);
    b.inputs.torque_raw_nm = 22.5;
    b.send(HostMsg::Heartbeat { host_time_us: 0 });
    b.run_ms(1);
    assert_eq!(b.dev.state(), DriveState::Fault);
    assert_ne!(b.dev.faults() & fault::OVER_TORQUE, 0);
}

#[test]
fn a_nan_reading_trips_and_does_not_poison_the_velocity_observer() {
    for poison in 0..3 {
        let mut b = Bench::new();
        b.handshake();
        b.send(HostMsg::Enable);
        b.run_ms(5);
        assert_eq!(b.dev.state(), DriveState::Enabled);
        match poison {
            0 => b.inputs.torque_raw_nm = f32::NAN,
            1 => b.inputs.shaft_angle_rad = f32::NAN,
            _ => b.motor.velocity_rad_s = f32::NAN,
        }
        b.send(HostMsg::Heartbeat { host_time_us: 0 });
        b.run_ms(1);
        assert_eq!(b.dev.state(), DriveState::Fault, "poison {poison}");
        assert_ne!(b.dev.faults() & fault::NOT_FINITE, 0, "poison {poison}");
        assert_eq!(b.last_current_a, 0.0, "poison {poison}");
        b.inputs.torque_raw_nm = 0.0;
        b.inputs.shaft_angle_rad = 0.5;
        b.motor.velocity_rad_s = 0.0;
        let t = b.latest_telemetry();
        assert!(
            t.shaft_velocity_rad_s.is_finite()
                && t.torque_nm.is_finite()
                && t.motor_velocity_rad_s.is_finite(),
            "poison {poison}: {t:?}"
        );
    }
}

#[test]
fn configurations_that_would_panic_or_never_trip_are_refused() {
    type Spoil = fn(&mut DeviceConfig);
    let spoils: [(&str, Spoil); 9] = [
        ("angle_min_rad / angle_max_rad", |c| c.angle_min_rad = 20.0),
        ("angle_min_rad / angle_max_rad", |c| {
            c.angle_max_rad = f32::NAN
        }),
        ("torque_limit_nm", |c| c.torque_limit_nm = f32::NAN),
        ("torque_limit_nm", |c| c.torque_limit_nm = -1.0),
        ("torque_trip_nm", |c| c.torque_trip_nm = f32::INFINITY),
        ("tare_max_nm", |c| c.tare_max_nm = 30.0),
        ("velocity_limit_rad_s", |c| c.velocity_limit_rad_s = 0.0),
        ("telemetry_rate_hz", |c| c.telemetry_rate_hz = 5000),
        ("default_gains", |c| {
            c.default_gains.vel_ki_nm_per_rad = f32::NAN
        }),
    ];
    for (field, spoil) in spoils {
        let mut cfg = config();
        spoil(&mut cfg);
        match Device::new(cfg, motor_config()) {
            Err(e) => {
                assert_eq!(e.field, field);
                assert!(e.to_string().contains(field), "{e}");
            }
            Ok(_) => panic!("{field}: an invalid configuration was accepted"),
        }
    }
    assert!(Device::new(config(), motor_config()).is_ok());
}

#[test]
fn a_host_of_another_protocol_version_does_not_complete_the_handshake() {
    let mut b = Bench::new();
    b.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION + 1,
    });
    let msgs = b.run_ms(5);
    // It is told our version, and nothing else flows.
    assert!(
        msgs.iter().any(
            |m| matches!(m, DeviceMsg::HelloReply(r) if r.protocol_version == PROTOCOL_VERSION)
        )
    );
    assert!(!msgs.iter().any(|m| matches!(m, DeviceMsg::Telemetry(_))));
    let seq = b.send(HostMsg::Enable);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NoHandshake
        }
    );
    // A connected host is dropped by a Hello of another version.
    b.handshake();
    b.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION.wrapping_sub(1),
    });
    let seq = b.send(HostMsg::Enable);
    assert_eq!(
        b.reply_to(seq),
        DeviceMsg::Reject {
            seq,
            reason: RejectReason::NoHandshake
        }
    );
}

#[test]
fn a_clock_that_goes_backwards_does_not_hold_off_the_watchdog() {
    let mut b = Bench::new();
    b.run_ms(1100);
    b.handshake();
    b.send(HostMsg::Enable);
    b.send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 2.0 }));
    b.run_ms(1);
    assert!(b.last_current_a > 0.0);
    // The clock jumps back by a second and runs on from there; the host is
    // silent.
    b.now_us -= 1_000_000;
    b.run_ms(60);
    assert_eq!(
        b.dev.state(),
        DriveState::Fault,
        "60 ms of servo ticks is past the 50 ms watchdog"
    );
    assert_ne!(b.dev.faults() & fault::WATCHDOG, 0);
    assert_eq!(b.last_current_a, 0.0);
    assert!(b.dev.stats().clock_backwards > 0);
}

#[test]
fn estop_and_disable_are_taken_without_a_handshake_and_after_a_watchdog_trip() {
    // Before any handshake.
    let mut b = Bench::new();
    let seq = b.send(HostMsg::EStop);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });
    assert_eq!(b.dev.state(), DriveState::EStop);
    let seq = b.send(HostMsg::Disable);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });

    // After the watchdog dropped the handshake.
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::Enable);
    b.run_ms(60);
    assert_ne!(b.dev.faults() & fault::WATCHDOG, 0);
    let seq = b.send(HostMsg::EStop);
    assert_eq!(b.reply_to(seq), DeviceMsg::Ack { seq });
    assert_eq!(b.dev.state(), DriveState::EStop);
    assert_ne!(b.dev.faults() & fault::ESTOP, 0);
}

#[test]
fn leaving_the_angle_range_or_overspeeding_trips_the_drive() {
    // The test configuration: angle -7..14 rad with a 0.5 rad margin,
    // velocity limit 20 rad/s (trip above 30).
    let cases: [(f32, f32, u16); 4] = [
        (14.6, 0.0, fault::ANGLE_LIMIT),
        (-7.6, 0.0, fault::ANGLE_LIMIT),
        (0.0, 30.5, fault::OVER_VELOCITY),
        (0.0, f32::INFINITY, fault::NOT_FINITE),
    ];
    for (angle_rad, velocity_rad_s, bit) in cases {
        let mut b = Bench::new();
        b.handshake();
        b.send(HostMsg::Enable);
        // Within the margin and below 1.5x: no trip.
        b.motor.angle_rad = 14.4;
        b.motor.velocity_rad_s = 29.5;
        b.send(HostMsg::Heartbeat { host_time_us: 0 });
        b.run_ms(2);
        assert_eq!(b.dev.state(), DriveState::Enabled);
        b.motor.angle_rad = angle_rad;
        b.motor.velocity_rad_s = velocity_rad_s;
        b.send(HostMsg::Heartbeat { host_time_us: 0 });
        b.run_ms(1);
        assert_eq!(
            b.dev.state(),
            DriveState::Fault,
            "{angle_rad} rad, {velocity_rad_s} rad/s"
        );
        assert_ne!(
            b.dev.faults() & bit,
            0,
            "{angle_rad} rad, {velocity_rad_s} rad/s"
        );
        assert_eq!(b.last_current_a, 0.0);
    }
}

#[test]
fn the_handshake_reports_the_boards_reset_cause_and_counters() {
    let mut b = Bench::new();
    let reply = |b: &mut Bench| {
        b.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        b.run_ms(1)
            .into_iter()
            .find_map(|m| match m {
                DeviceMsg::HelloReply(r) => Some(r.board),
                _ => None,
            })
            .expect("a handshake reply")
    };
    assert_eq!(reply(&mut b), loadrig_proto::BoardHealth::POWER_ON);
    let health = loadrig_proto::BoardHealth {
        reset_cause: loadrig_proto::ResetCause::Watchdog,
        boots: 3,
        watchdog_resets: 2,
        tick_overruns: 0,
        tick_overruns_previous_boot: 12,
        tick_cycles_max: 15_000,
        tick_cycles_max_previous_boot: 40_100,
    };
    b.dev.set_board_health(health);
    assert_eq!(reply(&mut b), health, "the present figures at every Hello");
}

/// The torque the motor applies, fresh and after the set point went stale,
/// for a position set point at the motor's angle with this torque
/// feed-forward.
/// A bench enabled in position mode, holding the motor's angle (0.2 rad)
/// with `torque_ff_nm` of torque feed-forward.
fn holding_in_position(cfg: DeviceConfig, torque_ff_nm: f32) -> Bench {
    let mut b = Bench::with(cfg);
    b.handshake();
    b.motor.angle_rad = 0.2;
    b.run_ms(1);
    b.send(HostMsg::SetDriveMode(DriveMode::Position));
    b.send(HostMsg::Enable);
    b.run_ms(1);
    b.send(HostMsg::SetPoint(SetPoint::Position {
        angle_rad: 0.2,
        velocity_rad_s: 0.0,
        accel_rad_s2: 0.0,
        torque_ff_nm,
    }));
    b
}

fn applied_with_torque_feed_forward(lower_loop: LowerLoop, torque_ff_nm: f32) -> (f32, f32) {
    let mut cfg = config();
    cfg.lower_loop = lower_loop;
    let mut b = holding_in_position(cfg, torque_ff_nm);
    b.run_ms(2);
    let fresh_nm = b.last_current_a * 0.6;
    // The host goes quiet: the hold keeps the load.
    b.send(HostMsg::Heartbeat { host_time_us: 0 });
    b.run_ms(8);
    let t = b.latest_telemetry();
    assert_ne!(
        t.status & status::SETPOINT_STALE,
        0,
        "the set point went stale"
    );
    (fresh_nm, b.last_current_a * 0.6)
}

#[test]
fn a_position_set_points_torque_feed_forward_is_applied_and_kept_while_stale() {
    let t_lsb_nm = motor_config().limits.t_nm.lsb(mit::TORQUE_BITS);
    for lower_loop in [LowerLoop::MotorPd, LowerLoop::Cascade] {
        let (fresh0, stale0) = applied_with_torque_feed_forward(lower_loop, 0.0);
        let (fresh, stale) = applied_with_torque_feed_forward(lower_loop, 4.0);
        assert!(
            (fresh - fresh0 - 4.0).abs() <= 1.01 * t_lsb_nm,
            "{lower_loop:?}: fresh {fresh} N·m with 4 N·m feed-forward, {fresh0} without"
        );
        assert!(
            (stale - stale0 - 4.0).abs() <= 1.01 * t_lsb_nm,
            "{lower_loop:?}: stale {stale} N·m with 4 N·m feed-forward, {stale0} without"
        );
    }
    // Clamped into the torque limit, and said so.
    let mut b = Bench::new();
    b.handshake();
    b.send(HostMsg::SetDriveMode(DriveMode::Position));
    b.send(HostMsg::Enable);
    b.run_ms(1);
    b.send(HostMsg::SetPoint(SetPoint::Position {
        angle_rad: 0.0,
        velocity_rad_s: 0.0,
        accel_rad_s2: 0.0,
        torque_ff_nm: 1.0e3,
    }));
    b.run_ms(1);
    let t = b.latest_telemetry();
    assert_ne!(t.status & status::LIMIT_CLAMPED, 0, "the clamp is reported");
    assert!(b.last_current_a * 0.6 <= config().torque_limit_nm + t_lsb_nm);
}

/// The motor torques of the last `n` ticks of a hold at the motor's angle
/// in position mode, with the position loops' dither at `dither_nm`.
fn held_torques_nm(lower_loop: LowerLoop, dither_nm: f32, n: usize) -> Vec<f32> {
    let mut cfg = config();
    cfg.lower_loop = lower_loop;
    cfg.default_gains.dither_nm = dither_nm;
    let mut b = holding_in_position(cfg, 1.0);
    b.run_ms(4);
    let all = &b.currents_a;
    all[all.len() - n..].iter().map(|a| a * 0.6).collect()
}

#[test]
fn the_position_loops_dither_flips_its_sign_every_tick_around_the_undithered_torque() {
    let t_lsb_nm = motor_config().limits.t_nm.lsb(mit::TORQUE_BITS);
    for lower_loop in [LowerLoop::MotorPd, LowerLoop::Cascade] {
        let plain = held_torques_nm(lower_loop, 0.0, 6);
        let dithered = held_torques_nm(lower_loop, 0.25, 6);
        for (i, (d, p)) in dithered.iter().zip(&plain).enumerate() {
            assert!(
                ((d - p).abs() - 0.25).abs() <= 2.0 * t_lsb_nm,
                "{lower_loop:?} tick {i}: {d} N·m dithered, {p} N·m without"
            );
        }
        for (i, w) in dithered.windows(2).zip(plain.windows(2)).enumerate() {
            let (d, p) = w;
            let step = (d[1] - p[1]) - (d[0] - p[0]);
            assert!(
                (step.abs() - 0.5).abs() <= 4.0 * t_lsb_nm,
                "{lower_loop:?}: the dither flips between ticks {i} and {}: {d:?} against {p:?}",
                i + 1
            );
        }
    }
}

#[test]
fn a_dither_that_is_negative_not_finite_or_above_the_torque_limit_is_refused() {
    let limit = config().torque_limit_nm;
    let mut cfg = config();
    cfg.default_gains.dither_nm = limit + 1.0;
    assert!(
        Device::new(cfg, motor_config()).is_err(),
        "a default dither above the torque limit is a configuration error"
    );
    let mut b = Bench::new();
    b.handshake();
    for (dither_nm, want) in [
        (limit + 0.5, RejectReason::OutOfRange),
        (-0.1, RejectReason::OutOfRange),
        (f32::NAN, RejectReason::NotFinite),
    ] {
        let mut g = config().default_gains;
        g.dither_nm = dither_nm;
        let seq = b.send(HostMsg::SetServoGains(g));
        match b.reply_to(seq) {
            DeviceMsg::Reject { reason, .. } => assert_eq!(reason, want, "dither {dither_nm}"),
            other => panic!("dither {dither_nm} N·m was not refused: {other:?}"),
        }
    }
    let mut g = config().default_gains;
    g.dither_nm = limit;
    let seq = b.send(HostMsg::SetServoGains(g));
    assert!(
        matches!(b.reply_to(seq), DeviceMsg::Ack { .. }),
        "a dither at the limit is taken"
    );
}
