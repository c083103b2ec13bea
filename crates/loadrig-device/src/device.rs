//! Protocol handling, drive state machine, watchdog, limits and telemetry.

use loadrig_proto::{
    BoardHealth, Capabilities, DecodeStats, Decoder, DeviceMsg, DriveMode, DriveState,
    FirmwareVersion, HandshakeReply, HostFrame, HostMsg, MAX_FRAME_LEN, RejectReason, ServoGains,
    SetPoint, Telemetry, capability, encode_frame, fault, status,
};

use loadrig_mit::{Command, ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO};

use crate::board::MotorConfig;
use crate::servo::{ServoLoops, TrackingObserver};

/// Which loops close the position and velocity loops below the host.
/// Both are real options with the HT04.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LowerLoop {
    /// The motor's own PD on its rotor encoder at the driver's loop rate:
    /// the device sends `p_des, v_des, kp = Kv·Kp, kd = Kv` and
    /// `t_ff = J_ff·a + ∫ Ki·(v_ref − ω) + T_ff` (`T_ff` the set point's
    /// torque feed-forward) plus the position command's quantization
    /// residual `kp·(p_des − p_des_quantized)` and the dither
    /// (`ServoGains::dither_nm`, its sign flipped every tick).
    MotorPd,
    /// The cascade on the STM32 at the command rate on the motor's reported
    /// angle and velocity, sending torque only (`kp = kd = 0`), the set
    /// point's torque feed-forward and the dither added.
    Cascade,
}

/// Everything the firmware is configured with. Limits here are enforced
/// whatever the host sends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceConfig {
    /// Identifier reported in the handshake.
    pub device_id: u32,
    /// Firmware version reported in the handshake.
    pub firmware: FirmwareVersion,
    /// Protocol version this device speaks (only a test changes it).
    pub protocol_version: u16,
    /// Rate at which [`Device::tick`] is called.
    pub servo_rate_hz: u32,
    /// Telemetry rate at start-up, Hz (1..=`max_telemetry_rate_hz`; the host
    /// may change it).
    pub telemetry_rate_hz: u16,
    /// Highest telemetry rate a host may set, Hz.
    pub max_telemetry_rate_hz: u16,
    /// The drive is disabled when no valid host frame arrives for this long, ms.
    pub watchdog_ms: u16,
    /// A set point older than this (while enabled) is stale: the device
    /// holds the motor at its angle of that moment with its own position
    /// loop (torque and velocity modes) or drops the velocity and
    /// acceleration feed-forward, keeping the torque feed-forward (position
    /// mode) until the next set point; `status::SETPOINT_STALE` says so.
    /// 0 turns it off (a stale command is then kept until the watchdog).
    pub setpoint_timeout_us: u32,
    /// Torque command limit at the reducer output.
    pub torque_limit_nm: f32,
    /// |measured torque| above this latches `OVER_TORQUE`. It is checked on
    /// the tared reading and on the raw one, so a tare cannot move the trip.
    pub torque_trip_nm: f32,
    /// A tare is refused when the transducer reads more than this at rest:
    /// a larger reading means a load on the shaft, not the zero offset.
    pub tare_max_nm: f32,
    /// Allowed range of the reducer-output angle; position set points are
    /// clamped into it, leaving it by more than `angle_trip_margin_rad`
    /// latches `ANGLE_LIMIT`.
    pub angle_min_rad: f32,
    /// Upper end of the allowed reducer-output angle, rad (see `angle_min_rad`).
    pub angle_max_rad: f32,
    /// How far beyond the allowed angle range the output may go before
    /// `ANGLE_LIMIT` latches, rad (not negative).
    pub angle_trip_margin_rad: f32,
    /// Velocity set points are clamped to ±this; exceeding 1.5× latches
    /// `OVER_VELOCITY`.
    pub velocity_limit_rad_s: f32,
    /// Highest clutch set torque, N·m: the clutch's duty 1; a higher
    /// `SetClutch` is refused.
    pub clutch_max_nm: f32,
    /// Output-side torque per ampere (motor Kt times reducer ratio), to
    /// report the motor's torque as a current.
    pub torque_constant_nm_per_a: f32,
    /// Bandwidth of the shaft encoder's velocity estimator.
    pub velocity_observer_hz: f32,
    /// The lower loops' strategy.
    pub lower_loop: LowerLoop,
    /// Gains of the lower loops until the host sends `SetServoGains`.
    pub default_gains: ServoGains,
    /// Capability flags reported in the handshake.
    pub flags: u16,
}

/// A [`DeviceConfig`] value the device cannot run with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeviceConfigError {
    /// The setting, as named in [`DeviceConfig`].
    pub field: &'static str,
    /// What it must be.
    pub requirement: &'static str,
}

impl core::fmt::Display for DeviceConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "device setting `{}` must be {}: fix the firmware or rig configuration",
            self.field, self.requirement
        )
    }
}

impl DeviceConfig {
    /// Every setting the limits, the clamps and the timers rely on: finite,
    /// in order, non-zero where a division or a period needs it. (A NaN or
    /// an inverted range here would make `f32::clamp` panic in the servo
    /// tick, or a limit check never trip.)
    pub fn validate(&self) -> Result<(), DeviceConfigError> {
        fn need(
            ok: bool,
            field: &'static str,
            requirement: &'static str,
        ) -> Result<(), DeviceConfigError> {
            if ok {
                Ok(())
            } else {
                Err(DeviceConfigError { field, requirement })
            }
        }
        let positive = |x: f32| x.is_finite() && x > 0.0;
        let non_negative = |x: f32| x.is_finite() && x >= 0.0;
        need(
            (1..=100_000).contains(&self.servo_rate_hz),
            "servo_rate_hz",
            "between 1 and 100000 Hz",
        )?;
        need(
            self.max_telemetry_rate_hz > 0,
            "max_telemetry_rate_hz",
            "at least 1 Hz",
        )?;
        need(
            self.telemetry_rate_hz > 0 && self.telemetry_rate_hz <= self.max_telemetry_rate_hz,
            "telemetry_rate_hz",
            "between 1 Hz and max_telemetry_rate_hz",
        )?;
        need(self.watchdog_ms > 0, "watchdog_ms", "at least 1 ms")?;
        need(
            positive(self.torque_limit_nm),
            "torque_limit_nm",
            "finite and positive",
        )?;
        need(
            positive(self.torque_trip_nm),
            "torque_trip_nm",
            "finite and positive",
        )?;
        need(
            non_negative(self.tare_max_nm) && self.tare_max_nm < self.torque_trip_nm,
            "tare_max_nm",
            "finite, not negative and below torque_trip_nm",
        )?;
        need(
            self.angle_min_rad.is_finite()
                && self.angle_max_rad.is_finite()
                && self.angle_min_rad < self.angle_max_rad,
            "angle_min_rad / angle_max_rad",
            "finite with angle_min_rad < angle_max_rad",
        )?;
        need(
            non_negative(self.angle_trip_margin_rad),
            "angle_trip_margin_rad",
            "finite and not negative",
        )?;
        need(
            positive(self.velocity_limit_rad_s),
            "velocity_limit_rad_s",
            "finite and positive",
        )?;
        need(
            non_negative(self.clutch_max_nm),
            "clutch_max_nm",
            "finite and not negative",
        )?;
        need(
            non_negative(self.torque_constant_nm_per_a),
            "torque_constant_nm_per_a",
            "finite and not negative",
        )?;
        need(
            positive(self.velocity_observer_hz),
            "velocity_observer_hz",
            "finite and positive",
        )?;
        let g = &self.default_gains;
        need(
            [
                g.pos_kp_per_s,
                g.vel_kp_nm_s_per_rad,
                g.vel_ki_nm_per_rad,
                g.inertia_ff_kg_m2,
                g.dither_nm,
            ]
            .into_iter()
            .all(non_negative),
            "default_gains",
            "finite and not negative",
        )?;
        need(
            g.dither_nm <= self.torque_limit_nm,
            "default_gains.dither_nm",
            "at most torque_limit_nm",
        )?;
        Ok(())
    }
}

/// The motor's state from its latest reply, at the reducer output.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorFeedback {
    /// Reducer-output angle, rad (the motor's position / gear).
    pub angle_rad: f32,
    /// Reducer-output velocity, rad/s.
    pub velocity_rad_s: f32,
    /// Torque at the reducer output the driver reports, N·m.
    pub torque_nm: f32,
}

/// Readings for one servo tick, in SI units (the [`crate::Firmware`]
/// converts the raw codes and counts).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    /// The motor's reply received since the last tick, if any.
    pub motor: Option<MotorFeedback>,
    /// Shaft encoder, multi-turn.
    pub shaft_angle_rad: f32,
    /// Transducer reading before the tare offset.
    pub torque_raw_nm: f32,
    /// The transducer reading is at the end of its range and cannot be
    /// trusted (treated as an over-torque while enabled).
    pub torque_saturated: bool,
}

/// What the motor is sent this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MotorRequest {
    /// The enter-motor-mode frame ([`ENTER_MOTOR_MODE`]).
    EnterMotorMode,
    /// The exit-motor-mode frame ([`EXIT_MOTOR_MODE`]): the driver applies no torque.
    ExitMotorMode,
    /// The set-zero frame ([`SET_ZERO`]): the motor's present position becomes 0.
    SetZero,
    /// A command in the motor's units, as packed.
    Command(Command),
}

/// What the board applies after a tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outputs {
    /// The frame for the motor (one per tick).
    pub motor: MotorRequest,
    /// Its 8 data bytes.
    pub motor_frame: [u8; 8],
    /// The clutch is to be engaged (false: uncoupled).
    pub clutch_engaged: bool,
    /// The clutch's set torque, N·m (0..=`clutch_max_nm`; kept while released).
    pub clutch_torque_nm: f32,
    /// Duty of the clutch's set-torque PWM, 0-1 (0 when released).
    pub clutch_duty: f32,
}

/// Counters the device keeps.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DeviceStats {
    /// Frames and bytes decoded from the host, and the rejections.
    pub rx: DecodeStats,
    /// Host frame sequence gaps seen.
    pub host_seq_gaps: u64,
    /// Messages dropped because the transmit queue was full.
    pub tx_dropped: u64,
    /// Telemetry messages queued for the host.
    pub telemetry_sent: u64,
    /// Times the host watchdog expired and disabled the drive.
    pub watchdog_trips: u64,
    /// Times a set point went stale (see `DeviceConfig::setpoint_timeout_us`).
    pub setpoint_timeouts: u64,
    /// Motor replies taken.
    pub motor_replies: u64,
    /// Ticks on which no motor reply had arrived.
    pub motor_reply_misses: u64,
    /// Motor commands whose fields were clamped into the driver's ranges.
    pub motor_clamped: u64,
    /// Ticks or receptions whose time was earlier than the latest seen (a
    /// clock fault: the timers then count servo ticks instead).
    pub clock_backwards: u64,
    /// Ticks with a non-finite reading (the reading was not taken).
    pub non_finite_inputs: u64,
    /// Mode frames (enter, exit, set zero) sent again because the motor's
    /// reply to the previous one did not come (or a zero did not show).
    pub mode_frame_repeats: u64,
    /// Zero requests given up after `ZERO_ATTEMPTS` set-zero frames whose
    /// replies never read the angle as zero.
    pub zero_failures: u64,
}

/// Ticks from a frame's tick to the tick that reads its reply: the frame
/// [`Device::tick`] returns on tick k leaves at the start of tick k+1
/// ([`crate::Firmware::servo_tick`]) and its reply, within ~270 µs, is read
/// on tick k+2. A mode frame is sent again when its reply is not in by then.
pub const MODE_ANSWER_TICKS: u8 = 2;

/// Set-zero frames sent for one zero request before it is given up.
pub const ZERO_ATTEMPTS: u8 = 5;

/// A zero is confirmed when a reply after the set-zero frame reads the
/// motor's angle within this many LSBs of the position field of 0.
const ZERO_TOLERANCE_LSB: f32 = 4.0;

/// Which frame went to the motor on a tick (for matching its reply).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Sent {
    Nothing,
    Command,
    Mode(ModeFrame),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ModeFrame {
    Enter,
    Exit,
    Zero,
}

/// Messages the device can hold for the UART (about 2 KiB of the F103's 20 KiB RAM).
const TX_QUEUE: usize = 32;

/// A message waiting for the UART. A handshake reply waits without its
/// board health, which is filled in when it is encoded (the present
/// figures): a `DeviceMsg` slot would be 28 bytes larger, 0.9 KiB over
/// the queue.
#[derive(Debug, Clone, Copy)]
enum Queued {
    Hello {
        protocol_version: u16,
        firmware: FirmwareVersion,
        device_id: u32,
        capabilities: Capabilities,
    },
    Other(SmallMsg),
}

/// The device messages other than the handshake reply.
#[derive(Debug, Clone, Copy)]
enum SmallMsg {
    Telemetry(Telemetry),
    Ack { seq: u32 },
    Reject { seq: u32, reason: RejectReason },
    Fault { time_us: u64, faults: u16 },
    HeartbeatEcho { seq: u32, host_time_us: u64 },
}

impl Queued {
    fn of(msg: DeviceMsg) -> Self {
        match msg {
            DeviceMsg::HelloReply(r) => Queued::Hello {
                protocol_version: r.protocol_version,
                firmware: r.firmware,
                device_id: r.device_id,
                capabilities: r.capabilities,
            },
            DeviceMsg::Telemetry(t) => Queued::Other(SmallMsg::Telemetry(t)),
            DeviceMsg::Ack { seq } => Queued::Other(SmallMsg::Ack { seq }),
            DeviceMsg::Reject { seq, reason } => Queued::Other(SmallMsg::Reject { seq, reason }),
            DeviceMsg::Fault { time_us, faults } => {
                Queued::Other(SmallMsg::Fault { time_us, faults })
            }
            DeviceMsg::HeartbeatEcho { seq, host_time_us } => {
                Queued::Other(SmallMsg::HeartbeatEcho { seq, host_time_us })
            }
        }
    }

    fn message(self, board: BoardHealth) -> DeviceMsg {
        match self {
            Queued::Hello {
                protocol_version,
                firmware,
                device_id,
                capabilities,
            } => DeviceMsg::HelloReply(HandshakeReply {
                protocol_version,
                firmware,
                device_id,
                capabilities,
                board,
            }),
            Queued::Other(SmallMsg::Telemetry(t)) => DeviceMsg::Telemetry(t),
            Queued::Other(SmallMsg::Ack { seq }) => DeviceMsg::Ack { seq },
            Queued::Other(SmallMsg::Reject { seq, reason }) => DeviceMsg::Reject { seq, reason },
            Queued::Other(SmallMsg::Fault { time_us, faults }) => {
                DeviceMsg::Fault { time_us, faults }
            }
            Queued::Other(SmallMsg::HeartbeatEcho { seq, host_time_us }) => {
                DeviceMsg::HeartbeatEcho { seq, host_time_us }
            }
        }
    }
}

/// The device core. See the crate docs.
pub struct Device {
    cfg: DeviceConfig,
    stats: DeviceStats,
    now_us: u64,
    /// Servo period, µs.
    servo_period_us: u64,
    servo: ServoLoops,
    /// Servo period, s.
    dt_s: f32,
    /// What the board reports about its resets (sent with every handshake
    /// reply).
    board_health: BoardHealth,
    host: HostLink,
    drive: Drive,
    motor: MotorLink,
    sensors: Sensors,
    telemetry: TelemetrySchedule,
}

/// The link to the host: its decoder, the transmit queue, the handshake, and
/// the watchdog's and set points' sequence.
struct HostLink {
    decoder: Decoder<HostFrame>,
    tx: [Option<Queued>; TX_QUEUE],
    tx_head: usize,
    tx_len: usize,
    handshake_done: bool,
    /// Telemetry flows from the first handshake on.
    streaming: bool,
    last_host_frame_us: u64,
    /// Servo ticks since the last host frame: the watchdog trips on this or
    /// on the clock, whichever says later, so a clock that stops or goes
    /// backwards cannot hold it off.
    ticks_since_host_frame: u32,
    last_host_seq: Option<u32>,
    last_setpoint_seq: u32,
}

/// The drive: its state, mode, faults and status bits, the set point in force,
/// and the clutch.
struct Drive {
    state: DriveState,
    mode: DriveMode,
    faults: u16,
    status: u16,
    setpoint: SetPoint,
    /// When the last set point arrived (or the drive was enabled).
    last_setpoint_us: u64,
    /// Servo ticks since then (as for the watchdog).
    ticks_since_setpoint: u32,
    /// Motor angle held while the set point is stale.
    stale_hold_rad: f32,
    /// The motor PD's position command: follows the set point at no more
    /// than the velocity limit (None: start from the motor's angle).
    pd_ref_rad: Option<f32>,
    torque_cmd_nm: f32,
    clutch_engaged: bool,
    clutch_torque_nm: f32,
}

/// The motor over CAN: its settings, what it last reported, and the mode and
/// zero frames in flight.
struct MotorLink {
    motor_cfg: MotorConfig,
    /// The motor has answered since power-up.
    motor_seen: bool,
    ticks_since_reply: u32,
    /// The motor's reply to an enter frame came, and none to an exit frame
    /// since: the driver is in motor mode.
    motor_mode: bool,
    /// An enter frame may have reached the driver since its last confirmed
    /// exit: exit frames go out (repeated) until one is answered.
    exit_needed: bool,
    zero_requested: bool,
    /// Set-zero frames sent for the present zero request.
    zero_attempts: u8,
    /// Ticks left to see the angle read zero after a set-zero frame was
    /// answered (0: not checking).
    zero_verify_ticks: u8,
    /// The mode frame waited for and the ticks since it was sent.
    mode_wait: Option<(ModeFrame, u8)>,
    /// The frames of the last two ticks, newest first: a reply read on this
    /// tick answers `sent[1]` (see [`MODE_ANSWER_TICKS`]).
    sent: [Sent; 2],
    motor_angle_rad: f32,
    motor_velocity_rad_s: f32,
    motor_torque_nm: f32,
    /// Half an LSB of the motor's torque field.
    t_half_lsb_nm: f32,
}

/// The shaft encoder's observer and the torque transducer's readings and tare.
struct Sensors {
    shaft_obs: TrackingObserver,
    shaft_angle_rad: f32,
    torque_raw_nm: f32,
    torque_saturated: bool,
    torque_filtered_raw_nm: f32,
    tare_nm: f32,
}

/// When telemetry goes out, and its sequence number.
struct TelemetrySchedule {
    telemetry_period_us: u64,
    next_telemetry_us: u64,
    /// Start the telemetry grid at the next tick (after a handshake).
    telemetry_restart: bool,
    telemetry_seq: u32,
}

impl Device {
    /// A device with firmware settings `cfg` commanding the motor `motor`.
    /// Refuses settings that would make a limit, a clamp or a timer
    /// meaningless ([`DeviceConfig::validate`]).
    pub fn new(cfg: DeviceConfig, motor: MotorConfig) -> Result<Self, DeviceConfigError> {
        cfg.validate()?;
        let dt = 1.0 / cfg.servo_rate_hz.max(1) as f32;
        Ok(Self {
            stats: DeviceStats::default(),
            now_us: 0,
            servo_period_us: 1_000_000 / u64::from(cfg.servo_rate_hz.max(1)),
            servo: ServoLoops::new(cfg.default_gains),
            dt_s: dt,
            board_health: BoardHealth::POWER_ON,
            host: HostLink {
                decoder: Decoder::new(),
                tx: [None; TX_QUEUE],
                tx_head: 0,
                tx_len: 0,
                handshake_done: false,
                streaming: false,
                last_host_frame_us: 0,
                ticks_since_host_frame: 0,
                last_host_seq: None,
                last_setpoint_seq: 0,
            },
            drive: Drive {
                state: DriveState::Disabled,
                mode: DriveMode::Torque,
                faults: 0,
                status: 0,
                setpoint: SetPoint::Torque { torque_nm: 0.0 },
                last_setpoint_us: 0,
                ticks_since_setpoint: 0,
                stale_hold_rad: 0.0,
                pd_ref_rad: None,
                torque_cmd_nm: 0.0,
                clutch_engaged: false,
                clutch_torque_nm: 0.0,
            },
            motor: MotorLink {
                motor_cfg: motor,
                motor_seen: false,
                ticks_since_reply: 0,
                motor_mode: false,
                exit_needed: false,
                zero_requested: false,
                zero_attempts: 0,
                zero_verify_ticks: 0,
                mode_wait: None,
                sent: [Sent::Nothing; 2],
                motor_angle_rad: 0.0,
                motor_velocity_rad_s: 0.0,
                motor_torque_nm: 0.0,
                t_half_lsb_nm: 0.5 * motor.limits.t_nm.lsb(loadrig_mit::TORQUE_BITS),
            },
            sensors: Sensors {
                shaft_obs: TrackingObserver::new(cfg.velocity_observer_hz, dt),
                shaft_angle_rad: 0.0,
                torque_raw_nm: 0.0,
                torque_saturated: false,
                torque_filtered_raw_nm: 0.0,
                tare_nm: 0.0,
            },
            telemetry: TelemetrySchedule {
                telemetry_period_us: period_us(cfg.telemetry_rate_hz),
                next_telemetry_us: 0,
                telemetry_restart: false,
                telemetry_seq: 0,
            },
            cfg,
        })
    }

    /// The settings the device was made with.
    pub fn config(&self) -> &DeviceConfig {
        &self.cfg
    }

    /// State of the drive now.
    pub fn state(&self) -> DriveState {
        self.drive.state
    }

    /// Drive mode the set points are taken in.
    pub fn mode(&self) -> DriveMode {
        self.drive.mode
    }

    /// Faults latched now, one bit per [`fault`] flag.
    pub fn faults(&self) -> u16 {
        self.drive.faults
    }

    /// Counters since creation, the host decoder's included.
    pub fn stats(&self) -> DeviceStats {
        DeviceStats {
            rx: *self.host.decoder.stats(),
            ..self.stats
        }
    }

    /// The capabilities reported in the handshake.
    pub fn capabilities(&self) -> Capabilities {
        Capabilities {
            telemetry_rate_hz: (1_000_000 / self.telemetry.telemetry_period_us.max(1)) as u16,
            max_telemetry_rate_hz: self.cfg.max_telemetry_rate_hz,
            servo_rate_hz: self.cfg.servo_rate_hz,
            watchdog_ms: self.cfg.watchdog_ms,
            torque_limit_nm: self.cfg.torque_limit_nm,
            torque_trip_nm: self.cfg.torque_trip_nm,
            angle_min_rad: self.cfg.angle_min_rad,
            angle_max_rad: self.cfg.angle_max_rad,
            velocity_limit_rad_s: self.cfg.velocity_limit_rad_s,
            clutch_max_nm: self.cfg.clutch_max_nm,
            flags: self.cfg.flags,
        }
    }

    /// Bytes from the UART, received at `now_us`.
    pub fn receive(&mut self, now_us: u64, bytes: &[u8]) {
        self.advance_clock(now_us);
        let mut rest = bytes;
        while let Some(result) = self.host.decoder.pull(&mut rest) {
            if let Ok(frame) = result {
                self.handle(frame);
            }
        }
    }

    /// The motor's configuration.
    pub fn motor_config(&self) -> &MotorConfig {
        &self.motor.motor_cfg
    }

    /// The board's reset cause and counters, for the next handshake replies
    /// (the board keeps them across resets; see `BoardHealth`).
    pub fn set_board_health(&mut self, health: BoardHealth) {
        self.board_health = health;
    }

    /// The board could not queue the frame the previous [`Device::tick`]
    /// returned (bus busy, off or not running): no reply will answer it.
    /// Called before the next tick.
    pub fn motor_frame_not_sent(&mut self) {
        self.motor.sent[0] = Sent::Nothing;
    }

    /// The driver is in motor mode: the motor answered an enter frame and no
    /// exit frame since (what `status::MOTOR_MODE` reports).
    pub fn motor_mode(&self) -> bool {
        self.motor.motor_mode
    }

    /// One servo tick at `now_us` with fresh readings; returns what to apply.
    pub fn tick(&mut self, now_us: u64, inputs: &Inputs) -> Outputs {
        let dt_s = self.dt_s;
        self.advance_clock(now_us);
        self.host.ticks_since_host_frame = self.host.ticks_since_host_frame.saturating_add(1);
        self.drive.ticks_since_setpoint = self.drive.ticks_since_setpoint.saturating_add(1);
        let finite = inputs.shaft_angle_rad.is_finite()
            && inputs.torque_raw_nm.is_finite()
            && inputs.motor.is_none_or(|m| {
                m.angle_rad.is_finite() && m.velocity_rad_s.is_finite() && m.torque_nm.is_finite()
            });
        if !finite {
            // A reading that is not a number is a sensor or conversion
            // fault: latch it and keep the previous readings, so that the
            // observers and filters are not poisoned.
            self.stats.non_finite_inputs += 1;
            self.raise(fault::NOT_FINITE);
        }
        // A reply this tick answers the frame of two ticks ago.
        let answered = match (inputs.motor, self.motor.sent[1]) {
            (Some(_), Sent::Mode(f)) => Some(f),
            _ => None,
        };
        match inputs.motor.filter(|_| finite) {
            Some(m) => {
                self.motor.motor_seen = true;
                self.motor.ticks_since_reply = 0;
                self.stats.motor_replies += 1;
                self.motor.motor_angle_rad = m.angle_rad;
                self.motor.motor_velocity_rad_s = m.velocity_rad_s;
                self.motor.motor_torque_nm = m.torque_nm;
            }
            None => {
                self.motor.ticks_since_reply = self.motor.ticks_since_reply.saturating_add(1);
                self.stats.motor_reply_misses += 1;
            }
        }
        self.sensors.torque_saturated = inputs.torque_saturated;
        if finite {
            self.sensors.shaft_angle_rad = inputs.shaft_angle_rad;
            self.sensors.torque_raw_nm = inputs.torque_raw_nm;
            // ~10 ms low-pass of the raw torque, used by the tare.
            let a = (dt_s / 0.01).min(1.0);
            self.sensors.torque_filtered_raw_nm +=
                a * (inputs.torque_raw_nm - self.sensors.torque_filtered_raw_nm);
            self.sensors.shaft_obs.update(inputs.shaft_angle_rad, dt_s);
        }

        if self.motor_silent() {
            self.raise(fault::MOTOR_COMM);
        }
        self.check_watchdog();
        self.check_limits(self.motor.motor_velocity_rad_s);

        self.confirm(answered, inputs.motor.is_some() && finite);
        let mut request = self.motor_request(dt_s);
        let frame = match self.pack(&mut request) {
            Some(frame) => frame,
            None => {
                // Not finite: never send it; leave motor mode instead.
                self.raise(fault::NOT_FINITE);
                request = MotorRequest::ExitMotorMode;
                self.motor.exit_needed = true;
                self.motor.mode_wait = Some((ModeFrame::Exit, 1));
                EXIT_MOTOR_MODE
            }
        };
        let sent = match request {
            MotorRequest::Command(_) => Sent::Command,
            MotorRequest::EnterMotorMode => Sent::Mode(ModeFrame::Enter),
            MotorRequest::ExitMotorMode => Sent::Mode(ModeFrame::Exit),
            MotorRequest::SetZero => Sent::Mode(ModeFrame::Zero),
        };
        self.motor.sent = [sent, self.motor.sent[0]];
        if self.motor.motor_mode {
            self.drive.status |= status::MOTOR_MODE;
        } else {
            self.drive.status &= !status::MOTOR_MODE;
        }

        if core::mem::take(&mut self.telemetry.telemetry_restart) {
            self.telemetry.next_telemetry_us = self.now_us;
        }
        if self.host.streaming && self.now_us >= self.telemetry.next_telemetry_us {
            self.send_telemetry();
            // Keep the schedule on a fixed grid; skip missed slots.
            self.telemetry.next_telemetry_us += self.telemetry.telemetry_period_us;
            if self.telemetry.next_telemetry_us <= self.now_us {
                self.telemetry.next_telemetry_us = self.now_us + self.telemetry.telemetry_period_us;
            }
        }

        let max = self.cfg.clutch_max_nm;
        let clutch_duty = if self.drive.clutch_engaged && max > 0.0 {
            (self.drive.clutch_torque_nm / max).clamp(0.0, 1.0)
        } else {
            0.0
        };
        Outputs {
            motor: request,
            motor_frame: frame,
            clutch_engaged: self.drive.clutch_engaged,
            clutch_torque_nm: self.drive.clutch_torque_nm,
            clutch_duty,
        }
    }

    /// What the motor's reply to a mode frame confirms (`answered`), and
    /// the check that a zero shows in the replies (`fresh`: this tick's
    /// reply was taken).
    fn confirm(&mut self, answered: Option<ModeFrame>, fresh: bool) {
        match answered {
            Some(ModeFrame::Enter)
                if self.drive.state == DriveState::Enabled && !self.motor.motor_mode =>
            {
                self.motor.motor_mode = true;
                self.servo.reset();
                self.drive.pd_ref_rad = None;
            }
            // Already in motor mode, or entered after the drive was
            // disabled (the exit cycle follows).
            Some(ModeFrame::Enter) => {}
            Some(ModeFrame::Exit) => {
                self.motor.motor_mode = false;
                self.motor.exit_needed = false;
            }
            Some(ModeFrame::Zero) => self.motor.zero_verify_ticks = MODE_ANSWER_TICKS,
            None => {}
        }
        if answered.is_some() {
            self.motor.mode_wait = None;
        }
        if self.motor.zero_verify_ticks > 0 {
            // The reply to the set-zero frame itself may still carry the old
            // angle (the reference driver packs it before its loop re-reads
            // the encoder): the next reply counts too.
            let lsb = self
                .motor
                .motor_cfg
                .limits
                .p_rad
                .lsb(loadrig_mit::POSITION_BITS);
            let tolerance_rad = ZERO_TOLERANCE_LSB * lsb / self.motor.motor_cfg.gear;
            if fresh && libm::fabsf(self.motor.motor_angle_rad) <= tolerance_rad {
                self.motor.zero_requested = false;
                self.motor.zero_attempts = 0;
                self.motor.zero_verify_ticks = 0;
            } else {
                self.motor.zero_verify_ticks -= 1;
            }
        }
    }

    /// `frame` for the motor, unless the previous one is still waiting for
    /// its reply: then a zero-torque command, which applies nothing whether
    /// or not the driver is in motor mode. Sent again once its reply is
    /// overdue ([`MODE_ANSWER_TICKS`]).
    fn mode_frame(&mut self, frame: ModeFrame) -> MotorRequest {
        match self.motor.mode_wait {
            Some((f, ticks)) if f == frame && ticks < MODE_ANSWER_TICKS => {
                self.motor.mode_wait = Some((f, ticks + 1));
                return MotorRequest::Command(Command::ZERO_TORQUE);
            }
            Some((f, _)) if f == frame => {
                self.stats.mode_frame_repeats += 1;
            }
            _ => {}
        }
        self.motor.mode_wait = Some((frame, 1));
        match frame {
            ModeFrame::Enter => {
                self.motor.exit_needed = true;
                MotorRequest::EnterMotorMode
            }
            ModeFrame::Exit => MotorRequest::ExitMotorMode,
            ModeFrame::Zero => {
                self.motor.zero_attempts += 1;
                MotorRequest::SetZero
            }
        }
    }

    /// The frame for the motor this tick: one per tick, since the bus
    /// carries one exchange per command period. Mode frames are repeated
    /// until the motor's replies confirm them ([`Device::confirm`]).
    fn motor_request(&mut self, dt_s: f32) -> MotorRequest {
        let enabled = self.drive.state == DriveState::Enabled;
        if !enabled {
            self.drive.torque_cmd_nm = 0.0;
            if self.motor.exit_needed {
                return self.mode_frame(ModeFrame::Exit);
            }
            if self.motor.zero_requested && self.motor.zero_verify_ticks == 0 {
                if self.motor.zero_attempts >= ZERO_ATTEMPTS {
                    self.motor.zero_requested = false;
                    self.motor.zero_attempts = 0;
                    self.stats.zero_failures += 1;
                } else {
                    return self.mode_frame(ModeFrame::Zero);
                }
            }
            // Out of motor mode the driver ignores commands but answers
            // them: a zero-torque command keeps the motor's state fresh.
            return MotorRequest::Command(Command::ZERO_TORQUE);
        }
        if !self.motor.motor_mode {
            return self.mode_frame(ModeFrame::Enter);
        }
        let out = self.servo_output(self.motor.motor_velocity_rad_s, dt_s);
        MotorRequest::Command(self.motor.motor_cfg.command(out))
    }

    /// The motor has answered since power-up and not been silent for
    /// longer than its reply timeout.
    fn motor_online(&self) -> bool {
        self.motor.motor_seen && !self.motor_silent()
    }

    fn motor_silent(&self) -> bool {
        self.motor.ticks_since_reply > u32::from(self.motor.motor_cfg.reply_timeout_ticks)
    }

    /// Pack `request`. For a command, the quantization residuals of the
    /// position and velocity fields ride in the feed-forward torque
    /// (`kp_q·(p − p_q) + kd_q·(v − v_q)`, what the driver will miss), and
    /// the torque field is rounded rather than truncated (half an LSB added
    /// before the reference packing truncates). None when a field is not
    /// finite.
    fn pack(&mut self, request: &mut MotorRequest) -> Option<[u8; 8]> {
        use loadrig_mit::{
            KD_BITS, KP_BITS, POSITION_BITS, TORQUE_BITS, VELOCITY_BITS, float_to_uint,
            uint_to_float,
        };
        match request {
            MotorRequest::EnterMotorMode => Some(ENTER_MOTOR_MODE),
            MotorRequest::ExitMotorMode => Some(EXIT_MOTOR_MODE),
            MotorRequest::SetZero => Some(SET_ZERO),
            MotorRequest::Command(c) => {
                let lim = &self.motor.motor_cfg.limits;
                let finite = c.p_des_rad.is_finite()
                    && c.v_des_rad_s.is_finite()
                    && c.kp_nm_per_rad.is_finite()
                    && c.kd_nm_s_per_rad.is_finite()
                    && c.t_ff_nm.is_finite();
                if !finite {
                    return None;
                }
                // Each field coded once, the residuals from the codes (not
                // through `command_codes_of`, which codes the torque field
                // before the residual too: +550 instructions a tick, 51.6 %
                // of the F103 at worst instead of 49.3 %).
                let (p, cp) = float_to_uint(c.p_des_rad, lim.p_rad, POSITION_BITS);
                let (v, cv) = float_to_uint(c.v_des_rad_s, lim.v_rad_s, VELOCITY_BITS);
                let (kp, ckp) = float_to_uint(c.kp_nm_per_rad, lim.kp_nm_per_rad, KP_BITS);
                let (kd, ckd) = float_to_uint(c.kd_nm_s_per_rad, lim.kd_nm_s_per_rad, KD_BITS);
                if kp != 0 {
                    let kp_q = uint_to_float(kp, lim.kp_nm_per_rad, KP_BITS);
                    let p_q = uint_to_float(p, lim.p_rad, POSITION_BITS);
                    c.t_ff_nm += kp_q * (c.p_des_rad - p_q);
                }
                if kd != 0 {
                    let kd_q = uint_to_float(kd, lim.kd_nm_s_per_rad, KD_BITS);
                    let v_q = uint_to_float(v, lim.v_rad_s, VELOCITY_BITS);
                    c.t_ff_nm += kd_q * (c.v_des_rad_s - v_q);
                }
                let half_lsb = self.motor.t_half_lsb_nm;
                if c.t_ff_nm + half_lsb < lim.t_nm.max {
                    c.t_ff_nm += half_lsb;
                }
                let (t, ct) = float_to_uint(c.t_ff_nm, lim.t_nm, TORQUE_BITS);
                if cp || cv || ckp || ckd || ct {
                    self.stats.motor_clamped += 1;
                }
                Some(loadrig_mit::pack_codes([p, v, kp, kd, t]))
            }
        }
    }
    /// Encode the next queued message into `out`; returns the frame bytes.
    pub fn poll_transmit<'a>(&mut self, out: &'a mut [u8; MAX_FRAME_LEN]) -> Option<&'a [u8]> {
        while self.host.tx_len > 0 {
            let msg = self.host.tx[self.host.tx_head]
                .take()
                .map(|q| q.message(self.board_health));
            self.host.tx_head = (self.host.tx_head + 1) % TX_QUEUE;
            self.host.tx_len -= 1;
            if let Some(msg) = msg {
                // Every DeviceMsg fits MAX_PAYLOAD_LEN (a proto test checks
                // the worst case), so encoding cannot fail here.
                let len = encode_frame(&msg, out).map(|f| f.len()).ok();
                if let Some(len) = len {
                    return Some(&out[..len]);
                }
            }
        }
        None
    }

    fn has(&self, flag: u16) -> bool {
        self.cfg.flags & flag != 0
    }

    fn queue(&mut self, msg: DeviceMsg) {
        if self.host.tx_len == TX_QUEUE {
            self.stats.tx_dropped += 1;
            return;
        }
        let idx = (self.host.tx_head + self.host.tx_len) % TX_QUEUE;
        self.host.tx[idx] = Some(Queued::of(msg));
        self.host.tx_len += 1;
    }

    fn ack(&mut self, seq: u32) {
        self.queue(DeviceMsg::Ack { seq });
    }

    fn reject(&mut self, seq: u32, reason: RejectReason) {
        self.queue(DeviceMsg::Reject { seq, reason });
    }

    fn raise(&mut self, bits: u16) {
        let new = bits & !self.drive.faults;
        if new == 0 {
            return;
        }
        self.drive.faults |= bits;
        if self.drive.state == DriveState::Enabled || self.drive.state == DriveState::Disabled {
            self.drive.state = DriveState::Fault;
        }
        self.queue(DeviceMsg::Fault {
            time_us: self.now_us,
            faults: self.drive.faults,
        });
    }

    /// Take `now_us` as the present unless it is earlier than the latest
    /// time seen (counted: the timers then go by servo ticks).
    fn advance_clock(&mut self, now_us: u64) {
        if now_us < self.now_us {
            self.stats.clock_backwards += 1;
        }
        self.now_us = self.now_us.max(now_us);
    }

    /// A frame from a host that has completed the handshake (only such a
    /// host feeds the watchdog).
    fn feed_watchdog(&mut self) {
        self.host.last_host_frame_us = self.now_us;
        self.host.ticks_since_host_frame = 0;
    }

    /// A set point arrived (or the drive was enabled): the set-point
    /// timeout starts again.
    fn restart_setpoint_timer(&mut self) {
        self.drive.last_setpoint_us = self.now_us;
        self.drive.ticks_since_setpoint = 0;
    }

    /// Time since `since_us`, or the servo ticks since then, whichever is
    /// longer.
    fn elapsed_us(&self, since_us: u64, ticks: u32) -> u64 {
        self.now_us
            .saturating_sub(since_us)
            .max(u64::from(ticks) * self.servo_period_us)
    }

    fn check_watchdog(&mut self) {
        let period_us = u64::from(self.cfg.watchdog_ms) * 1000;
        if self.drive.state == DriveState::Enabled
            && self.elapsed_us(
                self.host.last_host_frame_us,
                self.host.ticks_since_host_frame,
            ) > period_us
        {
            self.stats.watchdog_trips += 1;
            self.raise(fault::WATCHDOG);
            // The host is presumed gone: it must handshake again before
            // commanding anything. Telemetry keeps flowing.
            self.host.handshake_done = false;
            self.drive.status &= !status::HANDSHAKE_DONE;
        }
    }

    fn check_limits(&mut self, motor_vel_rad_s: f32) {
        if self.drive.state != DriveState::Enabled {
            return;
        }
        // Each check is written "within the limit, else trip", so that a
        // NaN trips. The torque is checked raw and tared: the tare is
        // bounded, but the transducer's range is what the trip protects.
        let trip = self.cfg.torque_trip_nm;
        let tared = self.sensors.torque_raw_nm - self.sensors.tare_nm;
        let within = libm::fabsf(self.sensors.torque_raw_nm) <= trip && libm::fabsf(tared) <= trip;
        if self.sensors.torque_saturated || !within {
            self.raise(fault::OVER_TORQUE);
        }
        let m = self.cfg.angle_trip_margin_rad;
        let a = self.motor.motor_angle_rad;
        if !(a >= self.cfg.angle_min_rad - m && a <= self.cfg.angle_max_rad + m) {
            self.raise(fault::ANGLE_LIMIT);
        }
        let speed_ok = libm::fabsf(motor_vel_rad_s) <= 1.5 * self.cfg.velocity_limit_rad_s;
        if !speed_ok {
            self.raise(fault::OVER_VELOCITY);
        }
    }

    /// The lower loops' command at the reducer output.
    fn servo_output(&mut self, motor_vel_rad_s: f32, dt_s: f32) -> Command {
        let limit = self.cfg.torque_limit_nm;
        let vlim = self.cfg.velocity_limit_rad_s;
        let timeout_us = u64::from(self.cfg.setpoint_timeout_us);
        let stale = timeout_us > 0
            && self.elapsed_us(self.drive.last_setpoint_us, self.drive.ticks_since_setpoint)
                > timeout_us
            && self.has(capability::SERVO_LOOPS);
        let command = if stale {
            if self.drive.status & status::SETPOINT_STALE == 0 {
                // The host is late: hold where the motor is, taking over
                // from the last command without a jump.
                self.drive.status |= status::SETPOINT_STALE;
                self.stats.setpoint_timeouts += 1;
                self.drive.stale_hold_rad = self.motor.motor_angle_rad;
                if !matches!(self.drive.setpoint, SetPoint::Position { .. }) {
                    self.drive.pd_ref_rad = None;
                }
                match self.drive.setpoint {
                    SetPoint::Torque { torque_nm } => self.servo.preload(torque_nm, limit),
                    SetPoint::Velocity { .. } => {
                        self.servo.preload(self.drive.torque_cmd_nm, limit)
                    }
                    SetPoint::Position { .. } => {}
                }
            }
            // A position set point's torque feed-forward is the load at its
            // angle: it stays while the motor holds there (dropping it would
            // drop the load); the velocity and acceleration feed-forward go.
            let (hold_rad, torque_ff_nm) = match self.drive.setpoint {
                SetPoint::Position {
                    angle_rad,
                    torque_ff_nm,
                    ..
                } => (angle_rad, torque_ff_nm),
                _ => (self.drive.stale_hold_rad, 0.0),
            };
            self.position_loop(hold_rad, 0.0, 0.0, torque_ff_nm, motor_vel_rad_s, dt_s)
        } else {
            if self.drive.status & status::SETPOINT_STALE != 0 {
                self.drive.status &= !status::SETPOINT_STALE;
                if !matches!(self.drive.setpoint, SetPoint::Position { .. }) {
                    self.servo.reset();
                }
            }
            match self.drive.setpoint {
                SetPoint::Torque { torque_nm } => Command {
                    t_ff_nm: torque_nm.clamp(-limit, limit),
                    ..Command::ZERO_TORQUE
                },
                SetPoint::Velocity { velocity_rad_s } => {
                    let v_ref = velocity_rad_s.clamp(-vlim, vlim);
                    let t = self
                        .servo
                        .velocity(v_ref, 0.0, motor_vel_rad_s, limit, dt_s);
                    match self.cfg.lower_loop {
                        LowerLoop::Cascade => Command {
                            t_ff_nm: t,
                            ..Command::ZERO_TORQUE
                        },
                        LowerLoop::MotorPd => Command {
                            p_des_rad: 0.0,
                            v_des_rad_s: v_ref,
                            kp_nm_per_rad: 0.0,
                            kd_nm_s_per_rad: self.servo.gains.vel_kp_nm_s_per_rad,
                            t_ff_nm: self.servo.integral_nm(),
                        },
                    }
                }
                SetPoint::Position {
                    angle_rad,
                    velocity_rad_s,
                    accel_rad_s2,
                    torque_ff_nm,
                } => self.position_loop(
                    angle_rad,
                    velocity_rad_s,
                    accel_rad_s2,
                    torque_ff_nm,
                    motor_vel_rad_s,
                    dt_s,
                ),
            }
        };
        // What the motor will apply, estimated on the reported state.
        self.drive.torque_cmd_nm = command.t_ff_nm
            + command.kp_nm_per_rad * (command.p_des_rad - self.motor.motor_angle_rad)
            + command.kd_nm_s_per_rad * (command.v_des_rad_s - motor_vel_rad_s);
        command
    }

    /// Position loop towards `angle_ref_rad` with the configured strategy;
    /// `torque_ff_nm` (the load expected there) is added to the torque the
    /// loops command, within the torque limit.
    fn position_loop(
        &mut self,
        angle_ref_rad: f32,
        velocity_ff_rad_s: f32,
        accel_ff_rad_s2: f32,
        torque_ff_nm: f32,
        motor_vel_rad_s: f32,
        dt_s: f32,
    ) -> Command {
        let limit = self.cfg.torque_limit_nm;
        let vlim = self.cfg.velocity_limit_rad_s;
        match self.cfg.lower_loop {
            LowerLoop::Cascade => {
                let v_ref = self
                    .servo
                    .position(angle_ref_rad, velocity_ff_rad_s, self.motor.motor_angle_rad)
                    .clamp(-vlim, vlim);
                let t = self
                    .servo
                    .velocity(v_ref, accel_ff_rad_s2, motor_vel_rad_s, limit, dt_s);
                Command {
                    t_ff_nm: (t + torque_ff_nm + self.dither_nm()).clamp(-limit, limit),
                    ..Command::ZERO_TORQUE
                }
            }
            LowerLoop::MotorPd => {
                let g = self.servo.gains;
                // The driver's PD acts on the position error itself: a far
                // target would accelerate the motor past the velocity
                // limit. Approach it at no more than the limit instead.
                let from = self.drive.pd_ref_rad.unwrap_or(self.motor.motor_angle_rad);
                let max_step = vlim * dt_s;
                let step = (angle_ref_rad - from).clamp(-max_step, max_step);
                let p_des_rad = from + step;
                self.drive.pd_ref_rad = Some(p_des_rad);
                let v_des_rad_s = if p_des_rad == angle_ref_rad {
                    velocity_ff_rad_s
                } else {
                    step / dt_s
                }
                .clamp(-vlim, vlim);
                // The integrator sees what the motor's PD sees (on the
                // reported state) and stops where the torque saturates.
                let v_ref = self
                    .servo
                    .position(p_des_rad, v_des_rad_s, self.motor.motor_angle_rad);
                self.servo
                    .velocity(v_ref, accel_ff_rad_s2, motor_vel_rad_s, limit, dt_s);
                Command {
                    p_des_rad,
                    v_des_rad_s,
                    kp_nm_per_rad: g.vel_kp_nm_s_per_rad * g.pos_kp_per_s,
                    kd_nm_s_per_rad: g.vel_kp_nm_s_per_rad,
                    t_ff_nm: (g.inertia_ff_kg_m2 * accel_ff_rad_s2
                        + self.servo.integral_nm()
                        + torque_ff_nm
                        + self.dither_nm())
                    .clamp(-limit, limit),
                }
            }
        }
    }

    /// This tick's dither torque (`ServoGains::dither_nm`): + on even servo
    /// ticks, − on odd ones, so it averages to nothing over two ticks.
    fn dither_nm(&self) -> f32 {
        let tick = self.now_us / self.servo_period_us.max(1);
        if tick.is_multiple_of(2) {
            self.servo.gains.dither_nm
        } else {
            -self.servo.gains.dither_nm
        }
    }

    /// The set point that holds the drive where it is in the present mode.
    fn holding_setpoint(&self) -> SetPoint {
        match self.drive.mode {
            DriveMode::Torque => SetPoint::Torque { torque_nm: 0.0 },
            DriveMode::Velocity => SetPoint::Velocity {
                velocity_rad_s: 0.0,
            },
            DriveMode::Position => SetPoint::Position {
                angle_rad: self
                    .motor
                    .motor_angle_rad
                    .clamp(self.cfg.angle_min_rad, self.cfg.angle_max_rad),
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
                torque_ff_nm: 0.0,
            },
        }
    }

    /// Clamp a set point into the limits; true when anything was clamped.
    fn clamp_setpoint(&self, sp: SetPoint) -> (SetPoint, bool) {
        let c = &self.cfg;
        match sp {
            SetPoint::Torque { torque_nm } => {
                let t = torque_nm.clamp(-c.torque_limit_nm, c.torque_limit_nm);
                (SetPoint::Torque { torque_nm: t }, t != torque_nm)
            }
            SetPoint::Velocity { velocity_rad_s } => {
                let v = velocity_rad_s.clamp(-c.velocity_limit_rad_s, c.velocity_limit_rad_s);
                (
                    SetPoint::Velocity { velocity_rad_s: v },
                    v != velocity_rad_s,
                )
            }
            SetPoint::Position {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
                torque_ff_nm,
            } => {
                let a = angle_rad.clamp(c.angle_min_rad, c.angle_max_rad);
                let v = velocity_rad_s.clamp(-c.velocity_limit_rad_s, c.velocity_limit_rad_s);
                let t = torque_ff_nm.clamp(-c.torque_limit_nm, c.torque_limit_nm);
                (
                    SetPoint::Position {
                        angle_rad: a,
                        velocity_rad_s: v,
                        accel_rad_s2,
                        torque_ff_nm: t,
                    },
                    a != angle_rad || v != velocity_rad_s || t != torque_ff_nm,
                )
            }
        }
    }

    /// One host frame: counts a sequence gap, then answers the message.
    /// Hello, Heartbeat, EStop and Disable are answered at any time;
    /// anything else needs a completed handshake.
    fn handle(&mut self, frame: HostFrame) {
        let seq = frame.seq;
        self.note_host_seq(seq);
        match frame.msg {
            HostMsg::Hello { protocol_version } => self.hello(protocol_version),
            HostMsg::Heartbeat { host_time_us } => {
                self.queue(DeviceMsg::HeartbeatEcho { seq, host_time_us })
            }
            // Stopping is always allowed: before a handshake, after the
            // watchdog dropped it, from a host of any version.
            HostMsg::EStop => self.estop(seq),
            HostMsg::Disable => self.disable(seq),
            _ if !self.host.handshake_done => self.reject(seq, RejectReason::NoHandshake),
            HostMsg::Enable => self.enable(seq),
            HostMsg::ClearFault => self.clear_fault(seq),
            HostMsg::SetDriveMode(mode) => self.set_drive_mode(seq, mode),
            HostMsg::SetPoint(sp) => self.set_point(seq, sp),
            HostMsg::SetServoGains(g) => self.set_servo_gains(seq, g),
            HostMsg::SetTelemetryRate { rate_hz } => self.set_telemetry_rate(seq, rate_hz),
            HostMsg::ZeroMotor => self.zero_motor(seq),
            HostMsg::TareTorque => self.tare_torque(seq),
            HostMsg::SetClutch { engaged, torque_nm } => self.set_clutch(seq, engaged, torque_nm),
        }
    }

    /// Any frame from a handshaken host feeds the watchdog; a sequence
    /// number that does not follow the last one is counted as a gap.
    fn note_host_seq(&mut self, seq: u32) {
        if self.host.handshake_done {
            self.feed_watchdog();
        }
        if let Some(prev) = self.host.last_host_seq
            && seq != prev.wrapping_add(1)
        {
            self.stats.host_seq_gaps += 1;
        }
        self.host.last_host_seq = Some(seq);
    }

    /// Always answers with our own version, so that the host can say what
    /// is wrong; but a host of another version does not complete the
    /// handshake (it may not read our telemetry or mean what we read in its
    /// commands): no commands, no telemetry, and a host that was connected
    /// is dropped.
    fn hello(&mut self, protocol_version: u16) {
        let same = protocol_version == self.cfg.protocol_version;
        self.host.handshake_done = same;
        if same {
            self.drive.status |= status::HANDSHAKE_DONE;
            self.feed_watchdog();
            if !self.host.streaming {
                self.host.streaming = true;
                self.telemetry.telemetry_restart = true;
            }
        } else {
            self.drive.status &= !status::HANDSHAKE_DONE;
            self.host.streaming = false;
        }
        let reply = HandshakeReply {
            protocol_version: self.cfg.protocol_version,
            firmware: self.cfg.firmware,
            device_id: self.cfg.device_id,
            capabilities: self.capabilities(),
            board: self.board_health,
        };
        self.queue(DeviceMsg::HelloReply(reply));
    }

    fn disable(&mut self, seq: u32) {
        if self.drive.state == DriveState::Enabled {
            self.drive.state = DriveState::Disabled;
        }
        self.ack(seq);
    }

    fn enable(&mut self, seq: u32) {
        match self.drive.state {
            DriveState::Disabled if !self.motor_online() => {
                self.reject(seq, RejectReason::MotorOffline)
            }
            DriveState::Disabled => {
                self.drive.state = DriveState::Enabled;
                // A zero not confirmed by now is dropped: it must not run
                // when this session ends.
                self.motor.zero_requested = false;
                self.motor.zero_attempts = 0;
                self.motor.zero_verify_ticks = 0;
                self.servo.reset();
                self.drive.setpoint = self.holding_setpoint();
                self.restart_setpoint_timer();
                self.drive.status &= !status::SETPOINT_STALE;
                self.ack(seq);
            }
            DriveState::Enabled => self.ack(seq),
            DriveState::Fault | DriveState::EStop => self.reject(seq, RejectReason::FaultLatched),
        }
    }

    fn clear_fault(&mut self, seq: u32) {
        self.drive.faults = 0;
        if self.drive.state != DriveState::Enabled {
            self.drive.state = DriveState::Disabled;
        }
        self.ack(seq);
    }

    fn set_drive_mode(&mut self, seq: u32, mode: DriveMode) {
        if mode != DriveMode::Torque && !self.has(capability::SERVO_LOOPS) {
            self.reject(seq, RejectReason::Unsupported);
        } else if self.drive.state == DriveState::Enabled {
            self.reject(seq, RejectReason::NotDisabled);
        } else {
            self.drive.mode = mode;
            self.drive.setpoint = self.holding_setpoint();
            self.servo.reset();
            self.ack(seq);
        }
    }

    /// A set point is not acknowledged (the telemetry's `setpoint_seq`
    /// shows it), only refused.
    fn set_point(&mut self, seq: u32, sp: SetPoint) {
        if !sp.is_finite() {
            self.reject(seq, RejectReason::NotFinite);
        } else if sp.mode() != self.drive.mode {
            self.reject(seq, RejectReason::WrongMode);
        } else if self.drive.state != DriveState::Enabled {
            self.reject(seq, RejectReason::NotEnabled);
        } else {
            let (sp, clamped) = self.clamp_setpoint(sp);
            if clamped {
                self.drive.status |= status::LIMIT_CLAMPED;
            } else {
                self.drive.status &= !status::LIMIT_CLAMPED;
            }
            self.drive.setpoint = sp;
            self.host.last_setpoint_seq = seq;
            self.restart_setpoint_timer();
        }
    }

    fn set_servo_gains(&mut self, seq: u32, g: ServoGains) {
        let vals = [
            g.pos_kp_per_s,
            g.vel_kp_nm_s_per_rad,
            g.vel_ki_nm_per_rad,
            g.inertia_ff_kg_m2,
            g.dither_nm,
        ];
        if !self.has(capability::SERVO_LOOPS) {
            self.reject(seq, RejectReason::Unsupported);
        } else if vals.iter().any(|v| !v.is_finite()) {
            self.reject(seq, RejectReason::NotFinite);
        } else if vals.iter().any(|v| *v < 0.0) || g.dither_nm > self.cfg.torque_limit_nm {
            self.reject(seq, RejectReason::OutOfRange);
        } else {
            self.servo.gains = g;
            self.ack(seq);
        }
    }

    fn set_telemetry_rate(&mut self, seq: u32, rate_hz: u16) {
        if rate_hz == 0 || rate_hz > self.cfg.max_telemetry_rate_hz {
            self.reject(seq, RejectReason::OutOfRange);
        } else {
            self.telemetry.telemetry_period_us = period_us(rate_hz);
            self.telemetry.next_telemetry_us = self.now_us + self.telemetry.telemetry_period_us;
            self.ack(seq);
        }
    }

    fn zero_motor(&mut self, seq: u32) {
        if self.drive.state == DriveState::Enabled {
            self.reject(seq, RejectReason::NotDisabled);
        } else {
            self.motor.zero_requested = true;
            self.motor.zero_attempts = 0;
            self.ack(seq);
        }
    }

    fn tare_torque(&mut self, seq: u32) {
        if !self.has(capability::TORQUE_SENSOR) {
            self.reject(seq, RejectReason::Unsupported);
        } else if self.drive.state == DriveState::Enabled {
            self.reject(seq, RejectReason::NotDisabled);
        } else if libm::fabsf(self.sensors.torque_filtered_raw_nm) <= self.cfg.tare_max_nm {
            self.sensors.tare_nm = self.sensors.torque_filtered_raw_nm;
            self.ack(seq);
        } else {
            // More than a zero offset (or NaN): a load on the shaft, or a
            // faulty transducer. Taring it would hide it.
            self.reject(seq, RejectReason::OutOfRange);
        }
    }

    fn set_clutch(&mut self, seq: u32, engaged: bool, torque_nm: f32) {
        if !self.has(capability::CLUTCH) {
            self.reject(seq, RejectReason::Unsupported);
        } else if !torque_nm.is_finite() {
            self.reject(seq, RejectReason::NotFinite);
        } else if !(0.0..=self.cfg.clutch_max_nm).contains(&torque_nm) {
            self.reject(seq, RejectReason::OutOfRange);
        } else {
            self.drive.clutch_engaged = engaged;
            self.drive.clutch_torque_nm = torque_nm;
            if engaged {
                self.drive.status |= status::CLUTCH_ENGAGED;
            } else {
                self.drive.status &= !status::CLUTCH_ENGAGED;
            }
            self.ack(seq);
        }
    }

    fn estop(&mut self, seq: u32) {
        self.drive.state = DriveState::EStop;
        self.ack(seq);
        if self.drive.faults & fault::ESTOP == 0 {
            self.drive.faults |= fault::ESTOP;
            self.queue(DeviceMsg::Fault {
                time_us: self.now_us,
                faults: self.drive.faults,
            });
        }
    }

    fn send_telemetry(&mut self) {
        let t = Telemetry {
            time_us: self.now_us,
            seq: self.telemetry.telemetry_seq,
            motor_angle_rad: self.motor.motor_angle_rad,
            shaft_angle_rad: self.sensors.shaft_angle_rad,
            motor_velocity_rad_s: self.motor.motor_velocity_rad_s,
            shaft_velocity_rad_s: self.sensors.shaft_obs.velocity_rad_s(),
            torque_nm: self.sensors.torque_raw_nm - self.sensors.tare_nm,
            current_a: if self.cfg.torque_constant_nm_per_a > 0.0 {
                self.motor.motor_torque_nm / self.cfg.torque_constant_nm_per_a
            } else {
                0.0
            },
            state: self.drive.state,
            mode: self.drive.mode,
            faults: self.drive.faults,
            status: self.drive.status,
            last_setpoint_seq: self.host.last_setpoint_seq,
        };
        self.telemetry.telemetry_seq = self.telemetry.telemetry_seq.wrapping_add(1);
        self.stats.telemetry_sent += 1;
        self.queue(DeviceMsg::Telemetry(t));
    }
}

fn period_us(rate_hz: u16) -> u64 {
    1_000_000 / u64::from(rate_hz.max(1))
}
