//! The simulated rig in real time on a pseudo-terminal.
//!
//! [`Pty::open`] creates a pty pair in raw mode; any program that opens
//! [`Pty::path`] as a serial port talks to the simulated STM32. The server
//! keeps its own handle on the slave side open so that the master never
//! sees a hang-up between two clients.

use std::fs::File;
use std::io::{self, Read, Write};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::lockstep::SimRig;

/// A pseudo-terminal pair: the simulator owns the master.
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

/// Counters of a real-time run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ServeStats {
    pub bytes_in: u64,
    pub bytes_out: u64,
    /// Frames not written because the client was not reading (pty full).
    pub frames_dropped: u64,
    /// Times the process was starved for more than 5 ms and the simulated
    /// clock slipped behind the wall clock.
    pub slips: u64,
    /// Total slipped time.
    pub slipped_us: u64,
}

/// Longest the simulation may fall behind the wall clock before it stops
/// catching up and lets its clock slip instead: a burst of catch-up ticks
/// would look to the device like a host that went silent.
const MAX_CATCH_UP_US: u64 = 5_000;

/// Serve `rig` on `pty` in real time until `stop` is set.
///
/// The rig's clock follows the wall clock. Bytes from the client are read
/// as soon as they arrive and handed to the device at the present simulated
/// time. When the process is starved of CPU for more than 5 ms the
/// simulated clock slips (counted in [`ServeStats::slips`]) instead of
/// replaying the lost time in a burst.
pub fn serve(pty: &mut Pty, rig: &mut SimRig, stop: &Arc<AtomicBool>) -> io::Result<ServeStats> {
    serve_with(pty, rig, stop, |_| {})
}

/// [`serve`], calling `after_tick` with the rig after every servo tick (for
/// example to take its ground truth at telemetry instants, see
/// [`SimRig::telemetry_time_us`]). Keep it short: it runs on the real-time
/// loop.
pub fn serve_with(
    pty: &mut Pty,
    rig: &mut SimRig,
    stop: &Arc<AtomicBool>,
    mut after_tick: impl FnMut(&mut SimRig),
) -> io::Result<ServeStats> {
    let mut stats = ServeStats::default();
    let start = Instant::now();
    // Wall time (µs since start) that corresponds to the rig's clock at t0.
    let mut origin_us: u64 = 0;
    let t0_us = rig.now_us();
    let mut rx = [0u8; 4096];
    let mut tx: Vec<u8> = Vec::with_capacity(4096);
    let period_us = rig.servo_period_us();
    while !stop.load(Ordering::Relaxed) {
        let sim_us = rig.now_us() - t0_us + origin_us;
        let wall_us = start.elapsed().as_micros() as u64;
        let wait_us = (sim_us + period_us).saturating_sub(wall_us);
        if pty.wait_readable(Duration::from_micros(wait_us.min(1000)))? {
            read_client(pty, rig, &mut rx, &mut stats)?;
        }
        let wall_us = start.elapsed().as_micros() as u64;
        let sim_us = rig.now_us() - t0_us + origin_us;
        if wall_us > sim_us + MAX_CATCH_UP_US {
            let slip = wall_us - sim_us - period_us;
            origin_us += slip;
            stats.slips += 1;
            stats.slipped_us += slip;
        }
        while rig.now_us() - t0_us + origin_us + period_us <= wall_us {
            rig.step_servo();
            after_tick(rig);
            rig.drain_output_into(&mut tx);
            if !tx.is_empty() {
                write_frames(&mut pty.master, &tx, &mut stats)?;
                tx.clear();
            }
        }
    }
    Ok(stats)
}

fn read_client(
    pty: &mut Pty,
    rig: &mut SimRig,
    rx: &mut [u8],
    stats: &mut ServeStats,
) -> io::Result<()> {
    loop {
        match pty.master.read(rx) {
            Ok(0) => return Ok(()),
            Ok(n) => {
                stats.bytes_in += n as u64;
                rig.host_write(&rx[..n]);
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => return Ok(()),
            // No client has the slave open: nothing to read.
            Err(e) if e.raw_os_error() == Some(libc::EIO) => return Ok(()),
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        }
    }
}

/// Write whole frames; when the pty is full, drop the rest of the frames.
fn write_frames(master: &mut File, bytes: &[u8], stats: &mut ServeStats) -> io::Result<()> {
    let mut rest = bytes;
    while !rest.is_empty() {
        match master.write(rest) {
            Ok(n) => {
                stats.bytes_out += n as u64;
                rest = &rest[n..];
            }
            Err(e)
                if e.kind() == io::ErrorKind::WouldBlock || e.raw_os_error() == Some(libc::EIO) =>
            {
                stats.frames_dropped += rest.iter().filter(|&&b| b == 0).count() as u64;
                // Finish a partly written frame with a delimiter so the
                // client resynchronises on the next one.
                if rest.len() != bytes.len() {
                    let _ = master.write(&[0]);
                }
                return Ok(());
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
            Err(e) => return Err(e),
        }
    }
    Ok(())
}
