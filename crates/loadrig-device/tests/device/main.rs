//! loadrig-device's integration tests: the device core through real
//! frames, the peripheral drivers, and the fuzz driver.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

#[path = "../common/mod.rs"]
mod common;
#[path = "../../../loadrig-proto/tests/fuzzing/mod.rs"]
mod fuzzing;

mod device;
mod drivers;
mod fuzz_device;
