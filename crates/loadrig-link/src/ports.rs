//! Port discovery: this machine's serial ports and the built-in simulated
//! rig (which `loadrig_sim::start_simulated_pty` serves on a pty).

use std::fmt;

/// One port the station can open.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PortEntry {
    /// The built-in simulated rig: start it with
    /// `loadrig_sim::start_simulated_pty` and open its path like any serial
    /// port.
    Simulated,
    /// A serial port of this machine.
    Serial {
        /// What to pass to [`SerialTransport::open`](crate::SerialTransport::open),
        /// for example `/dev/ttyACM0` or `COM3`.
        path: String,
        /// What it is, for a port menu (for example
        /// `USB STMicroelectronics STM32 Virtual ComPort (0483:5740)`).
        description: String,
        /// A USB port's identity (reconnects follow it to a new name).
        usb: Option<crate::usb::UsbIdentity>,
    },
}

impl PortEntry {
    /// Whether it is the built-in simulated rig.
    pub fn is_simulated(&self) -> bool {
        matches!(self, PortEntry::Simulated)
    }

    /// One line for a port menu.
    pub fn label(&self) -> String {
        self.to_string()
    }
}

impl fmt::Display for PortEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PortEntry::Simulated => f.write_str("Simulated rig (built in)"),
            PortEntry::Serial {
                path, description, ..
            } if description.is_empty() => f.write_str(path),
            PortEntry::Serial {
                path, description, ..
            } => write!(f, "{path} — {description}"),
        }
    }
}

/// The ports to offer: [`PortEntry::Simulated`] first, then this machine's
/// serial ports. Never fails: when the ports cannot be listed, a warning is
/// logged and only the simulated rig is offered.
pub fn list_ports() -> Vec<PortEntry> {
    let mut out = vec![PortEntry::Simulated];
    match serialport::available_ports() {
        Ok(ports) => {
            let mut serial: Vec<PortEntry> = ports
                .into_iter()
                .map(|p| PortEntry::Serial {
                    description: describe_port_type(&p.port_type),
                    usb: match &p.port_type {
                        serialport::SerialPortType::UsbPort(u) => {
                            Some(crate::usb::UsbIdentity::of(u))
                        }
                        _ => None,
                    },
                    path: p.port_name,
                })
                .collect();
            serial.sort_by_key(PortEntry::label);
            serial.dedup();
            out.extend(serial);
        }
        Err(e) => {
            tracing::warn!(
                "cannot list the serial ports ({e}); only the simulated rig is offered: type the port's path to open it anyway"
            );
        }
    }
    out
}

fn describe_port_type(t: &serialport::SerialPortType) -> String {
    match t {
        serialport::SerialPortType::UsbPort(u) => {
            let mut s = String::from("USB");
            for part in [&u.manufacturer, &u.product].into_iter().flatten() {
                if !part.is_empty() {
                    s.push(' ');
                    s.push_str(part);
                }
            }
            s.push_str(&format!(" ({:04x}:{:04x})", u.vid, u.pid));
            if let Some(sn) = u.serial_number.as_deref().filter(|s| !s.is_empty()) {
                s.push_str(&format!(" s/n {sn}"));
            }
            s
        }
        serialport::SerialPortType::PciPort => "PCI serial port".into(),
        serialport::SerialPortType::BluetoothPort => "Bluetooth serial port".into(),
        serialport::SerialPortType::Unknown => String::new(),
    }
}
