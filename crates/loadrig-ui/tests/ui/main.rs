//! loadrig-ui's integration tests that need no real time: the window
//! driven by label in virtual time, layout, ports, long reviews and the
//! snapshots. The live ones are in `tests/realtime`.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

#[path = "../common/mod.rs"]
mod common;

mod characterize;
mod layout;
mod ports;
mod review_long;
mod snapshots;
mod test_plan;
