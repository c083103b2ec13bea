//! loadrig-sim's integration tests: physics, the motor bus, the mode
//! frames and the lockstep rig (virtual time).
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

mod lockstep;
mod mode_frames;
mod motor_bus;
mod physics;
