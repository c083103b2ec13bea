//! The core's safety rules with a clock advanced by hand: no thread, no
//! port, no sleep. The device is played by hand-made telemetry frames and
//! acknowledgements; every frame the core sends is kept and looked at.

use std::sync::Arc;
use std::sync::mpsc::{Receiver, sync_channel};
use std::time::{Duration, Instant};

use loadrig_control::Chain;
use loadrig_link::{Backoff, LinkError, LinkStats};
use loadrig_proto::{
    Capabilities, DeviceMsg, DriveMode, DriveState, FirmwareVersion, HandshakeReply, HostMsg,
    PROTOCOL_VERSION, RejectReason, SetPoint, Telemetry, capability, fault, status,
};
use loadrig_record::{FileAttachment, Record};

use super::super::command::{CommandError, CoreCommand};
use super::super::config::{ArcLower, ControlMode, SessionConfig};
use super::super::state::{EventKind, LiveSample, SessionEvent, SessionState};
use super::{
    Connected, CoreConfig, Drive, Input, LinkSink, Phase, PublishSink, RecordSink, SessionCore,
};
use crate::gains::GainSets;
use crate::ident::{IdentArm, IdentStep};

/// What the core did.
#[derive(Default)]
struct TestIo {
    sent: Vec<(u32, HostMsg)>,
    seq: u32,
    events: Vec<SessionEvent>,
    records: usize,
    recording: bool,
    /// The next send fails (the link broke).
    fail_sends: bool,
    stats: Option<LinkStats>,
    /// Telemetry frames handed to the frame sink.
    frames: Vec<u32>,
}

impl TestIo {
    fn count(&self, f: impl Fn(&HostMsg) -> bool) -> usize {
        self.sent.iter().filter(|(_, m)| f(m)).count()
    }

    fn seq_of(&self, f: impl Fn(&HostMsg) -> bool) -> u32 {
        self.sent
            .iter()
            .rev()
            .find(|(_, m)| f(m))
            .map(|(s, _)| *s)
            .expect("the core sent it")
    }

    fn has_event(&self, kind: EventKind, text: &str) -> bool {
        self.events
            .iter()
            .any(|e| e.kind == kind && e.detail.contains(text))
    }
}

impl LinkSink for TestIo {
    fn send(&mut self, msg: HostMsg) -> Result<u32, LinkError> {
        if self.fail_sends {
            return Err(LinkError::Lost { silent_for_ms: 250 });
        }
        self.seq += 1;
        self.sent.push((self.seq, msg));
        Ok(self.seq)
    }

    fn link_stats(&mut self) -> Option<LinkStats> {
        self.stats
    }
}

impl RecordSink for TestIo {
    fn recording(&self) -> bool {
        self.recording
    }

    fn record(&mut self, _record: Record) {
        self.records += 1;
    }

    fn attach(&mut self, _a: FileAttachment) -> Result<(), String> {
        Ok(())
    }
}

impl PublishSink for TestIo {
    fn event(&mut self, event: SessionEvent) -> bool {
        self.events.push(event);
        true
    }

    fn live(&mut self, _sample: LiveSample) -> bool {
        true
    }

    fn frame(&mut self, telemetry: &Telemetry) {
        self.frames.push(telemetry.seq);
    }
}

fn handshake() -> HandshakeReply {
    HandshakeReply {
        protocol_version: PROTOCOL_VERSION,
        firmware: FirmwareVersion {
            major: 0,
            minor: 1,
            patch: 0,
        },
        device_id: 0x1234,
        capabilities: Capabilities {
            telemetry_rate_hz: 1000,
            max_telemetry_rate_hz: 2000,
            servo_rate_hz: 2000,
            watchdog_ms: 50,
            torque_limit_nm: 12.0,
            torque_trip_nm: 20.0,
            angle_min_rad: -10.0,
            angle_max_rad: 10.0,
            velocity_limit_rad_s: 20.0,
            clutch_max_nm: 25.0,
            flags: capability::TORQUE_SENSOR | capability::CLUTCH | capability::SERVO_LOOPS,
        },
        board: loadrig_proto::BoardHealth::POWER_ON,
    }
}

/// The clock, the core and its world.
struct Bench {
    t0: Instant,
    now: Instant,
    core: SessionCore,
    io: TestIo,
    frame: Telemetry,
}

impl Bench {
    fn new(mode: ControlMode) -> Bench {
        let gains = GainSets::shipped().expect("shipped gains");
        let s = SessionConfig::new(mode, gains);
        let chain_config = mode.chain_config(&gains);
        let chain = Chain::new(&chain_config).expect("chain");
        let t0 = Instant::now();
        let config = CoreConfig {
            mode,
            gains,
            backoff: Backoff::default(),
            auto_reconnect: true,
            angle_motion: s.angle_motion,
            torque_slew_nm_per_s: s.torque_slew_nm_per_s,
            ack_timeout: Duration::from_millis(500),
            require_recording: true,
            catch_up: false,
            external_target: false,
        };
        let core = SessionCore::new(t0, config, chain_config, chain);
        Bench {
            t0,
            now: t0,
            core,
            io: TestIo {
                recording: true,
                ..TestIo::default()
            },
            frame: Telemetry {
                time_us: 0,
                seq: 0,
                motor_angle_rad: 0.0,
                shaft_angle_rad: 0.0,
                motor_velocity_rad_s: 0.0,
                shaft_velocity_rad_s: 0.0,
                torque_nm: 0.0,
                current_a: 0.0,
                state: DriveState::Disabled,
                mode: DriveMode::Position,
                faults: 0,
                status: status::HANDSHAKE_DONE,
                last_setpoint_seq: 0,
            },
        }
    }

    fn input(&mut self, input: Input<'_>) {
        self.core.handle(self.now, input, &mut self.io);
    }

    fn advance(&mut self, d: Duration) {
        self.now += d;
    }

    /// One telemetry frame 1 ms after the last.
    fn frame(&mut self) {
        self.advance(Duration::from_millis(1));
        self.frame.time_us = self.now.duration_since(self.t0).as_micros() as u64;
        self.frame.seq += 1;
        let f = self.frame;
        self.input(Input::Telemetry {
            newest: f,
            stale: &[],
            external: None,
        });
        self.input(Input::Tick);
    }

    fn frames(&mut self, n: usize) {
        for _ in 0..n {
            self.frame();
        }
    }

    /// The device acknowledges every command it was sent since `from`.
    fn ack_all(&mut self, from: usize) {
        let seqs: Vec<u32> = self.io.sent[from..].iter().map(|(s, _)| *s).collect();
        for seq in seqs {
            self.input(Input::Device(DeviceMsg::Ack { seq }));
        }
    }

    fn command(&mut self, c: CoreCommand) -> Receiver<Result<(), CommandError>> {
        let (tx, rx) = sync_channel(1);
        self.input(Input::Command(c, Some(tx)));
        rx
    }

    /// Connected, drive mode acknowledged, one frame in.
    fn connect(&mut self) {
        let n = self.io.sent.len();
        self.input(Input::Connected(Connected {
            handshake: handshake(),
            port: Arc::from("test"),
            reconnect: false,
            reply: None,
            note: String::new(),
        }));
        self.ack_all(n);
        self.frame();
    }

    /// Armed in a position mode (the device acknowledged Enable).
    fn arm(&mut self) {
        let n = self.io.sent.len();
        let rx = self.command(CoreCommand::Arm);
        assert!(self.core.is_arming(), "arming");
        self.ack_all(n);
        assert_eq!(rx.try_recv().expect("answered"), Ok(()));
        self.frame.state = DriveState::Enabled;
        self.frame();
        assert!(self.core.is_armed());
    }
}

#[test]
fn an_unconfirmed_estop_is_sent_again_every_20_ms_until_the_device_shows_it() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.arm();
    b.input(Input::Command(CoreCommand::EStop, None));
    assert!(!b.core.is_armed());
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::EStop)), 1);
    // The device does not show it: one resend per 20 ms of frames.
    b.frame.state = DriveState::Disabled;
    b.frames(19);
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::EStop)), 1, "not yet");
    b.frames(1);
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::EStop)), 2, "at 20 ms");
    b.frames(40);
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::EStop)), 4, "at 60 ms");
    assert_eq!(b.core.counters().estop_resends, 3);
    // Now it shows it: confirmed, no more resends.
    b.frame.state = DriveState::EStop;
    b.frame.faults = fault::ESTOP;
    b.frames(100);
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::EStop)), 4);
    assert!(b.io.has_event(EventKind::EStop, "confirms"));
    assert_eq!(b.core.state(), SessionState::Faulted);
    // Arming is refused while latched.
    let rx = b.command(CoreCommand::Arm);
    assert_eq!(
        rx.try_recv().expect("answered"),
        Err(CommandError::EStopLatched)
    );
}

#[test]
fn an_enable_or_clear_fault_acknowledged_after_an_estop_arms_nothing_and_clears_nothing() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    let rx = b.command(CoreCommand::Arm);
    let enable = b.io.seq_of(|m| matches!(m, HostMsg::Enable));
    b.input(Input::Command(CoreCommand::EStop, None));
    assert_eq!(
        rx.try_recv().expect("answered"),
        Err(CommandError::EStopLatched)
    );
    // The Enable's ack arrives late: nothing arms.
    b.input(Input::Device(DeviceMsg::Ack { seq: enable }));
    b.frame();
    assert!(!b.core.drive_wanted());
    assert!(b.core.estop_latched());

    // A ClearFault sent, then an e-stop before its ack: the latch stays.
    b.frame.state = DriveState::EStop;
    b.frame();
    let rx = b.command(CoreCommand::ClearFault);
    let clear = b.io.seq_of(|m| matches!(m, HostMsg::ClearFault));
    b.input(Input::Command(CoreCommand::EStop, None));
    assert_eq!(
        rx.try_recv().expect("answered"),
        Err(CommandError::EStopLatched)
    );
    b.input(Input::Device(DeviceMsg::Ack { seq: clear }));
    assert!(
        b.core.estop_latched(),
        "a late ClearFault ack undid the latch"
    );
}

#[test]
fn an_acknowledgement_that_does_not_come_is_an_error_after_the_timeout_and_arming_ends() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    let rx = b.command(CoreCommand::Arm);
    assert!(b.core.is_arming());
    b.frames(499);
    assert!(rx.try_recv().is_err(), "not answered before the timeout");
    assert!(b.core.is_arming());
    b.frames(1);
    assert_eq!(
        rx.try_recv().expect("answered"),
        Err(CommandError::NoAnswer {
            command: "arm",
            timeout_ms: 500
        })
    );
    assert!(matches!(b.core.phase(), Phase::Linked(Drive::Disarmed)));
}

#[test]
fn arming_needs_fresh_telemetry_and_a_link_that_spoils_few_frames() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.advance(Duration::from_millis(101));
    let rx = b.command(CoreCommand::Arm);
    assert!(
        matches!(rx.try_recv(), Ok(Err(CommandError::NotReady { reason })) if reason.contains("no telemetry for 101 ms")),
    );
    b.frame();
    // 1000 frames, 200 of them spoilt, over the last second.
    let mut stats = LinkStats::default();
    b.io.stats = Some(stats);
    b.frames(100);
    stats.rx_frames = 800;
    stats.crc_errors = 200;
    stats.decode.crc = 200;
    b.io.stats = Some(stats);
    let rx = b.command(CoreCommand::Arm);
    assert!(
        matches!(rx.try_recv(), Ok(Err(CommandError::NotReady { reason })) if reason.contains("spoilt")),
    );
    assert!(!b.core.drive_wanted());
}

#[test]
fn a_drive_enabled_without_consent_is_disabled_at_most_every_50_ms() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.frame.state = DriveState::Enabled;
    let disables = |b: &Bench| b.io.count(|m| matches!(m, HostMsg::Disable));
    b.frame();
    assert_eq!(disables(&b), 1, "at once");
    b.frames(49);
    assert_eq!(disables(&b), 1, "not again within 50 ms");
    b.frames(1);
    assert_eq!(disables(&b), 2, "again at 50 ms");
    b.frames(50);
    assert_eq!(disables(&b), 3, "and at 100 ms");
}

#[test]
fn torque_loading_arms_only_with_the_clutch_engaged_and_the_transducer_tared() {
    let mut b = Bench::new(ControlMode::TorqueArc {
        lower: ArcLower::Device,
    });
    b.connect();
    let rx = b.command(CoreCommand::Arm);
    assert!(
        matches!(rx.try_recv(), Ok(Err(CommandError::NotReady { reason })) if reason.contains("clutch"))
    );
    let n = b.io.sent.len();
    let _ = b.command(CoreCommand::SetClutch {
        engaged: true,
        torque_nm: 5.0,
    });
    b.ack_all(n);
    b.frame.status |= status::CLUTCH_ENGAGED;
    b.frame();
    let rx = b.command(CoreCommand::Arm);
    assert!(
        matches!(rx.try_recv(), Ok(Err(CommandError::NotReady { reason })) if reason.contains("tared"))
    );
    let n = b.io.sent.len();
    let _ = b.command(CoreCommand::Tare);
    b.ack_all(n);
    b.frame();
    b.arm();
    // Releasing the clutch under torque loading is refused.
    let rx = b.command(CoreCommand::SetClutch {
        engaged: false,
        torque_nm: 0.0,
    });
    assert!(matches!(
        rx.try_recv(),
        Ok(Err(CommandError::MustDisarm { .. }))
    ));
}

#[test]
fn a_refused_set_point_while_armed_disarms_and_says_why() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.arm();
    let sp = b.io.seq_of(|m| matches!(m, HostMsg::SetPoint(_)));
    b.input(Input::Device(DeviceMsg::Reject {
        seq: sp,
        reason: RejectReason::NotEnabled,
    }));
    assert!(!b.core.is_armed());
    assert_eq!(b.core.counters().setpoint_rejects, 1);
    assert!(b.io.has_event(EventKind::Disarm, "refused set point"));
    assert!(matches!(b.io.sent.last(), Some((_, HostMsg::Disable))));
}

#[test]
fn a_recording_that_fails_while_armed_disarms_and_arming_waits_for_a_new_one() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.arm();
    b.input(Input::RecordingFailed("disk full".into()));
    assert!(!b.core.drive_wanted());
    assert!(b.io.has_event(EventKind::Disarm, "unrecorded"));
    b.frame();
    let rx = b.command(CoreCommand::Arm);
    assert!(
        matches!(rx.try_recv(), Ok(Err(CommandError::NotReady { reason })) if reason.contains("disk full"))
    );
    b.core.recording_started();
    b.frame();
    b.arm();
}

#[test]
fn a_lost_link_disarms_and_reconnects_after_the_backoff_until_an_error_needs_a_person() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.arm();
    b.io.fail_sends = true;
    b.frame();
    assert_eq!(b.core.state(), SessionState::LinkLost);
    assert!(b.io.has_event(EventKind::Disarm, "link lost"));
    let backoff = Backoff::default();
    assert!(
        !b.core
            .reconnect_due(b.now + backoff.delay(1) - Duration::from_millis(1))
    );
    assert!(b.core.reconnect_due(b.now + backoff.delay(1)));
    // Two failed attempts: the wait grows.
    b.io.fail_sends = false;
    let timeout = LinkError::HandshakeTimeout {
        port: "test".into(),
        timeout_ms: 500,
        bytes_received: 0,
        frames_ok: 0,
        decode_errors: 0,
        hint: "test",
    };
    for attempt in 1..=2 {
        b.advance(backoff.delay(attempt));
        b.input(Input::Connecting {
            reconnect: true,
            port: "test".into(),
        });
        assert_eq!(b.core.state(), SessionState::Reconnecting { attempt });
        b.input(Input::ConnectFailed {
            error: &timeout,
            reconnect: true,
        });
        assert_eq!(
            b.core.reconnect_at(),
            Some(b.now + backoff.delay(attempt)),
            "attempt {attempt}"
        );
    }
    // A version mismatch will not go away by waiting.
    b.advance(backoff.delay(2));
    b.input(Input::Connecting {
        reconnect: true,
        port: "test".into(),
    });
    b.input(Input::ConnectFailed {
        error: &LinkError::VersionMismatch {
            device: PROTOCOL_VERSION + 1,
            host: PROTOCOL_VERSION,
        },
        reconnect: true,
    });
    assert_eq!(b.core.state(), SessionState::Disconnected);
    assert!(b.io.has_event(EventKind::Error, "gave up"));
}

#[test]
fn a_watchdog_trip_found_at_connect_is_shown_not_cleared() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.frame.state = DriveState::Fault;
    b.frame.faults = fault::WATCHDOG;
    b.connect();
    assert!(b.io.has_event(EventKind::Fault, "watchdog"));
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::ClearFault)), 0);
    assert_eq!(b.core.state(), SessionState::Faulted);
}

// ------------------------------------------------------------ identification

fn ident(drive_mode: DriveMode, max_torque_nm: f64) -> IdentArm {
    IdentArm {
        drive_mode,
        max_torque_nm,
        max_velocity_rad_s: 6.0,
    }
}

impl Bench {
    /// Ask for an identification run; the answer (None: not yet).
    fn arm_ident(&mut self, arm: IdentArm) -> Receiver<Result<(), CommandError>> {
        self.command(CoreCommand::ArmIdentification(arm))
    }

    /// An identification run armed: acknowledged, and a frame showing the
    /// drive enabled in motor mode.
    fn identify(&mut self, arm: IdentArm) {
        let n = self.io.sent.len();
        let rx = self.arm_ident(arm);
        self.ack_all(n);
        assert_eq!(rx.try_recv().expect("answered"), Ok(()));
        self.frame.state = DriveState::Enabled;
        self.frame.mode = arm.drive_mode;
        self.frame.status |= status::MOTOR_MODE;
        self.frame();
        assert!(self.core.is_identifying());
    }

    fn ident_setpoint(&mut self, setpoint: SetPoint, offset: f64) {
        self.input(Input::IdentSetPoint(IdentStep::with_offset(
            setpoint, offset,
        )));
    }
}

#[test]
fn identification_arms_untared_with_the_clutch_released_once_motor_mode_shows_and_gives_the_mode_back()
 {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    let n = b.io.sent.len();
    let rx = b.arm_ident(ident(DriveMode::Velocity, 10.0));
    assert!(matches!(
        &b.io.sent[n..],
        [
            (_, HostMsg::SetDriveMode(DriveMode::Velocity)),
            (_, HostMsg::Enable)
        ]
    ));
    // Until the device acknowledges and shows motor mode, not armed.
    b.frame();
    assert!(!b.core.is_identifying());
    b.ack_all(n);
    assert_eq!(rx.try_recv().expect("answered"), Ok(()));
    b.frame.state = DriveState::Enabled;
    b.frame();
    assert!(
        !b.core.is_identifying(),
        "enabled, motor mode not shown yet"
    );
    b.frame.status |= status::MOTOR_MODE;
    b.frame();
    assert!(b.core.is_identifying());
    assert!(b.io.has_event(EventKind::Arm, "identification in Velocity mode"));
    // A normal arm is refused meanwhile, and torque loading's rule still
    // holds for it (no clutch, no tare).
    let rx = b.command(CoreCommand::Arm);
    assert!(matches!(
        rx.try_recv(),
        Ok(Err(CommandError::MustDisarm { .. }))
    ));
    // The client's set point goes out as given.
    b.ident_setpoint(
        SetPoint::Velocity {
            velocity_rad_s: 2.5,
        },
        0.0,
    );
    assert!(matches!(
        b.io.sent.last(),
        Some((_, HostMsg::SetPoint(SetPoint::Velocity { velocity_rad_s }))) if *velocity_rad_s == 2.5
    ));
    // Disarm ends it and gives the session's drive mode back (the PD's
    // output is a torque).
    let n = b.io.sent.len();
    b.input(Input::Command(CoreCommand::Disarm, None));
    assert!(
        matches!(
            &b.io.sent[n..],
            [
                (_, HostMsg::Disable),
                (_, HostMsg::SetDriveMode(DriveMode::Torque))
            ]
        ),
        "{:?}",
        &b.io.sent[n..]
    );
    assert!(!b.core.drive_wanted());
    // Nothing is sent for a set point after the run ended.
    let n = b.io.sent.len();
    b.ident_setpoint(
        SetPoint::Velocity {
            velocity_rad_s: 1.0,
        },
        0.0,
    );
    assert_eq!(b.io.sent.len(), n);
}

#[test]
fn identification_arming_is_refused_in_velocity_mode_while_the_clutch_is_engaged_or_when_it_holds_too_little()
 {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    let n = b.io.sent.len();
    let _ = b.command(CoreCommand::SetClutch {
        engaged: true,
        torque_nm: 5.0,
    });
    b.ack_all(n);
    b.frame.status |= status::CLUTCH_ENGAGED;
    b.frame();
    let rx = b.arm_ident(ident(DriveMode::Velocity, 4.0));
    assert!(
        matches!(rx.try_recv(), Ok(Err(CommandError::NotReady { reason })) if reason.contains("clutch released"))
    );
    // 5 N·m holds less than 1.2 × 10 N·m.
    let rx = b.arm_ident(ident(DriveMode::Torque, 10.0));
    assert!(
        matches!(rx.try_recv(), Ok(Err(CommandError::NotReady { reason })) if reason.contains("would slip"))
    );
    assert!(!b.core.drive_wanted());
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::Enable)), 0);
    // It holds 4 N·m: torque identification arms (untared).
    b.identify(ident(DriveMode::Torque, 4.0));
}

#[test]
fn identification_maxima_beyond_the_handshake_are_refused_before_anything_moves() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    // The handshake: torque limit 12 N·m, trip 20 N·m, velocity 20 rad/s.
    for (arm, what) in [
        (ident(DriveMode::Torque, 12.5), "torque limit"),
        (ident(DriveMode::Torque, f64::NAN), "positive"),
        (
            IdentArm {
                max_velocity_rad_s: 16.5,
                ..ident(DriveMode::Velocity, 5.0)
            },
            "80 %",
        ),
    ] {
        let rx = b.arm_ident(arm);
        assert!(
            matches!(rx.try_recv(), Ok(Err(CommandError::OutOfLimits(m))) if m.contains(what)),
            "{what}"
        );
    }
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::Enable)), 0);
}

#[test]
fn identification_set_points_beyond_the_maxima_disarm_with_the_offset_counted() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.identify(ident(DriveMode::Torque, 5.0));
    // 4 N·m and an offset of 0.5: 4.5 N·m goes out.
    b.ident_setpoint(SetPoint::Torque { torque_nm: 4.0 }, 0.5);
    assert!(matches!(
        b.io.sent.last(),
        Some((_, HostMsg::SetPoint(SetPoint::Torque { torque_nm }))) if *torque_nm == 4.5
    ));
    // 4 N·m and an offset of 1.5: beyond 5 N·m, nothing sent, disarmed.
    let n = b.io.sent.len();
    b.ident_setpoint(SetPoint::Torque { torque_nm: 4.0 }, 1.5);
    assert!(
        !b.io.sent[n..]
            .iter()
            .any(|(_, m)| matches!(m, HostMsg::SetPoint(_)))
    );
    assert!(matches!(b.io.sent[n], (_, HostMsg::Disable)));
    assert!(!b.core.drive_wanted());
    assert!(b.io.has_event(EventKind::Disarm, "exceeds the identification's maximum"));

    // A set point of another kind than the run's drive mode: refused too.
    b.frame.state = DriveState::Disabled;
    b.frame();
    b.identify(ident(DriveMode::Velocity, 5.0));
    let n = b.io.sent.len();
    b.ident_setpoint(SetPoint::Torque { torque_nm: 0.1 }, 0.0);
    assert!(matches!(b.io.sent[n], (_, HostMsg::Disable)));
    assert!(b.io.has_event(EventKind::Disarm, "does not fit"));
    // And a velocity beyond its maximum (6 rad/s).
    b.frame.state = DriveState::Disabled;
    b.frame();
    b.identify(ident(DriveMode::Velocity, 5.0));
    b.ident_setpoint(
        SetPoint::Velocity {
            velocity_rad_s: 6.5,
        },
        0.0,
    );
    assert!(!b.core.drive_wanted());
}

#[test]
fn the_estop_and_the_devices_watchdog_end_an_identification_run() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.identify(ident(DriveMode::Torque, 5.0));
    b.input(Input::Command(CoreCommand::EStop, None));
    assert!(!b.core.drive_wanted());
    assert_eq!(b.io.count(|m| matches!(m, HostMsg::EStop)), 1);
    let n = b.io.sent.len();
    b.ident_setpoint(SetPoint::Torque { torque_nm: 1.0 }, 0.0);
    assert_eq!(b.io.sent.len(), n, "no set point after the e-stop");
    let rx = b.arm_ident(ident(DriveMode::Torque, 5.0));
    assert_eq!(
        rx.try_recv().expect("answered"),
        Err(CommandError::EStopLatched)
    );

    // The device's watchdog trips during a run (its frames stopped coming
    // in time): the run ends, the session says so.
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    b.identify(ident(DriveMode::Velocity, 5.0));
    b.frame.state = DriveState::Fault;
    b.frame.faults = fault::WATCHDOG;
    b.frame();
    assert!(!b.core.is_identifying());
    assert!(!b.core.drive_wanted());
    assert!(b.io.has_event(EventKind::Fault, "watchdog"));
}

#[test]
fn an_identification_enable_that_is_not_acknowledged_ends_the_arming() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    let rx = b.arm_ident(ident(DriveMode::Torque, 5.0));
    assert!(b.core.drive_wanted());
    b.frames(500);
    assert!(matches!(
        rx.try_recv(),
        Ok(Err(CommandError::NoAnswer { .. }))
    ));
    assert!(!b.core.drive_wanted());
}

#[test]
fn every_telemetry_frame_reaches_the_frame_sink_and_notes_are_recorded_events() {
    let mut b = Bench::new(ControlMode::PositionPd);
    b.connect();
    let before = b.io.frames.len();
    b.frames(3);
    let mut stale = b.frame;
    stale.seq += 1;
    b.frame.seq += 1;
    let newest = b.frame;
    b.input(Input::Telemetry {
        newest,
        stale: &[stale],
        external: None,
    });
    let got = &b.io.frames[before..];
    assert_eq!(
        got.len(),
        5,
        "three frames, then a stale one and the newest"
    );
    assert_eq!(got[3], stale.seq);
    assert_eq!(got[4], newest.seq);
    let records = b.io.records;
    b.input(Input::Command(
        CoreCommand::Note("characterize: friction".into()),
        None,
    ));
    assert!(b.io.has_event(EventKind::Note, "characterize: friction"));
    assert!(b.io.records > records, "recorded");
}
