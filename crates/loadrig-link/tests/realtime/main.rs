//! loadrig-link's integration tests, all in real time: the in-process
//! transport, a real pty, reconnecting.
//!
//! Each module is one former test file (`tests/<module>.rs`); they share
//! one binary so that they link once (issue 22). Every test takes
//! [`realtime`] first, so the tests of this binary run one at a time, as
//! the files' own locks and separate binaries made them run before: a
//! CPU-heavy test beside a real-time one would make the latter fail
//! spuriously on a small machine.

use std::sync::{Mutex, MutexGuard};

/// The one lock of this binary: every test holds it while it runs.
fn realtime() -> MutexGuard<'static, ()> {
    static REALTIME: Mutex<()> = Mutex::new(());
    REALTIME.lock().unwrap_or_else(|p| p.into_inner())
}

mod inprocess;
mod pty;
mod reconnect;
