//! The simulated loading rig.
//!
//! [`physics`] is the bench itself: a two-inertia model (motor + reducer with
//! backlash, transducer + coupling stiffness and damping, loaded shaft,
//! magnetic powder clutch) with stick-slip friction, and the sensors as the
//! STM32 reads them. [`params`] describes the bench (`configs/rig/ht04.toml`).
//! [`lockstep`] runs physics and the device core (`loadrig-device`, the
//! firmware logic) in virtual time; [`pty`] serves them in real time on a
//! pseudo-terminal ([`start_simulated_pty`] on a thread of its own, with
//! feeds of the ground truth and the CAN traffic), [`inprocess`] behind an
//! in-memory pipe. The simulated transports live here, not in
//! `loadrig-link`: the link knows nothing of the simulator.

pub mod can;
pub mod config;
pub mod ht04;
pub mod inprocess;
pub mod lockstep;
pub mod params;
pub mod physics;
pub mod pty;
pub mod simulated_pty;

pub use can::{BusFrame, BusStats, CanBus, Direction};
pub use config::{BusSettings, DeviceSettings, LowerLoopSetting, SimConfig, SimConfigError};
pub use ht04::{DriverSettings, DriverStats, Ht04};
pub use inprocess::{SimControl, SimCounters, in_process, in_process_transport};
pub use loadrig_device::mit;
pub use lockstep::{LockstepError, SimRig};
pub use params::{ParamError, RigParams};
pub use physics::{MechanicalState, Physics, Sensors, Truth};
pub use pty::{Pty, ServeStats, serve, serve_with};
pub use simulated_pty::{
    CAN_FEED_CAPACITY, SimulatedPty, TRUTH_FEED_CAPACITY, TruthSample, start_simulated_pty,
};
