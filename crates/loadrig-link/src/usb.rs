//! A USB serial adapter found again by what it is, not where it was: when
//! the STM32's USB port (or a USB-serial adapter) is unplugged and comes
//! back, Linux may give it another name (`/dev/ttyACM0` → `/dev/ttyACM1`).
//! The identity is the USB vendor and product ids and the serial number.

use std::fmt;
use std::path::Path;

/// What a USB serial port is.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct UsbIdentity {
    /// USB vendor id (0x0483 for STMicroelectronics).
    pub vid: u16,
    /// USB product id (0x5740 for the STM32's virtual COM port).
    pub pid: u16,
    /// The device's serial number, if it reports one.
    pub serial: Option<String>,
}

impl UsbIdentity {
    /// What `serialport` says about a USB port.
    pub fn of(u: &serialport::UsbPortInfo) -> UsbIdentity {
        UsbIdentity {
            vid: u.vid,
            pid: u.pid,
            serial: u.serial_number.clone().filter(|s| !s.is_empty()),
        }
    }
}

impl fmt::Display for UsbIdentity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:04x}:{:04x}", self.vid, self.pid)?;
        if let Some(s) = &self.serial {
            write!(f, ":{s}")?;
        }
        Ok(())
    }
}

/// This machine's USB serial ports with their identities (empty when they
/// cannot be listed).
pub fn usb_ports() -> Vec<(String, UsbIdentity)> {
    serialport::available_ports()
        .unwrap_or_default()
        .into_iter()
        .filter_map(|p| match &p.port_type {
            serialport::SerialPortType::UsbPort(u) => Some((p.port_name, UsbIdentity::of(u))),
            _ => None,
        })
        .collect()
}

/// The identity of the USB port at `path` (a `/dev/serial/by-id/...` link
/// included), if it is one.
pub fn identity_of(path: &str) -> Option<UsbIdentity> {
    identity_in(path, &usb_ports())
}

fn same_port(a: &str, b: &str) -> bool {
    let canonical = |p: &str| std::fs::canonicalize(Path::new(p)).ok();
    a == b || matches!((canonical(a), canonical(b)), (Some(x), Some(y)) if x == y)
}

fn identity_in(path: &str, ports: &[(String, UsbIdentity)]) -> Option<UsbIdentity> {
    ports
        .iter()
        .find(|(p, _)| same_port(p, path))
        .map(|(_, id)| id.clone())
}

/// Where the device `id`, last opened at `path`, is now, if that is
/// somewhere else: None while `path` still is that device, or when it is
/// nowhere (then `path` is tried as it is). Without a serial number, only
/// a single port of the same vendor and product counts as the device.
pub fn relocate(path: &str, id: &UsbIdentity, ports: &[(String, UsbIdentity)]) -> Option<String> {
    if identity_in(path, ports).as_ref() == Some(id) {
        return None;
    }
    let mut same = ports.iter().filter(|(_, other)| other == id);
    let (found, _) = same.next()?;
    if id.serial.is_none() && same.next().is_some() {
        return None;
    }
    Some(found.clone())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(serial: Option<&str>) -> UsbIdentity {
        UsbIdentity {
            vid: 0x0483,
            pid: 0x5740,
            serial: serial.map(str::to_string),
        }
    }

    #[test]
    fn a_device_that_came_back_under_another_name_is_found() {
        let stm = id(Some("3574364B3036"));
        let other = UsbIdentity {
            vid: 0x0403,
            pid: 0x6001,
            serial: Some("A10K".into()),
        };
        // Still where it was.
        let ports = vec![
            ("/dev/ttyUSB0".to_string(), other.clone()),
            ("/dev/ttyACM0".to_string(), stm.clone()),
        ];
        assert_eq!(relocate("/dev/ttyACM0", &stm, &ports), None);
        // Back as ttyACM1.
        let ports = vec![
            ("/dev/ttyUSB0".to_string(), other.clone()),
            ("/dev/ttyACM1".to_string(), stm.clone()),
        ];
        assert_eq!(
            relocate("/dev/ttyACM0", &stm, &ports).as_deref(),
            Some("/dev/ttyACM1")
        );
        // Another device took its old name: follow the device.
        let ports = vec![
            ("/dev/ttyACM0".to_string(), other.clone()),
            ("/dev/ttyACM2".to_string(), stm.clone()),
        ];
        assert_eq!(
            relocate("/dev/ttyACM0", &stm, &ports).as_deref(),
            Some("/dev/ttyACM2")
        );
        // Not plugged in: nothing to follow.
        assert_eq!(relocate("/dev/ttyACM0", &stm, &ports[..1]), None);
    }

    #[test]
    fn without_a_serial_number_only_a_single_match_counts() {
        let anon = id(None);
        let one = vec![("/dev/ttyACM3".to_string(), anon.clone())];
        assert_eq!(
            relocate("/dev/ttyACM0", &anon, &one).as_deref(),
            Some("/dev/ttyACM3")
        );
        let two = vec![
            ("/dev/ttyACM3".to_string(), anon.clone()),
            ("/dev/ttyACM4".to_string(), anon.clone()),
        ];
        assert_eq!(relocate("/dev/ttyACM0", &anon, &two), None);
        assert_eq!(anon.to_string(), "0483:5740");
        assert_eq!(id(Some("X1")).to_string(), "0483:5740:X1");
    }
}
