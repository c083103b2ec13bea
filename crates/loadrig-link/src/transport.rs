//! The byte pipe under the link, and the serial-port implementation.

use std::io::{self, Read, Write};
use std::time::{Duration, Instant};

use crate::error::LinkError;

/// Default read timeout of a transport: one telemetry period at 1 kHz.
pub const DEFAULT_READ_TIMEOUT: Duration = Duration::from_millis(1);

/// Default time a write may wait for the port to accept bytes.
pub const DEFAULT_WRITE_TIMEOUT: Duration = Duration::from_millis(50);

/// A bidirectional byte pipe to the device. Synchronous: meant to be owned
/// by the one thread that runs the control loop.
pub trait Transport: Send {
    /// Read available bytes into `buf`, waiting at most the transport's short
    /// read timeout (about 1 ms) for the first one. Returns 0 on timeout; an
    /// error means the pipe is broken (port unplugged, pty closed, peer gone).
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize>;

    /// Write all of `bytes`, or fail.
    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()>;

    /// Human-readable name, for example `serial port /dev/ttyACM0 at 921600 baud`.
    fn describe(&self) -> String;
}

impl<T: Transport + ?Sized> Transport for Box<T> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        (**self).read(buf)
    }

    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        (**self).write_all(bytes)
    }

    fn describe(&self) -> String {
        (**self).describe()
    }
}

/// A serial port (a USB-serial adapter, the STM32's USB CDC port, or the
/// simulated rig's pseudo-terminal), through the `serialport` crate.
pub struct SerialTransport {
    port: Box<dyn serialport::SerialPort>,
    path: String,
    baud: u32,
    write_timeout: Duration,
}

impl SerialTransport {
    /// Open `path` at `baud` (8N1, no flow control) with the default 1 ms
    /// read timeout, in exclusive mode, and clear whatever was waiting in
    /// its input buffer.
    pub fn open(path: &str, baud: u32) -> Result<Self, LinkError> {
        let port = serialport::new(path, baud)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(DEFAULT_READ_TIMEOUT)
            .open()
            .map_err(|e| open_error(path, baud, &e))?;
        port.clear(serialport::ClearBuffer::Input)
            .map_err(|e| LinkError::OpenFailed {
                port: path.to_string(),
                baud,
                detail: format!("cannot clear its input buffer: {e}"),
            })?;
        Ok(Self {
            port,
            path: path.to_string(),
            baud,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
        })
    }

    /// Change the read timeout (the longest a [`Transport::read`] waits).
    pub fn set_read_timeout(&mut self, timeout: Duration) -> Result<(), LinkError> {
        self.port.set_timeout(timeout).map_err(|e| {
            LinkError::io(
                format!("setting the read timeout of {}", self.path),
                e.into(),
            )
        })
    }

    /// Change how long a write may wait for the port to accept bytes before
    /// it fails (default 50 ms).
    pub fn set_write_timeout(&mut self, timeout: Duration) {
        self.write_timeout = timeout;
    }

    /// The port's path.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The baud rate it was opened at.
    pub fn baud(&self) -> u32 {
        self.baud
    }
}

fn open_error(path: &str, baud: u32, e: &serialport::Error) -> LinkError {
    let port = path.to_string();
    let detail = e.to_string();
    match e.kind() {
        serialport::ErrorKind::NoDevice => LinkError::PortBusy { port, detail },
        serialport::ErrorKind::Io(io::ErrorKind::NotFound) => {
            LinkError::PortNotFound { port, detail }
        }
        serialport::ErrorKind::Io(io::ErrorKind::PermissionDenied) => {
            LinkError::PermissionDenied { port, detail }
        }
        serialport::ErrorKind::Io(io::ErrorKind::WouldBlock) => {
            LinkError::PortBusy { port, detail }
        }
        _ if !std::path::Path::new(path).exists() && cfg!(unix) => {
            LinkError::PortNotFound { port, detail }
        }
        _ => LinkError::OpenFailed { port, baud, detail },
    }
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
}

impl Transport for SerialTransport {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self.port.read(buf) {
            // A serial port never reports end of file while it is open; a
            // zero-length read after poll said "readable" is a hang-up.
            Ok(0) => Err(io::Error::new(
                io::ErrorKind::BrokenPipe,
                "the port reported end of file (hung up)",
            )),
            Ok(n) => Ok(n),
            Err(e) if is_timeout(&e) => Ok(0),
            Err(e) => Err(e),
        }
    }

    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        let deadline = Instant::now() + self.write_timeout;
        let mut rest = bytes;
        while !rest.is_empty() {
            match self.port.write(rest) {
                Ok(0) => {
                    return Err(io::Error::new(
                        io::ErrorKind::WriteZero,
                        "the port accepted no bytes",
                    ));
                }
                Ok(n) => rest = &rest[n..],
                Err(e) if is_timeout(&e) => {}
                Err(e) => return Err(e),
            }
            if !rest.is_empty() && Instant::now() >= deadline {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    format!(
                        "the port accepted no bytes for {} ms (is the device reading?)",
                        self.write_timeout.as_millis()
                    ),
                ));
            }
        }
        Ok(())
    }

    fn describe(&self) -> String {
        format!("serial port {} at {} baud", self.path, self.baud)
    }
}

/// The master side of a new pseudo-terminal: the program that opens
/// [`PtyTransport::path`] as a serial port (a station) talks to whoever
/// holds this transport (for example `loadrig relay`, which stands in for
/// the device). The pty keeps its own handle on the slave side, so that a
/// station closing and opening it again is no hang-up here.
pub struct PtyTransport {
    pty: crate::pty::Pty,
    read_timeout: Duration,
    write_timeout: Duration,
}

impl PtyTransport {
    /// Create the pty (raw mode) with the default timeouts.
    pub fn open() -> Result<Self, LinkError> {
        let pty = crate::pty::Pty::open().map_err(|e| {
            LinkError::io(
                "creating a pseudo-terminal (is /dev/ptmx available and /dev/pts mounted?)",
                e,
            )
        })?;
        Ok(Self {
            pty,
            read_timeout: DEFAULT_READ_TIMEOUT,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
        })
    }

    /// The slave side's path, for example `/dev/pts/4`: what the station opens.
    pub fn path(&self) -> &std::path::Path {
        self.pty.path()
    }

    /// Change how long a write may wait for the station to read before it
    /// fails with `TimedOut` (default 50 ms; bytes not taken are not written).
    pub fn set_write_timeout(&mut self, timeout: Duration) {
        self.write_timeout = timeout;
    }
}

impl Transport for PtyTransport {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if !self.pty.wait_readable(self.read_timeout)? {
            return Ok(0);
        }
        match self.pty.read(buf) {
            Ok(n) => Ok(n),
            Err(e) if is_timeout(&e) => Ok(0),
            // No station has the slave open: nothing to read.
            Err(e) if e.raw_os_error() == Some(libc::EIO) => Ok(0),
            Err(e) => Err(e),
        }
    }

    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        let deadline = Instant::now() + self.write_timeout;
        let mut rest = bytes;
        while !rest.is_empty() {
            match self.pty.write(rest) {
                Ok(0) => {
                    return Err(io::Error::new(
                        io::ErrorKind::WriteZero,
                        "the pseudo-terminal accepted no bytes",
                    ));
                }
                Ok(n) => rest = &rest[n..],
                Err(e) if is_timeout(&e) => {
                    if Instant::now() >= deadline {
                        return Err(io::Error::new(
                            io::ErrorKind::TimedOut,
                            format!(
                                "the pseudo-terminal stayed full for {} ms: the station is not reading",
                                self.write_timeout.as_millis()
                            ),
                        ));
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
                Err(e) => return Err(e),
            }
        }
        Ok(())
    }

    fn describe(&self) -> String {
        format!("pseudo-terminal {} (serving)", self.pty.path().display())
    }
}
