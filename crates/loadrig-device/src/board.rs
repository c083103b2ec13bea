//! What the firmware touches, as small traits, and the one servo step that
//! both the STM32F103 firmware and the simulated rig run over them.
//!
//! A board implements [`MotorBus`] (bxCAN to the HT04), [`Transducer`] (the
//! ADC reading the DYN-207), [`ShaftEncoder`] (a timer in encoder mode),
//! [`Clutch`] (the PWM that sets the powder clutch) and [`Clock`].
//! [`Firmware`] owns the [`Device`] and the conversions from raw readings
//! (ADC codes, timer counts) to SI units; [`Firmware::servo_tick`] is called
//! at the motor bus's command rate.

use loadrig_mit::{Command, Limits, ReplyFilter, ReplyStats};
use loadrig_proto::MAX_FRAME_LEN;

use crate::device::{Device, DeviceConfig, Inputs, MotorFeedback};

/// One classic CAN data frame (standard 11-bit id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CanFrame {
    /// Standard 11-bit identifier (0..=0x7FF): the motor id on commands.
    pub id: u16,
    /// Data length code, 0..=8 bytes of `data` used.
    pub len: u8,
    /// Data bytes; those past `len` are 0 and not sent.
    pub data: [u8; 8],
}

impl CanFrame {
    /// A frame with the first `len` bytes of `data`; `len` is capped at 8.
    #[inline]
    pub fn new(id: u16, bytes: &[u8]) -> Self {
        let len = bytes.len().min(8);
        let mut data = [0u8; 8];
        data[..len].copy_from_slice(&bytes[..len]);
        Self {
            id,
            len: len as u8,
            data,
        }
    }

    /// The data bytes.
    #[inline]
    pub fn payload(&self) -> &[u8] {
        &self.data[..usize::from(self.len.min(8))]
    }
}

/// All transmit mailboxes are full: the frame was not queued.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusBusy;

/// The CAN bus to the motor.
pub trait MotorBus {
    /// Queue a frame for transmission.
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusBusy>;
    /// The next received frame, if any.
    fn receive(&mut self) -> Option<CanFrame>;
}

/// The torque transducer's ADC.
pub trait Transducer {
    /// The latest conversion, in ADC codes.
    fn read_code(&mut self) -> u16;
}

/// The shaft encoder's timer in encoder mode.
pub trait ShaftEncoder {
    /// The timer's counter (wraps at 2^16).
    fn read_count(&mut self) -> u16;
}

/// The powder clutch's set-torque output.
pub trait Clutch {
    /// Duty of the set-torque PWM, 0 (released) to 1 (rated torque).
    fn set_duty(&mut self, duty: f32);
}

/// The board's microsecond clock.
pub trait Clock {
    /// Microseconds since power-up; never goes backwards.
    fn now_us(&mut self) -> u64;
}

/// Everything the servo step needs.
pub trait Board: MotorBus + Transducer + ShaftEncoder + Clutch + Clock {}
impl<T: MotorBus + Transducer + ShaftEncoder + Clutch + Clock> Board for T {}

/// ADC code -> N·m: `torque = (code - zero_code) · gain`, with the codes at
/// either end of the ADC's span reported as saturated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransducerCalibration {
    /// Code at zero torque.
    pub zero_code: f32,
    /// N·m per code (negative if the conditioning inverts).
    pub gain_nm_per_code: f32,
    /// Highest code the ADC gives (4095 for 12 bits).
    pub code_max: u16,
    /// Rated range of the transducer, ±N·m.
    pub range_nm: f32,
}

impl TransducerCalibration {
    /// A transducer whose ±`range_nm` spans the whole ADC of `bits` bits,
    /// mid-code at zero (the bench's conditioning, `configs/rig/ht04.toml`).
    pub fn full_scale(range_nm: f32, bits: u32) -> Self {
        let codes = (1u32 << bits.min(16)) as f32;
        Self {
            zero_code: codes / 2.0,
            gain_nm_per_code: 2.0 * range_nm / codes,
            code_max: ((1u32 << bits.min(16)) - 1) as u16,
            range_nm,
        }
    }

    /// Torque of `code` and whether the reading is saturated (at the ADC's
    /// end codes or beyond the rated range) and so cannot be trusted.
    pub fn to_nm(&self, code: u16) -> (f32, bool) {
        let nm = (f32::from(code) - self.zero_code) * self.gain_nm_per_code;
        // A NaN torque (a broken calibration) counts as saturated too.
        let within = libm::fabsf(nm) <= self.range_nm;
        let saturated = code == 0 || code >= self.code_max || !within;
        (nm, saturated)
    }
}

/// Timer counts -> multi-turn angle, extending the 16-bit counter in
/// software. Called more often than half a counter span passes (at the
/// bench's 4096 counts/rev: 8 turns between calls), it never loses a wrap.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EncoderCounter {
    rad_per_count: f32,
    last: u16,
    counts: i64,
    started: bool,
}

impl EncoderCounter {
    /// `counts_per_rev`: counts of the timer per shaft turn (after the
    /// quadrature ×4); `invert` when the encoder counts the other way.
    pub fn new(counts_per_rev: u32, invert: bool) -> Self {
        let r = core::f32::consts::TAU / counts_per_rev.max(1) as f32;
        Self {
            rad_per_count: if invert { -r } else { r },
            last: 0,
            counts: 0,
            started: false,
        }
    }

    /// Extend `count` and return the angle, rad (0 at the first call).
    pub fn update(&mut self, count: u16) -> f32 {
        if self.started {
            self.counts += i64::from(count.wrapping_sub(self.last) as i16);
        } else {
            self.started = true;
        }
        self.last = count;
        self.counts as f32 * self.rad_per_count
    }

    /// Extended count since the first reading.
    pub fn counts(&self) -> i64 {
        self.counts
    }
}

/// How the motor's own units relate to the reducer output, and which motor
/// on the bus is ours.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorConfig {
    /// CAN id of the motor (its commands go to this id; its replies carry it
    /// in their first byte).
    pub motor_id: u8,
    /// The ranges the motor's driver is configured with.
    pub limits: Limits,
    /// Motor units per reducer-output unit of angle: 1 when the driver
    /// reports the output angle, the reducer ratio when it reports the
    /// rotor's (not known for the HT04: check on the bench).
    pub gear: f32,
    /// A motor silent for more than this many servo ticks is a fault.
    pub reply_timeout_ticks: u16,
}

impl MotorConfig {
    /// A reply in the motor's units -> the reducer output.
    pub fn feedback(&self, r: &loadrig_mit::Reply) -> MotorFeedback {
        let g = self.gear;
        if g == 1.0 {
            return MotorFeedback {
                angle_rad: r.position_rad,
                velocity_rad_s: r.velocity_rad_s,
                torque_nm: r.torque_nm,
            };
        }
        MotorFeedback {
            angle_rad: r.position_rad / g,
            velocity_rad_s: r.velocity_rad_s / g,
            torque_nm: r.torque_nm * g,
        }
    }

    /// A command at the reducer output -> the motor's units.
    pub fn command(&self, c: Command) -> Command {
        let g = self.gear;
        if g == 1.0 {
            return c;
        }
        let g2 = g * g;
        Command {
            p_des_rad: c.p_des_rad * g,
            v_des_rad_s: c.v_des_rad_s * g,
            kp_nm_per_rad: c.kp_nm_per_rad / g2,
            kd_nm_s_per_rad: c.kd_nm_s_per_rad / g2,
            t_ff_nm: c.t_ff_nm / g,
        }
    }
}

/// Why a board configuration cannot be used.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum BoardConfigError {
    /// A range of the motor's driver limits is unusable (which one inside).
    MotorLimits(loadrig_mit::InvalidLimits),
    /// The motor's gear factor is not finite or not positive.
    Gear,
    /// The transducer's gain is zero or not finite, its zero code not
    /// finite, or its range not positive.
    Transducer,
    /// A device setting is unusable (which one inside).
    Device(crate::DeviceConfigError),
}

impl core::fmt::Display for BoardConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            BoardConfigError::MotorLimits(e) => write!(f, "{e}"),
            BoardConfigError::Gear => {
                write!(f, "the motor's gear factor must be finite and positive")
            }
            BoardConfigError::Device(e) => write!(f, "{e}"),
            BoardConfigError::Transducer => write!(
                f,
                "the transducer calibration needs a finite non-zero gain, a finite zero code and a positive range"
            ),
        }
    }
}

/// Conversions and counters around the device core on one board.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoardConfig {
    /// The motor's CAN id, driver ranges and gear factor.
    pub motor: MotorConfig,
    /// ADC code -> N·m of the torque transducer.
    pub transducer: TransducerCalibration,
    /// Timer counts per shaft turn of the shaft encoder (after the quadrature ×4).
    pub encoder_counts_per_rev: u32,
    /// The shaft encoder counts the other way: its angle is negated.
    pub encoder_inverted: bool,
}

impl BoardConfig {
    /// The motor's limits valid, the gear factor finite and positive, the
    /// transducer's gain finite and non-zero, its zero code finite and its
    /// range positive.
    pub fn validate(&self) -> Result<(), BoardConfigError> {
        self.motor
            .limits
            .validate()
            .map_err(BoardConfigError::MotorLimits)?;
        if !(self.motor.gear.is_finite() && self.motor.gear > 0.0) {
            return Err(BoardConfigError::Gear);
        }
        let t = &self.transducer;
        if !(t.gain_nm_per_code.is_finite()
            && t.gain_nm_per_code != 0.0
            && t.zero_code.is_finite()
            && t.range_nm.is_finite()
            && t.range_nm > 0.0)
        {
            return Err(BoardConfigError::Transducer);
        }
        Ok(())
    }
}

/// Counters of the board side.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BoardStats {
    /// Motor replies taken and ignored (wrong length, other motor's id).
    pub replies: ReplyStats,
    /// Frames the bus would not take (a stale frame in a mailbox, the
    /// controller off the bus or bus-off).
    pub bus_busy: u32,
    /// Frames received from other ids than the motor's reply id.
    pub foreign_frames: u32,
}

/// The device core on a board: one call of [`Firmware::servo_tick`] per
/// command period.
pub struct Firmware {
    device: Device,
    cfg: BoardConfig,
    replies: ReplyFilter,
    encoder: EncoderCounter,
    stats: BoardStats,
    /// The frame the last tick computed, sent at the start of the next.
    next_frame: Option<CanFrame>,
}

impl Firmware {
    /// The device core with `device` settings on a board with `board`
    /// settings. Refuses settings that would make the conversions
    /// meaningless.
    pub fn new(device: DeviceConfig, board: BoardConfig) -> Result<Self, BoardConfigError> {
        board.validate()?;
        Ok(Self {
            device: Device::new(device, board.motor).map_err(BoardConfigError::Device)?,
            replies: ReplyFilter::new(board.motor.motor_id, board.motor.limits),
            encoder: EncoderCounter::new(board.encoder_counts_per_rev, board.encoder_inverted),
            cfg: board,
            stats: BoardStats::default(),
            next_frame: None,
        })
    }

    /// The device core (drive state, faults, its counters).
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The board settings it was made with.
    pub fn board_config(&self) -> &BoardConfig {
        &self.cfg
    }

    /// Counters of the board side since creation.
    pub fn stats(&self) -> BoardStats {
        BoardStats {
            replies: self.replies.stats(),
            ..self.stats
        }
    }

    /// The board's reset cause and counters, reported in the handshake.
    pub fn set_board_health(&mut self, health: loadrig_proto::BoardHealth) {
        self.device.set_board_health(health);
    }

    /// Bytes from the host's UART.
    pub fn uart_receive(&mut self, now_us: u64, bytes: &[u8]) {
        self.device.receive(now_us, bytes);
    }

    /// The next frame for the host's UART.
    pub fn uart_transmit<'a>(&mut self, out: &'a mut [u8; MAX_FRAME_LEN]) -> Option<&'a [u8]> {
        self.device.poll_transmit(out)
    }

    /// One servo step: send the frame the previous step computed, take the
    /// motor's replies, read the sensors, run the device core (its frame
    /// waits for the next step), set the clutch.
    ///
    /// The frame leaves first, at a fixed phase of the period (the start),
    /// not after the soft-float work of the tick: its exchange (~206-250
    /// µs at 1 Mbit/s) is then over before the next step reads the replies,
    /// whatever the tick's length, and every reply is exactly one step old
    /// when it is used. A command thus reaches the motor one period after
    /// the readings it was computed from.
    pub fn servo_tick(&mut self, board: &mut impl Board) {
        if let Some(frame) = self.next_frame.take()
            && board.transmit(&frame).is_err()
        {
            self.stats.bus_busy = self.stats.bus_busy.wrapping_add(1);
            self.device.motor_frame_not_sent();
        }
        let now_us = board.now_us();
        let mut feedback = None;
        while let Some(frame) = board.receive() {
            // Replies come on the master id 0 in public HT04 drivers; the
            // motor id is checked in the payload.
            if frame.id != 0 && frame.id != u16::from(self.cfg.motor.motor_id) {
                self.stats.foreign_frames = self.stats.foreign_frames.wrapping_add(1);
                continue;
            }
            if let Some(r) = self.replies.accept(frame.payload()) {
                feedback = Some(self.cfg.motor.feedback(&r));
            }
        }
        let (torque_raw_nm, torque_saturated) = self.cfg.transducer.to_nm(board.read_code());
        let shaft_angle_rad = self.encoder.update(board.read_count());
        let out = self.device.tick(
            now_us,
            &Inputs {
                motor: feedback,
                shaft_angle_rad,
                torque_raw_nm,
                torque_saturated,
            },
        );
        self.next_frame = Some(CanFrame::new(
            u16::from(self.cfg.motor.motor_id),
            &out.motor_frame,
        ));
        board.set_duty(out.clutch_duty);
    }
}
