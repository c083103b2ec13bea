//! End-to-end tests of the `loadrig` binary that run in lockstep (no real
//! time): `reproduce`, `report` and `replay`. The ones on the live path
//! are in `tests/realtime`.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

#[path = "../common/mod.rs"]
mod common;

mod replay_cli;
mod report_cli;
mod reproduce;
mod test_layout;
