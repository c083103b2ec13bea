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
pub fn marks(input: GridInput, label_pt: f64) -> Vec<GridMark> {
    let per_pt = input.base_step_size / GRID_SPACING_MIN_PT;
    let (lo, hi) = input.bounds;
    if !(per_pt.is_finite() && per_pt > 0.0 && lo.is_finite() && hi.is_finite() && hi > lo) {
        return Vec::new();
    }
    let label = nice_at_least(per_pt * label_pt);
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

/// For `Plot::x_grid_spacer`: labels at least 70 points apart (egui_plot
/// draws an x label only when its step is over 60 points).
pub fn x_marks(input: GridInput) -> Vec<GridMark> {
    marks(input, 70.0)
}

/// For `Plot::y_grid_spacer`: labels at least 24 points apart (egui_plot
/// draws a y label only when its step is over 20 points).
pub fn y_marks(input: GridInput) -> Vec<GridMark> {
    marks(input, 24.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn labelled(bounds: (f64, f64), points: f64, label_pt: f64) -> Vec<f64> {
        let input = GridInput {
            bounds,
            base_step_size: (bounds.1 - bounds.0) / points * GRID_SPACING_MIN_PT,
        };
        let ms = marks(input, label_pt);
        // What egui_plot labels: marks whose step is over its minimum spacing.
        let min = if label_pt > 50.0 { 60.0 } else { 20.0 };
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
        // The profile preview: the rig's ±5472° across 170 points.
        let y = labelled((-5472.0, 5472.0), 170.0, 24.0);
        assert!(y.len() >= 3, "{y:?}");
        assert!(y.contains(&0.0));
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
