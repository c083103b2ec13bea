//! The profile editor: a table of segments (hold, step, ramp, sine,
//! chirp), the paper's presets, load and save (TOML or CSV), a preview that
//! marks where the profile would leave the rig's limits, and Start (refused
//! while the preview shows a problem).

use egui::{Color32, Ui};
use egui_plot::{HLine, Line, Plot, PlotPoints, Points};
use loadrig_control::{Quantity, Target};
use loadrig_session::{ControlMode, CoreCommand, Snapshot};

use crate::dialog::PendingPick;
use crate::panels::{PanelContext, PanelView};
use crate::profile_edit::{self, KINDS, ProfileEditor, SegmentRow};

/// The profile panel: the profile being edited and an open file dialog.
pub struct ProfilePanel {
    /// The profile being edited: its segments, name and preview state.
    pub editor: ProfileEditor,
    /// An open file dialog.
    pub pick: Option<PendingPick>,
    /// The quantity of the mode the profile was last matched to: a mode
    /// change to the other quantity brings that quantity's preset.
    mode_quantity: Quantity,
}

impl ProfilePanel {
    /// The staircase for a torque mode, else the angle steps.
    pub fn new(mode: ControlMode) -> Self {
        ProfilePanel {
            editor: if mode.is_torque() {
                ProfileEditor::staircase()
            } else {
                ProfileEditor::angle_steps()
            },
            pick: None,
            mode_quantity: mode.quantity(),
        }
    }
}

/// The value a profile of `q` would start from (SI): the present target,
/// else the present measurement, else 0.
fn start_value(q: Quantity, snapshot: Option<&Snapshot>) -> f64 {
    let Some(latest) = snapshot.and_then(|s| s.latest) else {
        return 0.0;
    };
    match (q, latest.target) {
        (Quantity::Angle, Some(Target::Angle { angle_rad, .. })) => angle_rad,
        (Quantity::Torque, Some(Target::Torque { torque_nm })) => torque_nm,
        (Quantity::Angle, _) => f64::from(latest.telemetry.shaft_angle_rad),
        (Quantity::Torque, _) => 0.0,
    }
}

fn limits(q: Quantity, ctx: &PanelContext<'_>) -> Option<loadrig_control::ProfileLimits> {
    let l = ctx.snapshot?.limits?;
    // The session's own defaults for the approach of angle targets and the torque slew.
    let cfg = loadrig_session::SessionConfig::new(ctx.mode, *ctx.gain_sets);
    Some(l.profile_limits(q, &cfg.angle_motion, cfg.torque_slew_nm_per_s))
}

impl PanelView for ProfilePanel {
    /// The mode changed to the other quantity (angle or torque): the
    /// profile follows it, with that quantity's preset (a profile of the
    /// quantity the mode runs is kept as it is).
    fn poll(&mut self, ctx: &mut PanelContext<'_>) {
        let q = ctx.mode.quantity();
        if q != self.mode_quantity {
            self.mode_quantity = q;
            if self.editor.quantity != q {
                let path = std::mem::take(&mut self.editor.path);
                self.editor = match q {
                    Quantity::Torque => ProfileEditor::staircase(),
                    Quantity::Angle => ProfileEditor::angle_steps(),
                };
                self.editor.path = path;
                self.editor.message = Some(Ok(format!(
                    "the mode now loads by {}: the profile is now the preset {:?}",
                    q.name(),
                    self.editor.name
                )));
            }
        }
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.heading("Profile");
        ui.horizontal_wrapped(|ui| {
            ui.label("Presets");
            if ui.button("Constant 10 N·m").clicked() {
                self.editor = ProfileEditor::constant_10nm();
            }
            if ui.button("Staircase 0–10 N·m").clicked() {
                self.editor = ProfileEditor::staircase();
            }
            if ui.button("Angle steps 100/200/300°").clicked() {
                self.editor = ProfileEditor::angle_steps();
            }
        });
        let ed = &mut self.editor;
        ui.horizontal(|ui| {
            let l = ui.label("Profile name");
            ui.add(egui::TextEdit::singleline(&mut ed.name).desired_width(140.0))
                .labelled_by(l.id);
            ui.label("of");
            ui.selectable_value(&mut ed.quantity, Quantity::Torque, "torque (N·m)");
            ui.selectable_value(&mut ed.quantity, Quantity::Angle, "angle (°)");
        });
        let (unit, _) = profile_edit::unit(ed.quantity);
        let parse_error = ed.segments().err();
        let mut remove = None;
        let mut move_up = None;
        egui::Grid::new("segments")
            .striped(true)
            .num_columns(8)
            .show(ui, |ui| {
                for h in [
                    "#",
                    "kind",
                    "s",
                    unit,
                    "Hz",
                    "Hz end",
                    &format!("{unit}/s"),
                    "",
                ] {
                    ui.strong(h);
                }
                ui.end_row();
                let n = ed.rows.len();
                for (i, row) in ed.rows.iter_mut().enumerate() {
                    let bad = parse_error.as_ref().is_some_and(|e| e.row == i);
                    let num = if bad {
                        ui.colored_label(Color32::RED, format!("{}", i + 1))
                    } else {
                        ui.label(format!("{}", i + 1))
                    };
                    egui::ComboBox::from_id_salt(("kind", i))
                        .selected_text(row.kind)
                        .width(60.0)
                        .show_ui(ui, |ui| {
                            for k in KINDS {
                                if ui.selectable_label(row.kind == k, k).clicked() && row.kind != k
                                {
                                    let keep = row.duration_s.clone();
                                    *row = SegmentRow {
                                        duration_s: keep,
                                        ..SegmentRow::new(k)
                                    };
                                }
                            }
                        })
                        .response
                        .labelled_by(num.id);
                    let (value, freq, freq2, lim) = row.uses();
                    let w = 48.0;
                    field(ui, true, &mut row.duration_s, w, ("duration", i));
                    field(ui, value, &mut row.value, w, ("value", i));
                    field(ui, freq, &mut row.freq_hz, w, ("frequency", i));
                    field(ui, freq2, &mut row.freq2_hz, w, ("end frequency", i));
                    field(ui, lim, &mut row.max_rate, w, ("max rate", i));
                    ui.horizontal(|ui| {
                        if ui.small_button("Up").on_hover_text("move up").clicked() && i > 0 {
                            move_up = Some(i);
                        }
                        if ui.small_button("Del").on_hover_text("remove").clicked() && n > 1 {
                            remove = Some(i);
                        }
                    });
                    ui.end_row();
                }
            });
        if let Some(i) = remove {
            ed.rows.remove(i);
        }
        if let Some(i) = move_up {
            ed.rows.swap(i - 1, i);
        }
        ui.horizontal(|ui| {
            ui.label("Add");
            for k in KINDS {
                if ui.small_button(k).clicked() {
                    ed.rows.push(SegmentRow::new(k));
                }
            }
        });

        // Files.
        ui.horizontal(|ui| {
            let l = ui.label("Profile file");
            ui.add(egui::TextEdit::singleline(&mut ed.path).desired_width(200.0))
                .labelled_by(l.id);
            if self.pick.is_none() && ui.button("…").on_hover_text("Choose a file").clicked() {
                self.pick = Some(PendingPick::open(
                    "profile",
                    &["toml", "csv"],
                    &ctx.options.profiles_dir,
                ));
            }
            if let Some(p) = &self.pick
                && let Some(choice) = p.poll()
            {
                self.pick = None;
                if let Some(path) = choice {
                    ed.path = path.display().to_string();
                }
            }
        });
        ui.horizontal(|ui| {
            if ui.button("Load").clicked() {
                let path = std::path::PathBuf::from(ed.path.trim());
                let mut loaded = ed.clone();
                ed.message = Some(match loaded.load(&path) {
                    Ok(()) => {
                        loaded.path = path.display().to_string();
                        let msg = format!("loaded {}", path.display());
                        *ed = loaded;
                        Ok(msg)
                    }
                    Err(e) => Err(e),
                });
            }
            if ui.button("Save").clicked() {
                let path = std::path::PathBuf::from(ed.path.trim());
                ed.message = Some(ed.save(&path).map(|()| format!("saved {}", path.display())));
            }
        });
        match &ed.message {
            Some(Ok(m)) => {
                ui.weak(m);
            }
            Some(Err(e)) => {
                ui.colored_label(Color32::RED, e);
            }
            None => {}
        }

        // Preview.
        let start = start_value(ed.quantity, ctx.snapshot);
        let lim = limits(ed.quantity, ctx);
        let pv = profile_edit::preview(ed, start, lim.as_ref());
        Plot::new("profile_preview")
            .height(170.0)
            .allow_drag(false)
            .allow_zoom(false)
            .allow_scroll(false)
            .custom_x_axes(vec![crate::panels::axes::x_axis("time (s)")])
            .y_axis_label(unit)
            .x_grid_spacer(crate::panels::axes::x_marks)
            .y_grid_spacer(crate::panels::axes::y_marks)
            .y_axis_formatter(crate::panels::axes::format)
            .show(ui, |p| {
                if !pv.points.is_empty() {
                    p.line(Line::new("profile", PlotPoints::new(pv.points.clone())).width(2.0));
                }
                if !pv.violations.is_empty() {
                    p.points(
                        Points::new("beyond the limits", PlotPoints::new(pv.violations.clone()))
                            .color(Color32::RED)
                            .radius(2.0),
                    );
                }
                if let Some((lo, hi)) = pv.limits {
                    for v in [lo, hi] {
                        p.hline(HLine::new("rig limit", v).color(Color32::from_rgb(200, 60, 60)));
                    }
                }
            });
        let connected = ctx.snapshot.is_some_and(|s| s.limits.is_some());
        let quantity_ok = ed.quantity == ctx.mode.quantity();
        let problem = if !quantity_ok {
            Some(match ed.quantity {
                Quantity::Angle => {
                    "an angle profile needs a position mode (pick one under Operate, or a torque preset here)"
                        .to_string()
                }
                Quantity::Torque => {
                    "a torque profile needs a torque mode (pick one under Operate, or an angle preset here)"
                        .to_string()
                }
            })
        } else {
            pv.error.clone()
        };
        ui.horizontal(|ui| {
            ui.label(format!("{:.1} s", pv.duration_s));
            let can = problem.is_none() && connected && ctx.armed();
            let start_btn = ui.add_enabled(can, egui::Button::new("Start profile"));
            if start_btn.clicked() {
                match ed.definition() {
                    Ok(definition) => {
                        let name = ed.name.clone();
                        // What Save would write: attached to the recording.
                        let text = ed.to_toml().unwrap_or_default();
                        ctx.send(CoreCommand::StartProfile {
                            name,
                            definition,
                            text,
                        });
                    }
                    Err(e) => ed.message = Some(Err(e.message)),
                }
            }
            if !ctx.armed() && problem.is_none() {
                ui.weak("arm to start");
            }
            if ctx.snapshot.is_some_and(|s| s.profile.is_some()) && ui.button("Stop").clicked() {
                ctx.send(CoreCommand::StopProfile);
            }
        });
        if let Some(p) = problem {
            ui.colored_label(Color32::RED, format!("cannot start: {p}"));
        }
    }
}

fn field(ui: &mut Ui, used: bool, text: &mut String, w: f32, id: (&str, usize)) {
    if used {
        ui.add(
            egui::TextEdit::singleline(text)
                .desired_width(w)
                .id_salt(id)
                .hint_text(format!("{} {}", id.0, id.1 + 1)),
        );
    } else {
        ui.label("");
    }
}
