//! Fault injection: a seeded byte corruptor (bit flips, dropped and
//! duplicated bytes, a fixed delay, stalls) and a [`Transport`] wrapper that
//! applies one in each direction.
//!
//! [`Corruptor`] is transport-agnostic and deterministic: it is given byte
//! chunks and the time they arrived, and hands out the corrupted bytes
//! when they are due. The same seed, configuration and calls give the same
//! bytes. [`CorruptingTransport`] puts two of them (host to device, device
//! to host) between the link and any transport, on the wall clock;
//! `loadrig relay` puts them between a station and a device.

use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use crate::transport::Transport;

/// Bytes a corruptor holds (delayed or held by a stall) before it drops
/// what comes next (counted in [`CorruptionCounters::overflowed`]): about
/// 11 s of a 921 600 baud line.
pub const MAX_HELD_BYTES: usize = 1 << 20;

/// What happens to the bytes due during a stall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StallBytes {
    /// Lost, as on a cut wire (the default).
    #[default]
    Dropped,
    /// Delivered in one burst when the stall ends, as a USB-serial adapter
    /// or a stalled driver delivers its buffer.
    Held,
}

/// Nothing passes from `start_s` for `duration_s` (both in seconds of the
/// corruptor's clock).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stall {
    /// When it starts, s (finite, not negative).
    pub start_s: f64,
    /// How long it lasts, s (finite, not negative).
    pub duration_s: f64,
}

impl Stall {
    /// When it ends, s (the first instant bytes pass again).
    pub fn end_s(&self) -> f64 {
        self.start_s + self.duration_s
    }

    fn contains(&self, t_s: f64) -> bool {
        t_s >= self.start_s && t_s < self.end_s()
    }
}

/// What a [`Corruptor`] does to the bytes through it. Rates are
/// probabilities per byte, drawn independently for each byte.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Corruption {
    /// A byte is dropped (before anything else is drawn for it).
    pub drop_rate: f64,
    /// One of a kept byte's eight bits, chosen uniformly, is inverted.
    pub flip_rate: f64,
    /// A kept byte (after its flip, if any) is sent twice.
    pub dup_rate: f64,
    /// Every byte is due this long after it arrived, s.
    pub delay_s: f64,
    /// Windows when nothing passes (see [`StallBytes`]).
    pub stalls: Vec<Stall>,
    /// Whether the bytes due in a stall are lost or come out at its end.
    pub stall_bytes: StallBytes,
}

impl Corruption {
    /// Nothing changed, nothing delayed.
    pub fn none() -> Self {
        Self::default()
    }

    /// Bit flips only.
    pub fn flips(flip_rate: f64) -> Self {
        Self {
            flip_rate,
            ..Self::default()
        }
    }

    /// True when it passes every byte unchanged and at once.
    pub fn is_identity(&self) -> bool {
        self.drop_rate == 0.0
            && self.flip_rate == 0.0
            && self.dup_rate == 0.0
            && self.delay_s == 0.0
            && self.stalls.iter().all(|s| s.duration_s == 0.0)
    }

    /// Refuse rates outside [0, 1] and negative or non-finite times.
    pub fn validate(&self) -> Result<(), InvalidCorruption> {
        for (name, rate) in [
            ("drop rate", self.drop_rate),
            ("flip rate", self.flip_rate),
            ("duplicate rate", self.dup_rate),
        ] {
            if !(0.0..=1.0).contains(&rate) {
                return Err(InvalidCorruption(format!(
                    "the {name} {rate} is not a probability: give a number from 0 to 1"
                )));
            }
        }
        if !(self.delay_s.is_finite() && self.delay_s >= 0.0) {
            return Err(InvalidCorruption(format!(
                "the delay {} s is not a time: give zero or more seconds",
                self.delay_s
            )));
        }
        for s in &self.stalls {
            check_stall(s)?;
        }
        Ok(())
    }
}

fn check_stall(s: &Stall) -> Result<(), InvalidCorruption> {
    if !(s.start_s.is_finite()
        && s.start_s >= 0.0
        && s.duration_s.is_finite()
        && s.duration_s >= 0.0)
    {
        return Err(InvalidCorruption(format!(
            "the stall of {} s at {} s is not a window: give a duration and a start of zero or more seconds",
            s.duration_s, s.start_s
        )));
    }
    Ok(())
}

/// A [`Corruption`] that cannot be applied, and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidCorruption(pub String);

/// What a [`Corruptor`] did, since it was made.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CorruptionCounters {
    /// Bytes given to it.
    pub bytes_in: u64,
    /// Bytes it handed out.
    pub bytes_out: u64,
    /// Bytes with one bit inverted.
    pub flipped: u64,
    /// Bytes dropped at random.
    pub dropped: u64,
    /// Bytes sent twice (the copies).
    pub duplicated: u64,
    /// Bytes due during a stall: dropped, or held to its end, as
    /// [`Corruption::stall_bytes`] says.
    pub stalled: u64,
    /// Bytes dropped because [`MAX_HELD_BYTES`] were already held.
    pub overflowed: u64,
}

impl CorruptionCounters {
    /// Bytes that did not get through unchanged (flipped, dropped,
    /// duplicated, stalled, overflowed).
    pub fn damaged(&self) -> u64 {
        self.flipped + self.dropped + self.duplicated + self.stalled + self.overflowed
    }
}

/// A seeded byte corruptor, deterministic: the same seed, configuration and
/// calls give the same bytes.
///
/// Each byte given to [`Corruptor::push`] at time `now_s` is dropped with
/// `drop_rate`, else has one bit flipped with `flip_rate` and is doubled
/// with `dup_rate`; it is then due at `now_s + delay_s`. A byte due inside
/// a stall is dropped, or becomes due at the stall's end
/// ([`StallBytes`]); while the present time is inside a stall nothing
/// comes out. [`Corruptor::pop_due`] hands out the bytes due, in order.
///
/// Time is the caller's, in seconds, and should not go backwards (a time
/// before the latest one counts as the latest; a non-finite one too).
pub struct Corruptor {
    config: Corruption,
    rng: Pcg64Mcg,
    /// (due time, byte), in order of arrival; due times, stalls applied,
    /// never decrease.
    queue: VecDeque<(f64, u8)>,
    counters: CorruptionCounters,
    latest_s: f64,
}

impl Corruptor {
    /// A corruptor applying `config`, its random draws seeded from `seed`;
    /// fails when `config` does not validate.
    pub fn new(config: Corruption, seed: u64) -> Result<Self, InvalidCorruption> {
        config.validate()?;
        Ok(Self {
            config,
            rng: Pcg64Mcg::seed_from_u64(seed),
            queue: VecDeque::new(),
            counters: CorruptionCounters::default(),
            latest_s: 0.0,
        })
    }

    /// The corruption applied now.
    pub fn config(&self) -> &Corruption {
        &self.config
    }

    /// Change the rates, delay and stalls from now on (the random sequence
    /// goes on; bytes already held keep their due times).
    pub fn set_config(&mut self, config: Corruption) -> Result<(), InvalidCorruption> {
        config.validate()?;
        self.config = config;
        Ok(())
    }

    /// Add a stall (it applies to the bytes already held too).
    pub fn add_stall(&mut self, stall: Stall) -> Result<(), InvalidCorruption> {
        check_stall(&stall)?;
        self.config.stalls.push(stall);
        Ok(())
    }

    /// What it did so far.
    pub fn counters(&self) -> CorruptionCounters {
        self.counters
    }

    /// Bytes held: delayed, or waiting for a stall to end.
    pub fn held(&self) -> usize {
        self.queue.len()
    }

    fn clock(&mut self, now_s: f64) -> f64 {
        if now_s.is_finite() && now_s > self.latest_s {
            self.latest_s = now_s;
        }
        self.latest_s
    }

    /// Take `bytes` that arrived at `now_s`.
    pub fn push(&mut self, bytes: &[u8], now_s: f64) {
        let now_s = self.clock(now_s);
        let due_s = now_s + self.config.delay_s;
        let Corruption {
            drop_rate,
            flip_rate,
            dup_rate,
            ..
        } = self.config;
        self.counters.bytes_in += bytes.len() as u64;
        for &b in bytes {
            if drop_rate > 0.0 && self.rng.random::<f64>() < drop_rate {
                self.counters.dropped += 1;
                continue;
            }
            let mut b = b;
            if flip_rate > 0.0 && self.rng.random::<f64>() < flip_rate {
                b ^= 1 << self.rng.random_range(0..8u32);
                self.counters.flipped += 1;
            }
            let copies = if dup_rate > 0.0 && self.rng.random::<f64>() < dup_rate {
                self.counters.duplicated += 1;
                2
            } else {
                1
            };
            for _ in 0..copies {
                if self.queue.len() >= MAX_HELD_BYTES {
                    self.counters.overflowed += 1;
                } else {
                    self.queue.push_back((due_s, b));
                }
            }
        }
    }

    /// The stall containing `t_s`, if any (the one that ends last).
    fn stall_at(&self, t_s: f64) -> Option<Stall> {
        self.config
            .stalls
            .iter()
            .filter(|s| s.contains(t_s))
            .copied()
            .max_by(|a, b| a.end_s().total_cmp(&b.end_s()))
    }

    /// Append the bytes due at `now_s` to `out`; returns how many.
    pub fn pop_due(&mut self, now_s: f64, out: &mut Vec<u8>) -> usize {
        let now_s = self.clock(now_s);
        if self.stall_at(now_s).is_some() {
            return 0;
        }
        let before = out.len();
        while let Some(&(due_s, b)) = self.queue.front() {
            if due_s > now_s {
                break;
            }
            match self.stall_at(due_s) {
                None => {
                    out.push(b);
                    self.queue.pop_front();
                }
                Some(_) if self.config.stall_bytes == StallBytes::Dropped => {
                    self.counters.stalled += 1;
                    self.queue.pop_front();
                }
                Some(stall) => {
                    // Held to the stall's end (and the end of any stall
                    // that contains that). Due times stay in order: this
                    // mapping never decreases.
                    let mut end_s = stall.end_s();
                    while let Some(next) = self.stall_at(end_s) {
                        end_s = next.end_s();
                    }
                    self.counters.stalled += 1;
                    if let Some(front) = self.queue.front_mut() {
                        front.0 = end_s;
                    }
                    // Held bytes later in the queue are due in the stall
                    // too and are moved (and counted) as they come up.
                    if end_s > now_s {
                        break;
                    }
                }
            }
        }
        let n = out.len() - before;
        self.counters.bytes_out += n as u64;
        n
    }

    /// [`Corruptor::push`] then [`Corruptor::pop_due`] at the same time.
    pub fn process(&mut self, bytes: &[u8], now_s: f64, out: &mut Vec<u8>) -> usize {
        self.push(bytes, now_s);
        self.pop_due(now_s, out)
    }
}

/// One of the two ways through a [`CorruptingTransport`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Host to device: what [`Transport::write_all`] is given.
    ToDevice,
    /// Device to host: what [`Transport::read`] returns.
    ToHost,
}

/// The counters of both directions.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RelayCounters {
    /// Host to device.
    pub to_device: CorruptionCounters,
    /// Device to host.
    pub to_host: CorruptionCounters,
}

struct Pair {
    to_device: Corruptor,
    to_host: Corruptor,
}

impl Pair {
    fn get(&mut self, d: Direction) -> &mut Corruptor {
        match d {
            Direction::ToDevice => &mut self.to_device,
            Direction::ToHost => &mut self.to_host,
        }
    }
}

/// The two corruptors of a relay and their clock (seconds since the handle
/// was made), shared by the transports it wraps and the code watching them.
#[derive(Clone)]
pub struct CorruptionHandle {
    pair: Arc<Mutex<Pair>>,
    epoch: Instant,
}

impl CorruptionHandle {
    /// Corruptors for both directions, seeded from `seed` (the two
    /// directions draw different sequences).
    pub fn new(
        to_device: Corruption,
        to_host: Corruption,
        seed: u64,
    ) -> Result<Self, InvalidCorruption> {
        let pair = Pair {
            to_device: Corruptor::new(to_device, seed)?,
            to_host: Corruptor::new(to_host, seed ^ 0x9E37_79B9_7F4A_7C15)?,
        };
        Ok(Self {
            pair: Arc::new(Mutex::new(pair)),
            epoch: Instant::now(),
        })
    }

    /// The same corruption both ways.
    pub fn symmetric(corruption: Corruption, seed: u64) -> Result<Self, InvalidCorruption> {
        Self::new(corruption.clone(), corruption, seed)
    }

    fn lock(&self) -> MutexGuard<'_, Pair> {
        // A panic while holding the lock leaves plain counters behind.
        self.pair.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Seconds since the handle was made: the corruptors' clock (stalls'
    /// `start_s` count from here).
    pub fn now_s(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }

    /// What both corruptors did so far.
    pub fn counters(&self) -> RelayCounters {
        let p = self.lock();
        RelayCounters {
            to_device: p.to_device.counters(),
            to_host: p.to_host.counters(),
        }
    }

    /// Replace one direction's corruption from now on.
    pub fn set(&self, direction: Direction, config: Corruption) -> Result<(), InvalidCorruption> {
        self.lock().get(direction).set_config(config)
    }

    /// Stall `direction` from now for `duration_s`; returns the stall.
    pub fn stall_now(
        &self,
        direction: Direction,
        duration_s: f64,
    ) -> Result<Stall, InvalidCorruption> {
        let stall = Stall {
            start_s: self.now_s(),
            duration_s,
        };
        self.lock().get(direction).add_stall(stall)?;
        Ok(stall)
    }

    /// Wrap `inner` in these corruptors. Several transports may share them
    /// one after the other (reconnects): bytes still held are delivered to
    /// the next, as bytes in flight on a wire.
    pub fn wrap<T: Transport>(&self, inner: T) -> CorruptingTransport<T> {
        CorruptingTransport {
            inner,
            handle: self.clone(),
            scratch: vec![0; 4096].into_boxed_slice(),
            ready: VecDeque::new(),
            outgoing: Vec::new(),
        }
    }

    /// Take `bytes` going `direction` and append what is due to `out`.
    pub fn process(&self, direction: Direction, bytes: &[u8], out: &mut Vec<u8>) -> usize {
        let now_s = self.now_s();
        self.lock().get(direction).process(bytes, now_s, out)
    }
}

/// A [`Transport`] whose bytes go through a [`Corruptor`] each way, on the
/// wall clock ([`CorruptionHandle`]).
///
/// Delayed bytes to the device are written at the next `read` or
/// `write_all` after they are due (the link reads every millisecond or so);
/// delayed bytes from the device come out of the first `read` after they
/// are due.
pub struct CorruptingTransport<T: Transport> {
    inner: T,
    handle: CorruptionHandle,
    scratch: Box<[u8]>,
    ready: VecDeque<u8>,
    outgoing: Vec<u8>,
}

impl<T: Transport> CorruptingTransport<T> {
    /// `inner` with `to_device` and `to_host` applied, seeded from `seed`.
    pub fn new(
        inner: T,
        to_device: Corruption,
        to_host: Corruption,
        seed: u64,
    ) -> Result<Self, InvalidCorruption> {
        Ok(CorruptionHandle::new(to_device, to_host, seed)?.wrap(inner))
    }

    /// The corruptors, to read their counters or stall them.
    pub fn handle(&self) -> CorruptionHandle {
        self.handle.clone()
    }

    /// The wrapped transport.
    pub fn inner(&self) -> &T {
        &self.inner
    }

    /// The wrapped transport, mutable (e.g. to change its timeouts); bytes
    /// read or written through it bypass the corruption.
    pub fn inner_mut(&mut self) -> &mut T {
        &mut self.inner
    }

    /// Write the bytes to the device that are due now.
    fn flush_to_device(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.outgoing.clear();
        self.handle
            .process(Direction::ToDevice, bytes, &mut self.outgoing);
        if self.outgoing.is_empty() {
            return Ok(());
        }
        self.inner.write_all(&self.outgoing)
    }
}

impl<T: Transport> Transport for CorruptingTransport<T> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.flush_to_device(&[])?;
        if self.ready.is_empty() {
            let n = self.inner.read(&mut self.scratch)?;
            let n = n.min(self.scratch.len());
            let mut out = Vec::new();
            self.handle
                .process(Direction::ToHost, &self.scratch[..n], &mut out);
            self.ready.extend(out);
        }
        let n = buf.len().min(self.ready.len());
        for (dst, src) in buf.iter_mut().zip(self.ready.drain(..n)) {
            *dst = src;
        }
        Ok(n)
    }

    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.flush_to_device(bytes)
    }

    fn describe(&self) -> String {
        format!("{} through a corrupting relay", self.inner.describe())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Pseudo-random test bytes (not from the corruptor's generator).
    fn bytes(n: usize) -> Vec<u8> {
        let mut x: u32 = 0x1234_5678;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 17;
                x ^= x << 5;
                (x >> 24) as u8
            })
            .collect()
    }

    /// Feed `input` in chunks of 64 bytes, one chunk per millisecond, and
    /// collect everything (the clock runs on until the queue is empty).
    fn run(c: &mut Corruptor, input: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        let mut t_s = 0.0;
        for chunk in input.chunks(64) {
            c.process(chunk, t_s, &mut out);
            t_s += 1e-3;
        }
        while c.held() > 0 {
            c.pop_due(t_s, &mut out);
            t_s += 1e-3;
        }
        out
    }

    /// Within `k` standard deviations of a binomial(n, p) count.
    fn within(count: u64, n: u64, p: f64, k: f64) -> bool {
        let mean = n as f64 * p;
        let sd = (n as f64 * p * (1.0 - p)).sqrt();
        (count as f64 - mean).abs() <= k * sd
    }

    #[test]
    fn a_zero_rate_corruptor_is_the_identity() {
        let input = bytes(100_000);
        let mut c = Corruptor::new(Corruption::none(), 7).expect("valid");
        let mut out = Vec::new();
        for chunk in input.chunks(100) {
            let n = c.process(chunk, 0.5, &mut out);
            assert_eq!(n, chunk.len(), "everything passes at once");
        }
        assert_eq!(out, input);
        let k = c.counters();
        assert_eq!(
            (k.bytes_in, k.bytes_out, k.damaged()),
            (100_000, 100_000, 0)
        );
    }

    #[test]
    fn rates_come_out_within_statistical_bounds() {
        const N: usize = 1_000_000;
        let input = bytes(N);
        let (drop_rate, flip_rate, dup_rate) = (1e-3, 2e-3, 5e-4);
        let config = Corruption {
            drop_rate,
            flip_rate,
            dup_rate,
            ..Corruption::none()
        };
        let mut c = Corruptor::new(config, 42).expect("valid");
        let out = run(&mut c, &input);
        let k = c.counters();
        let n = N as u64;
        // 5 standard deviations: the test fails by chance once in ~3.5 million.
        assert!(within(k.dropped, n, drop_rate, 5.0), "{k:?}");
        let kept = n - k.dropped;
        assert!(within(k.flipped, kept, flip_rate, 5.0), "{k:?}");
        assert!(within(k.duplicated, kept, dup_rate, 5.0), "{k:?}");
        assert_eq!(k.bytes_out, out.len() as u64);
        assert_eq!(k.bytes_in - k.dropped + k.duplicated, k.bytes_out, "{k:?}");
        // Without duplicates or drops, exactly `flipped` bytes differ, by one bit each.
        let mut c = Corruptor::new(Corruption::flips(flip_rate), 42).expect("valid");
        let out = run(&mut c, &input);
        assert_eq!(out.len(), N);
        let differ: Vec<u32> = input
            .iter()
            .zip(&out)
            .map(|(a, b)| (a ^ b).count_ones())
            .filter(|&d| d != 0)
            .collect();
        assert_eq!(differ.len() as u64, c.counters().flipped);
        assert!(differ.iter().all(|&d| d == 1));
        assert!(within(c.counters().flipped, n, flip_rate, 5.0));
    }

    #[test]
    fn the_same_seed_gives_the_same_output_and_another_seed_another() {
        let input = bytes(200_000);
        let config = Corruption {
            drop_rate: 1e-3,
            flip_rate: 1e-3,
            dup_rate: 1e-3,
            delay_s: 5e-3,
            stalls: vec![Stall {
                start_s: 0.5,
                duration_s: 0.2,
            }],
            stall_bytes: StallBytes::Dropped,
        };
        let first = run(
            &mut Corruptor::new(config.clone(), 9).expect("valid"),
            &input,
        );
        let again = run(
            &mut Corruptor::new(config.clone(), 9).expect("valid"),
            &input,
        );
        let other = run(&mut Corruptor::new(config, 10).expect("valid"), &input);
        assert_eq!(first, again);
        assert_ne!(first, other);
    }

    #[test]
    fn bytes_are_delayed_by_the_delay() {
        let mut c = Corruptor::new(
            Corruption {
                delay_s: 5e-3,
                ..Corruption::none()
            },
            1,
        )
        .expect("valid");
        let mut out = Vec::new();
        assert_eq!(c.process(b"abc", 1.0, &mut out), 0);
        assert_eq!(c.pop_due(1.004, &mut out), 0);
        assert_eq!(c.held(), 3);
        assert_eq!(c.pop_due(1.005, &mut out), 3);
        assert_eq!(out, b"abc");
    }

    #[test]
    fn nothing_passes_during_a_stall_and_its_bytes_are_dropped_or_held() {
        let stall = Stall {
            start_s: 1.0,
            duration_s: 0.2,
        };
        for mode in [StallBytes::Dropped, StallBytes::Held] {
            let mut c = Corruptor::new(
                Corruption {
                    stalls: vec![stall],
                    stall_bytes: mode,
                    ..Corruption::none()
                },
                1,
            )
            .expect("valid");
            let mut out = Vec::new();
            assert_eq!(c.process(b"before", 0.9, &mut out), 6);
            // One byte a millisecond through the stall.
            let mut t_s = 1.0;
            let mut during = 0;
            while t_s < 1.2 - 1e-9 {
                during += c.process(b"x", t_s, &mut out);
                t_s += 1e-3;
            }
            assert_eq!(during, 0, "{mode:?}: nothing passes during the stall");
            let after = c.process(b"after", 1.2, &mut out);
            // Counted as they come up, at the stall's end.
            assert_eq!(c.counters().stalled, 200, "{mode:?}");
            match mode {
                StallBytes::Dropped => {
                    assert_eq!(after, 5);
                    assert_eq!(out, b"beforeafter");
                }
                StallBytes::Held => {
                    assert_eq!(after, 205);
                    assert_eq!(out.len(), 6 + 200 + 5);
                    assert!(out.starts_with(b"before") && out.ends_with(b"xafter"));
                }
            }
        }
    }

    #[test]
    fn a_stall_added_later_holds_the_bytes_already_delayed() {
        let mut c = Corruptor::new(
            Corruption {
                delay_s: 0.1,
                stall_bytes: StallBytes::Held,
                ..Corruption::none()
            },
            1,
        )
        .expect("valid");
        let mut out = Vec::new();
        c.process(b"ab", 0.0, &mut out);
        c.add_stall(Stall {
            start_s: 0.05,
            duration_s: 0.1,
        })
        .expect("valid");
        // Overlapping stalls: held to the end of the last.
        c.add_stall(Stall {
            start_s: 0.14,
            duration_s: 0.06,
        })
        .expect("valid");
        assert_eq!(c.pop_due(0.12, &mut out), 0);
        assert_eq!(c.pop_due(0.199, &mut out), 0);
        assert_eq!(c.pop_due(0.2, &mut out), 2);
        assert_eq!(out, b"ab");
    }

    #[test]
    fn bad_settings_and_clocks_are_refused_or_tamed() {
        for bad in [
            Corruption::flips(1.5),
            Corruption::flips(f64::NAN),
            Corruption {
                drop_rate: -0.1,
                ..Corruption::none()
            },
            Corruption {
                delay_s: f64::INFINITY,
                ..Corruption::none()
            },
            Corruption {
                stalls: vec![Stall {
                    start_s: 1.0,
                    duration_s: -1.0,
                }],
                ..Corruption::none()
            },
        ] {
            assert!(Corruptor::new(bad.clone(), 1).is_err(), "{bad:?}");
        }
        // Every byte dropped, flipped and doubled: no panic.
        let all = Corruption {
            drop_rate: 1.0,
            flip_rate: 1.0,
            dup_rate: 1.0,
            ..Corruption::none()
        };
        let mut c = Corruptor::new(all, 1).expect("valid");
        let mut out = Vec::new();
        assert_eq!(c.process(b"abc", 0.0, &mut out), 0);
        let mut c = Corruptor::new(
            Corruption {
                delay_s: 1.0,
                ..Corruption::none()
            },
            1,
        )
        .expect("valid");
        // A clock that goes backwards or is not a number stays where it was.
        c.process(b"a", 5.0, &mut out);
        c.process(b"b", 1.0, &mut out);
        c.process(b"c", f64::NAN, &mut out);
        assert_eq!(c.pop_due(5.9, &mut out), 0);
        assert_eq!(c.pop_due(6.0, &mut out), 3);
        assert_eq!(out, b"abc");
    }

    #[test]
    fn the_transport_corrupts_both_ways_and_counts() {
        let (host, mut device) = crate::InProcessTransport::pair();
        let mut t = CorruptingTransport::new(host, Corruption::flips(1.0), Corruption::none(), 3)
            .expect("valid");
        let handle = t.handle();
        t.write_all(&[0u8; 100]).expect("write");
        let mut buf = [0u8; 256];
        let n = device.read(&mut buf).expect("read");
        assert_eq!(n, 100);
        assert!(buf[..n].iter().all(|b| b.count_ones() == 1));
        device.write_all(b"hello").expect("write");
        let n = t.read(&mut buf).expect("read");
        assert_eq!(&buf[..n], b"hello");
        let k = handle.counters();
        assert_eq!(k.to_device.flipped, 100);
        assert_eq!(k.to_host.bytes_out, 5);
        assert!(t.describe().contains("corrupting relay"));
    }
}
