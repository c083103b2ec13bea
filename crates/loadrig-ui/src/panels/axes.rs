//! Grid spacing for the plots: steps of 1, 2 or 5 × a power of ten, chosen
//! so that the labelled step is a readable distance apart on screen.
//!
//! egui_plot's default spacer steps by powers of ten only: an axis whose
//! range is a little too long for labels every 10^k (a twist of ±1° across
//! 400 points, the profile preview's ±5000° limits in 170 points) shows its
//! labels only every 10^(k+1), which can leave a single "0".

use egui_plot::{GridInput, GridMark};

/// egui_plot's default `grid_spacing.min`, points: `GridInput::base_step_size`
/// is the value of this many points.
const GRID_SPACING_MIN_PT: f64 = 8.0;

/// 1, 2 or 5 × 10^k, the smallest at least `x`.
fn nice_at_least(x: f64) -> f64 {
    let p = 10f64.powf(x.log10().floor());
    let m = x / p;
    let n = if m <= 1.0 {
        1.0
    } else if m <= 2.0 {
        2.0
    } else if m <= 5.0 {
        5.0
    } else {
        10.0
    };
    n * p
}

/// The marks of one axis: labelled ones at least `label_pt` points apart
/// (a 1-2-5 step), finer grid lines between, coarser ones every ten labels.
/// A finer step than `label` may be taken, down to `min_pt` points apart,
/// until three labels fall in the range (a narrow plot).
pub fn marks(input: GridInput, label_pt: f64, min_pt: f64) -> Vec<GridMark> {
    let per_pt = input.base_step_size / GRID_SPACING_MIN_PT;
    let (lo, hi) = input.bounds;
    if !(per_pt.is_finite() && per_pt > 0.0 && lo.is_finite() && hi.is_finite() && hi > lo) {
        return Vec::new();
    }
    let mut label = nice_at_least(per_pt * label_pt);
    loop {
        let labels = (hi / label).floor() - (lo / label).ceil() + 1.0;
        let finer = finer_step(label);
        if labels >= 3.0 || finer / per_pt < min_pt {
            break;
        }
        label = finer;
    }
    let mantissa = (label / 10f64.powf(label.log10().floor())).round();
    let fine = if mantissa == 2.0 {
        label / 2.0
    } else {
        label / 5.0
    };
    let coarse = label * 10.0;
    let mut out = Vec::new();
    let first = (lo / fine).ceil() as i64;
    let last = (hi / fine).floor() as i64;
    if last - first > 10_000 {
        return out;
    }
    let per_label = (label / fine).round() as i64;
    let per_coarse = (coarse / fine).round() as i64;
    for k in first..=last {
        let step_size = if k % per_coarse == 0 {
            coarse
        } else if k % per_label == 0 {
            label
        } else {
            fine
        };
        out.push(GridMark {
            value: k as f64 * fine,
            step_size,
        });
    }
    out
}

/// A tick's label with the decimals its step needs (0.5 → "0.5": egui_plot's
/// default rounds the decimals of a 0.5 step to none, "0" and "0" again).
pub fn format(mark: GridMark, _range: &std::ops::RangeInclusive<f64>) -> String {
    let decimals = if mark.step_size > 0.0 && mark.step_size.is_finite() {
        (-mark.step_size.log10() - 1e-9).ceil().clamp(0.0, 12.0) as usize
    } else {
        0
    };
    let text = format!("{:.*}", decimals, mark.value);
    // No "-0".
    if text
        .trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        text.trim_start_matches('-').to_string()
    } else {
        text
    }
}

/// The next 1-2-5 step below `step`.
fn finer_step(step: f64) -> f64 {
    let p = 10f64.powf(step.log10().floor());
    let m = (step / p).round();
    if m >= 5.0 {
        2.0 * p
    } else if m >= 2.0 {
        p
    } else {
        0.5 * p
    }
}

/// Labels on the x axis are drawn this many points apart at the least
/// (egui_plot's default, 60, left a narrow plot with one label).
pub const X_LABEL_MIN_PT: f32 = 38.0;

/// For `Plot::x_grid_spacer`: labels 70 points apart, or down to
/// [`X_LABEL_MIN_PT`] on a narrow plot.
pub fn x_marks(input: GridInput) -> Vec<GridMark> {
    marks(input, 70.0, f64::from(X_LABEL_MIN_PT) + 1.0)
}

/// For `Plot::y_grid_spacer`: labels at least 28 points apart, down to 22
/// on a short plot (egui_plot draws a y label only when its step is over
/// 20 points).
pub fn y_marks(input: GridInput) -> Vec<GridMark> {
    marks(input, 28.0, 22.0)
}

/// The x axis of a plot: `label`, ticks formatted by [`format()`], drawn down to
/// [`X_LABEL_MIN_PT`] apart (use with [`x_marks`]).
pub fn x_axis(label: &str) -> egui_plot::AxisHints<'static> {
    egui_plot::AxisHints::new_x()
        .label(label.to_string())
        .formatter(format)
        .label_spacing(X_LABEL_MIN_PT..=X_LABEL_MIN_PT + 20.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labelled(bounds: (f64, f64), points: f64, label_pt: f64) -> Vec<f64> {
        let input = GridInput {
            bounds,
            base_step_size: (bounds.1 - bounds.0) / points * GRID_SPACING_MIN_PT,
        };
        let (ms, min) = if label_pt > 50.0 {
            (x_marks(input), f64::from(X_LABEL_MIN_PT))
        } else {
            (y_marks(input), 20.0)
        };
        // What egui_plot labels: marks whose step is over its minimum spacing.
        ms.iter()
            .filter(|m| m.step_size / (bounds.1 - bounds.0) * points > min)
            .map(|m| m.value)
            .collect()
    }

    #[test]
    fn an_axis_just_too_long_for_powers_of_ten_still_has_several_labels() {
        // The XY plot's twist: ±0.9° across 400 points.
        let x = labelled((-0.9, 0.9), 400.0, 70.0);
        assert!(x.len() >= 3, "{x:?}");
        // The same in a narrow XY panel: 0.55° across 150 points.
        let x = labelled((-0.1, 0.45), 150.0, 70.0);
        assert!(x.len() >= 3, "{x:?}");
        // The profile preview: the rig's ±5472° across 170 points.
        let y = labelled((-5472.0, 5472.0), 170.0, 28.0);
        assert!(y.len() >= 3, "{y:?}");
        assert!(y.contains(&0.0));
    }

    #[test]
    fn labels_have_the_decimals_of_their_step() {
        let m = |value, step_size| format(GridMark { value, step_size }, &(0.0..=1.0));
        assert_eq!(m(0.5, 0.5), "0.5");
        assert_eq!(m(1.0, 0.5), "1.0");
        assert_eq!(m(0.2, 0.2), "0.2");
        assert_eq!(m(20.0, 10.0), "20");
        assert_eq!(m(-0.0, 0.05), "0.00");
        assert_eq!(m(0.05, 0.05), "0.05");
    }

    #[test]
    fn steps_are_one_two_or_five_times_a_power_of_ten() {
        for (x, want) in [
            (0.7, 1.0),
            (1.0, 1.0),
            (1.3, 2.0),
            (3.0, 5.0),
            (7.0, 10.0),
            (0.013, 0.02),
        ] {
            assert!((nice_at_least(x) - want).abs() < 1e-12, "{x}");
        }
    }
}
