//! Connection: pick a port (the simulated rig first, then this machine's
//! serial ports, or a typed path), a baud rate, connect and disconnect, and
//! the device's handshake once connected.

use std::time::{Duration, Instant};

use egui::{RichText, Ui};
use loadrig_link::PortEntry;
use loadrig_session::{Command, Port, SessionState};

use crate::app::AppOptions;

/// What the connection panel's fields select: the built-in simulated rig
/// or a serial port.
pub enum PortChoice {
    /// The built-in simulated rig with these parameters and noise seed.
    Simulated {
        /// Parameters of the simulated rig.
        config: Box<loadrig_sim::SimConfig>,
        /// Seed of the simulated sensor noise.
        seed: u64,
    },
    /// A serial port.
    Serial {
        /// The port's device path (`/dev/ttyACM0`, `COM3`).
        path: String,
        /// Baud rate.
        baud: u32,
    },
}

impl PortChoice {
    /// The session's port for it.
    pub fn into_port(self) -> Port {
        match self {
            PortChoice::Simulated { config, seed } => {
                loadrig_lab::builtin::simulated_port(*config, seed)
            }
            PortChoice::Serial { path, baud } => Port::Serial { path, baud },
        }
    }

    /// For messages.
    pub fn describe(&self) -> String {
        match self {
            PortChoice::Simulated { seed, .. } => loadrig_lab::builtin::describe(*seed),
            PortChoice::Serial { path, baud } => format!("{path} at {baud} baud"),
        }
    }
}
use crate::panels::{PanelContext, PanelView};

/// How often the port list is read again while disconnected.
pub const RELIST_EVERY: Duration = Duration::from_secs(2);

/// The port chosen: the list offered, the selection in it, the typed path
/// and the baud rate. The app holds it (the connection panel edits it;
/// characterization runs on it; the window remembers it).
#[derive(Debug, Clone)]
pub struct ConnectionState {
    /// The ports offered: the simulated rig first, then this machine's serial ports.
    pub ports: Vec<PortEntry>,
    /// Index into `ports`, or `ports.len()` for a typed path.
    pub selected: usize,
    /// A port path typed by hand (used when `selected == ports.len()`).
    pub custom_path: String,
    /// Baud rate as typed (parsed when connecting).
    pub baud: String,
    /// When `ports` was listed (listed again every [`RELIST_EVERY`] while
    /// disconnected, so that a device plugged in appears).
    pub listed_at: Instant,
}

impl ConnectionState {
    /// This machine's ports, with `serial_port` (path, baud) selected (or
    /// typed, if it is not listed), else the simulated rig.
    pub fn new(serial_port: Option<&(String, u32)>) -> Self {
        let ports = loadrig_link::list_ports();
        let (selected, custom_path, baud) = match serial_port {
            Some((path, baud)) => (
                ports
                    .iter()
                    .position(|p| matches!(p, PortEntry::Serial { path: q, .. } if q == path))
                    .unwrap_or(ports.len()),
                path.clone(),
                baud.to_string(),
            ),
            None => (0, String::new(), loadrig_session::DEFAULT_BAUD.to_string()),
        };
        ConnectionState {
            ports,
            selected,
            custom_path,
            baud,
            listed_at: Instant::now(),
        }
    }

    /// The serial port selected, listed or typed (trimmed; maybe empty),
    /// or None for the simulated rig.
    pub fn selected_path(&self) -> Option<String> {
        match self.ports.get(self.selected) {
            Some(PortEntry::Simulated) => None,
            Some(PortEntry::Serial { path, .. }) => Some(path.clone()),
            None => Some(self.custom_path.trim().to_string()),
        }
    }

    /// The port the fields describe (the simulated rig as `options` set
    /// it), or what is wrong with them.
    pub fn selected_port(&self, options: &AppOptions) -> Result<PortChoice, String> {
        let baud = self.baud.trim();
        let baud: u32 = baud.parse().ok().filter(|b| *b > 0).ok_or_else(|| {
            format!("the baud rate {baud:?} is not a whole number above 0: type e.g. 921600")
        })?;
        match self.selected_path() {
            None => Ok(PortChoice::Simulated {
                config: Box::new(options.sim_config.clone()),
                seed: options.sim_seed,
            }),
            Some(path) if path.is_empty() => {
                Err("type the path of the serial port (e.g. /dev/ttyACM0 or /dev/pts/3)".into())
            }
            Some(path) => Ok(PortChoice::Serial { path, baud }),
        }
    }

    fn port_label(&self, i: usize) -> String {
        self.ports
            .get(i)
            .map_or_else(|| "Other path…".to_string(), PortEntry::label)
    }

    /// List the ports again, keeping the selection on the same port (by
    /// path), and selecting a listed port whose path was typed.
    pub fn relist(&mut self) {
        let kept = self.selected_path();
        let was_listed = self.selected < self.ports.len();
        let ports = loadrig_link::list_ports();
        self.selected = match kept {
            None => 0,
            Some(want) => ports
                .iter()
                .position(|p| matches!(p, PortEntry::Serial { path, .. } if *path == want))
                .unwrap_or_else(|| {
                    // A listed port that is gone stays as a typed path, so
                    // that it is not silently swapped for another port (a
                    // typed path stays as typed).
                    if was_listed {
                        self.custom_path = want;
                    }
                    ports.len()
                }),
        };
        self.ports = ports;
        self.listed_at = Instant::now();
    }
}

/// The connection panel: it edits the app's [`ConnectionState`]
/// (`PanelContext::connection`) and has no state of its own.
#[derive(Debug, Clone, Copy, Default)]
pub struct ConnectionPanel;

impl PanelView for ConnectionPanel {
    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.heading("Connection");
        let state = ctx.snapshot.map_or(SessionState::Disconnected, |s| s.state);
        let linked = !matches!(state, SessionState::Disconnected);
        if !linked && ctx.connection.listed_at.elapsed() >= RELIST_EVERY {
            ctx.connection.relist();
        }
        ui.add_enabled_ui(!linked, |ui| {
            let c = &mut *ctx.connection;
            ui.horizontal(|ui| {
                let l = ui.label("Port");
                let n = c.ports.len();
                let current = c.port_label(c.selected);
                egui::ComboBox::from_id_salt("port")
                    .selected_text(current)
                    .width(230.0)
                    .show_ui(ui, |ui| {
                        for i in 0..=n {
                            let label = c.port_label(i);
                            ui.selectable_value(&mut c.selected, i, label);
                        }
                    })
                    .response
                    .labelled_by(l.id);
                if ui
                    .button("Refresh")
                    .on_hover_text("List the serial ports again")
                    .clicked()
                {
                    c.relist();
                }
            });
            if c.selected >= c.ports.len() {
                ui.horizontal(|ui| {
                    let l = ui.label("Path");
                    ui.add(
                        egui::TextEdit::singleline(&mut c.custom_path).hint_text("/dev/ttyACM0"),
                    )
                    .labelled_by(l.id);
                });
            }
            ui.horizontal(|ui| {
                let l = ui.label("Baud");
                ui.add(egui::TextEdit::singleline(&mut c.baud).desired_width(90.0))
                    .labelled_by(l.id);
                if c.ports.get(c.selected) == Some(&PortEntry::Simulated) {
                    ui.weak("(the simulated rig's pty ignores it)");
                }
            });
        });
        ui.horizontal(|ui| {
            if !linked {
                if ui.button("Connect").clicked() {
                    ctx.connect();
                }
            } else {
                if ui.button("Disconnect").clicked() {
                    ctx.send(Command::Disconnect);
                }
                if matches!(
                    state,
                    SessionState::LinkLost | SessionState::Reconnecting { .. }
                ) && ui.button("Reconnect now").clicked()
                {
                    ctx.send(Command::Reconnect);
                }
            }
            ui.label(RichText::new(state.label()).strong());
        });
        handshake(ui, ctx.snapshot);
    }
}

/// The port and the device's handshake: the same rows in every state
/// ("–" until a device answers), so that what is below never moves when
/// the link comes, goes, or shakes hands again to clear a fault.
fn handshake(ui: &mut Ui, s: Option<&loadrig_session::Snapshot>) {
    let port = s.and_then(|s| s.port.as_deref());
    ui.add(egui::Label::new(RichText::new(port.unwrap_or("no port open")).weak()).truncate());
    let h = s.and_then(|s| s.handshake.as_ref());
    let dash = || "–".to_string();
    let rows: [(&str, String); 9] = match h {
        Some(h) => {
            let c = &h.capabilities;
            let sim = c.flags & loadrig_proto::capability::SIMULATED != 0;
            [
                (
                    "Protocol",
                    format!(
                        "v{} (station v{})",
                        h.protocol_version,
                        loadrig_proto::PROTOCOL_VERSION
                    ),
                ),
                (
                    "Firmware",
                    format!(
                        "{}.{}.{}",
                        h.firmware.major, h.firmware.minor, h.firmware.patch
                    ),
                ),
                (
                    "Device id",
                    format!(
                        "{:#010x}{}",
                        h.device_id,
                        if sim { " (simulated)" } else { "" }
                    ),
                ),
                (
                    "Telemetry",
                    format!(
                        "{} Hz (max {}), servo {} Hz",
                        c.telemetry_rate_hz, c.max_telemetry_rate_hz, c.servo_rate_hz
                    ),
                ),
                ("Watchdog", format!("{} ms", c.watchdog_ms)),
                (
                    "Torque limit",
                    format!(
                        "±{:.1} N·m (trip {:.1} N·m)",
                        c.torque_limit_nm, c.torque_trip_nm
                    ),
                ),
                (
                    "Angle range",
                    format!(
                        "{:.1}° … {:.1}°",
                        f64::from(c.angle_min_rad).to_degrees(),
                        f64::from(c.angle_max_rad).to_degrees()
                    ),
                ),
                (
                    "Velocity limit",
                    format!("{:.0} °/s", f64::from(c.velocity_limit_rad_s).to_degrees()),
                ),
                ("Clutch", format!("up to {:.1} N·m", c.clutch_max_nm)),
            ]
        }
        None => [
            ("Protocol", dash()),
            ("Firmware", dash()),
            ("Device id", dash()),
            ("Telemetry", dash()),
            ("Watchdog", dash()),
            ("Torque limit", dash()),
            ("Angle range", dash()),
            ("Velocity limit", dash()),
            ("Clutch", dash()),
        ],
    };
    egui::Grid::new("handshake").num_columns(2).show(ui, |ui| {
        for (name, value) in rows {
            ui.label(name);
            ui.label(value);
            ui.end_row();
        }
    });
}
