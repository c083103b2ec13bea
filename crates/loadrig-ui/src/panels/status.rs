//! The top bar (views, the always-visible E-STOP, clear fault) and the
//! status bar (link, device, rates, errors, timing, arming, recording),
//! with the latest message so that errors are seen in the window.

use egui::{Color32, RichText, Ui};
use loadrig_session::{Command, CoreCommand, SessionState};

use crate::app::{Level, View};
use crate::panels::{PanelContext, PanelView};

fn human_bytes(n: u64) -> String {
    let n = n as f64;
    if n >= 1e9 {
        format!("{:.2} GB", n / 1e9)
    } else if n >= 1e6 {
        format!("{:.1} MB", n / 1e6)
    } else if n >= 1e3 {
        format!("{:.0} kB", n / 1e3)
    } else {
        format!("{n:.0} B")
    }
}

/// The top bar: it has no state of its own (the view is the app's).
#[derive(Debug, Clone, Copy, Default)]
pub struct TopBar;

/// The status bar: it has no state of its own.
#[derive(Debug, Clone, Copy, Default)]
pub struct StatusBar;

impl PanelView for TopBar {
    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        egui::Panel::top("top").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.heading("loadrig");
                ui.separator();
                ui.selectable_value(ctx.view, View::Operate, "Operate");
                ui.selectable_value(ctx.view, View::Review, "Review");
                ui.selectable_value(ctx.view, View::Characterize, "Characterize");
                ui.selectable_value(ctx.view, View::Test, "Test");
                ui.separator();
                let estop = egui::Button::new(
                    RichText::new("E-STOP")
                        .color(Color32::WHITE)
                        .strong()
                        .size(18.0),
                )
                .fill(Color32::from_rgb(200, 0, 0))
                .min_size(egui::vec2(120.0, 30.0));
                if ui
                    .add(estop)
                    .on_hover_text("Emergency stop (key: Esc, while this window has the keyboard focus). Latches until cleared.")
                    .clicked()
                {
                    ctx.estop();
                }
                let (latched, confirmed, faulted) =
                    ctx.snapshot.map_or((false, false, false), |s| {
                        (
                            s.estop_latched,
                            s.estop_confirmed,
                            s.state == SessionState::Faulted,
                        )
                    });
                let control_failed =
                    ctx.snapshot.is_some_and(|s| s.control_failed) || ctx.control_stopped();
                if control_failed {
                    ui.label(
                        RichText::new("CONTROL STOPPED: restart the station")
                            .color(Color32::RED)
                            .strong(),
                    )
                    .on_hover_text(
                        "The control thread failed and no longer runs: nothing you send is acted on. It e-stopped the drive if it could; see the messages.",
                    );
                } else if latched || faulted {
                    let (text, hover) = match (latched, confirmed) {
                        (true, true) => (
                            "E-STOP LATCHED",
                            "The device confirms the e-stop: the drive is off.",
                        ),
                        (true, false) => (
                            "E-STOP SENT, NOT CONFIRMED",
                            "The device has not shown the e-stop yet: the station sends it again every 20 ms. If this stays, cut the motor's power.",
                        ),
                        _ => (
                            "FAULT LATCHED",
                            "The device reports a latched fault: clear it when it is safe.",
                        ),
                    };
                    ui.label(RichText::new(text).color(Color32::RED).strong())
                        .on_hover_text(hover);
                    if ui.button("Clear fault / e-stop").clicked() {
                        ctx.send(CoreCommand::ClearFault);
                    }
                }
                ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                    ui.weak("Esc = E-STOP (window focused)").on_hover_text(
                        "The Esc key e-stops only while this window has the keyboard focus; with another window in front, click E-STOP.",
                    );
                });
            });
        });
    }
}

impl PanelView for StatusBar {
    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        egui::Panel::bottom("status").show(ui, |ui| {
            let messages = ctx.messages();
            if let Some(m) = messages.last() {
                let color = match m.level {
                    Level::Error => Color32::from_rgb(220, 40, 40),
                    Level::Warning => Color32::from_rgb(220, 150, 0),
                    Level::Info => ui.visuals().weak_text_color(),
                };
                ui.horizontal(|ui| {
                    // The menu first: it keeps its place whatever the line says.
                    ui.menu_button(format!("messages ({})", messages.len()), |ui| {
                        egui::ScrollArea::vertical()
                            .max_height(300.0)
                            .show(ui, |ui| {
                                for m in messages.iter().rev().take(100) {
                                    let c = match m.level {
                                        Level::Error => Color32::from_rgb(220, 40, 40),
                                        Level::Warning => Color32::from_rgb(220, 150, 0),
                                        Level::Info => ui.visuals().text_color(),
                                    };
                                    ui.colored_label(c, m.display());
                                }
                            });
                    });
                    let line = m.display();
                    ui.add(egui::Label::new(RichText::new(&line).color(color)).truncate())
                        .on_hover_text(line);
                });
            }
            let mut new_recording = false;
            ui.horizontal_wrapped(|ui| {
                let on_its_own_link = ctx.characterizing
                    && ctx.snapshot.is_none_or(|s| {
                        matches!(s.state, loadrig_session::SessionState::Disconnected)
                    });
                if on_its_own_link {
                    // Not the live session's figures: it is not connected,
                    // and the sequence has a link of its own.
                    ui.label(
                        "not connected: the characterization runs on its own link (see Characterize)",
                    );
                    return;
                }
                let Some(s) = ctx.snapshot else {
                    ui.label("no session");
                    return;
                };
                ui.label(format!("link: {}", s.state.label()));
                ui.separator();
                if let Some(h) = &s.handshake {
                    ui.label(format!(
                        "device {:#x} fw {}.{}.{}",
                        h.device_id, h.firmware.major, h.firmware.minor, h.firmware.patch
                    ));
                    ui.separator();
                }
                if let Some(l) = &s.link {
                    ui.label(format!(
                        "rx {:.0}/s tx {:.0}/s telemetry {:.0}/s",
                        l.rx_frames_per_s, l.tx_frames_per_s, l.telemetry_per_s
                    ));
                    ui.separator();
                    ui.label(format!(
                        "CRC err {} · bad frames {} · seq gaps {}",
                        l.crc_errors,
                        l.decode_errors(),
                        l.telemetry_missing
                    ));
                    ui.separator();
                    match l.rtt_ms {
                        Some(r) => ui.label(format!("RTT {:.2} ms (p99 {:.2})", r.p50, r.p99)),
                        None => ui.label("RTT –"),
                    };
                    ui.separator();
                    match l.telemetry_jitter_host_ms {
                        Some(j) => ui.label(format!("jitter σ {:.0} µs", j.std_dev * 1000.0)),
                        None => ui.label("jitter –"),
                    };
                    if let Some(c) = l.control_step_ms {
                        ui.label(format!("step p99 {:.0} µs", c.p99 * 1000.0));
                    }
                    ui.separator();
                }
                let arm = match s.state {
                    SessionState::Connected { armed: true } if s.device_holding => {
                        "ARMED, DEVICE HOLDING (set points late)"
                    }
                    SessionState::Connected { armed: true } => "ARMED",
                    SessionState::Faulted => "FAULT",
                    _ => "disarmed",
                };
                ui.label(RichText::new(arm).strong());
                ui.separator();
                let r = &s.recording;
                let recording = !r.path.as_os_str().is_empty();
                if recording {
                    let name = r.path.file_name().map_or_else(
                        || r.path.display().to_string(),
                        |n| n.to_string_lossy().into_owned(),
                    );
                    ui.label(format!(
                        "REC {name} {} {:.1} s",
                        human_bytes(r.size_bytes),
                        r.duration_s
                    ))
                    .on_hover_text(r.path.display().to_string());
                } else {
                    ui.label("not recording")
                        .on_hover_text("the session records from its first connect");
                }
                let disarmed =
                    recording && !matches!(s.state, SessionState::Connected { armed: true });
                new_recording = ui
                    .add_enabled(disarmed, egui::Button::new("New recording"))
                    .on_hover_text(
                        "finish this file and record on in a new one (a change of mode does this too)",
                    )
                    .on_disabled_hover_text(if recording {
                        "disarm first: a run stays in one recording"
                    } else {
                        "connect first: the first recording begins then"
                    })
                    .clicked();
                if r.dropped_records > 0 {
                    ui.colored_label(
                        Color32::RED,
                        format!("{} records dropped", r.dropped_records),
                    );
                }
                if let Some(e) = &r.error {
                    ui.colored_label(Color32::RED, format!("recording failed: {e}"));
                }
                ui.separator();
                let f = ctx.frame_stats;
                ui.weak(format!(
                    "UI {:.0} fps, {:.1} ms/frame, {} pts",
                    f.fps, f.ui_ms, f.plot_points
                ));
            });
            if new_recording {
                ctx.send(Command::NewRecording);
            }
        });
    }
}
