//! Reconnecting with exponential backoff.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::error::LinkError;

/// Wait between attempts: `initial`, multiplied by `factor` after every
/// failure, at most `max`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Backoff {
    /// Wait after the first failure.
    pub initial: Duration,
    /// Longest wait.
    pub max: Duration,
    /// Growth per failure (0 is taken as 1: a constant wait).
    pub factor: u32,
}

impl Default for Backoff {
    /// 100 ms, doubling, at most 2 s.
    fn default() -> Self {
        Self {
            initial: Duration::from_millis(100),
            max: Duration::from_secs(2),
            factor: 2,
        }
    }
}

impl Backoff {
    /// The wait after the `failures`-th failure in a row (1 for the first):
    /// 100, 200, 400, 800, 1600, 2000, 2000, ... ms by default.
    pub fn delay(&self, failures: u32) -> Duration {
        let mut d = self.initial;
        for _ in 1..failures.max(1) {
            if d >= self.max {
                break;
            }
            d = d.saturating_mul(self.factor.max(1));
        }
        d.min(self.max)
    }
}

/// One failed attempt, as reported to [`Reconnector::run`]'s callback.
#[derive(Debug)]
pub struct Attempt<'a> {
    /// 1 for the first attempt of this run.
    pub number: u32,
    /// Since the run started.
    pub elapsed: Duration,
    /// Why it failed.
    pub error: &'a LinkError,
    /// How long the reconnector waits before the next attempt if the
    /// callback answers [`Retry::Continue`].
    pub retry_in: Duration,
}

/// The callback's decision after a failed attempt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Retry {
    /// Wait [`Attempt::retry_in`], then try again.
    Continue,
    /// Stop and return this attempt's error.
    GiveUp,
}

/// Tries an opener until it succeeds, waiting with [`Backoff`] between
/// attempts.
///
/// ```no_run
/// # use loadrig_link::*;
/// let mut r = Reconnector::new(Backoff::default());
/// let (link, reply) = r.run(
///     || Link::connect(SerialTransport::open("/dev/ttyACM0", 921_600)?, ConnectOptions::default()),
///     |a| {
///         eprintln!("attempt {} failed: {}; retrying in {:?}", a.number, a.error, a.retry_in);
///         if a.error.is_transient() { Retry::Continue } else { Retry::GiveUp }
///     },
/// )?;
/// # Ok::<(), LinkError>(())
/// ```
#[derive(Debug, Clone)]
pub struct Reconnector {
    /// The waits between attempts.
    pub backoff: Backoff,
    /// Give up after this many attempts (`None`: never).
    pub max_attempts: Option<u32>,
    cancel: Option<Arc<AtomicBool>>,
    last_attempts: u32,
}

impl Default for Reconnector {
    fn default() -> Self {
        Self::new(Backoff::default())
    }
}

impl Reconnector {
    /// A reconnector waiting `backoff` between attempts, with no limit on
    /// them and no cancel flag.
    pub fn new(backoff: Backoff) -> Self {
        Self {
            backoff,
            max_attempts: None,
            cancel: None,
            last_attempts: 0,
        }
    }

    /// Setting `flag` (from any thread) stops a run within about 10 ms with
    /// [`LinkError::Cancelled`].
    pub fn with_cancel(mut self, flag: Arc<AtomicBool>) -> Self {
        self.cancel = Some(flag);
        self
    }

    /// Give up after `max` attempts (see [`Reconnector::max_attempts`]).
    pub fn with_max_attempts(mut self, max: u32) -> Self {
        self.max_attempts = Some(max);
        self
    }

    /// Attempts made by the last [`Reconnector::run`], the successful one
    /// included.
    pub fn last_attempts(&self) -> u32 {
        self.last_attempts
    }

    /// Call `open` until it succeeds. After each failure `report` is told
    /// about it and decides whether to go on; the wait before the next
    /// attempt follows the backoff (100 ms doubling to 2 s by default) and
    /// restarts from `initial` on every run.
    pub fn run<T>(
        &mut self,
        mut open: impl FnMut() -> Result<T, LinkError>,
        mut report: impl FnMut(&Attempt<'_>) -> Retry,
    ) -> Result<T, LinkError> {
        let start = Instant::now();
        let mut number = 0u32;
        loop {
            if self.cancelled() {
                self.last_attempts = number;
                return Err(LinkError::Cancelled { attempts: number });
            }
            number += 1;
            self.last_attempts = number;
            let error = match open() {
                Ok(v) => return Ok(v),
                Err(e) => e,
            };
            let retry_in = self.backoff.delay(number);
            let decision = report(&Attempt {
                number,
                elapsed: start.elapsed(),
                error: &error,
                retry_in,
            });
            if decision == Retry::GiveUp || self.max_attempts.is_some_and(|m| number >= m) {
                return Err(error);
            }
            if !self.sleep(retry_in) {
                return Err(LinkError::Cancelled { attempts: number });
            }
        }
    }

    fn cancelled(&self) -> bool {
        self.cancel
            .as_ref()
            .is_some_and(|c| c.load(Ordering::SeqCst))
    }

    /// Sleep `d` in slices, false when cancelled meanwhile.
    fn sleep(&self, d: Duration) -> bool {
        let end = Instant::now() + d;
        loop {
            if self.cancelled() {
                return false;
            }
            let now = Instant::now();
            if now >= end {
                return true;
            }
            std::thread::sleep((end - now).min(Duration::from_millis(10)));
        }
    }
}
