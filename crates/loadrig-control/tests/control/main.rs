//! loadrig-control's integration tests: the controllers, observer,
//! reference profiles, profile and gain files and metrics.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

#[path = "../common/mod.rs"]
mod common;

mod arc;
mod chain;
mod lower;
mod metrics;
mod observer;
mod profile_file;
mod reference;
