//! Two runs side by side: their constant-target levels aligned in order
//! (a level only one run has is listed as such), every figure of both
//! with its difference, and the measured signals overlaid on each level's
//! start for plots.

use std::path::{Path, PathBuf};

use loadrig_record::Recording;
use plotters::prelude::{RGBColor, SeriesLabelPosition};
use serde::Serialize;

use crate::png_canvas::{Series, Style, xy_chart};
use crate::report::{Quantity, Report, Segment, measured_signal, unit};

/// Two targets are the same level when they differ by less than this
/// fraction of the quantity's paper range (360° or 25 N·m: 0.036°, 2.5 mN·m).
pub const SAME_TARGET_FRACTION: f64 = 1e-4;

/// Why two runs cannot be compared.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum CompareError {
    /// One run loads angles, the other torques.
    #[error(
        "run A is about {a} and run B about {b}: compare two runs of the same kind, or pass --mode to report both on one quantity"
    )]
    DifferentQuantities {
        /// A's quantity.
        a: &'static str,
        /// B's quantity.
        b: &'static str,
    },
    /// A run has no constant-target level to align on.
    #[error(
        "run {run} has no constant-target level to compare (no set point held for the shortest segment): nothing to align"
    )]
    NoLevels {
        /// "A" or "B".
        run: &'static str,
    },
}

/// One figure of both runs: `b − a` when both have it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pair {
    /// Run A's value.
    pub a: Option<f64>,
    /// Run B's value.
    pub b: Option<f64>,
    /// B − A.
    pub diff: Option<f64>,
}

impl Pair {
    /// The pair of `a` and `b`.
    pub fn of(a: Option<f64>, b: Option<f64>) -> Pair {
        Pair {
            a,
            b,
            diff: a.zip(b).map(|(a, b)| b - a),
        }
    }
}

/// The names of the figures compared per level, in the order of [`Level::figures`].
pub const FIGURES: [&str; 10] = [
    "mean measured",
    "abs error",
    "RMS error",
    "abs error (true)",
    "RMS error (true)",
    "settling time s",
    "overshoot",
    "rise time s",
    "settling time (true) s",
    "overshoot (true)",
];

/// One level of A matched with one of B (or with nothing).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Level {
    /// The target, in the report's unit.
    pub target: f64,
    /// A's segment index (1-based), if A has this level here.
    pub a_index: Option<usize>,
    /// B's segment index (1-based), if B has this level here.
    pub b_index: Option<usize>,
    /// Where the level starts in A and in B (the step's start when there is
    /// one, else the level's), s: the plots align on it.
    pub start_s: Pair,
    /// How long the level lasts in A and in B, from `start_s` to its end, s.
    pub length_s: Pair,
    /// The figures of [`FIGURES`], in that order.
    pub figures: Vec<Pair>,
}

/// Two reports compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// A's file.
    pub a_file: String,
    /// B's file.
    pub b_file: String,
    /// What both runs are about.
    pub quantity: Quantity,
    /// Unit of every value: "deg" or "N·m".
    pub unit: &'static str,
    /// The levels in order, matched where their targets agree.
    pub levels: Vec<Level>,
    /// The paper's mean error of each run (over all its levels).
    pub mean_abs_error: Pair,
    /// The largest level error of each run.
    pub max_abs_error: Pair,
    /// The mean error against the true values, when both runs have them.
    pub mean_abs_error_true: Pair,
    /// Levels only one of the runs has.
    pub unmatched: usize,
}

/// Where the level starts: the step's start, else the segment's.
fn start_of(s: &Segment) -> f64 {
    s.step_start_s.unwrap_or(s.start_s)
}

fn figures(s: Option<&Segment>) -> [Option<f64>; 10] {
    let Some(s) = s else { return [None; 10] };
    [
        Some(s.mean_measured),
        Some(s.abs_error),
        Some(s.rms_error),
        s.abs_error_true,
        s.rms_error_true,
        s.settling_time_s,
        s.overshoot,
        s.rise_time_s,
        s.settling_time_true_s,
        s.overshoot_true,
    ]
}

/// The alignment of two target sequences that matches the most levels in
/// order (a longest common subsequence, targets equal within `tol`), as
/// index pairs; a `None` is a level the other run does not have there.
pub fn align(a: &[f64], b: &[f64], tol: f64) -> Vec<(Option<usize>, Option<usize>)> {
    let same = |i: usize, j: usize| (a[i] - b[j]).abs() <= tol;
    let (n, m) = (a.len(), b.len());
    // best[i][j]: most matches between a[i..] and b[j..].
    let mut best = vec![vec![0usize; m + 1]; n + 1];
    for i in (0..n).rev() {
        for j in (0..m).rev() {
            best[i][j] = if same(i, j) {
                best[i + 1][j + 1] + 1
            } else {
                best[i + 1][j].max(best[i][j + 1])
            };
        }
    }
    let (mut i, mut j, mut out) = (0, 0, Vec::with_capacity(n.max(m)));
    while i < n || j < m {
        if i < n && j < m && same(i, j) && best[i][j] == best[i + 1][j + 1] + 1 {
            out.push((Some(i), Some(j)));
            i += 1;
            j += 1;
        } else if j >= m || (i < n && best[i + 1][j] >= best[i][j + 1]) {
            out.push((Some(i), None));
            i += 1;
        } else {
            out.push((None, Some(j)));
            j += 1;
        }
    }
    out
}

impl Comparison {
    /// Compares the reports of two runs (see [`Report::open`]).
    pub fn of(a: &Report, b: &Report) -> Result<Comparison, CompareError> {
        if a.mode != b.mode {
            return Err(CompareError::DifferentQuantities {
                a: a.mode.name(),
                b: b.mode.name(),
            });
        }
        for (run, r) in [("A", a), ("B", b)] {
            if r.segments.is_empty() {
                return Err(CompareError::NoLevels { run });
            }
        }
        let tol = SAME_TARGET_FRACTION * crate::report::range(a.mode);
        let ta: Vec<f64> = a.segments.iter().map(|s| s.target).collect();
        let tb: Vec<f64> = b.segments.iter().map(|s| s.target).collect();
        let levels: Vec<Level> = align(&ta, &tb, tol)
            .into_iter()
            .map(|(i, j)| {
                let (sa, sb) = (i.map(|i| &a.segments[i]), j.map(|j| &b.segments[j]));
                let (fa, fb) = (figures(sa), figures(sb));
                Level {
                    target: sa.or(sb).map_or(f64::NAN, |s| s.target),
                    a_index: sa.map(|s| s.index),
                    b_index: sb.map(|s| s.index),
                    start_s: Pair::of(sa.map(start_of), sb.map(start_of)),
                    length_s: Pair::of(
                        sa.map(|s| s.end_s - start_of(s)),
                        sb.map(|s| s.end_s - start_of(s)),
                    ),
                    figures: fa.iter().zip(fb).map(|(&x, y)| Pair::of(x, y)).collect(),
                }
            })
            .collect();
        let unmatched = levels
            .iter()
            .filter(|l| l.a_index.is_none() || l.b_index.is_none())
            .count();
        Ok(Comparison {
            a_file: a.file.clone(),
            b_file: b.file.clone(),
            quantity: a.mode,
            unit: unit(a.mode),
            levels,
            mean_abs_error: Pair::of(a.mean_abs_error, b.mean_abs_error),
            max_abs_error: Pair::of(a.max_abs_error, b.max_abs_error),
            mean_abs_error_true: Pair::of(a.mean_abs_error_true, b.mean_abs_error_true),
            unmatched,
        })
    }
}

/// The samples of `series` (`(t_s, value)`, sorted) from `start_s` for
/// `length_s`, with the time measured from `start_s`: a level's trace
/// ready to overlay on another run's.
pub fn from_start(series: &[(f64, f64)], start_s: f64, length_s: f64) -> Vec<(f64, f64)> {
    let first = series.partition_point(|&(t, _)| t < start_s);
    series[first..]
        .iter()
        .take_while(|&&(t, _)| t <= start_s + length_s)
        .map(|&(t, y)| (t - start_s, y))
        .collect()
}

/// From SI to the comparison's unit.
fn in_unit(q: Quantity, si: f64) -> f64 {
    match q {
        Quantity::Angle => si.to_degrees(),
        Quantity::Torque => si,
    }
}

/// One PNG per level both runs have, in `dir` (created): A's and B's
/// measured signals from the level's start (the step's, when there is
/// one) to the end of the longer of the two, and the target. `a` and `b`
/// are the recordings `cmp` was made from, `a_name` and `b_name` their
/// legends. Returns the files written.
pub fn plot_levels(
    cmp: &Comparison,
    (a, a_name): (&Recording, &str),
    (b, b_name): (&Recording, &str),
    dir: &Path,
) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| {
        format!(
            "cannot create {}: {e}; choose a folder you can write to",
            dir.display()
        )
    })?;
    let q = cmp.quantity;
    let (sa, sb) = (measured_signal(a, q), measured_signal(b, q));
    let mut written = Vec::new();
    for level in &cmp.levels {
        let (Some(a0), Some(b0)) = (level.start_s.a, level.start_s.b) else {
            continue;
        };
        let length_s = level_length(level).max(0.1);
        let trace = |s: &[(f64, f64)], start: f64| -> Vec<(f64, f64)> {
            from_start(s, start, length_s)
                .into_iter()
                .map(|(t, y)| (t, in_unit(q, y)))
                .collect()
        };
        let series = [
            Series {
                label: format!("target {:.4} {}", level.target, cmp.unit),
                points: vec![(0.0, level.target), (length_s, level.target)],
                color: RGBColor(0, 0, 0),
                style: Style::Line,
            },
            Series {
                label: format!("A: {a_name}"),
                points: trace(&sa, a0),
                color: RGBColor(214, 39, 40),
                style: Style::Line,
            },
            Series {
                label: format!("B: {b_name}"),
                points: trace(&sb, b0),
                color: RGBColor(31, 119, 180),
                style: Style::Line,
            },
        ];
        let n = written.len() + 1;
        let path = dir.join(format!("level-{n:02}.png"));
        let title = format!(
            "level {n}: target {:.4} {} (A segment {}, B segment {})",
            level.target,
            cmp.unit,
            level.a_index.unwrap_or(0),
            level.b_index.unwrap_or(0)
        );
        let y_desc = format!("{} ({})", q.name(), cmp.unit);
        written.push(xy_chart(
            &path,
            (1000, 560),
            (&title, "time from the level's start (s)", &y_desc),
            &series,
            SeriesLabelPosition::LowerRight,
        )?);
    }
    Ok(written)
}

/// The longer of the level's two durations (from its start to its end), s.
fn level_length(level: &Level) -> f64 {
    level
        .length_s
        .a
        .unwrap_or(0.0)
        .max(level.length_s.b.unwrap_or(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_matches_the_most_levels_in_order() {
        // B skipped A's 5 and added a 7.5 before the end.
        let a = [0.0, 2.5, 5.0, 10.0, 0.0];
        let b = [0.0, 2.5, 10.0, 7.5, 0.0];
        let al = align(&a, &b, 1e-6);
        let matched: Vec<_> = al
            .iter()
            .filter_map(|&(i, j)| i.zip(j))
            .map(|(i, j)| (a[i], b[j]))
            .collect();
        assert_eq!(matched, [(0.0, 0.0), (2.5, 2.5), (10.0, 10.0), (0.0, 0.0)]);
        assert!(al.contains(&(Some(2), None)), "{al:?}");
        assert!(al.contains(&(None, Some(3))), "{al:?}");
        assert_eq!(al.len(), 6);
        // Within the tolerance is the same level, beyond it is not.
        assert_eq!(align(&[1.0], &[1.0 + 5e-7], 1e-6), [(Some(0), Some(0))]);
        assert_eq!(
            align(&[1.0], &[1.1], 1e-6),
            [(Some(0), None), (None, Some(0))]
        );
        assert!(align(&[], &[], 1e-6).is_empty());
    }

    #[test]
    fn a_trace_is_cut_at_the_level_and_timed_from_its_start() {
        let s: Vec<(f64, f64)> = (0..100)
            .map(|i| (f64::from(i) * 0.1, f64::from(i)))
            .collect();
        let t = from_start(&s, 2.0, 0.5);
        assert_eq!(t.len(), 6, "{t:?}");
        assert!((t[0].0).abs() < 1e-9 && (t[0].1 - 20.0).abs() < 1e-9);
        assert!((t[5].0 - 0.5).abs() < 1e-9);
        assert!(from_start(&s, 20.0, 1.0).is_empty());
    }

    #[test]
    fn differences_are_b_minus_a() {
        let p = Pair::of(Some(0.25), Some(0.5));
        assert_eq!(p.diff, Some(0.25));
        assert_eq!(Pair::of(None, Some(1.0)).diff, None);
    }
}
