//! A step's figures from what the rig did during it, and its verdict
//! against its limits. Every figure comes from `loadrig_analysis::metrics`
//! on plain SI series; the judging only chooses the windows and converts to
//! the units of files (degrees, N·m, s, %).

use std::collections::BTreeMap;

use loadrig_analysis::metrics::{self, Level, LevelOptions, Series, Span, Step as MetricStep};
use serde::{Deserialize, Serialize};

use crate::model::{Figure, Limit, Signal, Source};

/// One telemetry frame as a step sees it, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Session time, s.
    pub t_s: f64,
    /// The drive was armed at this frame.
    pub armed: bool,
    /// Loaded-shaft angle (encoder), rad.
    pub angle_rad: f64,
    /// Loaded-shaft velocity, rad/s.
    pub velocity_rad_s: f64,
    /// Transducer torque (tared), N·m.
    pub torque_nm: f64,
    /// The controller's reference at this frame (rad or N·m, of the mode's
    /// quantity), armed only.
    pub target: Option<f64>,
}

impl Sample {
    /// Its reading of `signal`.
    pub fn value(&self, signal: Signal) -> f64 {
        match signal {
            Signal::Encoder => self.angle_rad,
            Signal::Transducer => self.torque_nm,
        }
    }
}

/// The simulated rig's truth at one instant, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthSample {
    /// Session time, s.
    pub t_s: f64,
    /// True loaded-shaft angle, rad.
    pub angle_rad: f64,
    /// True torque through the transducer, N·m.
    pub torque_nm: f64,
}

impl TruthSample {
    /// Its value of `signal`.
    pub fn value(&self, signal: Signal) -> f64 {
        match signal {
            Signal::Encoder => self.angle_rad,
            Signal::Transducer => self.torque_nm,
        }
    }
}

/// What the rig did during one step.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepData {
    /// The frames, in time order.
    pub samples: Vec<Sample>,
    /// The truth, in time order (empty on a real bench).
    pub truth: Vec<TruthSample>,
}

/// How a step's figures are taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Measure {
    /// A change of target at `start_s` from `from` to `target` (SI), over
    /// `[start_s, end_s)`; errors over the last `window_s`.
    Step {
        /// The target before.
        from: f64,
        /// The new target.
        target: f64,
        /// When the target changed, s.
        start_s: f64,
        /// The step's end, s.
        end_s: f64,
        /// The measurement window at its end, s.
        window_s: f64,
        /// Settling band, fraction of the step.
        settling_band: f64,
    },
    /// The frames' own targets over the last `window_s` before `end_s`.
    Window {
        /// The window's length, s.
        window_s: f64,
        /// Its end, s.
        end_s: f64,
    },
    /// A profile over `[start_s, end_s)`: the errors against the frames'
    /// targets only (a mean, ripple or drift of a moving target means
    /// nothing).
    Profile {
        /// Its start, s.
        start_s: f64,
        /// Its end, s.
        end_s: f64,
    },
    /// A settle step that settled `settled_after_s` after its start.
    Settled {
        /// Seconds from the step's start.
        settled_after_s: f64,
    },
    /// No figures.
    None,
}

/// The figures of a step, by [`Figure::key`], in the units of files;
/// `controlled`: the signal the mode controls.
pub fn figures(data: &StepData, measure: &Measure, controlled: Signal) -> BTreeMap<String, f64> {
    let mut out = BTreeMap::new();
    let other = match controlled {
        Signal::Encoder => Signal::Transducer,
        Signal::Transducer => Signal::Encoder,
    };
    match *measure {
        Measure::None => {}
        Measure::Settled { settled_after_s } => {
            out.insert(
                Figure::SettlingTime.key(controlled, Source::Measured),
                settled_after_s,
            );
        }
        Measure::Step {
            from,
            target,
            start_s,
            end_s,
            window_s,
            settling_band,
        } => {
            let window = Span::new(end_s - window_s, end_s);
            for source in [Source::Measured, Source::True] {
                let Some(series) = series_of(data, controlled, source) else {
                    continue;
                };
                let errors: Vec<(f64, f64)> =
                    series.iter().map(|&(t, y)| (t, target - y)).collect();
                window_figures(&mut out, &series, &errors, window, controlled, source, true);
                let level = Level {
                    target,
                    span: Span::new(start_s, end_s),
                    step: Some(MetricStep { from, start_s }),
                };
                let options = LevelOptions {
                    hold_s: window_s,
                    settling_band,
                };
                if let Ok(Some(s)) = metrics::step_figures(
                    Series::new(controlled.quantity(), &series),
                    &level,
                    &options,
                ) {
                    if let Some(t) = s.settling_time_s {
                        out.insert(Figure::SettlingTime.key(controlled, source), t);
                    }
                    out.insert(Figure::Overshoot.key(controlled, source), s.overshoot_pct);
                }
                if let Some(series) = series_of(data, other, source) {
                    window_figures(&mut out, &series, &[], window, other, source, false);
                }
            }
        }
        Measure::Profile { start_s, end_s } => {
            let window = Span::new(start_s, end_s);
            for source in [Source::Measured, Source::True] {
                let Some(series) = series_of(data, controlled, source) else {
                    continue;
                };
                let errors = errors_against_frames(data, &series);
                error_figures(&mut out, &errors, window, controlled, source);
            }
        }
        Measure::Window { window_s, end_s } => {
            let window = Span::new(end_s - window_s, end_s);
            for source in [Source::Measured, Source::True] {
                let Some(series) = series_of(data, controlled, source) else {
                    continue;
                };
                let errors = errors_against_frames(data, &series);
                window_figures(&mut out, &series, &errors, window, controlled, source, true);
                if let Some(series) = series_of(data, other, source) {
                    window_figures(&mut out, &series, &[], window, other, source, false);
                }
            }
        }
    }
    out
}

/// `(t, y)` of `signal` from the frames or the truth (None: no truth).
fn series_of(data: &StepData, signal: Signal, source: Source) -> Option<Vec<(f64, f64)>> {
    let s: Vec<(f64, f64)> = match source {
        Source::Measured => data
            .samples
            .iter()
            .map(|s| (s.t_s, s.value(signal)))
            .collect(),
        Source::True => data
            .truth
            .iter()
            .map(|s| (s.t_s, s.value(signal)))
            .collect(),
    };
    let mut s = s;
    // The truth's session times are the frames' less the device's delay,
    // so the jitter of the frames' arrival can put one a little before the
    // one it follows: in time order for the metrics.
    s.sort_by(|a, b| a.0.total_cmp(&b.0));
    (!s.is_empty()).then_some(s)
}

/// `target − y` with each point's target the frame's at or just before it
/// (points before the first armed frame left out).
fn errors_against_frames(data: &StepData, series: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let targets: Vec<(f64, f64)> = data
        .samples
        .iter()
        .filter_map(|s| s.target.map(|r| (s.t_s, r)))
        .collect();
    series
        .iter()
        .filter_map(|&(t, y)| {
            let i = targets.partition_point(|&(tt, _)| tt <= t + 1e-9);
            (i > 0).then(|| (t, targets[i - 1].1 - y))
        })
        .collect()
}

/// The window's figures of one signal: the errors (when `with_errors`,
/// from `errors`), ripple, drift and mean.
fn window_figures(
    out: &mut BTreeMap<String, f64>,
    series: &[(f64, f64)],
    errors: &[(f64, f64)],
    window: Span,
    signal: Signal,
    source: Source,
    with_errors: bool,
) {
    let y = Series::new(signal.quantity(), series);
    let shown = |v: f64| signal.to_display(v);
    if with_errors {
        error_figures(out, errors, window, signal, source);
    }
    if let (Ok(m), Ok(r)) = (metrics::mean(y, window), metrics::ripple_rms(y, window)) {
        out.insert(Figure::Mean.key(signal, source), shown(m));
        out.insert(Figure::Ripple.key(signal, source), shown(r));
    }
    let half = window.duration_s() / 2.0;
    let first = Span::new(window.start_s, window.start_s + half);
    let second = Span::new(window.start_s + half, window.end_s);
    if let (Ok(a), Ok(b)) = (metrics::mean(y, first), metrics::mean(y, second)) {
        out.insert(Figure::Drift.key(signal, source), shown(b - a));
    }
}

/// The error figures over `window` from `errors` (`target − y`).
fn error_figures(
    out: &mut BTreeMap<String, f64>,
    errors: &[(f64, f64)],
    window: Span,
    signal: Signal,
    source: Source,
) {
    let e = Series::new(signal.quantity(), errors);
    let shown = |v: f64| signal.to_display(v);
    if let (Ok(m), Ok(r), Ok(max)) = (
        metrics::mean(e, window),
        metrics::ripple_rms(e, window),
        metrics::max_deviation(e, 0.0, window),
    ) {
        out.insert(Figure::MeanError.key(signal, source), shown(m.abs()));
        // mean(e²) = var(e) + mean(e)²: the RMS error from the ripple of
        // the error about its mean and that mean.
        out.insert(
            Figure::RmsError.key(signal, source),
            shown((r * r + m * m).sqrt()),
        );
        out.insert(Figure::MaxError.key(signal, source), shown(max));
    }
}

/// One limit judged.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LimitResult {
    /// The figure's key, e.g. `encoder.rms_error_deg`.
    pub figure: String,
    /// Lowest value that passes.
    pub min: Option<f64>,
    /// Highest value that passes.
    pub max: Option<f64>,
    /// The figure (None: the step did not produce it, which fails).
    pub value: Option<f64>,
    /// It passed.
    pub pass: bool,
}

/// Judge `limits` on `figures`.
pub fn judge(limits: &[Limit], figures: &BTreeMap<String, f64>) -> Vec<LimitResult> {
    limits
        .iter()
        .map(|l| {
            let key = l.key();
            let value = figures.get(&key).copied();
            LimitResult {
                pass: value.is_some_and(|v| l.passes(v)),
                figure: key,
                min: l.min,
                max: l.max,
                value,
            }
        })
        .collect()
}
