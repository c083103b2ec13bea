//! The HT04's own driver, as the STM32 sees it over CAN: it decodes MIT
//! frames with their quantization, closes its PD
//! `T = kp (p_des − p) + kd (v_des − v) + t_ff` at its own loop rate on its
//! rotor encoder, limits the torque to ±T_MAX, commands the current loop
//! (modelled in [`Physics`]), answers every frame with a quantized reply, and
//! leaves motor mode when commands stop for longer than its CAN timeout.

use loadrig_device::CanFrame;
use loadrig_device::mit::{self, Command, Limits, MotorFrame, Reply};
use serde::{Deserialize, Serialize};

use crate::physics::Physics;

/// The driver's settings, as written in the rig file's `[motor_driver]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverSettings {
    /// CAN id of the motor.
    pub motor_id: u8,
    /// Id the driver sends its replies on (the master id).
    pub reply_id: u16,
    /// Position range of the MIT packing, rad (±).
    pub p_max_rad: f32,
    /// Velocity range of the MIT packing, rad/s (±).
    pub v_max_rad_s: f32,
    /// Upper end of the kp range, N·m/rad (from 0).
    pub kp_max_nm_per_rad: f32,
    /// Upper end of the kd range, N·m·s/rad (from 0).
    pub kd_max_nm_s_per_rad: f32,
    /// Torque range of the packing and the driver's torque limit T_MAX, N·m (±).
    pub t_max_nm: f32,
    /// Rate of the driver's PD loop; the simulator runs it once per physics
    /// step, so this must equal the physics rate.
    pub loop_rate_hz: u32,
    /// The velocity the driver uses (and reports) is the rotor encoder's
    /// difference over this window, s.
    pub velocity_window_s: f64,
    /// Motor mode is left when no command arrives for this long; 0 = never.
    pub can_timeout_ms: u32,
    /// From a frame's arrival to its reply being ready to send, s.
    pub reply_delay_s: f64,
}

impl DriverSettings {
    /// The field ranges the driver packs with.
    pub fn limits(&self) -> Limits {
        Limits {
            p_rad: mit::Range::symmetric(self.p_max_rad),
            v_rad_s: mit::Range::symmetric(self.v_max_rad_s),
            kp_nm_per_rad: mit::Range::new(0.0, self.kp_max_nm_per_rad),
            kd_nm_s_per_rad: mit::Range::new(0.0, self.kd_max_nm_s_per_rad),
            t_nm: mit::Range::symmetric(self.t_max_nm),
        }
    }
}

/// Counters of the simulated driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DriverStats {
    /// MIT commands received (in motor mode or not).
    pub commands: u64,
    /// Enter-motor-mode frames received.
    pub enters: u64,
    /// Exit-motor-mode frames received.
    pub exits: u64,
    /// Set-zero frames obeyed (only out of motor mode).
    pub zeroings: u64,
    /// Frames for other ids or of the wrong length.
    pub ignored: u64,
    /// Times motor mode was left because commands stopped.
    pub can_timeouts: u64,
}

/// The simulated HT04 driver.
#[derive(Debug, Clone)]
pub struct Ht04 {
    cfg: DriverSettings,
    limits: Limits,
    motor_mode: bool,
    command: Command,
    last_command_s: f64,
    zero_rad: f64,
    /// Rotor-encoder angles (output side) over the velocity window.
    history: Vec<f64>,
    head: usize,
    filled: usize,
    /// 1 / (the velocity window's span), 1/s.
    inv_window_s: f64,
    /// The CAN timeout, s (0 = never).
    timeout_s: f64,
    velocity_rad_s: f64,
    torque_cmd_nm: f64,
    stats: DriverStats,
}

impl Ht04 {
    /// A driver out of motor mode, run every `step_s`.
    pub fn new(cfg: DriverSettings, step_s: f64) -> Self {
        let window = (cfg.velocity_window_s / step_s).round().max(1.0) as usize;
        Self {
            limits: cfg.limits(),
            cfg,
            motor_mode: false,
            command: Command::ZERO_TORQUE,
            last_command_s: 0.0,
            zero_rad: 0.0,
            history: vec![0.0; window + 1],
            head: 0,
            filled: 0,
            inv_window_s: 1.0 / (window as f64 * step_s),
            timeout_s: f64::from(cfg.can_timeout_ms) * 1e-3,
            velocity_rad_s: 0.0,
            torque_cmd_nm: 0.0,
            stats: DriverStats::default(),
        }
    }

    /// The settings the driver was built with.
    pub fn settings(&self) -> &DriverSettings {
        &self.cfg
    }

    /// The driver's counters so far.
    pub fn stats(&self) -> DriverStats {
        self.stats
    }

    /// True in motor mode (the driver applies its PD torque); false when it has left it or never entered.
    pub fn in_motor_mode(&self) -> bool {
        self.motor_mode
    }

    /// The torque the driver commands now, N·m at the output.
    pub fn torque_command_nm(&self) -> f64 {
        self.torque_cmd_nm
    }

    fn position_rad(&self, physics: &Physics) -> f64 {
        physics.motor_encoder_angle_rad() - self.zero_rad
    }

    /// A frame arrives at `t_s`; returns the reply to queue (the driver
    /// answers every frame addressed to it, special ones included).
    pub fn on_frame(&mut self, t_s: f64, frame: &CanFrame, physics: &Physics) -> Option<CanFrame> {
        if frame.id != u16::from(self.cfg.motor_id) {
            self.stats.ignored += 1;
            return None;
        }
        let Ok(parsed) = mit::parse_to_motor(frame.payload(), &self.limits) else {
            self.stats.ignored += 1;
            return None;
        };
        match parsed {
            MotorFrame::EnterMotorMode => {
                self.stats.enters += 1;
                self.motor_mode = true;
                self.command = Command::ZERO_TORQUE;
                self.last_command_s = t_s;
            }
            MotorFrame::ExitMotorMode => {
                self.stats.exits += 1;
                self.motor_mode = false;
            }
            MotorFrame::SetZero => {
                // The reference firmware zeroes only out of motor mode.
                if !self.motor_mode {
                    self.stats.zeroings += 1;
                    self.zero_rad = physics.motor_encoder_angle_rad();
                    self.filled = 0;
                }
            }
            MotorFrame::Command(c) => {
                self.stats.commands += 1;
                if self.motor_mode {
                    self.command = c;
                    self.last_command_s = t_s;
                }
            }
        }
        let reply = Reply {
            motor_id: self.cfg.motor_id,
            position_rad: self.position_rad(physics) as f32,
            velocity_rad_s: self.velocity_rad_s as f32,
            torque_nm: (physics.current_a() * physics.torque_constant_nm_per_a()) as f32,
        };
        Some(CanFrame::new(
            self.cfg.reply_id,
            &mit::pack_reply(&reply, &self.limits),
        ))
    }

    /// One loop of the driver at `t_s`: read the rotor encoder, update the
    /// velocity, apply the PD (or nothing out of motor mode) as a current
    /// command.
    pub fn control_step(&mut self, t_s: f64, physics: &mut Physics) {
        let p = self.position_rad(physics);
        let n = self.history.len();
        self.history[self.head] = p;
        let oldest = if self.head + 1 == n { 0 } else { self.head + 1 };
        self.filled = (self.filled + 1).min(n);
        self.velocity_rad_s = if self.filled == n {
            (p - self.history[oldest]) * self.inv_window_s
        } else {
            0.0
        };
        self.head = oldest;

        let timeout_s = self.timeout_s;
        if self.motor_mode && timeout_s > 0.0 && t_s - self.last_command_s > timeout_s {
            self.motor_mode = false;
            self.stats.can_timeouts += 1;
        }
        let t = if self.motor_mode {
            let c = &self.command;
            let raw = f64::from(c.kp_nm_per_rad) * (f64::from(c.p_des_rad) - p)
                + f64::from(c.kd_nm_s_per_rad) * (f64::from(c.v_des_rad_s) - self.velocity_rad_s)
                + f64::from(c.t_ff_nm);
            let t_max = f64::from(self.cfg.t_max_nm);
            raw.clamp(-t_max, t_max)
        } else {
            0.0
        };
        self.torque_cmd_nm = t;
        physics.set_current_command(t / physics.torque_constant_nm_per_a());
    }
}
