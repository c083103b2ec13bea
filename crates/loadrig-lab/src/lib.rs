//! The laboratory: what runs the simulated rig or a bench through fixed
//! sequences rather than an operator's hand. [`experiments`]: the lockstep
//! harness (the live session's own core against the simulated rig in
//! virtual time), the paper's experiments, the gain sweep, replay of a
//! recording; [`characterize`]: the identification sequence; [`builtin`]:
//! the built-in simulated rig as a port the live session opens.

pub mod builtin;
pub mod characterize;
pub mod experiments;

/// The README's examples, compiled as doc tests.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
