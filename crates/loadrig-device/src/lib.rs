//! The device core: everything the STM32F103 firmware does that does not
//! touch a register.
//!
//! Protocol handling, the drive state machine (disabled, enabled, fault,
//! e-stop latched), the lower servo loops (position -> velocity -> torque
//! command; the current loop itself lives in the motor driver), a watchdog
//! on host frames, limits enforced whatever the host sends, and telemetry at
//! a configurable rate.
//!
//! The motor is the HT04, an actuator with its own driver commanded over CAN
//! with the MIT protocol (`loadrig-mit`): the device enters motor mode on
//! Enable and leaves it on Disable, fault or e-stop, sends one frame per
//! servo tick (the bus's command rate), and faults when the motor stops
//! answering. Its lower loops are either the motor's own PD or a cascade on
//! the STM32 ([`LowerLoop`]).
//!
//! It is `no_std`, allocation-free and takes time as an argument. [`board`]
//! has the traits a board implements (motor bus, transducer ADC, shaft
//! encoder timer, clutch PWM, clock) and [`Firmware`], which calls
//! [`Device::tick`] once per servo period with converted readings. The
//! STM32F103 firmware (`firmware/`) and the simulated rig (`loadrig-sim`)
//! run the very same code.
#![no_std]
#![forbid(unsafe_code)]

pub mod board;
mod device;
pub mod drivers;
mod servo;

pub use board::{
    Board, BoardConfig, BoardConfigError, BoardStats, BusBusy, CanFrame, Clock, Clutch,
    EncoderCounter, Firmware, MotorBus, MotorConfig, ShaftEncoder, Transducer,
    TransducerCalibration,
};
pub use device::{
    Device, DeviceConfig, DeviceConfigError, DeviceStats, Inputs, LowerLoop, MotorFeedback,
    MotorRequest, Outputs,
};
pub use loadrig_mit as mit;
pub use servo::{ServoLoops, TrackingObserver};
