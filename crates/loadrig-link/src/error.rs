//! Every way the link can fail, each with what was wrong and what to do.

use std::io;

/// Why the link could not be opened, could not be set up, or stopped working.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The serial port does not exist.
    #[error(
        "cannot open serial port {port}: it does not exist ({detail}); check the cable and pick a port from the list (the simulated rig is always available)"
    )]
    PortNotFound {
        /// The port's path, as given.
        port: String,
        /// The system's error message.
        detail: String,
    },

    /// The user may not open the serial port.
    #[error(
        "cannot open serial port {port}: permission denied ({detail}); add your user to the group that owns the port (usually `dialout`: `sudo usermod -aG dialout $USER`, then log out and in again)"
    )]
    PermissionDenied {
        /// The port's path, as given.
        port: String,
        /// The system's error message.
        detail: String,
    },

    /// Another program holds the serial port.
    #[error(
        "cannot open serial port {port}: it is busy ({detail}); close the other program using it (another station, a serial monitor, ModemManager) and try again"
    )]
    PortBusy {
        /// The port's path, as given.
        port: String,
        /// The system's error message.
        detail: String,
    },

    /// Any other failure to open or configure the serial port.
    #[error(
        "cannot open serial port {port} at {baud} baud: {detail}; check that it is a serial device and that the baud rate is supported"
    )]
    OpenFailed {
        /// The port's path, as given.
        port: String,
        /// The baud rate asked for.
        baud: u32,
        /// What failed: the system's message, or the step that failed with it.
        detail: String,
    },

    /// The simulated rig could not be started with this configuration.
    #[error(
        "cannot start the simulated rig: {detail}; fix the rig configuration (configs/rig/*.toml)"
    )]
    Simulator {
        /// What the simulated rig refused or could not do.
        detail: String,
    },

    /// No `HelloReply` arrived in time.
    #[error(
        "no handshake reply from {port} within {timeout_ms} ms ({bytes_received} bytes received, {frames_ok} valid frames, {decode_errors} bad frames): {hint}"
    )]
    HandshakeTimeout {
        /// The transport's description, e.g. "serial port /dev/ttyACM0 at 921600 baud".
        port: String,
        /// How long the station waited, ms.
        timeout_ms: u64,
        /// Bytes that arrived meanwhile.
        bytes_received: u64,
        /// Frames among them that decoded.
        frames_ok: u64,
        /// Frames rejected (bad COBS or CRC, unknown, malformed, oversize).
        decode_errors: u64,
        /// What the counts above suggest to check.
        hint: &'static str,
    },

    /// The device speaks another protocol version.
    #[error(
        "protocol version mismatch: this station speaks protocol version {host}, the device speaks version {device}; update the device firmware or the station so that both speak the same version"
    )]
    VersionMismatch {
        /// The protocol version this station speaks.
        host: u16,
        /// The one the device's reply states.
        device: u16,
    },

    /// The device's handshake states limits or rates the station cannot
    /// use (not finite, not positive, or an inverted range).
    #[error(
        "the device's handshake states an unusable {field} ({value}): it must be {requirement}; check the device firmware's configuration (the station will not control a device whose limits it cannot trust)"
    )]
    BadCapabilities {
        /// The `Capabilities` field at fault, e.g. "torque_limit_nm".
        field: &'static str,
        /// Its value as stated (every value concerned, for a range or the rates).
        value: String,
        /// What it must be, e.g. "a finite positive number".
        requirement: &'static str,
    },

    /// No valid frame arrived for too long while connected.
    #[error(
        "link lost: no valid frame from the device for {silent_for_ms} ms; check the cable and that the device is powered and running, then reconnect"
    )]
    Lost {
        /// Time since the last valid frame, ms.
        silent_for_ms: u64,
    },

    /// Reading or writing the transport failed (port unplugged, pty closed,
    /// peer gone).
    #[error(
        "I/O error while {context}: {source}; check that the device is still connected, then reconnect"
    )]
    Io {
        /// What the link was doing, e.g. "reading from serial port /dev/ttyACM0 at 921600 baud".
        context: String,
        /// The transport's error.
        #[source]
        source: io::Error,
    },

    /// A host message could not be framed (a bug: every `HostFrame` fits).
    #[error("cannot frame a host message: {0}; this is a bug in loadrig, please report it")]
    Encode(#[from] loadrig_proto::EncodeError),

    /// [`Reconnector::run`](crate::Reconnector::run) was cancelled.
    #[error(
        "reconnecting was cancelled after {attempts} attempts; connect again when the device is ready"
    )]
    Cancelled {
        /// Attempts made (all failed) before the cancel.
        attempts: u32,
    },
}

impl LinkError {
    /// True for errors after which reopening the same port may help (the
    /// device went away, did not answer yet, or the port is busy for now);
    /// false for errors that need a person (version mismatch, permission,
    /// configuration).
    pub fn is_transient(&self) -> bool {
        matches!(
            self,
            LinkError::PortNotFound { .. }
                | LinkError::PortBusy { .. }
                | LinkError::HandshakeTimeout { .. }
                | LinkError::Lost { .. }
                | LinkError::Io { .. }
        )
    }

    pub(crate) fn io(context: impl Into<String>, source: io::Error) -> Self {
        LinkError::Io {
            context: context.into(),
            source,
        }
    }
}
