//! loadrig-mit's integration tests: the HT04 frames and their round trips.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that the crate's tests link once instead of once per file
//! (issue 22). Tests of different modules run on parallel threads, as the
//! tests of one file always did: nothing here measures real time.

mod frames;
mod roundtrip;
