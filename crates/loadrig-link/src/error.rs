//! Every way the link can fail, each with what was wrong and what to do.

use std::io;

/// Why the link could not be opened, could not be set up, or stopped working.
#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    /// The serial port does not exist.
    #[error(
        "cannot open serial port {port}: it does not exist ({detail}); check the cable and pick a port from the list (the simulated rig is always available)"
    )]
    PortNotFound { port: String, detail: String },

    /// The user may not open the serial port.
    #[error(
        "cannot open serial port {port}: permission denied ({detail}); add your user to the group that owns the port (usually `dialout`: `sudo usermod -aG dialout $USER`, then log out and in again)"
    )]
    PermissionDenied { port: String, detail: String },

    /// Another program holds the serial port.
    #[error(
        "cannot open serial port {port}: it is busy ({detail}); close the other program using it (another station, a serial monitor, ModemManager) and try again"
    )]
    PortBusy { port: String, detail: String },

    /// Any other failure to open or configure the serial port.
    #[error(
        "cannot open serial port {port} at {baud} baud: {detail}; check that it is a serial device and that the baud rate is supported"
    )]
    OpenFailed {
        port: String,
        baud: u32,
        detail: String,
    },

    /// The simulated rig could not be started with this configuration.
    #[error(
        "cannot start the simulated rig: {detail}; fix the rig configuration (configs/rig/*.toml)"
    )]
    Simulator { detail: String },

    /// No `HelloReply` arrived in time.
    #[error(
        "no handshake reply from {port} within {timeout_ms} ms ({bytes_received} bytes received, {frames_ok} valid frames, {decode_errors} bad frames): {hint}"
    )]
    HandshakeTimeout {
        port: String,
        timeout_ms: u64,
        bytes_received: u64,
        frames_ok: u64,
        decode_errors: u64,
        hint: &'static str,
    },

    /// The device speaks another protocol version.
    #[error(
        "protocol version mismatch: this station speaks protocol version {host}, the device speaks version {device}; update the device firmware or the station so that both speak the same version"
    )]
    VersionMismatch { host: u16, device: u16 },

    /// The device's handshake states limits or rates the station cannot
    /// use (not finite, not positive, or an inverted range).
    #[error(
        "the device's handshake states an unusable {field} ({value}): it must be {requirement}; check the device firmware's configuration (the station will not control a device whose limits it cannot trust)"
    )]
    BadCapabilities {
        field: &'static str,
        value: String,
        requirement: &'static str,
    },

    /// No valid frame arrived for too long while connected.
    #[error(
        "link lost: no valid frame from the device for {silent_for_ms} ms; check the cable and that the device is powered and running, then reconnect"
    )]
    Lost { silent_for_ms: u64 },

    /// Reading or writing the transport failed (port unplugged, pty closed,
    /// peer gone).
    #[error(
        "I/O error while {context}: {source}; check that the device is still connected, then reconnect"
    )]
    Io {
        context: String,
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
    Cancelled { attempts: u32 },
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
