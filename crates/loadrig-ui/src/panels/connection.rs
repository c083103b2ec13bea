//! Connection: pick a port (the simulated rig first, then this machine's
//! serial ports, or a typed path), a baud rate, connect and disconnect, and
//! the device's handshake once connected.

use egui::{RichText, Ui};
use loadrig_link::PortEntry;
use loadrig_station::session::{Command, Port, SessionState};

use crate::app::StationApp;

/// The port the panel's fields describe, or what is wrong with them.
pub fn selected_port(app: &StationApp) -> Result<Port, String> {
    let c = &app.connection;
    let baud = c.baud.trim();
    let baud: u32 = baud.parse().ok().filter(|b| *b > 0).ok_or_else(|| {
        format!("the baud rate {baud:?} is not a whole number above 0: type e.g. 921600")
    })?;
    match c.selected_path() {
        None => Ok(Port::Simulated {
            config: Box::new(app.options.sim_config.clone()),
            seed: app.options.sim_seed,
        }),
        Some(path) if path.is_empty() => {
            Err("type the path of the serial port (e.g. /dev/ttyACM0 or /dev/pts/3)".into())
        }
        Some(path) => Ok(Port::Serial { path, baud }),
    }
}

fn port_label(app: &StationApp, i: usize) -> String {
    app.connection
        .ports
        .get(i)
        .map_or_else(|| "Other path…".to_string(), PortEntry::label)
}

/// How often the port list is read again while disconnected.
pub const RELIST_EVERY: std::time::Duration = std::time::Duration::from_secs(2);

/// List the ports again, keeping the selection on the same port (by path),
/// and selecting a listed port whose path was typed.
pub fn relist_ports(app: &mut StationApp) {
    let c = &mut app.connection;
    let kept = c.selected_path();
    let was_listed = c.selected < c.ports.len();
    let ports = loadrig_link::list_ports();
    c.selected = match kept {
        None => 0,
        Some(want) => ports
            .iter()
            .position(|p| matches!(p, PortEntry::Serial { path, .. } if *path == want))
            .unwrap_or_else(|| {
                // A listed port that is gone stays as a typed path, so that
                // it is not silently swapped for another port (a typed
                // path stays as typed).
                if was_listed {
                    c.custom_path = want;
                }
                ports.len()
            }),
    };
    c.ports = ports;
    c.listed_at = std::time::Instant::now();
}

pub fn ui(ui: &mut Ui, app: &mut StationApp) {
    ui.heading("Connection");
    let state = app
        .snapshot
        .as_ref()
        .map_or(SessionState::Disconnected, |s| s.state);
    let linked = !matches!(state, SessionState::Disconnected);
    if !linked && app.connection.listed_at.elapsed() >= RELIST_EVERY {
        relist_ports(app);
    }
    ui.add_enabled_ui(!linked, |ui| {
        ui.horizontal(|ui| {
            let l = ui.label("Port");
            let n = app.connection.ports.len();
            let current = port_label(app, app.connection.selected);
            egui::ComboBox::from_id_salt("port")
                .selected_text(current)
                .width(230.0)
                .show_ui(ui, |ui| {
                    for i in 0..=n {
                        let label = port_label(app, i);
                        ui.selectable_value(&mut app.connection.selected, i, label);
                    }
                })
                .response
                .labelled_by(l.id);
            if ui
                .button("Refresh")
                .on_hover_text("List the serial ports again")
                .clicked()
            {
                relist_ports(app);
            }
        });
        if app.connection.selected >= app.connection.ports.len() {
            ui.horizontal(|ui| {
                let l = ui.label("Path");
                ui.add(
                    egui::TextEdit::singleline(&mut app.connection.custom_path)
                        .hint_text("/dev/ttyACM0"),
                )
                .labelled_by(l.id);
            });
        }
        ui.horizontal(|ui| {
            let l = ui.label("Baud");
            ui.add(egui::TextEdit::singleline(&mut app.connection.baud).desired_width(90.0))
                .labelled_by(l.id);
            if app.connection.ports.get(app.connection.selected) == Some(&PortEntry::Simulated) {
                ui.weak("(the simulated rig's pty ignores it)");
            }
        });
    });
    ui.horizontal(|ui| {
        if !linked {
            if ui.button("Connect").clicked() {
                app.connect();
            }
        } else {
            if ui.button("Disconnect").clicked() {
                app.send(Command::Disconnect);
            }
            if matches!(
                state,
                SessionState::LinkLost | SessionState::Reconnecting { .. }
            ) && ui.button("Reconnect now").clicked()
            {
                app.send(Command::Reconnect);
            }
        }
        ui.label(RichText::new(state.label()).strong());
    });
    if let Some(s) = &app.snapshot {
        if let Some(port) = &s.port {
            ui.weak(port.to_string());
        }
        if let Some(h) = &s.handshake {
            let c = &h.capabilities;
            egui::Grid::new("handshake").num_columns(2).show(ui, |ui| {
                ui.label("Protocol");
                ui.label(format!(
                    "v{} (station v{})",
                    h.protocol_version,
                    loadrig_proto::PROTOCOL_VERSION
                ));
                ui.end_row();
                ui.label("Firmware");
                ui.label(format!(
                    "{}.{}.{}",
                    h.firmware.major, h.firmware.minor, h.firmware.patch
                ));
                ui.end_row();
                ui.label("Device id");
                let sim = c.flags & loadrig_proto::capability::SIMULATED != 0;
                ui.label(format!(
                    "{:#010x}{}",
                    h.device_id,
                    if sim { " (simulated)" } else { "" }
                ));
                ui.end_row();
                ui.label("Telemetry");
                ui.label(format!(
                    "{} Hz (max {}), servo {} Hz",
                    c.telemetry_rate_hz, c.max_telemetry_rate_hz, c.servo_rate_hz
                ));
                ui.end_row();
                ui.label("Watchdog");
                ui.label(format!("{} ms", c.watchdog_ms));
                ui.end_row();
                ui.label("Torque limit");
                ui.label(format!(
                    "±{:.1} N·m (trip {:.1} N·m)",
                    c.torque_limit_nm, c.torque_trip_nm
                ));
                ui.end_row();
                ui.label("Angle range");
                ui.label(format!(
                    "{:.1}° … {:.1}°",
                    f64::from(c.angle_min_rad).to_degrees(),
                    f64::from(c.angle_max_rad).to_degrees()
                ));
                ui.end_row();
                ui.label("Velocity limit");
                ui.label(format!(
                    "{:.0} °/s",
                    f64::from(c.velocity_limit_rad_s).to_degrees()
                ));
                ui.end_row();
                ui.label("Clutch");
                ui.label(format!("up to {:.1} N·m", c.clutch_max_nm));
                ui.end_row();
            });
        }
    }
}
