//! The figures of a run from plain signals: the one metrics pipeline behind
//! `loadrig reproduce` (`loadrig_lab::experiments::paper`, on lockstep traces in
//! memory) and `loadrig report` ([`crate::report`], on a recorded session).
//!
//! Each caller adapts its own data to [`Series`] and [`Level`]s and calls
//! this module; neither computes a figure itself. The arithmetic on one
//! signal (a mean over a window, the step response) is
//! `loadrig_control::metrics`'s; this module decides which samples it sees,
//! so that both commands measure the same thing the same way.
//!
//! # Inputs
//!
//! * A [`Series`]: `(t_s, value)` samples of one [`Quantity`] in SI (rad or
//!   N·m), finite and sorted by time. The measured signal and, on the
//!   simulated rig, the true one are two series.
//! * A [`Level`]: a constant target held over a [`Span`] of the run, with the
//!   [`Step`] into it (the previous level's target and the time the target
//!   left it), if there was one.
//! * [`LevelOptions`]: the hold window's length and the settling band.
//!
//! Every figure comes out in SI, like the series; the callers convert for
//! display (the report shows angles in degrees).
//!
//! # Definitions
//!
//! * **Span** `[start_s, end_s)`: the samples with
//!   `start_s − ε ≤ t_s < end_s − ε`, ε = [`BOUNDARY_TOLERANCE_S`] (1 µs).
//!   A boundary given as a sample's time (the report's set points), or as a
//!   nominal time that a sum of sample periods only approximates (the
//!   experiments' `i · 1.5 s`), takes that sample into the span it starts
//!   and leaves it out of the span it ends, whichever way its time rounded.
//!   Every window below is a span.
//! * **Hold window** of a level ([`HoldWindow::of`]): its last `hold_s` when
//!   the level lasts at least `2 · hold_s`, else its last third.
//! * **Hold figures** ([`hold_figures`]), over the hold window: the **mean**
//!   value, the paper's **absolute error** `|mean(target − y)|` and the
//!   **RMS error** `sqrt(mean((target − y)²))`.
//! * **Step figures** ([`step_figures`]) of the step from `y0` at `t0` to the
//!   target `r`, over the span from `t0` to the level's end: the 10–90 %
//!   **rise time**, the **settling time** from `t0` to the last entry into
//!   the band `|y − r| ≤ settling_band · |r − y0|`, None if the signal ends
//!   outside it, and the **overshoot** beyond `r` in the step's direction,
//!   absolute and in % of `|r − y0|` (`loadrig_control::metrics::step_metrics`).
//!   A step of zero height (`y0 = r`) is settled at `t0`: settling 0 s, no
//!   overshoot, no rise time.
//! * **Error summary** over levels or runs ([`error_summary`]): the mean of
//!   their absolute errors (the paper's *mean error*), the *relative error*
//!   `100 · mean / range` with the range 2π rad (360°) or 25 N·m
//!   ([`range_si`]), and the largest absolute error.
//! * **Step summary** over the steps of a staircase ([`step_summary`]): the
//!   longest settling time (None if one step never settled) and the largest
//!   overshoot.
//! * **Hold ripple**, over a span: the RMS of a signal about its own mean
//!   ([`ripple_rms`]) and the largest `|target − y|` ([`max_deviation`]).
//!
//! # What had to agree
//!
//! `reproduce` took a level's samples as `start ≤ t < end` and its hold
//! window as the closed `[end − hold, end]`; its hold ripple and its
//! physics-step check took "the last second" back from the last sample
//! (`t ≥ t_last − 1 s`, one sample more than a second at 1 kHz). `report`
//! took the half-open spans with the 1 µs tolerance above. Both now take the
//! report's spans: a window of `hold_s` at 1 kHz then holds exactly
//! `1000 · hold_s` samples whichever way the sample times round, where the
//! closed windows held one more or one fewer depending on that rounding. The
//! experiments' figures move by that one sample in 500 to 2000; what they
//! mean is unchanged. `reproduce` also wrote a torque hold's absolute error
//! as `|(target − mean error) − target|`, which rounds differently from the
//! `|mean(target − y)|` its position runs and the report use; it is now that.

use core::fmt;

pub use loadrig_control::Quantity;
pub use loadrig_control::metrics::MetricsError;
use loadrig_control::metrics::{self as signal, Band, StepSpec, TimeWindow};

/// Tolerance ε on every span's boundaries.
pub const BOUNDARY_TOLERANCE_S: f64 = 1e-6;
/// The settling band both commands use by default: ±2 % of the step height.
pub const DEFAULT_SETTLING_BAND: f64 = 0.02;

/// The paper's range for relative errors, in SI: 2π rad (0–360°) for
/// angles, 25 N·m for torques.
pub fn range_si(quantity: Quantity) -> f64 {
    match quantity {
        Quantity::Angle => signal::ANGLE_RANGE_RAD,
        Quantity::Torque => signal::TORQUE_RANGE_NM,
    }
}

/// One signal of a run: `(t_s, value)` in SI, finite, sorted by time.
#[derive(Debug, Clone, Copy)]
pub struct Series<'a> {
    /// What the values are (rad or N·m).
    pub quantity: Quantity,
    /// The samples.
    pub samples: &'a [(f64, f64)],
}

impl<'a> Series<'a> {
    /// `samples` of `quantity`.
    pub fn new(quantity: Quantity, samples: &'a [(f64, f64)]) -> Self {
        Series { quantity, samples }
    }

    /// The samples in `span` (see the module docs).
    pub fn within(&self, span: Span) -> &'a [(f64, f64)] {
        let a = self
            .samples
            .partition_point(|&(t, _)| t < span.start_s - BOUNDARY_TOLERANCE_S);
        let b = self
            .samples
            .partition_point(|&(t, _)| t < span.end_s - BOUNDARY_TOLERANCE_S);
        &self.samples[a..b.max(a)]
    }

    /// The same signal restricted to `span`.
    fn restricted(&self, span: Span) -> Series<'a> {
        Series::new(self.quantity, self.within(span))
    }
}

/// A half-open time span `[start_s, end_s)`, with the tolerance of the
/// module docs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    /// Start, s (its sample included).
    pub start_s: f64,
    /// End, s (its sample excluded).
    pub end_s: f64,
}

impl Span {
    /// `[start_s, end_s)`.
    pub fn new(start_s: f64, end_s: f64) -> Self {
        Span { start_s, end_s }
    }

    /// `end_s − start_s`.
    pub fn duration_s(&self) -> f64 {
        self.end_s - self.start_s
    }

    /// The last `length_s` of the span.
    pub fn last(&self, length_s: f64) -> Span {
        Span::new(self.end_s - length_s, self.end_s)
    }
}

/// How a level's hold window was chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum HoldRule {
    /// The last `hold_s` of the level.
    Last {
        /// The window's length, s.
        hold_s: f64,
    },
    /// The level lasted less than twice the hold: its last third.
    LastThird,
}

impl fmt::Display for HoldRule {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HoldRule::Last { hold_s } => write!(f, "last {hold_s:.2} s"),
            HoldRule::LastThird => f.write_str("last third"),
        }
    }
}

/// The window at the end of a level over which the hold figures are taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldWindow {
    /// The window.
    pub span: Span,
    /// Its length, s.
    pub length_s: f64,
    /// Why that length.
    pub rule: HoldRule,
}

impl HoldWindow {
    /// The last `hold_s` of `level` when it lasts at least `2 · hold_s`,
    /// else its last third.
    pub fn of(level: Span, hold_s: f64) -> Self {
        let duration_s = level.duration_s();
        let (length_s, rule) = if duration_s >= 2.0 * hold_s {
            (hold_s, HoldRule::Last { hold_s })
        } else {
            (duration_s / 3.0, HoldRule::LastThird)
        };
        HoldWindow {
            span: level.last(length_s),
            length_s,
            rule,
        }
    }
}

/// The step into a level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// The previous level's target (`y0`), SI.
    pub from: f64,
    /// When the target left the previous level (`t0`), s.
    pub start_s: f64,
}

/// A constant target held over a span of the run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Level {
    /// The target (`r`), SI.
    pub target: f64,
    /// Where the level lasts.
    pub span: Span,
    /// The step into it (None: none, e.g. the recording's first level).
    pub step: Option<Step>,
}

/// How to measure a level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LevelOptions {
    /// Length of the hold window (see [`HoldWindow::of`]), s.
    pub hold_s: f64,
    /// Settling band as a fraction of the step height (0.02: ±2 %).
    pub settling_band: f64,
}

/// A level's figures over its hold window, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldFigures {
    /// The hold window used.
    pub window: HoldWindow,
    /// Samples in the level's span.
    pub level_samples: usize,
    /// Samples in the hold window.
    pub hold_samples: usize,
    /// Mean value over the hold window.
    pub mean: f64,
    /// The paper's absolute error `|mean(target − y)|`.
    pub abs_error: f64,
    /// `sqrt(mean((target − y)²))`.
    pub rms_error: f64,
}

/// The closed window over all of `samples` (which are one span's), or why
/// there is none.
fn covering(samples: &[(f64, f64)], span: Span) -> Result<TimeWindow, MetricsError> {
    match (samples.first(), samples.last()) {
        (Some(a), Some(b)) => Ok(TimeWindow::new(a.0, b.0)),
        _ => Err(MetricsError::EmptyWindow {
            start_s: span.start_s,
            end_s: span.end_s,
        }),
    }
}

/// The hold figures of `level` on `series` (see the module docs).
///
/// Fails with [`MetricsError::Empty`] when no sample falls in the level, with
/// [`MetricsError::EmptyWindow`] when none falls in its hold window, and on
/// samples that are not finite or not sorted.
pub fn hold_figures(
    series: Series<'_>,
    level: &Level,
    options: &LevelOptions,
) -> Result<HoldFigures, MetricsError> {
    let in_level = series.restricted(level.span);
    signal::check_samples(in_level.samples)?;
    let window = HoldWindow::of(level.span, options.hold_s);
    let held = in_level.within(window.span);
    let all = covering(held, window.span)?;
    let mean_error = signal::mean_error(held, level.target, all)?;
    Ok(HoldFigures {
        window,
        level_samples: in_level.samples.len(),
        hold_samples: held.len(),
        mean: level.target - mean_error,
        abs_error: mean_error.abs(),
        rms_error: signal::rms_error(held, |_| level.target, all)?,
    })
}

/// A step's figures, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepFigures {
    /// Settling time from the step's start; None if the signal ends outside
    /// the band.
    pub settling_time_s: Option<f64>,
    /// Overshoot beyond the target in the step's direction (≥ 0).
    pub overshoot: f64,
    /// The same in % of the step's height.
    pub overshoot_pct: f64,
    /// 10–90 % rise time; None if 90 % was never reached.
    pub rise_time_s: Option<f64>,
}

impl StepFigures {
    /// A step of zero height: settled at its start.
    pub const SETTLED: StepFigures = StepFigures {
        settling_time_s: Some(0.0),
        overshoot: 0.0,
        overshoot_pct: 0.0,
        rise_time_s: None,
    };
}

/// The figures of the step into `level` on `series`; None when the level
/// has no step (see the module docs).
pub fn step_figures(
    series: Series<'_>,
    level: &Level,
    options: &LevelOptions,
) -> Result<Option<StepFigures>, MetricsError> {
    let Some(step) = level.step else {
        return Ok(None);
    };
    if step.from == level.target {
        return Ok(Some(StepFigures::SETTLED));
    }
    let window = HoldWindow::of(level.span, options.hold_s);
    let m = signal::step_metrics(
        series.within(Span::new(step.start_s, level.span.end_s)),
        &StepSpec {
            start_time_s: step.start_s,
            initial_value: step.from,
            final_value: level.target,
            band: Band::Relative(options.settling_band),
            steady_window_s: window.length_s,
        },
    )?;
    Ok(Some(StepFigures {
        settling_time_s: m.settling_time_s,
        overshoot: m.overshoot_abs,
        overshoot_pct: m.overshoot_pct,
        rise_time_s: m.rise_time_s,
    }))
}

/// Absolute errors of several levels or runs in short, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ErrorSummary {
    /// Their mean (the paper's "mean error").
    pub mean_abs_error: f64,
    /// `100 · mean / range` (the paper's "relative error"), %.
    pub relative_error_pct: f64,
    /// The largest.
    pub max_abs_error: f64,
}

/// The summary of `abs_errors` (SI, of `quantity`); fails when there are
/// none or one is not finite.
pub fn error_summary(quantity: Quantity, abs_errors: &[f64]) -> Result<ErrorSummary, MetricsError> {
    let mean_abs_error = signal::mean(abs_errors)?;
    Ok(ErrorSummary {
        mean_abs_error,
        relative_error_pct: signal::relative_error_pct(mean_abs_error, range_si(quantity))?,
        max_abs_error: abs_errors.iter().copied().fold(f64::NEG_INFINITY, f64::max),
    })
}

/// The mean of several figures (e.g. the RMS errors of a few runs); fails
/// when there are none or one is not finite.
pub fn mean_of(values: &[f64]) -> Result<f64, MetricsError> {
    signal::mean(values)
}

/// The steps of a staircase in short.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepSummary {
    /// The longest settling time; None if a step never settled.
    pub max_settling_time_s: Option<f64>,
    /// The largest overshoot, SI (0 for no steps).
    pub max_overshoot: f64,
}

/// The summary of `steps`.
pub fn step_summary(steps: &[StepFigures]) -> StepSummary {
    StepSummary {
        max_settling_time_s: steps
            .iter()
            .map(|s| s.settling_time_s)
            .try_fold(0.0, |acc: f64, s| s.map(|v| acc.max(v))),
        max_overshoot: steps.iter().map(|s| s.overshoot).fold(0.0, f64::max),
    }
}

/// The mean of `series` over `span`.
pub fn mean(series: Series<'_>, span: Span) -> Result<f64, MetricsError> {
    let s = series.within(span);
    // mean(0 − y), negated: exactly the mean of y.
    Ok(-signal::mean_error(s, 0.0, covering(s, span)?)?)
}

/// The RMS of `series` about its own mean over `span`: a hold's ripple.
pub fn ripple_rms(series: Series<'_>, span: Span) -> Result<f64, MetricsError> {
    let m = mean(series, span)?;
    let s = series.within(span);
    signal::rms_error(s, |_| m, covering(s, span)?)
}

/// The largest `|target − y|` of `series` over `span`.
pub fn max_deviation(series: Series<'_>, target: f64, span: Span) -> Result<f64, MetricsError> {
    let s = series.within(span);
    signal::check_samples(s)?;
    Ok(s.iter()
        .map(|&(_, y)| (target - y).abs())
        .fold(0.0, f64::max))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `(t_k, f(k))` at 1 kHz from 0 for `n` samples, the times as the
    /// lockstep harness makes them (µs counts × 1e-6, so some round low).
    fn khz(n: usize, f: impl Fn(usize) -> f64) -> Vec<(f64, f64)> {
        (0..n)
            .map(|k| ((k as u64 * 1000) as f64 * 1e-6, f(k)))
            .collect()
    }

    fn torque(samples: &[(f64, f64)]) -> Series<'_> {
        Series::new(Quantity::Torque, samples)
    }

    fn close(a: f64, b: f64) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }

    const OPTIONS: LevelOptions = LevelOptions {
        hold_s: 0.5,
        settling_band: 0.02,
    };

    #[test]
    fn hold_figures_of_a_known_signal() {
        // Over the last 0.5 s the signal alternates 9 and 11 around a
        // target of 10.5: mean 10, absolute error 0.5, RMS sqrt(mean(
        // 1.5², 0.5²)) = sqrt(1.25).
        let s = khz(2000, |k| match k {
            ..1500 => 0.0,
            _ if k.is_multiple_of(2) => 9.0,
            _ => 11.0,
        });
        let level = Level {
            target: 10.5,
            span: Span::new(0.0, 2.0),
            step: None,
        };
        let h = hold_figures(torque(&s), &level, &OPTIONS).expect("figures");
        assert_eq!(h.window.rule, HoldRule::Last { hold_s: 0.5 });
        assert_eq!(h.window.rule.to_string(), "last 0.50 s");
        assert_eq!((h.level_samples, h.hold_samples), (2000, 500));
        close(h.mean, 10.0);
        close(h.abs_error, 0.5);
        close(h.rms_error, 1.25f64.sqrt());
        assert_eq!(
            step_figures(torque(&s), &level, &OPTIONS).expect("no step"),
            None
        );
    }

    #[test]
    fn a_short_level_is_held_over_its_last_third() {
        let s = khz(900, |_| 1.0);
        let level = Level {
            target: 2.0,
            span: Span::new(0.0, 0.9),
            step: None,
        };
        let h = hold_figures(torque(&s), &level, &OPTIONS).expect("figures");
        assert_eq!(h.window.rule, HoldRule::LastThird);
        assert_eq!(h.window.rule.to_string(), "last third");
        close(h.window.length_s, 0.3);
        assert_eq!(h.hold_samples, 300);
        close(h.abs_error, 1.0);
        close(h.rms_error, 1.0);
    }

    #[test]
    fn spans_take_a_boundary_sample_whichever_way_its_time_rounded() {
        // Times summed from 0.1 s periods: 0.30000000000000004 for 0.3,
        // 0.7999999999999999 for 0.8, ...
        let mut t = 0.0;
        let s: Vec<(f64, f64)> = (0..10)
            .map(|k| {
                let x = (t, f64::from(k));
                t += 0.1;
                x
            })
            .collect();
        assert!(s[3].0 > 0.3 && s[8].0 < 0.8, "the sums round both ways");
        let values = |span| -> Vec<f64> { torque(&s).within(span).iter().map(|p| p.1).collect() };
        assert_eq!(values(Span::new(0.3, 0.6)), [3.0, 4.0, 5.0]);
        // 0.7999999999999999 starts [0.8, 1.0), not ends [0.5, 0.8).
        assert_eq!(values(Span::new(0.5, 0.8)), [5.0, 6.0, 7.0]);
        assert_eq!(values(Span::new(0.8, 1.0)), [8.0, 9.0]);
        // Back to back spans share no sample and lose none.
        let a = torque(&s).within(Span::new(0.0, 0.5)).len();
        let b = torque(&s).within(Span::new(0.5, 1.0)).len();
        assert_eq!((a, b), (5, 5));
    }

    #[test]
    fn step_figures_of_a_known_overshoot() {
        // 0 → 1 at t = 0, samples 1 s apart: 0, 0.5, 1.2, 1.0, 1.0, 1.0.
        let s = [
            (0.0, 0.0),
            (1.0, 0.5),
            (2.0, 1.2),
            (3.0, 1.0),
            (4.0, 1.0),
            (5.0, 1.0),
        ];
        let level = Level {
            target: 1.0,
            span: Span::new(0.0, 6.0),
            step: Some(Step {
                from: 0.0,
                start_s: 0.0,
            }),
        };
        let options = LevelOptions {
            hold_s: 2.0,
            settling_band: 0.02,
        };
        let f = step_figures(torque(&s), &level, &options)
            .expect("figures")
            .expect("a step");
        // The largest excursion: 1.2 − 1 = 0.2, 20 % of the step.
        close(f.overshoot, 0.2);
        close(f.overshoot_pct, 20.0);
        // Back into ±0.02 between 2 s (1.2) and 3 s (1.0): at 1.02, t = 2.9 s.
        close(f.settling_time_s.expect("settles"), 2.9);
        // 10 % at 0.2 s (0 → 0.5), 90 % at 1 + 0.4/0.7 s (0.5 → 1.2).
        close(f.rise_time_s.expect("rises"), 1.0 + 0.4 / 0.7 - 0.2);
        let h = hold_figures(torque(&s), &level, &options).expect("figures");
        assert_eq!(h.hold_samples, 2);
        close(h.abs_error, 0.0);
    }

    #[test]
    fn a_step_that_never_settles_and_a_step_of_zero_height() {
        let s = khz(1000, |k| if k < 500 { 0.0 } else { 0.5 });
        let mut level = Level {
            target: 1.0,
            span: Span::new(0.0, 1.0),
            step: Some(Step {
                from: 0.0,
                start_s: 0.0,
            }),
        };
        let f = step_figures(torque(&s), &level, &OPTIONS)
            .expect("figures")
            .expect("a step");
        assert_eq!(f.settling_time_s, None);
        assert_eq!(f.rise_time_s, None);
        assert_eq!(f.overshoot, 0.0);
        level.target = 0.0;
        assert_eq!(
            step_figures(torque(&s), &level, &OPTIONS).expect("figures"),
            Some(StepFigures::SETTLED)
        );
    }

    #[test]
    fn summaries_of_known_errors() {
        let e = error_summary(Quantity::Torque, &[1.0, 2.0, 3.0]).expect("summary");
        close(e.mean_abs_error, 2.0);
        close(e.relative_error_pct, 8.0); // 2 of 25 N·m
        close(e.max_abs_error, 3.0);
        let one_deg = 1f64.to_radians();
        let e = error_summary(Quantity::Angle, &[one_deg]).expect("summary");
        close(e.relative_error_pct, 100.0 / 360.0);
        assert_eq!(
            error_summary(Quantity::Torque, &[]),
            Err(MetricsError::Empty)
        );
        assert_eq!(
            error_summary(Quantity::Torque, &[1.0, f64::NAN]),
            Err(MetricsError::NotFinite { index: 1 })
        );
        close(mean_of(&[0.5, 1.5]).expect("mean"), 1.0);

        let settled = StepFigures {
            settling_time_s: Some(0.2),
            overshoot: 0.3,
            ..StepFigures::SETTLED
        };
        let s = step_summary(&[StepFigures::SETTLED, settled]);
        assert_eq!(s.max_settling_time_s, Some(0.2));
        close(s.max_overshoot, 0.3);
        let never = StepFigures {
            settling_time_s: None,
            ..settled
        };
        assert_eq!(step_summary(&[settled, never]).max_settling_time_s, None);
    }

    #[test]
    fn ripple_and_deviation_of_a_square_wave() {
        // 1, 3, 1, 3, ... about a mean of 2: ripple 1; from a target of
        // 2.5 the largest deviation is 1.5.
        let s = khz(1000, |k| if k.is_multiple_of(2) { 1.0 } else { 3.0 });
        let span = Span::new(0.0, 1.0);
        close(mean(torque(&s), span).expect("mean"), 2.0);
        close(ripple_rms(torque(&s), span).expect("ripple"), 1.0);
        close(max_deviation(torque(&s), 2.5, span).expect("max"), 1.5);
    }

    #[test]
    fn empty_and_unsorted_signals_are_errors() {
        let level = Level {
            target: 1.0,
            span: Span::new(5.0, 6.0),
            step: None,
        };
        let s = khz(100, |_| 1.0);
        assert_eq!(
            hold_figures(torque(&s), &level, &OPTIONS),
            Err(MetricsError::Empty)
        );
        assert!(matches!(
            ripple_rms(torque(&s), level.span),
            Err(MetricsError::EmptyWindow { .. })
        ));
        let unsorted = [(0.0, 1.0), (0.2, 1.0), (0.1, 1.0)];
        let level = Level {
            span: Span::new(0.0, 1.0),
            ..level
        };
        assert_eq!(
            hold_figures(torque(&unsorted), &level, &OPTIONS),
            Err(MetricsError::NotSorted { index: 2 })
        );
        let not_finite = [(0.0, 1.0), (0.1, f64::NAN)];
        assert_eq!(
            max_deviation(torque(&not_finite), 1.0, level.span),
            Err(MetricsError::NotFinite { index: 1 })
        );
    }
}
