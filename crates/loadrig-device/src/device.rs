//! Protocol handling, drive state machine, watchdog, limits and telemetry.

use loadrig_proto::{
    Capabilities, DecodeStats, Decoder, DeviceMsg, DriveMode, DriveState, FirmwareVersion,
    HandshakeReply, HostFrame, HostMsg, MAX_FRAME_LEN, RejectReason, ServoGains, SetPoint,
    Telemetry, capability, encode_frame, fault, status,
};

use crate::servo::{ServoLoops, TrackingObserver};

/// Everything the firmware is configured with. Limits here are enforced
/// whatever the host sends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviceConfig {
    pub device_id: u32,
    pub firmware: FirmwareVersion,
    /// Protocol version this device speaks (only a test changes it).
    pub protocol_version: u16,
    /// Rate at which [`Device::tick`] is called.
    pub servo_rate_hz: u32,
    pub telemetry_rate_hz: u16,
    pub max_telemetry_rate_hz: u16,
    pub watchdog_ms: u16,
    /// A set point older than this (while enabled) is stale: the device
    /// holds the motor at its angle of that moment with its own position
    /// loop (torque and velocity modes) or drops the feed-forward (position
    /// mode) until the next set point; `status::SETPOINT_STALE` says so.
    /// 0 turns it off (a stale command is then kept until the watchdog).
    pub setpoint_timeout_us: u32,
    /// Torque command limit at the reducer output.
    pub torque_limit_nm: f32,
    /// |measured torque| above this latches `OVER_TORQUE`.
    pub torque_trip_nm: f32,
    /// Allowed range of the reducer-output angle; position set points are
    /// clamped into it, leaving it by more than `angle_trip_margin_rad`
    /// latches `ANGLE_LIMIT`.
    pub angle_min_rad: f32,
    pub angle_max_rad: f32,
    pub angle_trip_margin_rad: f32,
    /// Velocity set points are clamped to ±this; exceeding 1.5× latches
    /// `OVER_VELOCITY`.
    pub velocity_limit_rad_s: f32,
    pub clutch_max_nm: f32,
    /// Output-side torque per ampere (motor Kt times reducer ratio).
    pub torque_constant_nm_per_a: f32,
    /// Bandwidth of the encoder velocity estimators.
    pub velocity_observer_hz: f32,
    pub default_gains: ServoGains,
    /// Capability flags reported in the handshake.
    pub flags: u16,
}

/// Sensor readings for one servo tick, as the ADC and encoders give them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Inputs {
    pub motor_angle_rad: f32,
    pub shaft_angle_rad: f32,
    /// Transducer reading before the tare offset.
    pub torque_raw_nm: f32,
    pub current_a: f32,
}

/// What the board applies after a tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Outputs {
    /// Current command to the motor driver (zero whenever not enabled).
    pub current_cmd_a: f32,
    pub clutch_engaged: bool,
    pub clutch_torque_nm: f32,
}

/// Counters the device keeps.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DeviceStats {
    pub rx: DecodeStats,
    /// Host frame sequence gaps seen.
    pub host_seq_gaps: u64,
    /// Messages dropped because the transmit queue was full.
    pub tx_dropped: u64,
    pub telemetry_sent: u64,
    pub watchdog_trips: u64,
    /// Times a set point went stale (see `DeviceConfig::setpoint_timeout_us`).
    pub setpoint_timeouts: u64,
}

/// Messages the device can hold for the UART (about 2 KiB of the F103's 20 KiB RAM).
const TX_QUEUE: usize = 32;

/// The device core. See the crate docs.
pub struct Device {
    cfg: DeviceConfig,
    decoder: Decoder<HostFrame>,
    tx: [Option<DeviceMsg>; TX_QUEUE],
    tx_head: usize,
    tx_len: usize,
    stats: DeviceStats,

    now_us: u64,
    handshake_done: bool,
    /// Telemetry flows from the first handshake on.
    streaming: bool,
    state: DriveState,
    mode: DriveMode,
    faults: u16,
    status: u16,
    last_host_frame_us: u64,
    last_host_seq: Option<u32>,
    last_setpoint_seq: u32,
    setpoint: SetPoint,
    /// When the last set point arrived (or the drive was enabled).
    last_setpoint_us: u64,
    /// Motor angle held while the set point is stale.
    stale_hold_rad: f32,

    servo: ServoLoops,
    motor_obs: TrackingObserver,
    shaft_obs: TrackingObserver,
    motor_angle_rad: f32,
    shaft_angle_rad: f32,
    torque_raw_nm: f32,
    torque_filtered_raw_nm: f32,
    tare_nm: f32,
    current_a: f32,
    torque_cmd_nm: f32,

    telemetry_period_us: u64,
    next_telemetry_us: u64,
    /// Start the telemetry grid at the next tick (after a handshake).
    telemetry_restart: bool,
    telemetry_seq: u32,
    clutch_engaged: bool,
    clutch_torque_nm: f32,
}

impl Device {
    pub fn new(cfg: DeviceConfig) -> Self {
        let dt = 1.0 / cfg.servo_rate_hz.max(1) as f32;
        Self {
            decoder: Decoder::new(),
            tx: [None; TX_QUEUE],
            tx_head: 0,
            tx_len: 0,
            stats: DeviceStats::default(),
            now_us: 0,
            handshake_done: false,
            streaming: false,
            state: DriveState::Disabled,
            mode: DriveMode::Torque,
            faults: 0,
            status: 0,
            last_host_frame_us: 0,
            last_host_seq: None,
            last_setpoint_seq: 0,
            setpoint: SetPoint::Torque { torque_nm: 0.0 },
            last_setpoint_us: 0,
            stale_hold_rad: 0.0,
            servo: ServoLoops::new(cfg.default_gains),
            motor_obs: TrackingObserver::new(cfg.velocity_observer_hz, dt),
            shaft_obs: TrackingObserver::new(cfg.velocity_observer_hz, dt),
            motor_angle_rad: 0.0,
            shaft_angle_rad: 0.0,
            torque_raw_nm: 0.0,
            torque_filtered_raw_nm: 0.0,
            tare_nm: 0.0,
            current_a: 0.0,
            torque_cmd_nm: 0.0,
            telemetry_period_us: period_us(cfg.telemetry_rate_hz),
            next_telemetry_us: 0,
            telemetry_restart: false,
            telemetry_seq: 0,
            clutch_engaged: false,
            clutch_torque_nm: 0.0,
            cfg,
        }
    }

    pub fn config(&self) -> &DeviceConfig {
        &self.cfg
    }

    pub fn state(&self) -> DriveState {
        self.state
    }

    pub fn mode(&self) -> DriveMode {
        self.mode
    }

    pub fn faults(&self) -> u16 {
        self.faults
    }

    pub fn stats(&self) -> DeviceStats {
        DeviceStats {
            rx: *self.decoder.stats(),
            ..self.stats
        }
    }

    /// The capabilities reported in the handshake.
    pub fn capabilities(&self) -> Capabilities {
        Capabilities {
            telemetry_rate_hz: (1_000_000 / self.telemetry_period_us.max(1)) as u16,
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
        self.now_us = self.now_us.max(now_us);
        for &b in bytes {
            if let Some(Ok(frame)) = self.decoder.push(b) {
                self.handle(frame);
            }
        }
    }

    /// One servo tick at `now_us` with fresh readings; returns what to apply.
    pub fn tick(&mut self, now_us: u64, inputs: &Inputs) -> Outputs {
        let dt_s = 1.0 / self.cfg.servo_rate_hz.max(1) as f32;
        self.now_us = self.now_us.max(now_us);
        self.motor_angle_rad = inputs.motor_angle_rad;
        self.shaft_angle_rad = inputs.shaft_angle_rad;
        self.torque_raw_nm = inputs.torque_raw_nm;
        self.current_a = inputs.current_a;
        // ~10 ms low-pass of the raw torque, used by the tare.
        let a = (dt_s / 0.01).min(1.0);
        self.torque_filtered_raw_nm += a * (inputs.torque_raw_nm - self.torque_filtered_raw_nm);
        let motor_vel = self.motor_obs.update(inputs.motor_angle_rad, dt_s);
        self.shaft_obs.update(inputs.shaft_angle_rad, dt_s);

        self.check_watchdog();
        self.check_limits(motor_vel);

        self.torque_cmd_nm = if self.state == DriveState::Enabled {
            self.servo_output(motor_vel, dt_s)
        } else {
            0.0
        };

        if core::mem::take(&mut self.telemetry_restart) {
            self.next_telemetry_us = self.now_us;
        }
        if self.streaming && self.now_us >= self.next_telemetry_us {
            self.send_telemetry();
            // Keep the schedule on a fixed grid; skip missed slots.
            self.next_telemetry_us += self.telemetry_period_us;
            if self.next_telemetry_us <= self.now_us {
                self.next_telemetry_us = self.now_us + self.telemetry_period_us;
            }
        }

        let k = self.cfg.torque_constant_nm_per_a;
        Outputs {
            current_cmd_a: if k > 0.0 { self.torque_cmd_nm / k } else { 0.0 },
            clutch_engaged: self.clutch_engaged,
            clutch_torque_nm: self.clutch_torque_nm,
        }
    }

    /// Encode the next queued message into `out`; returns the frame bytes.
    pub fn poll_transmit<'a>(&mut self, out: &'a mut [u8; MAX_FRAME_LEN]) -> Option<&'a [u8]> {
        while self.tx_len > 0 {
            let msg = self.tx[self.tx_head].take();
            self.tx_head = (self.tx_head + 1) % TX_QUEUE;
            self.tx_len -= 1;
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
        if self.tx_len == TX_QUEUE {
            self.stats.tx_dropped += 1;
            return;
        }
        let idx = (self.tx_head + self.tx_len) % TX_QUEUE;
        self.tx[idx] = Some(msg);
        self.tx_len += 1;
    }

    fn ack(&mut self, seq: u32) {
        self.queue(DeviceMsg::Ack { seq });
    }

    fn reject(&mut self, seq: u32, reason: RejectReason) {
        self.queue(DeviceMsg::Reject { seq, reason });
    }

    fn raise(&mut self, bits: u16) {
        let new = bits & !self.faults;
        if new == 0 {
            return;
        }
        self.faults |= bits;
        if self.state == DriveState::Enabled || self.state == DriveState::Disabled {
            self.state = DriveState::Fault;
        }
        self.queue(DeviceMsg::Fault {
            time_us: self.now_us,
            faults: self.faults,
        });
    }

    fn check_watchdog(&mut self) {
        let period_us = u64::from(self.cfg.watchdog_ms) * 1000;
        if self.state == DriveState::Enabled
            && self.now_us.saturating_sub(self.last_host_frame_us) > period_us
        {
            self.stats.watchdog_trips += 1;
            self.raise(fault::WATCHDOG);
            // The host is presumed gone: it must handshake again before
            // commanding anything. Telemetry keeps flowing.
            self.handshake_done = false;
            self.status &= !status::HANDSHAKE_DONE;
        }
    }

    fn check_limits(&mut self, motor_vel_rad_s: f32) {
        if self.state != DriveState::Enabled {
            return;
        }
        let torque = self.torque_raw_nm - self.tare_nm;
        if libm::fabsf(torque) > self.cfg.torque_trip_nm {
            self.raise(fault::OVER_TORQUE);
        }
        let m = self.cfg.angle_trip_margin_rad;
        if self.motor_angle_rad < self.cfg.angle_min_rad - m
            || self.motor_angle_rad > self.cfg.angle_max_rad + m
        {
            self.raise(fault::ANGLE_LIMIT);
        }
        if libm::fabsf(motor_vel_rad_s) > 1.5 * self.cfg.velocity_limit_rad_s {
            self.raise(fault::OVER_VELOCITY);
        }
    }

    fn servo_output(&mut self, motor_vel_rad_s: f32, dt_s: f32) -> f32 {
        let limit = self.cfg.torque_limit_nm;
        let vlim = self.cfg.velocity_limit_rad_s;
        let timeout_us = u64::from(self.cfg.setpoint_timeout_us);
        let stale = timeout_us > 0
            && self.now_us.saturating_sub(self.last_setpoint_us) > timeout_us
            && self.has(capability::SERVO_LOOPS);
        if stale {
            if self.status & status::SETPOINT_STALE == 0 {
                // The host is late: hold where the motor is, taking over
                // from the last command without a jump.
                self.status |= status::SETPOINT_STALE;
                self.stats.setpoint_timeouts += 1;
                self.stale_hold_rad = self.motor_angle_rad;
                match self.setpoint {
                    SetPoint::Torque { torque_nm } => self.servo.preload(torque_nm, limit),
                    SetPoint::Velocity { .. } => self.servo.preload(self.torque_cmd_nm, limit),
                    SetPoint::Position { .. } => {}
                }
            }
            let hold_rad = match self.setpoint {
                SetPoint::Position { angle_rad, .. } => angle_rad,
                _ => self.stale_hold_rad,
            };
            let v_ref = self
                .servo
                .position(hold_rad, 0.0, self.motor_angle_rad)
                .clamp(-vlim, vlim);
            return self
                .servo
                .velocity(v_ref, 0.0, motor_vel_rad_s, limit, dt_s);
        }
        if self.status & status::SETPOINT_STALE != 0 {
            self.status &= !status::SETPOINT_STALE;
            if !matches!(self.setpoint, SetPoint::Position { .. }) {
                self.servo.reset();
            }
        }
        match self.setpoint {
            SetPoint::Torque { torque_nm } => torque_nm.clamp(-limit, limit),
            SetPoint::Velocity { velocity_rad_s } => self.servo.velocity(
                velocity_rad_s.clamp(-vlim, vlim),
                0.0,
                motor_vel_rad_s,
                limit,
                dt_s,
            ),
            SetPoint::Position {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
            } => {
                let v_ref = self
                    .servo
                    .position(angle_rad, velocity_rad_s, self.motor_angle_rad)
                    .clamp(-vlim, vlim);
                self.servo
                    .velocity(v_ref, accel_rad_s2, motor_vel_rad_s, limit, dt_s)
            }
        }
    }

    /// The set point that holds the drive where it is in the present mode.
    fn holding_setpoint(&self) -> SetPoint {
        match self.mode {
            DriveMode::Torque => SetPoint::Torque { torque_nm: 0.0 },
            DriveMode::Velocity => SetPoint::Velocity {
                velocity_rad_s: 0.0,
            },
            DriveMode::Position => SetPoint::Position {
                angle_rad: self
                    .motor_angle_rad
                    .clamp(self.cfg.angle_min_rad, self.cfg.angle_max_rad),
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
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
            } => {
                let a = angle_rad.clamp(c.angle_min_rad, c.angle_max_rad);
                let v = velocity_rad_s.clamp(-c.velocity_limit_rad_s, c.velocity_limit_rad_s);
                (
                    SetPoint::Position {
                        angle_rad: a,
                        velocity_rad_s: v,
                        accel_rad_s2,
                    },
                    a != angle_rad || v != velocity_rad_s,
                )
            }
        }
    }

    fn handle(&mut self, frame: HostFrame) {
        let seq = frame.seq;
        self.last_host_frame_us = self.now_us;
        if let Some(prev) = self.last_host_seq
            && seq != prev.wrapping_add(1)
        {
            self.stats.host_seq_gaps += 1;
        }
        self.last_host_seq = Some(seq);

        match frame.msg {
            HostMsg::Hello { .. } => {
                // Always answer with our own version; the host decides.
                self.handshake_done = true;
                self.status |= status::HANDSHAKE_DONE;
                if !self.streaming {
                    self.streaming = true;
                    self.telemetry_restart = true;
                }
                let reply = HandshakeReply {
                    protocol_version: self.cfg.protocol_version,
                    firmware: self.cfg.firmware,
                    device_id: self.cfg.device_id,
                    capabilities: self.capabilities(),
                };
                self.queue(DeviceMsg::HelloReply(reply));
                return;
            }
            HostMsg::Heartbeat { host_time_us } => {
                self.queue(DeviceMsg::HeartbeatEcho { seq, host_time_us });
                return;
            }
            _ if !self.handshake_done => {
                self.reject(seq, RejectReason::NoHandshake);
                return;
            }
            _ => {}
        }

        match frame.msg {
            HostMsg::Hello { .. } | HostMsg::Heartbeat { .. } => {}
            HostMsg::Enable => match self.state {
                DriveState::Disabled => {
                    self.state = DriveState::Enabled;
                    self.servo.reset();
                    self.setpoint = self.holding_setpoint();
                    self.last_setpoint_us = self.now_us;
                    self.status &= !status::SETPOINT_STALE;
                    self.ack(seq);
                }
                DriveState::Enabled => self.ack(seq),
                DriveState::Fault | DriveState::EStop => {
                    self.reject(seq, RejectReason::FaultLatched)
                }
            },
            HostMsg::Disable => {
                if self.state == DriveState::Enabled {
                    self.state = DriveState::Disabled;
                }
                self.ack(seq);
            }
            HostMsg::EStop => {
                self.state = DriveState::EStop;
                self.ack(seq);
                if self.faults & fault::ESTOP == 0 {
                    self.faults |= fault::ESTOP;
                    self.queue(DeviceMsg::Fault {
                        time_us: self.now_us,
                        faults: self.faults,
                    });
                }
            }
            HostMsg::ClearFault => {
                self.faults = 0;
                if self.state != DriveState::Enabled {
                    self.state = DriveState::Disabled;
                }
                self.ack(seq);
            }
            HostMsg::SetDriveMode(mode) => {
                if mode != DriveMode::Torque && !self.has(capability::SERVO_LOOPS) {
                    self.reject(seq, RejectReason::Unsupported);
                } else if self.state == DriveState::Enabled {
                    self.reject(seq, RejectReason::NotDisabled);
                } else {
                    self.mode = mode;
                    self.setpoint = self.holding_setpoint();
                    self.servo.reset();
                    self.ack(seq);
                }
            }
            HostMsg::SetPoint(sp) => {
                if !sp.is_finite() {
                    self.reject(seq, RejectReason::NotFinite);
                } else if sp.mode() != self.mode {
                    self.reject(seq, RejectReason::WrongMode);
                } else if self.state != DriveState::Enabled {
                    self.reject(seq, RejectReason::NotEnabled);
                } else {
                    let (sp, clamped) = self.clamp_setpoint(sp);
                    if clamped {
                        self.status |= status::LIMIT_CLAMPED;
                    } else {
                        self.status &= !status::LIMIT_CLAMPED;
                    }
                    self.setpoint = sp;
                    self.last_setpoint_seq = seq;
                    self.last_setpoint_us = self.now_us;
                }
            }
            HostMsg::SetServoGains(g) => {
                let vals = [
                    g.pos_kp_per_s,
                    g.vel_kp_nm_s_per_rad,
                    g.vel_ki_nm_per_rad,
                    g.inertia_ff_kg_m2,
                ];
                if !self.has(capability::SERVO_LOOPS) {
                    self.reject(seq, RejectReason::Unsupported);
                } else if vals.iter().any(|v| !v.is_finite()) {
                    self.reject(seq, RejectReason::NotFinite);
                } else if vals.iter().any(|v| *v < 0.0) {
                    self.reject(seq, RejectReason::OutOfRange);
                } else {
                    self.servo.gains = g;
                    self.ack(seq);
                }
            }
            HostMsg::SetTelemetryRate { rate_hz } => {
                if rate_hz == 0 || rate_hz > self.cfg.max_telemetry_rate_hz {
                    self.reject(seq, RejectReason::OutOfRange);
                } else {
                    self.telemetry_period_us = period_us(rate_hz);
                    self.next_telemetry_us = self.now_us + self.telemetry_period_us;
                    self.ack(seq);
                }
            }
            HostMsg::TareTorque => {
                if !self.has(capability::TORQUE_SENSOR) {
                    self.reject(seq, RejectReason::Unsupported);
                } else if self.state == DriveState::Enabled {
                    self.reject(seq, RejectReason::NotDisabled);
                } else {
                    self.tare_nm = self.torque_filtered_raw_nm;
                    self.ack(seq);
                }
            }
            HostMsg::SetClutch { engaged, torque_nm } => {
                if !self.has(capability::CLUTCH) {
                    self.reject(seq, RejectReason::Unsupported);
                } else if !torque_nm.is_finite() {
                    self.reject(seq, RejectReason::NotFinite);
                } else if !(0.0..=self.cfg.clutch_max_nm).contains(&torque_nm) {
                    self.reject(seq, RejectReason::OutOfRange);
                } else {
                    self.clutch_engaged = engaged;
                    self.clutch_torque_nm = torque_nm;
                    if engaged {
                        self.status |= status::CLUTCH_ENGAGED;
                    } else {
                        self.status &= !status::CLUTCH_ENGAGED;
                    }
                    self.ack(seq);
                }
            }
        }
    }

    fn send_telemetry(&mut self) {
        let t = Telemetry {
            time_us: self.now_us,
            seq: self.telemetry_seq,
            motor_angle_rad: self.motor_angle_rad,
            shaft_angle_rad: self.shaft_angle_rad,
            motor_velocity_rad_s: self.motor_obs.velocity_rad_s(),
            shaft_velocity_rad_s: self.shaft_obs.velocity_rad_s(),
            torque_nm: self.torque_raw_nm - self.tare_nm,
            current_a: self.current_a,
            state: self.state,
            mode: self.mode,
            faults: self.faults,
            status: self.status,
            last_setpoint_seq: self.last_setpoint_seq,
        };
        self.telemetry_seq = self.telemetry_seq.wrapping_add(1);
        self.stats.telemetry_sent += 1;
        self.queue(DeviceMsg::Telemetry(t));
    }
}

fn period_us(rate_hz: u16) -> u64 {
    1_000_000 / u64::from(rate_hz.max(1))
}
