//! The motor exchange's timing and the mode frames (enter, exit, set zero)
//! against the simulated HT04 and its bus: every reply is one tick old when
//! it is used, and a mode frame the driver loses is sent again until the
//! driver's replies confirm it.

use loadrig_device::CanFrame;
use loadrig_device::mit::{self, Command, Reply};
use loadrig_proto::{
    Decoder, DeviceMsg, DriveMode, HostFrame, HostMsg, PROTOCOL_VERSION, SetPoint, Telemetry,
    encode_frame_vec, status,
};
use loadrig_sim::can::BusConfig;
use loadrig_sim::{CanBus, Direction, MechanicalState, SimConfig, SimRig};

struct Host {
    rig: SimRig,
    seq: u32,
    rx: Decoder<DeviceMsg>,
    last: Option<Telemetry>,
}

impl Host {
    fn new() -> Self {
        let rig = SimRig::new(&SimConfig::ht04(), 5).expect("rig");
        let mut h = Self {
            rig,
            seq: 0,
            rx: Decoder::new(),
            last: None,
        };
        h.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        h.run_ms(2);
        h
    }

    fn send(&mut self, msg: HostMsg) {
        self.seq += 1;
        let bytes = encode_frame_vec(&HostFrame { seq: self.seq, msg }).expect("frame fits");
        self.rig.host_write(&bytes);
    }

    /// Run `ms` with a heartbeat every millisecond (the watchdog stays fed).
    fn run_ms(&mut self, ms: u64) {
        for _ in 0..ms {
            self.send(HostMsg::Heartbeat { host_time_us: 0 });
            let until = self.rig.now_us() + 1_000;
            self.rig.run_until_us(until);
            let last = &mut self.last;
            self.rx.feed(&self.rig.take_output(), |m| {
                if let Ok(DeviceMsg::Telemetry(t)) = m {
                    *last = Some(t);
                }
            });
        }
    }

    fn motor_mode_shown(&self) -> bool {
        self.last.expect("telemetry").status & status::MOTOR_MODE != 0
    }
}

fn is_enter(f: &CanFrame) -> bool {
    f.payload() == mit::ENTER_MOTOR_MODE
}
fn is_exit(f: &CanFrame) -> bool {
    f.payload() == mit::EXIT_MOTOR_MODE
}
fn is_zero(f: &CanFrame) -> bool {
    f.payload() == mit::SET_ZERO
}

#[test]
fn every_reply_is_read_on_the_tick_after_its_command_with_a_constant_age() {
    let mut h = Host::new();
    h.rig.log_can(true);
    h.send(HostMsg::SetDriveMode(DriveMode::Position));
    h.send(HostMsg::Enable);
    for _ in 0..200 {
        h.send(HostMsg::SetPoint(SetPoint::Position {
            angle_rad: 0.2,
            velocity_rad_s: 0.0,
            accel_rad_s2: 0.0,
            torque_ff_nm: 0.0,
        }));
        h.run_ms(1);
    }
    let period_s = h.rig.servo_period_us() as f64 * 1e-6;
    let log: Vec<_> = h.rig.drain_can_log().collect();
    // The driver samples its state when a command arrives; the firmware
    // reads the reply at the first tick after the reply's end.
    let mut ages_us = Vec::new();
    for pair in log.windows(2) {
        let (cmd, reply) = (&pair[0], &pair[1]);
        if cmd.direction != Direction::ToMotor || reply.direction != Direction::FromMotor {
            continue;
        }
        // Queued at the start of a tick, as the firmware now sends.
        let phase_s = cmd.queued_s / period_s - (cmd.queued_s / period_s).round();
        assert!(phase_s.abs() < 1e-6, "queued at {} s", cmd.queued_s);
        let read_s = (reply.t_s / period_s).ceil() * period_s;
        assert!(
            read_s - cmd.queued_s <= period_s + 1e-9,
            "reply at {} s for a command queued at {} s: read a tick late",
            reply.t_s,
            cmd.queued_s
        );
        ages_us.push((read_s - cmd.t_s) * 1e6);
    }
    assert!(ages_us.len() > 350, "{} exchanges", ages_us.len());
    let min = ages_us.iter().copied().fold(f64::INFINITY, f64::min);
    let max = ages_us.iter().copied().fold(0.0, f64::max);
    println!(
        "feedback age at use, command sent at the tick's start: {min:.0}-{max:.0} µs over {} exchanges",
        ages_us.len()
    );
    // An 8-byte command is 111-135 bits: the age varies by its stuffing only.
    assert!(max - min <= 25.0, "{min}-{max} µs");
    assert!(min > 300.0 && max < 400.0, "{min}-{max} µs");
}

/// The late send this replaced, on the same bus model: the command queued
/// after the tick's soft-float work (150-250 µs into the period, more when
/// an interrupt delays the tick), its reply read at the next tick if in by
/// then, else one tick later.
#[test]
fn a_command_sent_late_in_the_tick_makes_the_feedback_age_jump_by_a_period() {
    let cfg = SimConfig::ht04();
    let period_s = 1.0 / f64::from(cfg.device.servo_rate_hz);
    let limits = cfg.driver.limits();
    let mut ages_us = Vec::new();
    for (k, send_at_us) in (150..=300).step_by(10).enumerate() {
        // Commands and replies of varied content (their stuffing differs).
        let c = Command {
            p_des_rad: 0.37 * k as f32,
            v_des_rad_s: -1.3 * k as f32,
            kp_nm_per_rad: 60.0,
            kd_nm_s_per_rad: 1.0,
            t_ff_nm: 0.1 * k as f32,
        };
        let r = Reply {
            motor_id: cfg.driver.motor_id,
            position_rad: 0.37 * k as f32,
            velocity_rad_s: 0.5,
            torque_nm: 0.2,
        };
        let mut bus = CanBus::new(BusConfig::from(cfg.bus));
        let queued_s = f64::from(send_at_us) * 1e-6;
        let cmd = CanFrame::new(
            u16::from(cfg.driver.motor_id),
            &mit::pack_command(&c, &limits).expect("finite").data,
        );
        assert!(bus.transmit_from_device(queued_s, cmd));
        let reply = CanFrame::new(cfg.driver.reply_id, &mit::pack_reply(&r, &limits));
        let mut arrived_s = None;
        let mut reply_end_s = None;
        bus.advance(1.0, |bus, bf| match bf.direction {
            Direction::ToMotor => {
                arrived_s = Some(bf.t_s);
                bus.transmit_from_motor(bf.t_s + cfg.driver.reply_delay_s, reply);
            }
            Direction::FromMotor => reply_end_s = Some(bf.t_s),
        });
        let (arrived_s, end_s) = (arrived_s.expect("sent"), reply_end_s.expect("answered"));
        let read_s = if end_s <= period_s {
            period_s
        } else {
            2.0 * period_s
        };
        ages_us.push((send_at_us, (read_s - arrived_s) * 1e6));
    }
    println!("feedback age at use, command sent late (send µs, age µs): {ages_us:?}");
    // Within the 150-250 µs of soft-float the age follows the tick's length.
    let within: Vec<f64> = ages_us
        .iter()
        .filter(|(t, _)| *t <= 250)
        .map(|(_, a)| *a)
        .collect();
    let spread_us = within.iter().copied().fold(0.0, f64::max)
        - within.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(spread_us > 80.0, "{ages_us:?}");
    // A little later and the reply misses the next tick's read: one period more.
    let late = ages_us.iter().filter(|(_, a)| *a > 500.0).count();
    assert!(late > 0, "{ages_us:?}");
    let first_late = ages_us.iter().find(|(_, a)| *a > 500.0).map(|(t, _)| *t);
    println!("replies miss the next tick's read from a send at {first_late:?} µs on");
}

#[test]
fn a_lost_enter_frame_is_sent_again_and_motor_mode_shows_only_once_entered() {
    let mut h = Host::new();
    h.rig.log_can(true);
    h.rig.drop_to_motor(is_enter, 3);
    h.send(HostMsg::Enable);
    h.run_ms(2);
    assert!(
        !h.rig.motor().in_motor_mode(),
        "the driver lost the enter frames"
    );
    assert!(
        !h.motor_mode_shown(),
        "MOTOR_MODE is not claimed before the driver entered"
    );
    h.run_ms(8);
    assert_eq!(h.rig.drops_left(), 0);
    assert!(h.rig.motor().in_motor_mode());
    assert!(h.motor_mode_shown());
    let enters = h.rig.drain_can_log().filter(|f| is_enter(&f.frame)).count();
    assert_eq!(enters, 4, "three lost, the fourth taken, no more");
    assert_eq!(h.rig.motor_stats().enters, 1);
    assert_eq!(h.rig.device().stats().mode_frame_repeats, 3);
}

#[test]
fn a_lost_exit_frame_is_sent_again_until_the_driver_has_left_motor_mode() {
    let mut h = Host::new();
    h.send(HostMsg::Enable);
    h.run_ms(5);
    assert!(h.rig.motor().in_motor_mode());
    h.rig.drop_to_motor(is_exit, 2);
    h.send(HostMsg::Disable);
    h.run_ms(1);
    assert!(
        h.rig.motor().in_motor_mode(),
        "the driver lost the exit frames"
    );
    assert!(
        h.motor_mode_shown(),
        "MOTOR_MODE clears only on the exit's reply"
    );
    h.run_ms(4);
    assert!(!h.rig.motor().in_motor_mode());
    assert!(!h.motor_mode_shown());
    // Left on the repeated exit frame, well before the driver's CAN timeout.
    let s = h.rig.motor_stats();
    assert_eq!((s.exits, s.can_timeouts), (1, 0), "{s:?}");
}

#[test]
fn a_lost_set_zero_frame_is_sent_again_until_the_angle_reads_zero() {
    let mut h = Host::new();
    h.rig.physics_mut().set_mechanical_state(MechanicalState {
        motor_angle_rad: 0.8,
        motor_velocity_rad_s: 0.0,
        shaft_angle_rad: 0.8,
        shaft_velocity_rad_s: 0.0,
    });
    h.run_ms(2);
    let before = h.last.expect("telemetry").motor_angle_rad;
    assert!((before - 0.8).abs() < 0.01, "{before}");
    h.rig.log_can(true);
    h.rig.drop_to_motor(is_zero, 2);
    h.send(HostMsg::ZeroMotor);
    h.run_ms(10);
    let zeros = h.rig.drain_can_log().filter(|f| is_zero(&f.frame)).count();
    assert_eq!(zeros, 3, "two lost, the third applied");
    assert_eq!(h.rig.motor_stats().zeroings, 1);
    let after = h.last.expect("telemetry").motor_angle_rad;
    assert!(after.abs() < 0.006, "{after}");
    assert_eq!(h.rig.device().stats().zero_failures, 0);
}
