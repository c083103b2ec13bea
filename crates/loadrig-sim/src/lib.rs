//! The simulated loading rig.
//!
//! [`physics`] is the bench itself: a two-inertia model (motor + reducer with
//! backlash, transducer + coupling stiffness and damping, loaded shaft,
//! magnetic powder clutch) with stick-slip friction, and the sensors as the
//! STM32 reads them. [`params`] describes the bench (`configs/rig/ht04.toml`).
//! [`lockstep`] runs physics and the device core (`loadrig-device`, the
//! firmware logic) in virtual time; [`pty`] serves them in real time on a
//! pseudo-terminal.

pub mod can;
pub mod config;
pub mod ht04;
pub mod lockstep;
pub mod params;
pub mod physics;
pub mod pty;

pub use can::{BusFrame, BusStats, CanBus, Direction};
pub use config::{BusSettings, DeviceSettings, LowerLoopSetting, SimConfig, SimConfigError};
pub use ht04::{DriverSettings, DriverStats, Ht04};
pub use loadrig_device::mit;
pub use lockstep::{LockstepError, SimRig};
pub use params::{ParamError, RigParams};
pub use physics::{MechanicalState, Physics, Sensors, Truth};
pub use pty::{Pty, ServeStats, serve, serve_with};
