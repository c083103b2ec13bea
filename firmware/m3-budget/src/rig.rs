//! A fake board and a small physics model behind it: what the firmware
//! sees on the bench, cheap enough to stay out of the measurement.
//!
//! The board's trait methods only copy values prepared between ticks (a
//! real board's are a few register accesses each); the motor's reply is
//! packed with `loadrig_mit::pack_reply`, the transducer gives a 12-bit
//! ADC code, the shaft encoder a wrapping 16-bit count. The physics (an
//! HT04 driver applying `kp·(p_des − p) + kd·(v_des − v) + t_ff` at 20 kHz
//! to the output inertia of configs/rig/ht04.toml, with friction) runs
//! between ticks, outside the measured regions.

use loadrig_device::board::{BusBusy, CanFrame, Clock, Clutch, MotorBus, ShaftEncoder, Transducer};
use loadrig_device::drivers::{CanTx, CanTxRegs, ControllerStatus};
use loadrig_device::mit::{self, Limits, MotorFrame, Reply};

/// bxCAN's MSR, ESR and TSR as words in RAM, read and written volatile as
/// the firmware's `Mailboxes` does on the peripheral: the mailbox rules
/// (`loadrig_device::drivers::CanTx`) run in the measured tick at the cost
/// of their register accesses.
pub struct FakeCanRegs {
    msr: u32,
    esr: u32,
    tsr: u32,
    mailbox: [u32; 4],
    pub loaded: Option<CanFrame>,
}

impl CanTxRegs for FakeCanRegs {
    fn status(&mut self) -> ControllerStatus {
        // SAFETY: volatile reads of plain fields.
        let (msr, esr) = unsafe {
            (
                core::ptr::read_volatile(&self.msr),
                core::ptr::read_volatile(&self.esr),
            )
        };
        ControllerStatus {
            offline: msr & 0b11 != 0,
            bus_off: esr & 0b100 != 0,
        }
    }
    fn pending(&mut self) -> u8 {
        // SAFETY: as above.
        let tsr = unsafe { core::ptr::read_volatile(&self.tsr) };
        (!(tsr >> 26) & 0b111) as u8
    }
    fn request_abort(&mut self, mask: u8) {
        // SAFETY: as above.
        unsafe { core::ptr::write_volatile(&mut self.tsr, u32::from(mask) << 7) };
    }
    fn load(&mut self, frame: &CanFrame) {
        // The mailbox's four words (identifier, length, two data words).
        let d = &frame.data;
        let words = [
            (u32::from(frame.id) << 21) | 1,
            u32::from(frame.len),
            u32::from_le_bytes([d[0], d[1], d[2], d[3]]),
            u32::from_le_bytes([d[4], d[5], d[6], d[7]]),
        ];
        for (slot, w) in self.mailbox.iter_mut().zip(words) {
            // SAFETY: as above.
            unsafe { core::ptr::write_volatile(slot, w) };
        }
        self.loaded = Some(*frame);
    }
}

/// What the firmware's servo tick talks to.
pub struct FakeBoard {
    pub now_us: u64,
    /// The motor's reply to the previous frame, waiting in the CAN FIFO.
    pub rx: Option<CanFrame>,
    /// The frame the firmware sent this tick.
    pub tx: Option<CanFrame>,
    pub can_tx: CanTx,
    pub can_regs: FakeCanRegs,
    pub adc_code: u16,
    pub encoder_count: u16,
    pub clutch_duty: f32,
}

impl FakeBoard {
    pub const fn new() -> Self {
        Self {
            now_us: 0,
            rx: None,
            tx: None,
            can_tx: CanTx::new(),
            // Running, error-free, all three mailboxes empty.
            can_regs: FakeCanRegs {
                msr: 0,
                esr: 0,
                tsr: 0b111 << 26,
                mailbox: [0; 4],
                loaded: None,
            },
            adc_code: 2048,
            encoder_count: 0,
            clutch_duty: 0.0,
        }
    }
}

impl MotorBus for FakeBoard {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusBusy> {
        self.can_tx
            .transmit(&mut self.can_regs, frame)
            .map_err(|_| BusBusy)?;
        self.tx = self.can_regs.loaded.take();
        Ok(())
    }

    fn receive(&mut self) -> Option<CanFrame> {
        self.rx.take()
    }
}

impl Transducer for FakeBoard {
    fn read_code(&mut self) -> u16 {
        self.adc_code
    }
}

impl ShaftEncoder for FakeBoard {
    fn read_count(&mut self) -> u16 {
        self.encoder_count
    }
}

impl Clutch for FakeBoard {
    fn set_duty(&mut self, duty: f32) {
        self.clutch_duty = duty;
    }
}

impl Clock for FakeBoard {
    fn now_us(&mut self) -> u64 {
        self.now_us
    }
}

/// Output-side inertia: rotor 6.3e-5 × 6² + reducer 2e-4 + shaft 1.5e-4 +
/// clutch rotor 2e-3 (configs/rig/ht04.toml), rigidly coupled.
const INERTIA_KG_M2: f32 = 0.0046;
/// Shaft-side share of the inertia: what the transducer feels of an
/// acceleration.
const SHAFT_SHARE: f32 = 2.15e-3 / INERTIA_KG_M2;
const VISCOUS_NM_S: f32 = 0.01;
const COULOMB_NM: f32 = 0.2;
const SUBSTEPS: u32 = 10;
const TORQUE_MAX_NM: f32 = 18.0;

/// The HT04 and the shaft behind it.
pub struct Motor {
    pub id: u8,
    limits: Limits,
    in_motor_mode: bool,
    cmd: mit::Command,
    pub angle_rad: f32,
    pub velocity_rad_s: f32,
    torque_nm: f32,
    shaft_torque_nm: f32,
    zero_offset_rad: f32,
    rng: u32,
}

impl Motor {
    pub fn new(id: u8, limits: Limits) -> Self {
        Self {
            id,
            limits,
            in_motor_mode: false,
            cmd: mit::Command::ZERO_TORQUE,
            angle_rad: 0.0,
            velocity_rad_s: 0.0,
            torque_nm: 0.0,
            shaft_torque_nm: 0.0,
            zero_offset_rad: 0.0,
            rng: 0x1234_5678,
        }
    }

    fn noise(&mut self) -> i32 {
        // xorshift32: -1, 0 or +1 ADC code of noise.
        self.rng ^= self.rng << 13;
        self.rng ^= self.rng >> 17;
        self.rng ^= self.rng << 5;
        (self.rng % 3) as i32 - 1
    }

    /// Take the firmware's frame of this tick (if it sent one), step the
    /// physics over `dt_s`, and leave the reply and the sensor readings on
    /// the board for the next tick.
    pub fn step(&mut self, board: &mut FakeBoard, dt_s: f32) {
        let mut answer = false;
        if let Some(frame) = board.tx.take()
            && frame.id == u16::from(self.id)
        {
            answer = true;
            match mit::parse_to_motor(frame.payload(), &self.limits) {
                Ok(MotorFrame::EnterMotorMode) => self.in_motor_mode = true,
                Ok(MotorFrame::ExitMotorMode) => {
                    self.in_motor_mode = false;
                    self.cmd = mit::Command::ZERO_TORQUE;
                }
                Ok(MotorFrame::SetZero) => self.zero_offset_rad = self.angle_rad,
                Ok(MotorFrame::Command(c)) => {
                    if self.in_motor_mode {
                        self.cmd = c;
                    }
                }
                Err(_) => answer = false,
            }
        }
        let h = dt_s / SUBSTEPS as f32;
        for _ in 0..SUBSTEPS {
            let p = self.angle_rad - self.zero_offset_rad;
            let c = &self.cmd;
            let t = if self.in_motor_mode {
                (c.kp_nm_per_rad * (c.p_des_rad - p)
                    + c.kd_nm_s_per_rad * (c.v_des_rad_s - self.velocity_rad_s)
                    + c.t_ff_nm)
                    .clamp(-TORQUE_MAX_NM, TORQUE_MAX_NM)
            } else {
                0.0
            };
            let v = self.velocity_rad_s;
            let friction = VISCOUS_NM_S * v + COULOMB_NM * v / (abs(v) + 0.05);
            let accel = (t - friction) / INERTIA_KG_M2;
            self.velocity_rad_s += h * accel;
            self.angle_rad += h * self.velocity_rad_s;
            self.torque_nm = t;
            self.shaft_torque_nm = SHAFT_SHARE * INERTIA_KG_M2 * accel;
        }
        if answer {
            let reply = Reply {
                motor_id: self.id,
                position_rad: self.angle_rad - self.zero_offset_rad,
                velocity_rad_s: self.velocity_rad_s,
                torque_nm: self.torque_nm,
            };
            // Public HT04 drivers answer on the master id 0.
            board.rx = Some(CanFrame::new(0, &mit::pack_reply(&reply, &self.limits)));
        }
        // DYN-207 ±20 N·m over the 12-bit ADC, mid-code at zero, ±1 code noise.
        let code = 2048 + round(self.shaft_torque_nm * 4096.0 / 40.0) + self.noise();
        board.adc_code = code.clamp(1, 4094) as u16;
        // SE58T20, 4096 counts per turn, on the (rigidly coupled) shaft.
        let counts = round(self.angle_rad * 4096.0 / core::f32::consts::TAU);
        board.encoder_count = counts as u16;
    }
}

fn abs(x: f32) -> f32 {
    if x < 0.0 { -x } else { x }
}

fn round(x: f32) -> i32 {
    if x < 0.0 {
        (x - 0.5) as i32
    } else {
        (x + 0.5) as i32
    }
}
