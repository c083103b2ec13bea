//! Gains: a numeric drag field for every gain of the controllers in use
//! (steps that fit each gain, Shift finer, click to type), applied live
//! (`CoreCommand::SetGains`, recorded by the session as a gain change) when a
//! drag ends or a value is typed, except a large change while armed, held
//! until Apply; reset to the shipped defaults; presets saved to and loaded
//! from the presets folder (the platform's config directory), the shipped
//! files offered read-only.

mod table;

use egui::{Color32, Ui};
use loadrig_session::gains::GainSets;
use loadrig_session::{ControlMode, CoreCommand, GainUpdate};

pub use table::{
    FIELDS, GainField, GainKey, Gains, LARGE_FACTOR, LARGE_FRACTION_OF_RANGE,
    RELATIVE_STEP_PER_POINT, Scale, describe, large_changes,
};

use crate::panels::{PanelContext, PanelView};
use crate::presets::{
    list_presets, load_preset, load_preset_text, preset_label, save_preset, shipped_files,
};
use loadrig_control::LowerConfig;
use std::path::PathBuf;
use table::significant;

/// The gains panel: the gains being edited and its presets.
#[derive(Debug, Clone)]
pub struct GainsPanel {
    /// The mode whose gains are shown.
    pub mode: ControlMode,
    /// The gains as the fields show them (applied when a drag ends or a
    /// value is typed, unless a large change is held).
    pub gains: Gains,
    /// What the session runs (last applied).
    pub applied: Gains,
    /// Name to save the next preset under, as typed.
    pub preset_name: String,
    /// Preset files found in the presets folder (see [`list_presets`]).
    pub presets: Vec<PathBuf>,
    /// The panel's latest status line: `Ok` for news, `Err` for a failure; `None`
    /// before any.
    pub message: Option<Result<String, String>>,
    /// A large change made while armed, waiting for Apply (or Revert).
    pub held: Vec<String>,
}

impl GainsPanel {
    /// The panel showing `mode`'s gains from `sets`, taken as applied.
    pub fn new(mode: ControlMode, sets: &GainSets) -> Self {
        let gains = Gains {
            chain: mode.chain_config(sets),
            servo: sets.device,
        };
        GainsPanel {
            mode,
            gains,
            applied: gains,
            preset_name: "my-gains".into(),
            presets: Vec::new(),
            message: None,
            held: Vec::new(),
        }
    }

    /// The session changed mode: show the gains it runs now (that mode's,
    /// with the live changes made the last time it was in use).
    pub fn set_mode(&mut self, mode: ControlMode, running: Gains) {
        let presets = std::mem::take(&mut self.presets);
        *self = GainsPanel {
            mode,
            gains: running,
            applied: running,
            presets,
            preset_name: std::mem::take(&mut self.preset_name),
            message: None,
            held: Vec::new(),
        };
    }

    /// The update to send for the present values, or why they are unusable.
    pub fn update(&self) -> Result<GainUpdate, String> {
        self.gains.chain.validate().map_err(|e| e.to_string())?;
        let uses_servo = matches!(self.gains.chain.lower, LowerConfig::Device(_));
        Ok(GainUpdate {
            chain: Some(self.gains.chain),
            device_servo: uses_servo.then_some(self.gains.servo),
        })
    }
}

impl GainsPanel {
    /// Load a preset with `load` into the panel's gains and apply them, or
    /// say why not.
    fn take_preset(
        &mut self,
        ctx: &mut PanelContext<'_>,
        load: impl FnOnce(&mut Gains) -> Result<String, String>,
    ) {
        let mut g = self.gains;
        match load(&mut g) {
            Ok(m) => {
                self.gains = g;
                self.message = Some(Ok(m));
                let large = large_changes(&self.applied, &self.gains);
                if ctx.armed() && !large.is_empty() {
                    self.held = large;
                } else {
                    self.apply(ctx);
                }
            }
            Err(e) => self.message = Some(Err(e)),
        }
    }

    /// Apply the gains now.
    pub fn apply(&mut self, ctx: &mut PanelContext<'_>) {
        match self.update() {
            Ok(u) => {
                self.applied = self.gains;
                self.held.clear();
                self.message = Some(Ok("applied".into()));
                ctx.send(CoreCommand::SetGains(Box::new(u)));
            }
            Err(e) => self.message = Some(Err(format!("not applied: {e}"))),
        }
    }
}

impl PanelView for GainsPanel {
    /// The session changed mode: show the gains it runs now.
    fn poll(&mut self, ctx: &mut PanelContext<'_>) {
        if let Some(s) = ctx.snapshot
            && s.mode != self.mode
        {
            let running = Gains {
                chain: s.chain_config,
                servo: s.servo_gains,
            };
            self.set_mode(s.mode, running);
        }
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.heading("Gains");
        ui.weak(format!(
            "{} — drag a value (Shift: finer) or click it to type one; applied live when you let go or press Enter",
            describe(&self.gains.chain)
        ));
        let mut release = false;
        let mut group = "";
        egui::Grid::new("gains")
            .num_columns(2)
            .striped(true)
            .show(ui, |ui| {
                for f in FIELDS {
                    let Some(mut v) = f.get(&self.gains) else {
                        continue;
                    };
                    if f.group != group {
                        group = f.group;
                        ui.strong(group);
                        ui.end_row();
                    }
                    let l = ui.label(f.title());
                    let step = f.step_per_point(v);
                    let drag = egui::DragValue::new(&mut v)
                        .range(f.min..=f.max)
                        .clamp_existing_to_range(false)
                        .speed(step)
                        .max_decimals(6)
                        .update_while_editing(false);
                    let how = if f.scale == Scale::Log {
                        format!(
                            "{} % of the value per point of drag",
                            RELATIVE_STEP_PER_POINT * 100.0
                        )
                    } else {
                        format!("{} {} per point of drag", significant(step), f.unit)
                    };
                    let r = ui
                        .add_sized([140.0, 18.0], drag)
                        .labelled_by(l.id)
                        .on_hover_text(format!(
                            "{} … {} {}; {how} (Shift: a tenth of it); click to type a value, Enter to apply",
                            significant(f.min),
                            significant(f.max),
                            f.unit
                        ));
                    if r.changed() && v.is_finite() {
                        f.set(&mut self.gains, v);
                    }
                    // Apply when a drag ends or a value was typed (not on every frame of a drag).
                    if r.drag_stopped() || (r.changed() && !r.dragged()) {
                        release = true;
                    }
                    ui.end_row();
                }
            });
        if release && self.gains != self.applied {
            let large = large_changes(&self.applied, &self.gains);
            if ctx.armed() && !large.is_empty() {
                // Armed: a large change waits to be confirmed.
                self.held = large;
            } else {
                self.apply(ctx);
            }
        }
        // The line for a held change is always there, so nothing below moves.
        let pending = self.gains != self.applied;
        ui.add(
            egui::Label::new(if self.held.is_empty() {
                egui::RichText::new(if pending {
                    "changed, not applied yet"
                } else {
                    " "
                })
                .weak()
            } else {
                egui::RichText::new(format!(
                    "a large change while armed, not applied: {}. Apply to send it, Revert to go back.",
                    self.held.join(", ")
                ))
                .color(Color32::from_rgb(220, 120, 0))
            })
            .wrap(),
        );
        ui.horizontal(|ui| {
            if ui
                .add_enabled(pending, egui::Button::new("Apply"))
                .on_hover_text(
                    "Send the values shown to the controller now. A change is applied by itself when you let go of a drag or press Enter; a large one while armed (more than ×1.5, or a tenth of the range) waits here for Apply.",
                )
                .clicked()
            {
                self.apply(ctx);
            }
            if ui
                .add_enabled(pending, egui::Button::new("Revert"))
                .on_hover_text("Back to the values the controller runs")
                .clicked()
            {
                self.gains = self.applied;
                self.held.clear();
            }
            if ui.button("Reset to defaults").clicked() {
                match GainSets::shipped() {
                    Ok(sets) => {
                        self.gains = Gains {
                            chain: self.mode.chain_config(&sets),
                            servo: sets.device,
                        };
                        let large = large_changes(&self.applied, &self.gains);
                        if ctx.armed() && !large.is_empty() {
                            self.held = large;
                        } else {
                            self.apply(ctx);
                        }
                    }
                    Err(e) => self.message = Some(Err(e.to_string())),
                }
            }
        });
        let options = ctx.options;
        let dir = &options.presets_dir;
        ui.horizontal(|ui| {
            let l = ui.label("Preset");
            ui.add(egui::TextEdit::singleline(&mut self.preset_name).desired_width(120.0))
                .labelled_by(l.id);
            if ui.button("Save").clicked() {
                self.message = Some(
                    save_preset(dir, &self.preset_name, &self.gains)
                        .map(|p| format!("saved {}", p.display())),
                );
                self.presets = list_presets(dir);
            }
        });
        ui.horizontal(|ui| {
            let menu = ui.menu_button("Load preset…", |ui| {
                for p in self.presets.clone() {
                    if ui
                        .button(preset_label(&p))
                        .on_hover_text(p.display().to_string())
                        .clicked()
                    {
                        self.take_preset(ctx, |g| load_preset(&p, g));
                        ui.close();
                    }
                }
                if self.presets.is_empty() {
                    ui.label(format!("no presets in {} yet", dir.display()));
                }
                ui.separator();
                // The shipped sets, read-only (the same files the CLI uses).
                for (file, text) in shipped_files() {
                    if ui.button(format!("shipped: {file}")).clicked() {
                        let name = format!("the shipped {file}");
                        self.take_preset(ctx, |g| load_preset_text(&name, text, None, g));
                        ui.close();
                    }
                }
            });
            if menu.response.clicked() {
                self.presets = list_presets(dir);
            }
        });
        match &self.message {
            Some(Ok(m)) => {
                ui.weak(m);
            }
            Some(Err(e)) => {
                ui.colored_label(Color32::RED, e);
            }
            None => {}
        }
    }
}
