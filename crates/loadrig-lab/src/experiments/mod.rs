//! Runs of the simulated rig in lockstep virtual time: [`harness`] plays
//! the station's own session core against the simulated STM32 through real
//! frames; [`paper`] defines the paper's experiments and their figures;
//! [`precision`] repeats Tables 3 and 4 at the ends of the bench's ranges;
//! [`tune`] is the gain sweep, [`replay`] a recording's scenario with other
//! gains; [`plots`] draws the figures; [`record`] writes a run as a session
//! recording.

pub mod harness;
pub mod paper;
pub mod plots;
pub mod precision;
pub mod record;
pub mod replay;
pub mod tune;

pub use harness::{HostStalls, LockstepHost, RunError, RunSetup, Sample, Trace, run};
pub use record::{record_trace, record_trace_with};
