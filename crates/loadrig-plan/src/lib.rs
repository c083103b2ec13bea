//! Test plans for the loadrig bench: sequences of loading steps with
//! limits, run through the session core, judged, recorded and reported.
//!
//! - [`model`]: the plan file and its checks before anything moves.
//! - [`judge`]: a step's figures (`loadrig_analysis::metrics`) and verdict.
//! - [`run`]: the runner over a [`run::Bench`], the results, the `/test`
//!   marks.
//! - [`live`]: the bench of a live session.
//! - [`lockstep`]: the session core against the simulated rig in virtual
//!   time, recorded.
//! - [`report`]: the report of a plan run from its recording alone.
//! - [`compare`]: two runs side by side.

pub mod compare;
pub mod judge;
pub mod live;
pub mod lockstep;
pub mod model;
pub mod report;
pub mod run;

#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
