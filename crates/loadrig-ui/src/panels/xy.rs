//! The XY plot beside the time plots: torque against the shaft angle, the
//! twist (motor angle − shaft angle) or the shaft velocity, over the time
//! range the time plots show (live: the followed window; review: the
//! visible range, B overlaid). It is the plot a loading bench's users read
//! stiffness (slope against twist), backlash (the flat middle) and
//! hysteresis (the loop's width) from, and friction against velocity.

use egui::{Color32, Ui};
use egui_plot::{Legend, Line, Plot, PlotPoints};

use crate::history::History;
use crate::panels::plots::Trace;
use crate::signals::col;

/// What the x axis shows (the y axis is always the measured torque).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum XAxis {
    /// Shaft angle, degrees.
    ShaftAngle,
    /// Twist: motor angle minus shaft angle, degrees.
    Twist,
    /// Shaft velocity, degrees per second.
    ShaftVelocity,
}

impl XAxis {
    /// Every choice, in the selector's order.
    pub const ALL: [XAxis; 3] = [XAxis::Twist, XAxis::ShaftAngle, XAxis::ShaftVelocity];

    /// The axis label, with its unit.
    pub fn label(self) -> &'static str {
        match self {
            XAxis::ShaftAngle => "shaft angle (°)",
            XAxis::Twist => "twist, motor − shaft (°)",
            XAxis::ShaftVelocity => "shaft velocity (°/s)",
        }
    }
}

/// The XY plot's state (one per time-plot view).
#[derive(Debug, Clone, PartialEq)]
pub struct XyView {
    /// Whether the XY plot is shown beside the time plots.
    pub shown: bool,
    /// What its x axis shows.
    pub x: XAxis,
    /// Points drawn in the last frame (all traces).
    pub last_points: usize,
    /// The XY panel's width, points (as last drawn).
    pub panel_width: f32,
}

impl Default for XyView {
    fn default() -> Self {
        XyView {
            shown: false,
            x: XAxis::Twist,
            last_points: 0,
            panel_width: 420.0,
        }
    }
}

/// Points per trace at most: every k-th sample of the range beyond that.
pub const MAX_POINTS: usize = 4000;

/// `(x, torque)` of `history` over `[t0, t1]` (display units), samples
/// where either is not a number left out, thinned to [`MAX_POINTS`].
pub fn points(history: &History, x: XAxis, t0: f64, t1: f64) -> Vec<[f64; 2]> {
    let torque = history.samples(col::TORQUE, t0, t1);
    let xs: Vec<f32> = match x {
        XAxis::ShaftAngle => history.samples(col::SHAFT_ANGLE, t0, t1),
        XAxis::ShaftVelocity => history.samples(col::SHAFT_VELOCITY, t0, t1),
        XAxis::Twist => {
            let motor = history.samples(col::MOTOR_ANGLE, t0, t1);
            let shaft = history.samples(col::SHAFT_ANGLE, t0, t1);
            motor
                .iter()
                .zip(&shaft)
                .map(|(m, s)| (m.0, m.1 - s.1))
                .collect()
        }
    }
    .into_iter()
    .map(|(_, v)| v)
    .collect();
    let stride = torque.len().div_ceil(MAX_POINTS).max(1);
    xs.iter()
        .zip(&torque)
        .step_by(stride)
        .filter(|(x, (_, y))| x.is_finite() && y.is_finite())
        .map(|(&x, &(_, y))| [f64::from(x), f64::from(y)])
        .collect()
}

/// The toggle and the x-axis choice (in the plots' toolbar).
pub fn controls(ui: &mut Ui, view: &mut XyView) {
    ui.checkbox(&mut view.shown, "XY plot")
        .on_hover_text("torque against twist, shaft angle or velocity, beside the time plots");
    if view.shown {
        egui::ComboBox::new("xy_x", "XY x axis")
            .selected_text(view.x.label())
            .show_ui(ui, |ui| {
                for x in XAxis::ALL {
                    ui.selectable_value(&mut view.x, x, x.label());
                }
            });
    }
}

/// The plot of `traces` over the time range `x0..x1` (in the time plots'
/// axis: each trace's own times are that minus its offset).
pub fn show(ui: &mut Ui, id: &str, view: &mut XyView, traces: &[Trace<'_>], x0: f64, x1: f64) {
    let mut total = 0;
    Plot::new(format!("{id}/xy"))
        .legend(Legend::default().position(egui_plot::Corner::LeftTop))
        .custom_x_axes(vec![crate::panels::axes::x_axis(view.x.label())])
        .y_axis_label("torque (N·m)")
        .x_grid_spacer(crate::panels::axes::x_marks)
        .y_grid_spacer(crate::panels::axes::y_marks)
        .y_axis_formatter(crate::panels::axes::format)
        .show(ui, |plot| {
            for (i, t) in traces.iter().enumerate() {
                // An overview's minima and maxima are not pairs of samples.
                if t.envelope {
                    continue;
                }
                let p = points(t.history, view.x, x0 - t.x_offset, x1 - t.x_offset);
                total += p.len();
                let colour = if i == 0 {
                    Color32::from_rgb(31, 119, 180)
                } else {
                    Color32::from_rgb(44, 160, 44)
                };
                plot.line(
                    Line::new(format!("Torque{}", t.suffix), PlotPoints::from(p))
                        .color(colour)
                        .width(1.2),
                );
            }
        });
    view.last_points = total;
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::signals::{Row, new_history};

    #[test]
    fn points_pair_torque_with_the_chosen_axis_and_are_thinned() {
        let mut h = new_history(20_000);
        for i in 0..10_000 {
            let t = f64::from(i) * 1e-3;
            let row = Row {
                shaft_angle_rad: 0.01 * t,
                motor_angle_rad: 0.01 * t + 0.002,
                shaft_velocity_rad_s: 0.01,
                torque_nm: 3.0 * t,
                ..Row::default()
            };
            h.push(t, &row.values());
        }
        let p = points(&h, XAxis::Twist, 1.0, 2.0);
        assert_eq!(p.len(), 1001);
        for [x, y] in &p {
            assert!((x - 0.002f64.to_degrees()).abs() < 1e-3, "{x}");
            assert!((1.0..=6.0).contains(y), "{y}");
        }
        let all = points(&h, XAxis::ShaftAngle, 0.0, 10.0);
        assert!(all.len() <= MAX_POINTS, "{}", all.len());
        assert!(all.len() > MAX_POINTS / 2, "{}", all.len());
        let v = points(&h, XAxis::ShaftVelocity, 0.0, 0.5);
        assert!(
            v.iter()
                .all(|[x, _]| (x - 0.01f64.to_degrees()).abs() < 1e-3)
        );
    }
}
