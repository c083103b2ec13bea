//! loadrig-proto's integration tests: round trips, sizes, errors,
//! corruption, the fuzz driver and the generated spec examples.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

#[path = "../common/mod.rs"]
mod common;
#[path = "../fuzzing/mod.rs"]
mod fuzzing;

mod corruption;
mod errors;
mod fuzz_decoders;
mod roundtrip;
mod sizes;
mod spec_examples;
