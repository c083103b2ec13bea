//! The HT04's CAN protocol: the MIT Mini Cheetah motor-controller frames.
//!
//! Every field is a fixed-point number over a configured range
//! ([`Limits`]): `u = trunc((x - min) * (2^bits - 1) / (max - min))` after
//! clamping into `[min, max]`, and back `x = u * (max - min) / (2^bits - 1) + min`.
//!
//! - A **command** (host of the bus -> motor, DLC 8, standard id = motor id):
//!   position 16 bit, velocity 12, kp 12, kd 12, feed-forward torque 12,
//!   packed MSB first. The driver applies
//!   `T = kp (p_des - p) + kd (v_des - v) + t_ff` on its own encoder.
//! - **Special frames** (DLC 8): `FF×7 FC` enter motor mode, `… FD` exit,
//!   `… FE` set the present position as zero.
//! - A **reply** (motor -> bus, DLC 6) to every frame: motor id, position
//!   16 bit, velocity 12, torque 12.
//!
//! Input policy: finite values outside a field's range are **clamped** (the
//! frame can only say the range's end; [`Packed::clamped`] says it
//! happened), non-finite values are **refused** ([`PackError`]): a NaN has no
//! nearest representable value, and a command built from one is a bug
//! upstream that must stop the drive, not move it.
#![no_std]
#![forbid(unsafe_code)]

use core::fmt;

/// Payload of the enter-motor-mode frame.
pub const ENTER_MOTOR_MODE: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFC];
/// Payload of the exit-motor-mode frame.
pub const EXIT_MOTOR_MODE: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD];
/// Payload of the set-zero frame (the present position becomes 0).
pub const SET_ZERO: [u8; 8] = [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFE];

/// Length of a command frame's data.
pub const COMMAND_LEN: usize = 8;
/// Length of a reply frame's data.
pub const REPLY_LEN: usize = 6;

/// Bits of the position field (command and reply).
pub const POSITION_BITS: u32 = 16;
/// Bits of the velocity field (command and reply).
pub const VELOCITY_BITS: u32 = 12;
/// Bits of the stiffness gain field (command only).
pub const KP_BITS: u32 = 12;
/// Bits of the damping gain field (command only).
pub const KD_BITS: u32 = 12;
/// Bits of the torque field (feed-forward in a command, measured in a reply).
pub const TORQUE_BITS: u32 = 12;

/// `2^bits - 1` of the widest field (16 bits).
const MAX_FULL_SCALE: f32 = 65535.0;

/// The closed interval a field spans.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range {
    /// Value of code 0, in the field's unit.
    pub min: f32,
    /// Value of the all-ones code, in the field's unit; must exceed `min`.
    pub max: f32,
}

impl Range {
    /// `min ..= max`, in the field's unit (not checked: see [`Limits::validate`]).
    pub const fn new(min: f32, max: f32) -> Self {
        Self { min, max }
    }

    /// `-x ..= x`.
    pub const fn symmetric(x: f32) -> Self {
        Self { min: -x, max: x }
    }

    /// Finite, `max > min`, and a span small enough that `span * (2^16 - 1)`
    /// (the largest intermediate of [`float_to_uint`] and [`uint_to_float`])
    /// is finite: a wider range would code to NaN or infinity.
    fn valid(&self) -> bool {
        self.min.is_finite()
            && self.max.is_finite()
            && self.max > self.min
            && ((self.max - self.min) * MAX_FULL_SCALE).is_finite()
    }

    /// One least-significant bit of a field of `bits` bits over this range.
    pub fn lsb(&self, bits: u32) -> f32 {
        (self.max - self.min) / ((1u32 << bits) - 1) as f32
    }
}

/// The ranges the motor's driver is configured with. They are driver
/// settings (T_MAX differs between HT04 firmwares): configuration, not code.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Position, rad.
    pub p_rad: Range,
    /// Velocity, rad/s.
    pub v_rad_s: Range,
    /// Stiffness gain, N·m/rad.
    pub kp_nm_per_rad: Range,
    /// Damping gain, N·m·s/rad.
    pub kd_nm_s_per_rad: Range,
    /// Torque (feed-forward in commands, measured in replies), N·m.
    pub t_nm: Range,
}

/// Why a [`Limits`] cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InvalidLimits {
    /// The field whose range is not finite, not increasing, or too wide.
    pub field: Field,
}

impl fmt::Display for InvalidLimits {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "the {} range must be finite with max > min; check the motor's driver settings",
            self.field.name()
        )
    }
}

impl Limits {
    /// The ranges every public HT04 driver agrees on (P ±95.5 rad, V ±45
    /// rad/s, KP 0-500, KD 0-5) with the torque range `±t_max_nm`, which
    /// differs between firmwares (±18, ±35, ±40 N·m are in use).
    pub const fn ht04(t_max_nm: f32) -> Self {
        Self {
            p_rad: Range::symmetric(95.5),
            v_rad_s: Range::symmetric(45.0),
            kp_nm_per_rad: Range::new(0.0, 500.0),
            kd_nm_s_per_rad: Range::new(0.0, 5.0),
            t_nm: Range::symmetric(t_max_nm),
        }
    }

    /// Every range finite with max > min (and a span that does not overflow
    /// the fixed-point arithmetic, i.e. below about 5e33).
    pub fn validate(&self) -> Result<(), InvalidLimits> {
        let fields = [
            (Field::Position, self.p_rad),
            (Field::Velocity, self.v_rad_s),
            (Field::Kp, self.kp_nm_per_rad),
            (Field::Kd, self.kd_nm_s_per_rad),
            (Field::Torque, self.t_nm),
        ];
        for (field, r) in fields {
            if !r.valid() {
                return Err(InvalidLimits { field });
            }
        }
        Ok(())
    }
}

/// A field of a command or reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Field {
    /// Position (`p_des` in a command), rad.
    Position,
    /// Velocity (`v_des` in a command), rad/s.
    Velocity,
    /// Stiffness gain, N·m/rad (commands only).
    Kp,
    /// Damping gain, N·m·s/rad (commands only).
    Kd,
    /// Torque (feed-forward in a command, measured in a reply), N·m.
    Torque,
}

impl Field {
    /// Lower-case name of the field, for messages (`"position"`, `"kp"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Field::Position => "position",
            Field::Velocity => "velocity",
            Field::Kp => "kp",
            Field::Kd => "kd",
            Field::Torque => "torque",
        }
    }
}

/// What the driver is told: `T = kp (p_des - p) + kd (v_des - v) + t_ff`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Desired position on the motor's encoder, rad (within [`Limits::p_rad`]).
    pub p_des_rad: f32,
    /// Desired velocity, rad/s (within [`Limits::v_rad_s`]).
    pub v_des_rad_s: f32,
    /// Stiffness gain on the position error, N·m/rad (0 disables it).
    pub kp_nm_per_rad: f32,
    /// Damping gain on the velocity error, N·m·s/rad (0 disables it).
    pub kd_nm_s_per_rad: f32,
    /// Feed-forward torque added to the gains' output, N·m.
    pub t_ff_nm: f32,
}

impl Command {
    /// Zero gains, zero torque: the motor applies nothing (used to poll its
    /// state while the drive is disabled).
    pub const ZERO_TORQUE: Self = Self {
        p_des_rad: 0.0,
        v_des_rad_s: 0.0,
        kp_nm_per_rad: 0.0,
        kd_nm_s_per_rad: 0.0,
        t_ff_nm: 0.0,
    };
}

/// A command refused because a field is not a finite number.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PackError {
    /// The field that is NaN or infinite.
    pub field: Field,
}

impl fmt::Display for PackError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "the {} field of a motor command is not finite; the command was not sent",
            self.field.name()
        )
    }
}

/// A packed command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Packed {
    /// The frame's data bytes, to send on the motor's CAN id.
    pub data: [u8; COMMAND_LEN],
    /// At least one field was outside its range and was clamped.
    pub clamped: bool,
}

/// Fixed-point code of `x` (clamped into `range`) on `bits` bits (1 to 16),
/// and whether it had to be clamped. `x` must be finite.
pub fn float_to_uint(x: f32, range: Range, bits: u32) -> (u16, bool) {
    let clamped_x = x.max(range.min).min(range.max);
    let span = range.max - range.min;
    let top = (1u32 << bits) - 1;
    if clamped_x >= range.max {
        // `span * full / span` rounds to just below `full` for about a
        // quarter of all spans, which would make the range's end (and every
        // value clamped to it) one code short.
        return (top as u16, clamped_x != x);
    }
    let full = top as f32;
    // Same order of operations as the reference firmware; `as` truncates
    // (and saturates, so rounding error at the top cannot overflow).
    let u = ((clamped_x - range.min) * full / span) as u32;
    (u.min(top) as u16, clamped_x != x)
}

/// Value of the fixed-point code `u` on `bits` bits over `range`.
pub fn uint_to_float(u: u16, range: Range, bits: u32) -> f32 {
    let span = range.max - range.min;
    let full = ((1u32 << bits) - 1) as f32;
    f32::from(u) * span / full + range.min
}

fn finite(x: f32, field: Field) -> Result<f32, PackError> {
    if x.is_finite() {
        Ok(x)
    } else {
        Err(PackError { field })
    }
}

/// Pack a command: out-of-range fields clamped, non-finite ones refused.
///
/// A command whose codes are all ones except a torque code of `0xFFC`,
/// `0xFFD` or `0xFFE` (p, v, kp, kd at their maxima, t just below its
/// maximum) would be bit-identical to [`ENTER_MOTOR_MODE`],
/// [`EXIT_MOTOR_MODE`] or [`SET_ZERO`], and the driver would execute that
/// instead. Such a command is sent with kd one code lower (one LSB, within
/// the quantization of every other command; not reported as clamped).
pub fn pack_command(cmd: &Command, lim: &Limits) -> Result<Packed, PackError> {
    let (codes, clamped) = command_codes_of(cmd, lim)?;
    Ok(Packed {
        data: pack_codes(codes),
        clamped,
    })
}

/// The fields' codes (p, v, kp, kd, t) and whether any was clamped: the
/// first half of [`pack_command`], same policy (clamped if finite, refused
/// if not), for callers that adjust a field before packing.
pub fn command_codes_of(cmd: &Command, lim: &Limits) -> Result<([u16; 5], bool), PackError> {
    let (p, cp) = float_to_uint(
        finite(cmd.p_des_rad, Field::Position)?,
        lim.p_rad,
        POSITION_BITS,
    );
    let (v, cv) = float_to_uint(
        finite(cmd.v_des_rad_s, Field::Velocity)?,
        lim.v_rad_s,
        VELOCITY_BITS,
    );
    let (kp, ckp) = float_to_uint(
        finite(cmd.kp_nm_per_rad, Field::Kp)?,
        lim.kp_nm_per_rad,
        KP_BITS,
    );
    let (kd, ckd) = float_to_uint(
        finite(cmd.kd_nm_s_per_rad, Field::Kd)?,
        lim.kd_nm_s_per_rad,
        KD_BITS,
    );
    let (t, ct) = float_to_uint(finite(cmd.t_ff_nm, Field::Torque)?, lim.t_nm, TORQUE_BITS);
    Ok(([p, v, kp, kd, t], cp || cv || ckp || ckd || ct))
}

/// A command frame from codes already computed (p, v, kp, kd, t), each
/// within its field's bits. Like [`pack_command`], a command whose bytes
/// would read as a special frame is sent with kd one code lower.
pub fn pack_codes([p, v, kp, kd, t]: [u16; 5]) -> [u8; COMMAND_LEN] {
    let data = command_bytes([p, v, kp, kd, t]);
    if is_special(&data) {
        // Only reachable with kd = 0xFFF, so this cannot underflow.
        command_bytes([p, v, kp, kd.saturating_sub(1), t])
    } else {
        data
    }
}

/// Whether `data` is one of the special frames.
fn is_special(data: &[u8; COMMAND_LEN]) -> bool {
    [ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO].contains(data)
}

/// A command frame from its codes in field order (p, v, kp, kd, t).
fn command_bytes([p, v, kp, kd, t]: [u16; 5]) -> [u8; COMMAND_LEN] {
    [
        (p >> 8) as u8,
        (p & 0xFF) as u8,
        (v >> 4) as u8,
        (((v & 0xF) << 4) | (kp >> 8)) as u8,
        (kp & 0xFF) as u8,
        (kd >> 4) as u8,
        (((kd & 0xF) << 4) | (t >> 8)) as u8,
        (t & 0xFF) as u8,
    ]
}

/// The raw codes of a command frame, in field order (p, v, kp, kd, t).
pub fn command_codes(data: &[u8; COMMAND_LEN]) -> [u16; 5] {
    let b = data.map(u16::from);
    [
        (b[0] << 8) | b[1],
        (b[2] << 4) | (b[3] >> 4),
        ((b[3] & 0xF) << 8) | b[4],
        (b[5] << 4) | (b[6] >> 4),
        ((b[6] & 0xF) << 8) | b[7],
    ]
}

/// Unpack a command frame's fields (what the motor's driver reads).
pub fn unpack_command(data: &[u8; COMMAND_LEN], lim: &Limits) -> Command {
    let [p, v, kp, kd, t] = command_codes(data);
    Command {
        p_des_rad: uint_to_float(p, lim.p_rad, POSITION_BITS),
        v_des_rad_s: uint_to_float(v, lim.v_rad_s, VELOCITY_BITS),
        kp_nm_per_rad: uint_to_float(kp, lim.kp_nm_per_rad, KP_BITS),
        kd_nm_s_per_rad: uint_to_float(kd, lim.kd_nm_s_per_rad, KD_BITS),
        t_ff_nm: uint_to_float(t, lim.t_nm, TORQUE_BITS),
    }
}

/// A frame as the motor's driver sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MotorFrame {
    /// [`ENTER_MOTOR_MODE`]: the driver starts applying commands.
    EnterMotorMode,
    /// [`EXIT_MOTOR_MODE`]: the driver stops applying torque.
    ExitMotorMode,
    /// [`SET_ZERO`]: the present position becomes 0 rad.
    SetZero,
    /// Any other 8 bytes: a command, its fields decoded over the limits.
    Command(Command),
}

/// Why the motor ignores a frame addressed to it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// Not 8 data bytes: the length it had.
    Length(usize),
}

/// What the motor's driver makes of a frame's data.
pub fn parse_to_motor(data: &[u8], lim: &Limits) -> Result<MotorFrame, FrameError> {
    let d: &[u8; COMMAND_LEN] = data
        .try_into()
        .map_err(|_| FrameError::Length(data.len()))?;
    Ok(match *d {
        ENTER_MOTOR_MODE => MotorFrame::EnterMotorMode,
        EXIT_MOTOR_MODE => MotorFrame::ExitMotorMode,
        SET_ZERO => MotorFrame::SetZero,
        _ => MotorFrame::Command(unpack_command(d, lim)),
    })
}

/// The motor's state as it reports it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Reply {
    /// CAN id of the motor that sent the reply (data byte 0).
    pub motor_id: u8,
    /// Position on the motor's encoder, rad (16-bit over [`Limits::p_rad`]).
    pub position_rad: f32,
    /// Velocity, rad/s (12-bit over [`Limits::v_rad_s`]).
    pub velocity_rad_s: f32,
    /// Torque the driver reports, N·m (12-bit over [`Limits::t_nm`]).
    pub torque_nm: f32,
}

/// Pack a reply (what the motor's driver sends). Values are clamped into
/// their ranges; a non-finite value is sent as 0.0 (clamped into the range
/// like any other; the driver's own state is always finite, the simulated
/// motor never passes one).
pub fn pack_reply(reply: &Reply, lim: &Limits) -> [u8; REPLY_LEN] {
    let f = |x: f32| if x.is_finite() { x } else { 0.0 };
    let (p, _) = float_to_uint(f(reply.position_rad), lim.p_rad, POSITION_BITS);
    let (v, _) = float_to_uint(f(reply.velocity_rad_s), lim.v_rad_s, VELOCITY_BITS);
    let (t, _) = float_to_uint(f(reply.torque_nm), lim.t_nm, TORQUE_BITS);
    [
        reply.motor_id,
        (p >> 8) as u8,
        (p & 0xFF) as u8,
        (v >> 4) as u8,
        (((v & 0xF) << 4) | (t >> 8)) as u8,
        (t & 0xFF) as u8,
    ]
}

/// Parse a reply's data without checking whose it is.
pub fn unpack_reply(data: &[u8; REPLY_LEN], lim: &Limits) -> Reply {
    let b = data.map(u16::from);
    let p = (b[1] << 8) | b[2];
    let v = (b[3] << 4) | (b[4] >> 4);
    let t = ((b[4] & 0xF) << 8) | b[5];
    Reply {
        motor_id: data[0],
        position_rad: uint_to_float(p, lim.p_rad, POSITION_BITS),
        velocity_rad_s: uint_to_float(v, lim.v_rad_s, VELOCITY_BITS),
        torque_nm: uint_to_float(t, lim.t_nm, TORQUE_BITS),
    }
}

/// Replies accepted and ignored by a [`ReplyFilter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplyStats {
    /// Replies from the filter's motor, passed on (wraps at `u32::MAX`).
    pub accepted: u32,
    /// Frames whose data was not [`REPLY_LEN`] bytes.
    pub wrong_length: u32,
    /// Frames of the right length from another motor.
    pub wrong_id: u32,
}

/// Accepts the replies of one motor and counts what it ignores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReplyFilter {
    motor_id: u8,
    limits: Limits,
    stats: ReplyStats,
}

impl ReplyFilter {
    /// A filter for the replies of motor `motor_id` (its CAN id), decoded over
    /// `limits`; all counts at 0.
    pub fn new(motor_id: u8, limits: Limits) -> Self {
        Self {
            motor_id,
            limits,
            stats: ReplyStats::default(),
        }
    }

    /// Counts of the replies accepted and ignored so far.
    pub fn stats(&self) -> ReplyStats {
        self.stats
    }

    /// The reply in `data` if it is one of our motor's; otherwise counted
    /// and ignored.
    pub fn accept(&mut self, data: &[u8]) -> Option<Reply> {
        let Ok(d) = <&[u8; REPLY_LEN]>::try_from(data) else {
            self.stats.wrong_length = self.stats.wrong_length.wrapping_add(1);
            return None;
        };
        if d[0] != self.motor_id {
            self.stats.wrong_id = self.stats.wrong_id.wrapping_add(1);
            return None;
        }
        self.stats.accepted = self.stats.accepted.wrapping_add(1);
        Some(unpack_reply(d, &self.limits))
    }
}
