//! loadrig-lab's lockstep integration tests: characterization against the
//! rig file and the report's library. `tests/characterize_live.rs`, which
//! runs in real time for about 95 s, keeps a binary of its own.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

#[path = "../common/mod.rs"]
mod common;

mod characterize;
mod report;
