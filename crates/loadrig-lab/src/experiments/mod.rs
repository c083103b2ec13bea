//! The paper's section 5 experiments, run in lockstep on the simulated rig.
//!
//! [`harness`] plays the station against the simulated STM32 through real
//! frames; [`paper`] defines the experiments and their metrics; [`plots`]
//! draws the figures; [`precision`] repeats Tables 3 and 4 at the ends of
//! the bench's ranges; [`record`] writes a run as a session recording.

pub mod harness;
pub mod paper;
pub mod plots;
pub mod precision;
pub mod record;
pub mod replay;
pub mod tune;

pub use harness::{HostStalls, LockstepHost, RunError, RunSetup, Sample, Trace, run};
pub use record::{record_trace, record_trace_with};
