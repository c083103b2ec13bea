//! A pseudo-terminal pair: what stands in for a serial port here.
//!
//! [`Pty::open`] creates a pty pair in raw mode; a program that opens
//! [`Pty::path`] as a serial port talks to whoever holds the master (the
//! simulated rig, `loadrig relay`). The holder keeps its own handle on the
//! slave side open, so that the master never sees a hang-up between two
//! clients.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// A pseudo-terminal pair: its holder owns the master.
pub struct Pty {
    master: File,
    _slave: OwnedFd,
    path: PathBuf,
}

impl Pty {
    /// Create a pty pair, slave side in raw mode (no echo, no line editing).
    pub fn open() -> io::Result<Self> {
        // SAFETY: plain libc calls on descriptors we own; every return value
        // is checked, and the descriptors are wrapped in owning types at once.
        unsafe {
            let master = libc::posix_openpt(libc::O_RDWR | libc::O_NOCTTY | libc::O_NONBLOCK);
            if master < 0 {
                return Err(io::Error::last_os_error());
            }
            let master = File::from_raw_fd(master);
            let fd = master.as_raw_fd();
            if libc::grantpt(fd) != 0 || libc::unlockpt(fd) != 0 {
                return Err(io::Error::last_os_error());
            }
            let mut name = [0 as libc::c_char; 128];
            if libc::ptsname_r(fd, name.as_mut_ptr(), name.len()) != 0 {
                return Err(io::Error::last_os_error());
            }
            let cpath = std::ffi::CStr::from_ptr(name.as_ptr());
            let path = PathBuf::from(cpath.to_string_lossy().into_owned());
            let slave = libc::open(cpath.as_ptr(), libc::O_RDWR | libc::O_NOCTTY);
            if slave < 0 {
                return Err(io::Error::last_os_error());
            }
            let slave = OwnedFd::from_raw_fd(slave);
            let mut tio: libc::termios = std::mem::zeroed();
            if libc::tcgetattr(slave.as_raw_fd(), &mut tio) != 0 {
                return Err(io::Error::last_os_error());
            }
            libc::cfmakeraw(&mut tio);
            if libc::tcsetattr(slave.as_raw_fd(), libc::TCSANOW, &tio) != 0 {
                return Err(io::Error::last_os_error());
            }
            Ok(Self {
                master,
                _slave: slave,
                path,
            })
        }
    }

    /// Path of the slave side, for example `/dev/pts/3`.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Wait up to `timeout` for bytes from the client.
    pub fn wait_readable(&self, timeout: Duration) -> io::Result<bool> {
        let mut pfd = libc::pollfd {
            fd: self.master.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        let ts = libc::timespec {
            tv_sec: timeout.as_secs() as libc::time_t,
            tv_nsec: timeout.subsec_nanos() as libc::c_long,
        };
        // SAFETY: one valid pollfd, a valid timespec, no signal mask.
        let n = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if n < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                return Ok(false);
            }
            return Err(e);
        }
        Ok(n > 0 && pfd.revents & libc::POLLIN != 0)
    }
}

/// The master side, non-blocking: a read with nothing to read and a write
/// to a full pty fail with `WouldBlock` (a read with no client fails with
/// `EIO` on some systems; this pty keeps its own handle on the slave).
impl Read for Pty {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.master.read(buf)
    }
}

impl Write for Pty {
    fn write(&mut self, bytes: &[u8]) -> io::Result<usize> {
        self.master.write(bytes)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.master.flush()
    }
}
