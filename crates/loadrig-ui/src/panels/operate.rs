//! Operate: the controller (mode), arm and disarm, the target angle (a
//! field, presets 100°, 200°, 300°, Go) or torque, and for torque loading
//! the clutch and the tare.

use egui::{Color32, RichText, Ui};
use loadrig_session::{ControlMode, CoreCommand, SessionState};

use crate::app::{MODES, mode_label};
use crate::panels::{PanelContext, PanelView};

/// The operate panel: the mode selected and the typed fields.
#[derive(Debug, Clone)]
pub struct OperatePanel {
    /// The mode picked in the selector (applied with SetMode while
    /// disarmed; the session starts in it).
    pub mode: ControlMode,
    /// Target angle, degrees, as typed.
    pub target_deg: String,
    /// Target torque, N·m, as typed.
    pub target_nm: String,
    /// Clutch torque, N·m, as typed.
    pub clutch_nm: String,
    /// A typed value that did not parse, shown under its field.
    pub field_error: Option<String>,
}

/// Parse a number typed in a field: finite, or a message saying what to type.
pub fn parse_number(text: &str, what: &str, unit: &str) -> Result<f64, String> {
    let t = text.trim();
    match t.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        _ if t.is_empty() => Err(format!(
            "{what}: the field is empty; type a number of {unit}"
        )),
        _ => Err(format!(
            "{what}: {t:?} is not a number; type a number of {unit} (e.g. 100 or 12.5)"
        )),
    }
}

impl OperatePanel {
    /// The panel with `mode` selected and the default targets (100°, 5 N·m, clutch
    /// 15 N·m).
    pub fn new(mode: ControlMode) -> Self {
        OperatePanel {
            mode,
            target_deg: "100".into(),
            target_nm: "5".into(),
            clutch_nm: "15".into(),
            field_error: None,
        }
    }

    /// The command for the typed angle target, or None with the field's
    /// error shown.
    pub fn angle_command(&mut self) -> Option<CoreCommand> {
        match parse_number(&self.target_deg, "target angle", "degrees") {
            Ok(deg) => {
                self.field_error = None;
                Some(CoreCommand::SetTargetDeg(deg))
            }
            Err(e) => {
                self.field_error = Some(e);
                None
            }
        }
    }

    /// The command for the typed torque target, or None with the field's
    /// error shown.
    pub fn torque_command(&mut self) -> Option<CoreCommand> {
        match parse_number(&self.target_nm, "target torque", "N·m") {
            Ok(nm) => {
                self.field_error = None;
                Some(CoreCommand::SetTargetTorqueNm(nm))
            }
            Err(e) => {
                self.field_error = Some(e);
                None
            }
        }
    }

    /// Send the typed angle target.
    fn go_angle(&mut self, ctx: &mut PanelContext<'_>) {
        if let Some(c) = self.angle_command() {
            ctx.send(c);
        }
    }

    /// Send the typed torque target.
    fn go_torque(&mut self, ctx: &mut PanelContext<'_>) {
        if let Some(c) = self.torque_command() {
            ctx.send(c);
        }
    }
}

impl PanelView for OperatePanel {
    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.heading("Operate");
        let snap = ctx.snapshot;
        let state = snap.map_or(SessionState::Disconnected, |s| s.state);
        let armed = state.is_armed();
        let connected = matches!(
            state,
            SessionState::Connected { .. } | SessionState::Faulted
        );
        let mode = ctx.mode;

        // Mode: changeable while disarmed.
        ui.horizontal(|ui| {
            let l = ui.label("Mode");
            ui.add_enabled_ui(!armed, |ui| {
                let before = self.mode;
                egui::ComboBox::from_id_salt("mode")
                    .selected_text(mode_label(self.mode))
                    .width(250.0)
                    .show_ui(ui, |ui| {
                        for (m, label) in MODES {
                            ui.selectable_value(&mut self.mode, m, label);
                        }
                    })
                    .response
                    .labelled_by(l.id);
                if self.mode != before {
                    ctx.send(CoreCommand::SetMode(self.mode));
                }
            });
        });
        // Every line below is drawn in every state (empty or "–" when it
        // has nothing to say), so that nothing under it moves when the
        // drive is armed, a fault is cleared or a profile starts.
        ui.weak(if snap.is_some() {
            format!("running: {}", mode_label(mode))
        } else {
            "running: no session".to_string()
        });

        // Arm / disarm.
        ui.horizontal(|ui| {
            let holding = snap.is_some_and(|s| s.device_holding);
            let (text, color, hover) = match state {
                SessionState::Connected { armed: true } if holding => (
                    "ARMED, DEVICE HOLDING",
                    Color32::from_rgb(220, 40, 200),
                    "The device holds the drive where it is on its own: the station's set points reach it late (SETPOINT_STALE), so the controller is not in charge. It ends by itself when they arrive on time again; see the user guide (Messages) if it repeats.",
                ),
                SessionState::Connected { armed: true } => (
                    "ARMED",
                    Color32::from_rgb(200, 120, 0),
                    "The drive is enabled under the station's controller.",
                ),
                SessionState::Connected { armed: false } => {
                    ("disarmed", Color32::GRAY, "The drive is off.")
                }
                SessionState::Faulted => (
                    "FAULT / E-STOP latched",
                    Color32::RED,
                    "Clear it in the top bar when it is safe.",
                ),
                _ => ("not connected", Color32::GRAY, "Connect first."),
            };
            // One button in one place: Arm, or Disarm while armed.
            let button = if armed {
                egui::Button::new("Disarm")
            } else {
                egui::Button::new("Arm")
            }
            .min_size(egui::vec2(70.0, 0.0));
            if ui.add_enabled(connected || armed, button).clicked() {
                ctx.send(if armed { CoreCommand::Disarm } else { CoreCommand::Arm });
            }
            ui.label(RichText::new(text).color(color).strong())
                .on_hover_text(hover);
        });

        if mode.is_torque() {
            self.torque_controls(ui, ctx, armed, connected);
        } else {
            self.angle_controls(ui, ctx);
        }
        // The field's error, or an empty line in its place.
        ui.add(
            egui::Label::new(
                RichText::new(self.field_error.as_deref().unwrap_or(" ")).color(Color32::RED),
            )
            .wrap(),
        );
        // The readings, one line each that never wraps (a wrapped line
        // would push everything below down a row once numbers come).
        let latest = snap.and_then(|s| s.latest);
        let line = |ui: &mut Ui, text: String| {
            ui.add(egui::Label::new(RichText::new(text).monospace()).truncate());
        };
        let t = latest.map(|l| l.telemetry);
        line(
            ui,
            match &t {
                Some(t) => format!(
                    "shaft {:8.2}°  motor {:8.2}°",
                    f64::from(t.shaft_angle_rad).to_degrees(),
                    f64::from(t.motor_angle_rad).to_degrees(),
                ),
                None => "shaft –  motor –".to_string(),
            },
        );
        let torque = t.map_or("torque –".to_string(), |t| {
            format!("torque {:7.3} N·m", t.torque_nm)
        });
        let target = match latest.and_then(|l| l.target) {
            Some(loadrig_control::Target::Angle { angle_rad, .. }) => {
                format!("target {:8.2}°", angle_rad.to_degrees())
            }
            Some(loadrig_control::Target::Torque { torque_nm }) => {
                format!("target {torque_nm:7.3} N·m")
            }
            None => "target –".to_string(),
        };
        line(ui, format!("{torque}  {target}"));
        let profile = snap.and_then(|s| s.profile.as_ref());
        ui.horizontal(|ui| {
            let running = profile.is_some();
            if ui
                .add_enabled(running, egui::Button::new("Stop profile"))
                .clicked()
            {
                ctx.send(CoreCommand::StopProfile);
            }
            ui.label(match profile {
                Some(p) => format!(
                    "profile {}: {:.1} / {:.1} s",
                    p.name, p.elapsed_s, p.duration_s
                ),
                None => "no profile running".to_string(),
            });
        });
    }
}

impl OperatePanel {
    fn angle_controls(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.horizontal(|ui| {
            let l = ui.label("Target angle");
            let r = ui
                .add(
                    egui::TextEdit::singleline(&mut self.target_deg)
                        .desired_width(80.0)
                        .id_salt("target_deg"),
                )
                .labelled_by(l.id);
            ui.label("°");
            let enter = r.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter));
            if ui.button("Go").clicked() || enter {
                self.go_angle(ctx);
            }
        });
        ui.horizontal(|ui| {
            ui.label("Presets");
            for deg in [0.0, 100.0, 200.0, 300.0] {
                if ui.button(format!("{deg:.0}°")).clicked() {
                    self.target_deg = format!("{deg:.0}");
                    self.go_angle(ctx);
                }
            }
        });
    }

    fn torque_controls(
        &mut self,
        ui: &mut Ui,
        ctx: &mut PanelContext<'_>,
        armed: bool,
        connected: bool,
    ) {
        let (clutch, tared) = ctx
            .snapshot
            .map_or((Default::default(), false), |s| (s.clutch, s.tared));
        ui.horizontal(|ui| {
            let l = ui.label("Clutch");
            ui.add(egui::TextEdit::singleline(&mut self.clutch_nm).desired_width(60.0))
                .labelled_by(l.id);
            ui.label("N·m");
            if clutch.engaged {
                if ui
                    .add_enabled(!armed, egui::Button::new("Release"))
                    .clicked()
                {
                    ctx.send(CoreCommand::SetClutch {
                        engaged: false,
                        torque_nm: 0.0,
                    });
                }
            } else if ui
                .add_enabled(connected, egui::Button::new("Engage"))
                .clicked()
            {
                match parse_number(&self.clutch_nm, "clutch torque", "N·m") {
                    Ok(t) => {
                        self.field_error = None;
                        ctx.send(CoreCommand::SetClutch {
                            engaged: true,
                            torque_nm: t,
                        });
                    }
                    Err(e) => self.field_error = Some(e),
                }
            }
        });

        ui.horizontal(|ui| {
            if ui
                .add_enabled(connected && !armed, egui::Button::new("Tare"))
                .on_hover_text("Take the present torque reading as zero (disarmed, shaft at rest)")
                .clicked()
            {
                ctx.send(CoreCommand::Tare);
            }
            if ui
                .add_enabled(connected && !armed, egui::Button::new("Zero motor"))
                .on_hover_text(
                    "Make the motor's present position its zero (disarmed; the HT04's set-zero frame)",
                )
                .clicked()
            {
                ctx.send(CoreCommand::ZeroMotor);
            }
        });
        // The clutch's and the tare's state on a line of their own, in
        // every state: it neither widens the panel nor moves what is below.
        let clutch_text = if clutch.engaged {
            format!(
                "clutch engaged {:.1} N·m{}",
                clutch.torque_nm,
                clutch
                    .engaged_for_s
                    .map_or(String::new(), |s| format!(" for {s:.1} s"))
            )
        } else {
            "clutch released".to_string()
        };
        let tare_text = if tared {
            "tared"
        } else {
            "not tared (arming needs a tare)"
        };
        // Short lines: neither wraps in the panel's width.
        ui.add(egui::Label::new(clutch_text).truncate());
        ui.add(egui::Label::new(tare_text).truncate());
        ui.horizontal(|ui| {
            let l = ui.label("Target torque");
            let r = ui
                .add(
                    egui::TextEdit::singleline(&mut self.target_nm)
                        .desired_width(80.0)
                        .id_salt("target_nm"),
                )
                .labelled_by(l.id);
            ui.label("N·m");
            let enter = r.lost_focus() && ui.input(|i| i.key_pressed(egui::Key::Enter));
            if ui.button("Go").clicked() || enter {
                self.go_torque(ctx);
            }
        });
        ui.horizontal(|ui| {
            ui.label("Presets");
            for nm in [0.0, 2.5, 5.0, 10.0] {
                if ui.button(format!("{nm} N·m")).clicked() {
                    self.target_nm = format!("{nm}");
                    self.go_torque(ctx);
                }
            }
        });
    }
}
