//! loadrig-record's integration tests: round trips, schemas, the index,
//! crash safety and hostile files. `tests/scheduling.rs` keeps a binary of
//! its own: it finds the recorder's writer thread by name in
//! /proc/self/task, which another test's recorder would answer for.
//! `hostile`'s counting allocator is this binary's global allocator; it
//! counts per thread, so the other modules' tests do not disturb it.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

#[path = "../common/mod.rs"]
mod common;

mod crash;
mod hostile;
mod index;
mod roundtrip;
mod schemas;
