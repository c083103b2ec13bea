//! The stacked time plots (live and review): one shared time axis, pause,
//! zoom, follow-latest, and a cursor that reads every trace; and the
//! operate view's live plots ([`LivePlots`]).
//!
//! The x range is the station's, not each plot's: every plot is given the
//! same range each frame, and a plot the user pans or zooms hands its new
//! range back, so all plots move together. Each trace is decimated for the
//! visible range and the plot's pixel width ([`History::decimate`]).

use egui::{Color32, Ui};
use egui_plot::{Legend, Line, LineStyle, Plot, PlotPoints, VLine};

use crate::history::History;
use crate::panels::{PanelContext, PanelView};
use crate::remember::Layout;
use crate::signals::{self, PLOTS, PlotDef};

/// The plots' shared view.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotView {
    /// Keep the newest sample at the right edge.
    pub follow: bool,
    /// Paused: the live view stands still at this time (data keeps coming).
    pub paused_at: Option<f64>,
    /// Width of the followed window, s.
    pub window_s: f64,
    /// The visible time range, s.
    pub x_range: (f64, f64),
    /// Time under the pointer in any plot.
    pub hover_t: Option<f64>,
    /// The cursor placed by a click (drawn in every plot).
    pub cursor_t: Option<f64>,
    /// Which of [`PLOTS`] are shown.
    pub visible: Vec<bool>,
    /// Points handed to the plots in the last frame (all traces).
    pub last_points: usize,
    /// Per line drawn in the last frame (plot id, legend): the time of its
    /// last point (tests check that the traces reach the end of a file).
    pub drawn_ends: Vec<(String, f64)>,
    /// Set by "Zoom to all": the next frame shows everything.
    pub zoom_all: bool,
    /// The XY plot beside the time plots.
    pub xy: crate::panels::xy::XyView,
}

impl PlotView {
    /// The live plots' view: following the newest 10 s.
    pub fn live() -> Self {
        PlotView {
            follow: true,
            paused_at: None,
            window_s: 10.0,
            x_range: (0.0, 10.0),
            hover_t: None,
            cursor_t: None,
            visible: vec![true; PLOTS.len()],
            last_points: 0,
            drawn_ends: Vec::new(),
            zoom_all: false,
            xy: crate::panels::xy::XyView::default(),
        }
    }

    /// The review plots' view: like [`Self::live`] but not following.
    pub fn review() -> Self {
        PlotView {
            follow: false,
            ..PlotView::live()
        }
    }

    /// The time the readout shows: the clicked cursor, else the pointer.
    pub fn readout_t(&self) -> Option<f64> {
        self.cursor_t.or(self.hover_t)
    }
}

/// The live plots: the session's history, following the newest sample.
#[derive(Debug, Clone, PartialEq)]
pub struct LivePlots {
    /// What the live plots show (range, cursor, plots shown, XY).
    pub view: PlotView,
}

impl LivePlots {
    /// With the plots shown and the XY panel as `layout` remembers them.
    pub fn new(layout: &Layout) -> Self {
        let mut view = PlotView::live();
        if let Some(shown) = &layout.live_plots
            && shown.len() == view.visible.len()
        {
            view.visible = shown.clone();
        }
        view.xy.shown = layout.live_xy.unwrap_or(false);
        view.xy.panel_width = layout.panel("live/xy_panel", view.xy.panel_width);
        LivePlots { view }
    }
}

impl PanelView for LivePlots {
    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        let latest = ctx.history.time_span().map(|s| s.1);
        toolbar(ui, &mut self.view, latest, true);
        let trace = Trace {
            history: ctx.history,
            x_offset: 0.0,
            suffix: "",
            real_angle: signals::real_angle_legend(ctx.mode.name()),
            secondary: false,
            envelope: false,
        };
        show(ui, "live", &mut self.view, &[trace]);
    }
}

/// One recording's (or the live session's) data on the plots.
pub struct Trace<'a> {
    /// The samples to plot (display units, [`crate::signals`] layout).
    pub history: &'a History,
    /// Added to the history's times (review overlays align their starts).
    pub x_offset: f64,
    /// Appended to every legend (e.g. `" [B]"` for an overlay).
    pub suffix: &'a str,
    /// Legend of the shaft angle ([`crate::signals::real_angle_legend`]).
    pub real_angle: &'static str,
    /// Draw lighter / dashed (overlay).
    pub secondary: bool,
    /// The history is an overview's envelope (min and max per bucket of a
    /// long recording), not samples: no XY plot, readouts marked "≈".
    pub envelope: bool,
}

fn color(def_index: usize, line_index: usize, secondary: bool) -> Color32 {
    // Target lines red, measured lines blue, internals in their own colours;
    // an overlay's measured line green.
    let base = match (def_index, line_index) {
        (0 | 1, 0) => Color32::from_rgb(214, 39, 40),
        (0 | 1, _) if secondary => Color32::from_rgb(44, 160, 44),
        (0 | 1, _) => Color32::from_rgb(31, 119, 180),
        (_, 0) => Color32::from_rgb(148, 103, 189),
        _ => Color32::from_rgb(255, 127, 14),
    };
    if secondary && line_index == 0 {
        base.gamma_multiply(0.6)
    } else {
        base
    }
}

/// The controls above the plots. `latest` is the newest sample's time.
pub fn toolbar(ui: &mut Ui, view: &mut PlotView, latest: Option<f64>, live: bool) {
    ui.horizontal_wrapped(|ui| {
        if live {
            if view.paused_at.is_some() {
                if ui.button("Resume").clicked() {
                    view.paused_at = None;
                    view.follow = true;
                }
            } else if ui.button("Pause").clicked() {
                view.paused_at = latest;
            }
            ui.checkbox(&mut view.follow, "Follow latest");
            let l = ui.label("window");
            ui.add(
                egui::DragValue::new(&mut view.window_s)
                    .range(0.5..=600.0)
                    .speed(0.5)
                    .suffix(" s"),
            )
            .labelled_by(l.id);
        }
        if ui.button("Zoom to all").clicked() {
            view.follow = false;
            view.zoom_all = true;
        }
        if view.cursor_t.is_some() && ui.button("Clear cursor").clicked() {
            view.cursor_t = None;
        }
        ui.separator();
        for (i, def) in PLOTS.iter().enumerate() {
            if let Some(v) = view.visible.get_mut(i) {
                ui.checkbox(v, def.title);
            }
        }
        ui.separator();
        crate::panels::xy::controls(ui, &mut view.xy);
    });
}

/// Draw the visible plots for `traces`, sharing one x range.
pub fn show(ui: &mut Ui, id: &str, view: &mut PlotView, traces: &[Trace<'_>]) {
    let span = traces
        .iter()
        .filter_map(|t| {
            t.history
                .time_span()
                .map(|(a, b)| (a + t.x_offset, b + t.x_offset))
        })
        .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)));
    let latest = view.paused_at.or(span.map(|s| s.1));
    if view.zoom_all {
        view.zoom_all = false;
        if let Some((a, b)) = span {
            view.x_range = (a, if b > a { b } else { a + 1.0 });
        }
    } else if view.follow {
        let end = latest.unwrap_or(view.window_s);
        let start = end - view.window_s;
        view.x_range = (start, end.max(start + 1e-3));
    }
    let (x0, x1) = view.x_range;
    if view.xy.shown {
        // At most half the width: the time plots keep the other half
        // (a width remembered from a larger window would crush them).
        let half = (ui.available_width() * 0.5).max(150.0);
        let shown = egui::Panel::right(format!("{id}/xy_panel"))
            .default_size(view.xy.panel_width.min(half))
            .max_size(half)
            .resizable(true)
            .show(ui, |ui| {
                crate::panels::xy::show(ui, id, &mut view.xy, traces, x0, x1);
            });
        view.xy.panel_width = shown.response.rect.width();
    }
    // The angle and torque plots always show; the others once a trace has
    // data for them (the ARC's and the observer's only in torque loading).
    let has_data = |def: &PlotDef| {
        traces.iter().any(|t| {
            t.history.time_span().is_some_and(|(a, b)| {
                def.lines
                    .iter()
                    .any(|(c, _)| t.history.min_max(*c, a, b).is_some())
            })
        })
    };
    let shown: Vec<(usize, &PlotDef)> = PLOTS
        .iter()
        .enumerate()
        .filter(|(i, def)| {
            view.visible.get(*i).copied().unwrap_or(true) && (*i < 2 || has_data(def))
        })
        .collect();
    if shown.is_empty() {
        ui.label("No plot selected: tick one above.");
        return;
    }
    let readout_h = 22.0 * (1 + traces.len()) as f32;
    let per_plot =
        ((ui.available_height() - readout_h) / shown.len() as f32 - 6.0).clamp(90.0, 400.0);
    let mut new_range: Option<(f64, f64)> = None;
    let mut hover: Option<f64> = None;
    let mut clicked: Option<f64> = None;
    let mut points = 0;
    let cursor = view.cursor_t;
    let mut ends: Vec<(String, f64)> = Vec::new();
    for (k, (def_index, def)) in shown.iter().enumerate() {
        let is_last = k + 1 == shown.len();
        let plot = Plot::new(format!("{id}/{}", def.id))
            .height(per_plot)
            .legend(Legend::default().position(egui_plot::Corner::LeftTop))
            .allow_drag([true, false])
            .allow_zoom([true, false])
            .allow_scroll([true, false])
            .allow_boxed_zoom(false)
            .allow_double_click_reset(false)
            .show_x(true)
            .show_y(true)
            // The unit only: a title as well, turned along the axis, is
            // longer than a plot is high when six share the height, and
            // runs into the next plot's (the legend names the lines).
            .y_axis_label(def.unit)
            .x_grid_spacer(crate::panels::axes::x_marks)
            .y_grid_spacer(crate::panels::axes::y_marks)
            .y_axis_formatter(crate::panels::axes::format)
            .y_axis_min_width(48.0)
            .show_axes([is_last, true])
            .custom_x_axes(vec![crate::panels::axes::x_axis(if is_last {
                "time (s)"
            } else {
                ""
            })]);
        let response = plot.show(ui, |plot_ui| {
            plot_ui.set_plot_bounds_x(x0..=x1);
            plot_ui.set_auto_bounds([false, true]);
            let width = plot_ui.transform().frame().width().max(100.0) as usize;
            let mut n = 0;
            // The measured lines first, the targets (line 0 of the angle and
            // torque plots) last: drawn on top, dashed, in their own colour.
            let order: Vec<usize> = if *def_index < 2 {
                (0..def.lines.len()).rev().collect()
            } else {
                (0..def.lines.len()).collect()
            };
            for (line_index, trace) in order
                .iter()
                .flat_map(|&l| traces.iter().map(move |t| (l, t)))
            {
                let (column, legend) = &def.lines[line_index];
                let (t0, t1) = (x0 - trace.x_offset, x1 - trace.x_offset);
                {
                    let d = trace.history.decimate(*column, t0, t1, width);
                    if d.points.is_empty() {
                        continue;
                    }
                    n += d.points.len();
                    if let Some(last) = d.points.last() {
                        ends.push((
                            format!(
                                "{}/{}{}",
                                def.id,
                                legend.unwrap_or(trace.real_angle),
                                trace.suffix
                            ),
                            last[0] + trace.x_offset,
                        ));
                    }
                    let pts: Vec<[f64; 2]> = if trace.x_offset == 0.0 {
                        d.points
                    } else {
                        d.points
                            .into_iter()
                            .map(|[x, y]| [x + trace.x_offset, y])
                            .collect()
                    };
                    let name = format!("{}{}", legend.unwrap_or(trace.real_angle), trace.suffix);
                    let target = line_index == 0 && def.lines.len() > 1 && *def_index < 2;
                    let mut line = Line::new(name, PlotPoints::new(pts))
                        .color(color(*def_index, line_index, trace.secondary))
                        .width(if target { 2.0 } else { 1.5 });
                    if target {
                        line = line.style(LineStyle::dashed_loose());
                    }
                    plot_ui.line(line);
                }
            }
            if let Some(c) = cursor {
                plot_ui.vline(VLine::new("cursor", c).color(Color32::GRAY).width(1.0));
            }
            let hovered = plot_ui
                .pointer_coordinate()
                .filter(|_| plot_ui.response().hovered())
                .map(|p| p.x);
            let clicked = plot_ui.response().clicked().then_some(hovered).flatten();
            (n, hovered, clicked)
        });
        let (n, h, c) = response.inner;
        points += n;
        hover = hover.or(h);
        clicked = clicked.or(c);
        let b = response.transform.bounds();
        let (nx0, nx1) = (b.min()[0], b.max()[0]);
        let moved = (nx0 - x0).abs() > 1e-9 * (x1 - x0).abs().max(1.0)
            || (nx1 - x1).abs() > 1e-9 * (x1 - x0).abs().max(1.0);
        if moved && nx1 > nx0 && new_range.is_none() {
            new_range = Some((nx0, nx1));
        }
    }
    view.last_points = points;
    view.drawn_ends = ends;
    view.hover_t = hover;
    if let Some(c) = clicked {
        view.cursor_t = Some(c);
    }
    if let Some(r) = new_range {
        view.x_range = r;
        view.follow = false;
    }
    readout(ui, view, traces);
}

/// Values of every shown trace at the cursor (or pointer).
fn readout(ui: &mut Ui, view: &PlotView, traces: &[Trace<'_>]) {
    let Some(t) = view.readout_t() else {
        ui.label("Point at a plot to read values; click to place the cursor.");
        return;
    };
    for trace in traces {
        ui.horizontal_wrapped(|ui| {
            let kind = if view.cursor_t.is_some() {
                "cursor"
            } else {
                "pointer"
            };
            ui.label(format!("{kind} t = {t:.3} s{}:", trace.suffix));
            for (i, def) in PLOTS.iter().enumerate() {
                if !view.visible.get(i).copied().unwrap_or(true) {
                    continue;
                }
                for (column, legend) in def.lines {
                    if let Some((_, v)) = trace.history.value_near(*column, t - trace.x_offset)
                        && v.is_finite()
                    {
                        let about = if trace.envelope { "≈" } else { "" };
                        ui.monospace(format!(
                            "{}={about}{v:.3}",
                            legend.unwrap_or(trace.real_angle)
                        ));
                    }
                }
            }
        });
    }
}
