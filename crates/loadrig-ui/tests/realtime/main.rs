//! loadrig-ui's live integration tests: the window on the simulated rig in
//! real time over a pty, the operator's workflows, and the log messages.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that they link once (issue 22). Every test takes
//! `common::serial()` first, so the tests of this binary run one at a time,
//! as the files' own lock and separate binaries made them run before: a
//! CPU-heavy test beside a real-time one would make the latter fail
//! spuriously on a small machine. `logging` is here too: the log sink goes
//! to the newest window, so no other window may open while it runs.

#[path = "../common/mod.rs"]
mod common;

mod characterize_live;
mod live;
mod logging;
mod operator;
