//! Identification fits for the loadrig bench (see the crate README).
//!
//! Every function takes plain samples in SI units and returns values with
//! a standard uncertainty ([`Estimate`]), or a [`FitError`] saying what the
//! data lacked; none panics on any input.

pub mod frf;
pub mod friction;
pub mod inertia;
pub mod noise;
pub mod spring;
pub mod stats;

pub use frf::{
    FrfPoint, LoopFigures, Margins, Multisine, Resonance, frequency_response, loop_figures,
    margins, resonance,
};
pub use friction::{FrictionFit, FrictionPoint, friction_fit};
pub use inertia::{InertiaFit, Push, PushMotion, inertia_fit};
pub use noise::{NoiseFit, noise_fit};
pub use spring::{RampSample, SpringFit, spring_fit};
pub use stats::{Estimate, FitError};
