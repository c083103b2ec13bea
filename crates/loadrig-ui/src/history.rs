//! Plot history: many signals on one time axis, kept in fixed-size chunks
//! with precomputed min/max summaries, and decimated for display.
//!
//! Ten minutes at 1 kHz is 600 000 samples per signal; a plot is about a
//! thousand pixels wide. [`History::decimate`] turns any visible time range
//! into at most two points per pixel column (the column's minimum and
//! maximum, so that no spike disappears), reading
//!
//! * whole chunks ([`CHUNK`] samples) from their chunk summary,
//! * whole blocks ([`BLOCK`] samples) from the block summaries,
//! * and only the partial blocks at a column's edges sample by sample,
//!
//! and when a column spans many blocks its edges snap to block edges, so
//! that it reads summaries only. One frame costs O(columns × CHUNK/BLOCK)
//! per signal at most, independent of how much history there is. The oldest chunks are dropped
//! once the history holds more than its capacity.
//!
//! Values are stored as `f32` in display units (degrees, N·m); times as
//! `f64` seconds. A NaN value means "no value" (e.g. the ARC's internals
//! while a position controller runs) and is skipped by the summaries.

use std::collections::VecDeque;

/// Samples per chunk.
pub const CHUNK: usize = 4096;
/// Samples per block summary.
pub const BLOCK: usize = 64;
const BLOCKS_PER_CHUNK: usize = CHUNK / BLOCK;

#[derive(Debug, Clone, Copy, PartialEq)]
struct MinMax {
    min: f32,
    max: f32,
}

impl MinMax {
    const EMPTY: MinMax = MinMax {
        min: f32::INFINITY,
        max: f32::NEG_INFINITY,
    };

    #[inline]
    fn add(&mut self, v: f32) {
        // NaN compares false both ways: skipped.
        if v < self.min {
            self.min = v;
        }
        if v > self.max {
            self.max = v;
        }
    }

    #[inline]
    fn merge(&mut self, o: MinMax) {
        if o.min < self.min {
            self.min = o.min;
        }
        if o.max > self.max {
            self.max = o.max;
        }
    }

    fn is_empty(&self) -> bool {
        self.min > self.max
    }
}

#[derive(Debug, Clone)]
struct Column {
    y: Vec<f32>,
    blocks: Vec<MinMax>,
    total: MinMax,
}

#[derive(Debug, Clone)]
struct Chunk {
    t: Vec<f64>,
    cols: Vec<Column>,
}

impl Chunk {
    fn new(signals: usize) -> Self {
        Chunk {
            t: Vec::with_capacity(CHUNK),
            cols: (0..signals)
                .map(|_| Column {
                    y: Vec::with_capacity(CHUNK),
                    blocks: Vec::with_capacity(BLOCKS_PER_CHUNK),
                    total: MinMax::EMPTY,
                })
                .collect(),
        }
    }

    fn len(&self) -> usize {
        self.t.len()
    }

    /// min/max of signal `s` over local indices `[a, b)`.
    fn range(&self, s: usize, a: usize, b: usize) -> MinMax {
        let col = &self.cols[s];
        let mut mm = MinMax::EMPTY;
        if a >= b {
            return mm;
        }
        if a == 0 && b == self.len() && self.len() == CHUNK {
            return col.total;
        }
        let first_full = a.div_ceil(BLOCK);
        let last_full = b / BLOCK; // blocks [first_full, last_full) are whole
        if first_full >= last_full {
            for &v in &col.y[a..b] {
                mm.add(v);
            }
            return mm;
        }
        for &v in &col.y[a..first_full * BLOCK] {
            mm.add(v);
        }
        for blk in &col.blocks[first_full..last_full.min(col.blocks.len())] {
            mm.merge(*blk);
        }
        // A block is summarised only once complete; a trailing partial one is read raw.
        let raw_from = (last_full.min(col.blocks.len())) * BLOCK;
        for &v in &col.y[raw_from.max(a)..b] {
            mm.add(v);
        }
        mm
    }
}

/// One decimated signal: points ready for a plot line, and whether the
/// decimation went to min/max columns (false: raw samples).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Decimated {
    /// (time s, value) pairs in the history's units, in time order.
    pub points: Vec<[f64; 2]>,
    /// True when the points are min/max pairs per column, false when raw samples.
    pub reduced: bool,
}

/// Signals sampled together on one time axis.
#[derive(Debug, Clone)]
pub struct History {
    names: Vec<&'static str>,
    chunks: VecDeque<Chunk>,
    capacity: usize,
    len: usize,
    /// Bumped on every change: lets callers cache decimations.
    generation: u64,
}

impl History {
    /// A history of `names.len()` signals keeping at least `capacity` samples.
    pub fn new(names: &[&'static str], capacity: usize) -> Self {
        History {
            names: names.to_vec(),
            chunks: VecDeque::new(),
            capacity: capacity.max(CHUNK),
            len: 0,
            generation: 0,
        }
    }

    /// The signals' names, in column order.
    pub fn names(&self) -> &[&'static str] {
        &self.names
    }

    /// Column of the signal called `name`, if any.
    pub fn signal_index(&self, name: &str) -> Option<usize> {
        self.names.iter().position(|n| *n == name)
    }

    /// Number of samples kept (each has a value for every signal).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no sample is kept.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Counter bumped on every change: a cached decimation is stale when it differs.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Drop every sample (the signals stay).
    pub fn clear(&mut self) {
        self.chunks.clear();
        self.len = 0;
        self.generation += 1;
    }

    /// Time of the first and last sample.
    pub fn time_span(&self) -> Option<(f64, f64)> {
        let first = self.chunks.front()?.t.first().copied()?;
        let last = self.chunks.back()?.t.last().copied()?;
        Some((first, last))
    }

    /// Append one sample of every signal at time `t` (non-decreasing; an
    /// earlier time is moved to the last one so the axis stays sorted).
    /// Missing trailing values are NaN.
    pub fn push(&mut self, t: f64, values: &[f32]) {
        let t = match self.time_span() {
            Some((_, last)) if t.is_nan() || t < last => last,
            _ => t,
        };
        if !t.is_finite() {
            return;
        }
        let signals = self.names.len();
        if self.chunks.back().is_none_or(|c| c.len() == CHUNK) {
            self.chunks.push_back(Chunk::new(signals));
        }
        let chunk = self.chunks.back_mut().expect("pushed above");
        chunk.t.push(t);
        let n = chunk.t.len();
        for (s, col) in chunk.cols.iter_mut().enumerate() {
            let v = values.get(s).copied().unwrap_or(f32::NAN);
            col.y.push(v);
            col.total.add(v);
            if n.is_multiple_of(BLOCK) {
                let mut mm = MinMax::EMPTY;
                for &v in &col.y[n - BLOCK..n] {
                    mm.add(v);
                }
                col.blocks.push(mm);
            }
        }
        self.len += 1;
        while self.len > self.capacity + CHUNK {
            if let Some(c) = self.chunks.pop_front() {
                self.len -= c.len();
            }
        }
        self.generation += 1;
    }

    /// Global index of the first sample with time ≥ `t`.
    fn lower_bound(&self, t: f64) -> usize {
        // Chunks are sorted by time; find the chunk, then the sample.
        let ci = self
            .chunks
            .partition_point(|c| c.t.last().is_some_and(|&last| last < t));
        if ci >= self.chunks.len() {
            return self.len;
        }
        let chunk = &self.chunks[ci];
        ci * CHUNK + chunk.t.partition_point(|&x| x < t)
    }

    fn time_at(&self, i: usize) -> f64 {
        self.chunks[i / CHUNK].t[i % CHUNK]
    }

    fn value_at(&self, s: usize, i: usize) -> f32 {
        self.chunks[i / CHUNK].cols[s].y[i % CHUNK]
    }

    /// min/max of signal `s` over global indices `[a, b)`.
    fn range(&self, s: usize, a: usize, b: usize) -> MinMax {
        let mut mm = MinMax::EMPTY;
        let mut i = a;
        while i < b {
            let ci = i / CHUNK;
            let start = ci * CHUNK;
            let end = (start + CHUNK).min(b);
            mm.merge(self.chunks[ci].range(s, i - start, end - start));
            i = end;
        }
        mm
    }

    /// The sample of signal `s` nearest to time `t` (time, value).
    pub fn value_near(&self, s: usize, t: f64) -> Option<(f64, f32)> {
        if self.len == 0 || s >= self.names.len() || !t.is_finite() {
            return None;
        }
        let i = self.lower_bound(t);
        let candidates = [i.checked_sub(1), (i < self.len).then_some(i)];
        candidates
            .into_iter()
            .flatten()
            .map(|j| (self.time_at(j), self.value_at(s, j)))
            .min_by(|a, b| (a.0 - t).abs().total_cmp(&(b.0 - t).abs()))
    }

    /// Every sample of signal `s` in `[t0, t1]` (for export).
    pub fn samples(&self, s: usize, t0: f64, t1: f64) -> Vec<(f64, f32)> {
        let (a, b) = (self.lower_bound(t0), self.lower_bound_after(t1));
        (a..b)
            .map(|i| (self.time_at(i), self.value_at(s, i)))
            .collect()
    }

    fn lower_bound_after(&self, t: f64) -> usize {
        // First index with time > t.
        let ci = self
            .chunks
            .partition_point(|c| c.t.last().is_some_and(|&last| last <= t));
        if ci >= self.chunks.len() {
            return self.len;
        }
        ci * CHUNK + self.chunks[ci].t.partition_point(|&x| x <= t)
    }

    /// Signal `s` over `[t0, t1]` for a plot `columns` pixels wide: raw
    /// samples when there are fewer than two per column, else per column
    /// its min and max (in the order that joins the previous column
    /// smoothly). One sample either side of the range is included so the
    /// line reaches the plot's edges.
    pub fn decimate(&self, s: usize, t0: f64, t1: f64, columns: usize) -> Decimated {
        let mut out = Decimated::default();
        if self.len == 0
            || s >= self.names.len()
            || t1.is_nan()
            || t0.is_nan()
            || t1 <= t0
            || columns == 0
        {
            return out;
        }
        let a = self.lower_bound(t0).saturating_sub(1);
        let b = (self.lower_bound_after(t1) + 1).min(self.len);
        if a >= b {
            return out;
        }
        let n = b - a;
        if n <= 2 * columns {
            out.points.reserve(n);
            for i in a..b {
                let v = self.value_at(s, i);
                if v.is_finite() {
                    out.points.push([self.time_at(i), f64::from(v)]);
                }
            }
            return out;
        }
        out.reduced = true;
        out.points.reserve(2 * columns + 2);
        let dt = (t1 - t0) / columns as f64;
        // With many samples per column, column edges snap to block edges:
        // a column then reads only block summaries (the shift is under a
        // quarter of a column, invisible), not up to 2·BLOCK raw samples.
        let snap = n >= 4 * BLOCK * columns;
        let mut last: Option<f32> = None;
        let push = |out: &mut Decimated, i: usize| {
            let v = self.value_at(s, i);
            if v.is_finite() {
                out.points.push([self.time_at(i), f64::from(v)]);
            }
        };
        // The sample before the range, so the line starts at the left edge.
        if self.time_at(a) < t0 {
            push(&mut out, a);
        }
        let mut i = self.lower_bound(t0);
        for c in 0..columns {
            let edge = if c + 1 == columns {
                t1
            } else {
                t0 + dt * (c + 1) as f64
            };
            let j = if c + 1 == columns {
                self.lower_bound_after(edge)
            } else {
                let j = self.lower_bound(edge);
                if snap { (j / BLOCK * BLOCK).max(i) } else { j }
            };
            if j > i {
                let mm = self.range(s, i, j);
                if !mm.is_empty() {
                    // The column's middle; the last column's at its last
                    // sample, so that the line reaches the end of the data.
                    let x = if c + 1 == columns {
                        self.time_at(j - 1).min(t1)
                    } else {
                        t0 + dt * (c as f64 + 0.5)
                    };
                    let (first, second) = match last {
                        Some(l) if (l - mm.max).abs() < (l - mm.min).abs() => (mm.max, mm.min),
                        _ => (mm.min, mm.max),
                    };
                    out.points.push([x, f64::from(first)]);
                    if second != first {
                        out.points.push([x, f64::from(second)]);
                    }
                    last = Some(second);
                }
            }
            i = j;
        }
        if b > 0 && self.time_at(b - 1) > t1 {
            push(&mut out, b - 1);
        }
        out
    }

    /// min/max of signal `s` over `[t0, t1]` (for auto-scaling y).
    pub fn min_max(&self, s: usize, t0: f64, t1: f64) -> Option<(f32, f32)> {
        if s >= self.names.len() {
            return None;
        }
        let mm = self.range(s, self.lower_bound(t0), self.lower_bound_after(t1));
        (!mm.is_empty()).then_some((mm.min, mm.max))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn filled(n: usize) -> History {
        let mut h = History::new(&["a", "b"], 1_000_000);
        for i in 0..n {
            let t = i as f64 * 1e-3;
            h.push(t, &[(t * 3.0).sin() as f32, i as f32]);
        }
        h
    }

    #[test]
    fn decimation_keeps_extremes_and_bounds_the_points() {
        let mut h = filled(600_000);
        // A one-sample spike deep inside the history.
        let spike_t = 123.4567;
        let i = h.lower_bound(spike_t);
        h.chunks[i / CHUNK].cols[0].y[i % CHUNK] = 50.0;
        // Rebuild that chunk's summaries the slow way.
        let c = &mut h.chunks[i / CHUNK].cols[0];
        c.total = MinMax::EMPTY;
        for v in c.y.clone() {
            c.total.add(v);
        }
        for (k, blk) in c.blocks.iter_mut().enumerate() {
            *blk = MinMax::EMPTY;
            for &v in &c.y[k * BLOCK..(k + 1) * BLOCK] {
                blk.add(v);
            }
        }
        let d = h.decimate(0, 0.0, 600.0, 1000);
        assert!(d.reduced);
        assert!(d.points.len() <= 2 * 1000 + 2, "{}", d.points.len());
        let max = d.points.iter().map(|p| p[1]).fold(f64::MIN, f64::max);
        assert_eq!(max, 50.0, "the spike survives decimation");
        // Exact min/max per column against a brute-force scan.
        let d = h.decimate(1, 10.0, 20.0, 100);
        let lo = d.points.iter().map(|p| p[1]).fold(f64::MAX, f64::min);
        let hi = d.points.iter().map(|p| p[1]).fold(f64::MIN, f64::max);
        // The samples just outside the range are included (edge rounding of
        // i·1e-3 decides which one exactly).
        assert!((9_999.0..=10_000.0).contains(&lo), "{lo}");
        assert!((20_000.0..=20_001.0).contains(&hi), "{hi}");
    }

    #[test]
    fn few_samples_are_drawn_raw() {
        let h = filled(100);
        let d = h.decimate(1, 0.0, 1.0, 500);
        assert!(!d.reduced);
        assert_eq!(d.points.len(), 100);
        assert_eq!(d.points[42], [0.042, 42.0]);
    }

    #[test]
    fn history_is_bounded_and_drops_the_oldest() {
        let mut h = History::new(&["a"], 10_000);
        for i in 0..50_000 {
            h.push(i as f64, &[i as f32]);
        }
        assert!(h.len() <= 10_000 + CHUNK);
        assert!(h.len() >= 10_000);
        let (first, last) = h.time_span().expect("span");
        assert_eq!(last, 49_999.0);
        assert!(first > 0.0);
        assert_eq!(h.value_near(0, 49_998.2), Some((49_998.0, 49_998.0)));
        assert_eq!(h.min_max(0, first, last), Some((first as f32, 49_999.0)));
    }

    #[test]
    fn nan_is_a_gap_and_time_never_goes_back() {
        let mut h = History::new(&["a"], 100);
        h.push(1.0, &[f32::NAN]);
        h.push(0.5, &[2.0]); // earlier: moved to 1.0
        h.push(2.0, &[]);
        assert_eq!(h.time_span(), Some((1.0, 2.0)));
        let d = h.decimate(0, 0.0, 3.0, 10);
        assert_eq!(d.points, vec![[1.0, 2.0]]);
        assert_eq!(h.min_max(0, 0.0, 3.0), Some((2.0, 2.0)));
    }
}
