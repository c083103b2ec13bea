//! loadrig's controllers, in one `no_std` crate shared by the station, the
//! simulated rig's lockstep mode, the tests and (one day) the firmware.
//!
//! The crate's one job: turn a [`Measurement`] and a [`Target`] into a
//! [`DriveCommand`], through one composition, the [`Chain`]:
//!
//! ```text
//! Target::Torque ─► ArcController (eq. 26) ─q_c─► DifferentialObserver (eqs. 30-31) ─(q̂c, q̂̇c, q̂̈c)─┐
//! Target::Angle  ───────────────────────────────────────────────────────────────────(x_d, ẋ_d, ẍ_d)─┤
//!                                                                                                   ▼
//!                              Lower: Pd (eq. 15) | VsPid (eq. 16) | FrictionComp | DeviceServo ─► DriveCommand
//! ```
//!
//! Everything implements or feeds the one [`Controller`] trait. Beside it:
//! reference generators ([`mod@reference`]), piecewise profiles ([`profile`], file
//! loading behind the `std` feature in `profile_file`) and metrics
//! ([`metrics`]).
//!
//! Sign convention (see the README): `T = k·(q − q_e) + d`, torque positive
//! when the reducer output `q` leads the loaded shaft `q_e`; `e1 = ∫(T − T_d) dt`;
//! the adaptation law is `θ̂̇ = Proj(Γ·φ·e1)` with `φ = [q_ca, 1]`.
//!
//! Units: SI everywhere (rad, rad/s, N·m, s), `f64` internally.
#![no_std]
#![warn(missing_docs)]

#[cfg(feature = "std")]
extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

pub mod arc;
pub mod chain;
pub mod device;
pub mod error;
pub mod fc;
pub mod filters;
pub mod metrics;
pub mod observer;
pub mod pd;
pub mod profile;
#[cfg(feature = "std")]
pub mod profile_file;
pub mod reference;
pub mod types;
pub mod vspid;

pub use arc::{ArcConfig, ArcController, ArcInternals};
pub use chain::{Chain, ChainConfig, ChainMode, Internals, LowerConfig, PositionFeedback, Status};
pub use device::{DeviceServo, DeviceServoConfig};
pub use error::ConfigError;
#[cfg(feature = "std")]
pub use error::ConfigFileError;
pub use fc::{FrictionComp, FrictionCompConfig};
pub use observer::{DifferentialObserver, ObserverConfig, ObserverHold, ObserverState};
pub use pd::{DerivativeInput, Pd, PdConfig};
pub use profile::{Profile, ProfileError, ProfileLimits, Quantity, Segment};
#[cfg(feature = "std")]
pub use profile_file::{
    ProfileDefinition, ProfileFileError, load_profile_csv, load_profile_file, load_profile_toml,
};
pub use reference::{Chirp, MotionLimits, MotionPlan, ProfileSample, Ramp, Reference, Sine};
pub use types::{
    Controller, DriveCommand, DriveKind, LoopFeedback, LoopReference, LowerInternals, Measurement,
    Target,
};
pub use vspid::{AntiWindup, VsPid, VsPidConfig};
