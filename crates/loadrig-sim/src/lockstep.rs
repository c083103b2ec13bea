//! The simulated rig in virtual time: physics plus the device core, advanced
//! by hand, far faster than real time.
//!
//! Host bytes go in with [`SimRig::host_write`]; the device's frames come out
//! of [`SimRig::take_output`]. The same framing and the same device code run
//! as on the pty and on the bench; only the clock differs.

use loadrig_device::{
    BusBusy, CanFrame, Clock, Clutch, Device, Firmware, MotorBus, ShaftEncoder, Transducer,
};
use loadrig_proto::MAX_FRAME_LEN;

use crate::can::{BusFrame, BusStats, CanBus, Direction, RxFifo};
use crate::config::SimConfig;
use crate::ht04::{DriverStats, Ht04};
use crate::physics::{Physics, Sensors, Truth};

/// Physics, the HT04's driver, the CAN bus and the device core in lockstep.
pub struct SimRig {
    physics: Physics,
    motor: Ht04,
    bus: CanBus,
    rx_fifo: RxFifo,
    firmware: Firmware,
    clutch_max_nm: f64,
    /// The transducer ADC's mid-code (the simulated sensor gives its code
    /// signed about it).
    torque_zero_code: i32,
    now_us: u64,
    servo_period_us: u64,
    physics_steps_per_servo: usize,
    step_us: f64,
    out: Vec<u8>,
    telemetry_sent: u64,
    truth_at_telemetry: Option<Truth>,
    /// Device clock (`Telemetry::time_us`) of the latest telemetry frame.
    telemetry_time_us: Option<u64>,
    /// CAN frames since the last [`SimRig::drain_can_log`], when logging.
    can_log: Option<Vec<BusFrame>>,
    /// Frames to the motor its driver loses (see [`SimRig::drop_to_motor`]).
    drops: Option<FrameDrops>,
}

/// Which frames to the motor the driver loses: the next `count` whose data
/// `matches` says so.
#[derive(Debug, Clone, Copy)]
struct FrameDrops {
    matches: fn(&CanFrame) -> bool,
    count: u32,
}

/// Why a rig cannot be simulated with a configuration.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    #[error(
        "the servo period ({servo_period_s} s) is not a whole number of physics steps ({step_s} s): choose device.servo_rate_hz and physics step so that one divides the other"
    )]
    /// The servo period is not a whole number of physics steps.
    StepMismatch {
        /// The servo period, 1/`device.servo_rate_hz`, s.
        servo_period_s: f64,
        /// The physics step, `simulation.step_s`, s.
        step_s: f64,
    },
    #[error("device.servo_rate_hz must be between 1 and 1000000, got {0}")]
    /// `device.servo_rate_hz` is 0 or above 1 MHz (the value given).
    ServoRate(u32),
    #[error(
        "motor_driver.loop_rate_hz ({loop_rate_hz}) must equal the physics rate (1/simulation.step_s = {physics_rate_hz} Hz): the simulator runs the driver's PD once per physics step"
    )]
    /// The driver's loop rate is not the physics rate.
    DriverRate {
        /// `motor_driver.loop_rate_hz` as given, Hz.
        loop_rate_hz: u32,
        /// The physics rate, 1/`simulation.step_s`, Hz.
        physics_rate_hz: f64,
    },
    #[error("the simulated board's configuration is invalid: {0}")]
    /// The board's configuration derived from the rig file was refused.
    Board(loadrig_device::BoardConfigError),
}

/// The board the firmware sees during one servo tick.
struct TickBoard<'a> {
    now_us: u64,
    now_s: f64,
    bus: &'a mut CanBus,
    rx_fifo: &'a mut RxFifo,
    sensors: Sensors,
    torque_zero_code: i32,
    duty: f32,
}

impl MotorBus for TickBoard<'_> {
    fn transmit(&mut self, frame: &CanFrame) -> Result<(), BusBusy> {
        if self.bus.transmit_from_device(self.now_s, *frame) {
            Ok(())
        } else {
            Err(BusBusy)
        }
    }
    fn receive(&mut self) -> Option<CanFrame> {
        self.rx_fifo.pop()
    }
}
impl Transducer for TickBoard<'_> {
    fn read_code(&mut self) -> u16 {
        (self.sensors.torque_code + self.torque_zero_code).clamp(0, i32::from(u16::MAX)) as u16
    }
}
impl ShaftEncoder for TickBoard<'_> {
    fn read_count(&mut self) -> u16 {
        // A 16-bit timer sees the count modulo 2^16.
        self.sensors.shaft_counts.rem_euclid(1 << 16) as u16
    }
}
impl Clutch for TickBoard<'_> {
    fn set_duty(&mut self, duty: f32) {
        self.duty = duty;
    }
}
impl Clock for TickBoard<'_> {
    fn now_us(&mut self) -> u64 {
        self.now_us
    }
}

impl SimRig {
    /// A rig at rest at t = 0 with noise from `seed`.
    pub fn new(config: &SimConfig, seed: u64) -> Result<Self, LockstepError> {
        let physics = Physics::new(&config.rig, seed);
        let device_cfg = config.device_config(physics.torque_constant_nm_per_a());
        let rate = device_cfg.servo_rate_hz;
        if rate == 0 || rate > 1_000_000 || 1_000_000 % rate != 0 {
            return Err(LockstepError::ServoRate(rate));
        }
        let servo_period_us = 1_000_000 / u64::from(rate);
        let servo_period_s = servo_period_us as f64 * 1e-6;
        let step_s = physics.step_s();
        let ratio = servo_period_s / step_s;
        let steps = ratio.round();
        if steps < 1.0 || (ratio - steps).abs() > 1e-6 {
            return Err(LockstepError::StepMismatch {
                servo_period_s,
                step_s,
            });
        }
        let physics_rate_hz = 1.0 / step_s;
        if (f64::from(config.driver.loop_rate_hz) - physics_rate_hz).abs() > 1e-6 * physics_rate_hz
        {
            return Err(LockstepError::DriverRate {
                loop_rate_hz: config.driver.loop_rate_hz,
                physics_rate_hz,
            });
        }
        let firmware =
            Firmware::new(device_cfg, config.board_config()).map_err(LockstepError::Board)?;
        Ok(Self {
            motor: Ht04::new(config.driver, step_s),
            bus: CanBus::new(config.bus.into()),
            rx_fifo: RxFifo::new(config.bus.rx_fifo_depth),
            firmware,
            clutch_max_nm: f64::from(config.device.clutch_max_nm),
            torque_zero_code: 1 << (config.rig.torque_sensor.adc_bits.min(16) - 1),
            physics,
            now_us: 0,
            servo_period_us,
            physics_steps_per_servo: steps as usize,
            step_us: step_s * 1e6,
            out: Vec::with_capacity(4096),
            telemetry_sent: 0,
            truth_at_telemetry: None,
            telemetry_time_us: None,
            can_log: None,
            drops: None,
        })
    }

    /// Device clock.
    pub fn now_us(&self) -> u64 {
        self.now_us
    }

    /// The servo period (one tick of the firmware), µs.
    pub fn servo_period_us(&self) -> u64 {
        self.servo_period_us
    }

    /// The rig's physics (truth and sensors).
    pub fn physics(&self) -> &Physics {
        &self.physics
    }

    /// The physics, for tests that need to disturb the rig.
    pub fn physics_mut(&mut self) -> &mut Physics {
        &mut self.physics
    }

    /// The device core the firmware runs.
    pub fn device(&self) -> &Device {
        self.firmware.device()
    }

    /// The firmware around the device core (board counters).
    pub fn firmware(&self) -> &Firmware {
        &self.firmware
    }

    /// The simulated HT04 driver.
    pub fn motor(&self) -> &Ht04 {
        &self.motor
    }

    /// The simulated HT04 driver's counters.
    pub fn motor_stats(&self) -> DriverStats {
        self.motor.stats()
    }

    /// The CAN bus's counters.
    pub fn bus_stats(&self) -> BusStats {
        self.bus.stats()
    }

    /// Keep every CAN frame from now on for [`SimRig::drain_can_log`].
    pub fn log_can(&mut self, on: bool) {
        self.can_log = on.then(Vec::new);
    }

    /// The CAN frames since the last call (empty unless logging).
    /// (Drained in place: the log keeps its capacity, so that the real-time
    /// loop does not allocate per tick.)
    pub fn drain_can_log(&mut self) -> impl Iterator<Item = BusFrame> + '_ {
        self.can_log.iter_mut().flat_map(|log| log.drain(..))
    }

    /// The next `count` frames to the motor for which `matches` is true
    /// cross the bus (and are logged) but the driver loses them: it neither
    /// applies nor answers them, as when its receive path drops a frame.
    pub fn drop_to_motor(&mut self, matches: fn(&CanFrame) -> bool, count: u32) {
        self.drops = Some(FrameDrops { matches, count });
    }

    /// Frames still to be dropped by [`SimRig::drop_to_motor`].
    pub fn drops_left(&self) -> u32 {
        self.drops.map_or(0, |d| d.count)
    }

    /// True state behind the sensors.
    pub fn truth(&self) -> Truth {
        self.physics.truth()
    }

    /// True state at the instant the sensors of the latest telemetry frame
    /// were read (None before the first frame).
    pub fn truth_at_telemetry(&self) -> Option<Truth> {
        self.truth_at_telemetry
    }

    /// Device clock (`Telemetry::time_us`) of the latest telemetry frame,
    /// the instant of [`SimRig::truth_at_telemetry`] (None before the first).
    pub fn telemetry_time_us(&self) -> Option<u64> {
        self.telemetry_time_us
    }

    /// Telemetry frames the device has sent since power-up.
    pub fn telemetry_sent(&self) -> u64 {
        self.firmware.device().stats().telemetry_sent
    }

    /// Bytes from the host, arriving now.
    pub fn host_write(&mut self, bytes: &[u8]) {
        self.firmware.uart_receive(self.now_us, bytes);
    }

    /// One servo tick: read the sensors, run the firmware (which first sends
    /// the motor frame of the previous tick on the bus, at the tick's start
    /// as the board does), apply the clutch, then advance the bus, the
    /// motor's driver and the physics by one servo period, one physics step
    /// at a time.
    pub fn step_servo(&mut self) {
        let sensors = self.physics.read_sensors();
        let now_s = self.now_us as f64 * 1e-6;
        let sent_before = self.firmware.device().stats().telemetry_sent;
        let mut board = TickBoard {
            now_us: self.now_us,
            now_s,
            bus: &mut self.bus,
            rx_fifo: &mut self.rx_fifo,
            sensors,
            torque_zero_code: self.torque_zero_code,
            duty: 0.0,
        };
        self.firmware.servo_tick(&mut board);
        let duty = f64::from(board.duty);
        if self.firmware.device().stats().telemetry_sent != sent_before {
            self.truth_at_telemetry = Some(self.physics.truth());
            self.telemetry_time_us = Some(self.now_us);
        }
        self.physics
            .set_clutch(duty > 0.0, duty * self.clutch_max_nm);
        let mut buf = [0u8; MAX_FRAME_LEN];
        while let Some(frame) = self.firmware.uart_transmit(&mut buf) {
            self.out.extend_from_slice(frame);
        }
        for k in 0..self.physics_steps_per_servo {
            let t_s = (self.now_us as f64 + k as f64 * self.step_us) * 1e-6;
            let (motor, rx_fifo, physics, log, drops) = (
                &mut self.motor,
                &mut self.rx_fifo,
                &self.physics,
                &mut self.can_log,
                &mut self.drops,
            );
            self.bus.advance(t_s, |bus, bf: BusFrame| {
                if let Some(log) = log.as_mut() {
                    log.push(bf);
                }
                match bf.direction {
                    Direction::ToMotor => {
                        if let Some(d) = drops.as_mut()
                            && d.count > 0
                            && (d.matches)(&bf.frame)
                        {
                            d.count -= 1;
                            return;
                        }
                        if let Some(reply) = motor.on_frame(bf.t_s, &bf.frame, physics) {
                            bus.transmit_from_motor(bf.t_s + motor.settings().reply_delay_s, reply);
                        }
                    }
                    Direction::FromMotor => {
                        if !rx_fifo.push(bf.frame) {
                            bus.count_rx_overrun();
                        }
                    }
                }
            });
            self.motor.control_step(t_s, &mut self.physics);
            self.physics.step();
        }
        self.now_us += self.servo_period_us;
    }

    /// Run servo ticks until the device clock reaches `t_us`.
    pub fn run_until_us(&mut self, t_us: u64) {
        while self.now_us < t_us {
            self.step_servo();
        }
    }

    /// Run servo ticks until the device has sent one more telemetry frame
    /// (or `max_us` of device time has passed); true when one was sent.
    pub fn run_until_telemetry(&mut self, max_us: u64) -> bool {
        let deadline = self.now_us + max_us;
        while self.now_us < deadline {
            self.step_servo();
            let sent = self.firmware.device().stats().telemetry_sent;
            if sent > self.telemetry_sent {
                self.telemetry_sent = sent;
                return true;
            }
        }
        false
    }

    /// Bytes the device has sent since the last call.
    pub fn take_output(&mut self) -> Vec<u8> {
        core::mem::take(&mut self.out)
    }

    /// Append the bytes the device has sent since the last call to `buf`.
    pub fn drain_output_into(&mut self, buf: &mut Vec<u8>) {
        buf.append(&mut self.out);
    }
}
