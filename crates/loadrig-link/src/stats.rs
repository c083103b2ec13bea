//! Link statistics: rates over a sliding window, counters, and percentiles
//! of recent samples from fixed-size rings (no unbounded growth).

use std::time::{Duration, Instant};

use loadrig_proto::DecodeStats;

/// Samples kept per ring: percentiles are over the most recent ones.
pub const SAMPLE_RING_LEN: usize = 4096;

/// A fixed-size ring of the most recent samples, in microseconds.
#[derive(Debug, Clone)]
pub struct SampleRing {
    buf: Box<[f64]>,
    head: usize,
    len: usize,
    total: u64,
}

impl Default for SampleRing {
    fn default() -> Self {
        Self::new(SAMPLE_RING_LEN)
    }
}

impl SampleRing {
    /// A ring that keeps the last `capacity` samples (at least 1).
    pub fn new(capacity: usize) -> Self {
        Self {
            buf: vec![0.0; capacity.max(1)].into_boxed_slice(),
            head: 0,
            len: 0,
            total: 0,
        }
    }

    /// Add a sample, dropping the oldest when full; non-finite ones are
    /// ignored (neither kept nor counted).
    pub fn push(&mut self, sample: f64) {
        if !sample.is_finite() {
            return;
        }
        self.buf[self.head] = sample;
        self.head = (self.head + 1) % self.buf.len();
        self.len = (self.len + 1).min(self.buf.len());
        self.total += 1;
    }

    /// Samples held now (at most the capacity).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether it holds no sample.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Samples pushed since creation.
    pub fn total(&self) -> u64 {
        self.total
    }

    /// Forget the samples held ([`SampleRing::total`] keeps counting).
    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
    }

    /// Summary of the samples held, `None` when there are none. The values
    /// are divided by `scale` (1000 turns microseconds into milliseconds).
    pub fn summary(&self, scale: f64) -> Option<SampleSummary> {
        if self.len == 0 {
            return None;
        }
        let mut v: Vec<f64> = self.buf[..self.len].iter().map(|x| x / scale).collect();
        v.sort_unstable_by(f64::total_cmp);
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
        Some(SampleSummary {
            samples: self.len,
            total: self.total,
            mean,
            std_dev: var.sqrt(),
            p50: percentile_sorted(&v, 0.50),
            p99: percentile_sorted(&v, 0.99),
            max: v[v.len() - 1],
        })
    }
}

/// Nearest-rank percentile of sorted values (`q` in 0..=1).
pub fn percentile_sorted(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = (q.clamp(0.0, 1.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

/// Summary of recent samples, in milliseconds unless stated otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleSummary {
    /// Samples the summary is over (at most [`SAMPLE_RING_LEN`]).
    pub samples: usize,
    /// Samples recorded since the link was created.
    pub total: u64,
    /// Mean.
    pub mean: f64,
    /// Standard deviation (population: over n, not n − 1).
    pub std_dev: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 99th percentile (nearest rank).
    pub p99: f64,
    /// Largest sample.
    pub max: f64,
}

/// Events per second over a sliding window of 1 s, in 20 buckets of 50 ms.
#[derive(Debug, Clone)]
pub struct RateMeter {
    epoch: Instant,
    buckets: [(u64, u32); RATE_BUCKETS],
}

const RATE_BUCKETS: usize = 20;
const RATE_BUCKET: Duration = Duration::from_millis(50);

impl RateMeter {
    /// A meter with no events, its buckets counted from `epoch`.
    pub fn new(epoch: Instant) -> Self {
        Self {
            epoch,
            buckets: [(u64::MAX, 0); RATE_BUCKETS],
        }
    }

    fn index(&self, now: Instant) -> u64 {
        (now.saturating_duration_since(self.epoch).as_micros() / RATE_BUCKET.as_micros()) as u64
    }

    /// Count one event at `now`.
    pub fn record(&mut self, now: Instant) {
        self.record_n(now, 1);
    }

    /// Count `n` events at `now`.
    pub fn record_n(&mut self, now: Instant, n: u32) {
        let idx = self.index(now);
        let slot = &mut self.buckets[(idx % RATE_BUCKETS as u64) as usize];
        if slot.0 != idx {
            *slot = (idx, 0);
        }
        slot.1 = slot.1.saturating_add(n);
    }

    /// Events per second over the last second (or since the epoch, if that
    /// is shorter).
    pub fn rate(&self, now: Instant) -> f64 {
        let cur = self.index(now);
        let oldest = cur.saturating_sub(RATE_BUCKETS as u64 - 1);
        let count: u64 = self
            .buckets
            .iter()
            .filter(|(i, _)| *i != u64::MAX && *i >= oldest && *i <= cur)
            .map(|(_, c)| u64::from(*c))
            .sum();
        let since_epoch = now.saturating_duration_since(self.epoch);
        let into_bucket = since_epoch.as_secs_f64() % RATE_BUCKET.as_secs_f64();
        let window = (into_bucket + (RATE_BUCKETS - 1) as f64 * RATE_BUCKET.as_secs_f64())
            .min(since_epoch.as_secs_f64());
        if window <= 0.0 {
            0.0
        } else {
            count as f64 / window
        }
    }
}

/// A snapshot of the link's statistics (see [`Link::stats`](crate::Link::stats)).
/// Durations in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LinkStats {
    /// Since the link was created.
    pub uptime: Duration,
    /// Valid frames received per second (sliding 1 s window).
    pub rx_frames_per_s: f64,
    /// Frames sent per second (sliding 1 s window).
    pub tx_frames_per_s: f64,
    /// Telemetry frames received per second (sliding 1 s window).
    pub telemetry_per_s: f64,
    /// Bytes received since the link was created, valid frames or not.
    pub rx_bytes: u64,
    /// Bytes sent since the link was created.
    pub tx_bytes: u64,
    /// Valid frames received.
    pub rx_frames: u64,
    /// Frames sent.
    pub tx_frames: u64,
    /// Telemetry frames received.
    pub telemetry_frames: u64,
    /// Frames rejected for a bad CRC.
    pub crc_errors: u64,
    /// Frames rejected for bad COBS.
    pub cobs_errors: u64,
    /// Other rejected frames: oversize, unknown message, malformed.
    pub other_decode_errors: u64,
    /// The decoder's counters, every kind apart.
    pub decode: DecodeStats,
    /// Times the telemetry sequence number jumped.
    pub telemetry_seq_gaps: u64,
    /// Telemetry sequence numbers missing (frames lost or corrupted).
    pub telemetry_missing: u64,
    /// Nominal telemetry period (from the handshake or the last accepted
    /// `SetTelemetryRate`).
    pub telemetry_period: Duration,
    /// Round trip host -> device -> host, from heartbeat echoes.
    pub rtt_ms: Option<SampleSummary>,
    /// |arrival interval on the host - nominal period| of consecutive
    /// telemetry frames.
    pub telemetry_jitter_host_ms: Option<SampleSummary>,
    /// |interval of the device's `time_us` - nominal period| of consecutive
    /// telemetry frames.
    pub telemetry_jitter_device_ms: Option<SampleSummary>,
    /// Control-step latencies recorded with
    /// [`Link::record_control_step`](crate::Link::record_control_step).
    pub control_step_ms: Option<SampleSummary>,
    /// Since the last valid frame arrived.
    pub since_last_rx: Duration,
}

impl LinkStats {
    /// All rejected frames.
    pub fn decode_errors(&self) -> u64 {
        self.decode.errors()
    }
}

/// What the link keeps to produce [`LinkStats`].
#[derive(Debug, Clone)]
pub(crate) struct StatsCollector {
    pub epoch: Instant,
    pub rx_rate: RateMeter,
    pub tx_rate: RateMeter,
    pub telemetry_rate: RateMeter,
    pub tx_bytes: u64,
    pub tx_frames: u64,
    pub telemetry_frames: u64,
    pub seq_gaps: u64,
    pub missing: u64,
    pub rtt_us: SampleRing,
    pub jitter_host_us: SampleRing,
    pub jitter_device_us: SampleRing,
    pub control_step_us: SampleRing,
    /// Last telemetry: (host arrival, device time_us, seq).
    pub last_telemetry: Option<(Instant, u64, u32)>,
}

impl StatsCollector {
    pub fn new(epoch: Instant) -> Self {
        Self {
            epoch,
            rx_rate: RateMeter::new(epoch),
            tx_rate: RateMeter::new(epoch),
            telemetry_rate: RateMeter::new(epoch),
            tx_bytes: 0,
            tx_frames: 0,
            telemetry_frames: 0,
            seq_gaps: 0,
            missing: 0,
            rtt_us: SampleRing::default(),
            jitter_host_us: SampleRing::default(),
            jitter_device_us: SampleRing::default(),
            control_step_us: SampleRing::default(),
            last_telemetry: None,
        }
    }

    /// Account for one telemetry frame that arrived at `now`.
    pub fn telemetry(&mut self, now: Instant, time_us: u64, seq: u32, period: Duration) {
        self.telemetry_frames += 1;
        self.telemetry_rate.record(now);
        let nominal_us = period.as_secs_f64() * 1e6;
        if let Some((t_prev, dev_prev, seq_prev)) = self.last_telemetry {
            let expected = seq_prev.wrapping_add(1);
            let jump = seq.wrapping_sub(expected);
            if jump == 0 {
                let host_dt = now.saturating_duration_since(t_prev).as_secs_f64() * 1e6;
                self.jitter_host_us.push((host_dt - nominal_us).abs());
                if time_us >= dev_prev {
                    self.jitter_device_us
                        .push(((time_us - dev_prev) as f64 - nominal_us).abs());
                }
            } else if jump < 1 << 31 {
                self.seq_gaps += 1;
                self.missing += u64::from(jump);
            } else {
                // Backwards: a duplicate or a device restart. Count a gap,
                // no missing frames, and restart the sequence from here.
                self.seq_gaps += 1;
            }
        }
        self.last_telemetry = Some((now, time_us, seq));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_keeps_only_the_last_samples() {
        let mut r = SampleRing::new(100);
        for i in 0..1000 {
            r.push(f64::from(i));
        }
        assert_eq!(r.len(), 100);
        assert_eq!(r.total(), 1000);
        let s = r.summary(1.0).unwrap();
        assert_eq!(s.samples, 100);
        assert_eq!(s.max, 999.0);
        assert_eq!(s.p50, 949.0);
        assert_eq!(s.p99, 998.0);
        assert!((s.mean - 949.5).abs() < 1e-9);
        r.push(f64::NAN);
        assert_eq!(r.total(), 1000, "NaN is not a sample");
        r.clear();
        assert!(r.summary(1.0).is_none());
    }

    #[test]
    fn nearest_rank_percentiles() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile_sorted(&v, 0.5), 50.0);
        assert_eq!(percentile_sorted(&v, 0.99), 99.0);
        assert_eq!(percentile_sorted(&v, 1.0), 100.0);
        assert_eq!(percentile_sorted(&v, 0.0), 1.0);
        assert_eq!(percentile_sorted(&[7.0], 0.99), 7.0);
        assert!(percentile_sorted(&[], 0.5).is_nan());
    }

    #[test]
    fn rate_over_a_sliding_second() {
        let epoch = Instant::now();
        let mut m = RateMeter::new(epoch);
        // 1 kHz for 3 s.
        for i in 0..3000u64 {
            m.record(epoch + Duration::from_micros(i * 1000));
        }
        let r = m.rate(epoch + Duration::from_millis(3000));
        assert!((r - 1000.0).abs() < 60.0, "{r}");
        // Silence: the window empties within a second.
        let r = m.rate(epoch + Duration::from_millis(4100));
        assert_eq!(r, 0.0);
        // Half a second after the start.
        let mut m = RateMeter::new(epoch);
        for i in 0..500u64 {
            m.record(epoch + Duration::from_micros(i * 1000));
        }
        let r = m.rate(epoch + Duration::from_millis(500));
        assert!((r - 1000.0).abs() < 10.0, "{r}");
    }

    #[test]
    fn telemetry_gaps_and_jitter() {
        let epoch = Instant::now();
        let mut c = StatsCollector::new(epoch);
        let p = Duration::from_millis(1);
        let at = |us: u64| epoch + Duration::from_micros(us);
        c.telemetry(at(0), 0, 10, p);
        c.telemetry(at(1100), 1000, 11, p);
        c.telemetry(at(1900), 2000, 12, p);
        c.telemetry(at(5000), 5000, 15, p); // 13 and 14 missing
        c.telemetry(at(6000), 6000, 16, p);
        c.telemetry(at(7000), 7000, 3, p); // backwards: device restarted
        c.telemetry(at(8000), 8000, 4, p);
        assert_eq!(c.seq_gaps, 2);
        assert_eq!(c.missing, 2);
        let j = c.jitter_host_us.summary(1.0).unwrap();
        assert_eq!(j.samples, 4);
        assert!((j.max - 200.0).abs() < 1.0, "{j:?}");
        let d = c.jitter_device_us.summary(1.0).unwrap();
        assert_eq!(d.max, 0.0);
        // Wrapping sequence numbers are consecutive.
        c.telemetry(at(9000), 9000, u32::MAX, p);
        c.telemetry(at(10000), 10000, 0, p);
        assert_eq!(c.seq_gaps, 3, "the jump to u32::MAX is one gap");
        assert_eq!(c.jitter_host_us.total(), 5);
    }
}
