//! An in-memory transport: a pair of byte pipes. The simulated rig runs
//! behind one in `loadrig_sim::in_process`, on a [`DeviceEnd`].

use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::transport::{DEFAULT_READ_TIMEOUT, DEFAULT_WRITE_TIMEOUT, Transport};

/// Bytes one direction of a pipe holds before writers wait (about the
/// kernel buffer of a pty).
pub const PIPE_CAPACITY: usize = 64 * 1024;

/// One direction: a bounded byte queue.
#[derive(Default)]
struct Pipe {
    state: Mutex<PipeState>,
    /// Signalled when bytes arrive or the writer closes.
    readable: Condvar,
    /// Signalled when bytes are taken or the reader closes.
    writable: Condvar,
}

#[derive(Default)]
struct PipeState {
    bytes: VecDeque<u8>,
    /// The writing end was dropped.
    writer_closed: bool,
    /// The reading end was dropped.
    reader_closed: bool,
}

impl Pipe {
    fn lock(&self) -> MutexGuard<'_, PipeState> {
        // A panic while holding the lock leaves plain bytes behind: keep going.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Take up to `buf.len()` bytes, waiting up to `timeout` for the first.
    fn read(&self, buf: &mut [u8], timeout: Duration) -> io::Result<usize> {
        let deadline = Instant::now() + timeout;
        let mut st = self.lock();
        loop {
            if !st.bytes.is_empty() {
                let n = buf.len().min(st.bytes.len());
                for (dst, src) in buf.iter_mut().zip(st.bytes.drain(..n)) {
                    *dst = src;
                }
                drop(st);
                self.writable.notify_all();
                return Ok(n);
            }
            if st.writer_closed {
                return Err(io::Error::new(
                    io::ErrorKind::BrokenPipe,
                    "the other end of the in-process pipe was closed",
                ));
            }
            let now = Instant::now();
            if now >= deadline || buf.is_empty() {
                return Ok(0);
            }
            st = self
                .readable
                .wait_timeout(st, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    /// Append all of `bytes`, waiting up to `timeout` for room.
    fn write_all(&self, bytes: &[u8], timeout: Duration) -> io::Result<()> {
        let deadline = Instant::now() + timeout;
        let mut rest = bytes;
        let mut st = self.lock();
        while !rest.is_empty() {
            if st.reader_closed {
                return Err(io::Error::new(
                    io::ErrorKind::BrokenPipe,
                    "the other end of the in-process pipe was closed",
                ));
            }
            let room = PIPE_CAPACITY.saturating_sub(st.bytes.len());
            if room > 0 {
                let n = room.min(rest.len());
                st.bytes.extend(&rest[..n]);
                rest = &rest[n..];
                self.readable.notify_all();
                continue;
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "the in-process pipe is full: its reader is not reading",
                ));
            }
            st = self
                .writable
                .wait_timeout(st, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
        Ok(())
    }

    /// Append `bytes` if they all fit now; false (nothing written) if not.
    fn try_write(&self, bytes: &[u8]) -> bool {
        let mut st = self.lock();
        if st.reader_closed || st.bytes.len() + bytes.len() > PIPE_CAPACITY {
            return false;
        }
        st.bytes.extend(bytes);
        drop(st);
        self.readable.notify_all();
        true
    }

    /// Wait up to `timeout` until bytes are readable; false on timeout.
    fn wait_readable(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        let mut st = self.lock();
        loop {
            if !st.bytes.is_empty() || st.writer_closed {
                return !st.bytes.is_empty();
            }
            let now = Instant::now();
            if now >= deadline {
                return false;
            }
            st = self
                .readable
                .wait_timeout(st, deadline - now)
                .unwrap_or_else(|p| p.into_inner())
                .0;
        }
    }

    fn close_writer(&self) {
        self.lock().writer_closed = true;
        self.readable.notify_all();
    }

    fn close_reader(&self) {
        self.lock().reader_closed = true;
        self.writable.notify_all();
    }
}

/// An in-memory byte pipe end. [`InProcessTransport::pair`] gives two ends
/// connected to each other; `loadrig_sim::in_process` gives one end with
/// the simulated rig at the other.
///
/// Dropping an end closes both directions for its peer: the peer's reads
/// fail with `BrokenPipe` once the bytes in flight are read, as a serial
/// port fails when unplugged.
pub struct InProcessTransport {
    rx: Arc<Pipe>,
    tx: Arc<Pipe>,
    name: String,
    read_timeout: Duration,
    write_timeout: Duration,
    /// Kept alive as long as this end and dropped first (the thread of a
    /// simulated device at the other end, which stops when dropped).
    held: Option<Box<dyn Send>>,
}

impl InProcessTransport {
    /// Two connected ends: bytes written to one are read from the other.
    pub fn pair() -> (InProcessTransport, InProcessTransport) {
        let a_to_b = Arc::new(Pipe::default());
        let b_to_a = Arc::new(Pipe::default());
        let a = InProcessTransport {
            rx: b_to_a.clone(),
            tx: a_to_b.clone(),
            name: "in-process pipe (end A)".into(),
            read_timeout: DEFAULT_READ_TIMEOUT,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
            held: None,
        };
        let b = InProcessTransport {
            rx: a_to_b,
            tx: b_to_a,
            name: "in-process pipe (end B)".into(),
            read_timeout: DEFAULT_READ_TIMEOUT,
            write_timeout: DEFAULT_WRITE_TIMEOUT,
            held: None,
        };
        (a, b)
    }

    /// Change the read timeout (default 1 ms).
    pub fn set_read_timeout(&mut self, timeout: Duration) {
        self.read_timeout = timeout;
    }

    /// A handle that puts bytes into this end's receive direction, as if the
    /// peer had sent them (to inject garbage or partial frames in tests).
    pub fn injector(&self) -> Injector {
        Injector {
            pipe: self.rx.clone(),
        }
    }

    /// Keeps `owner` alive as long as this end, and drops it first when
    /// this end is dropped (before the pipe closes): for the thread of a
    /// device simulated at the other end, which stops when dropped.
    pub fn hold(&mut self, owner: Box<dyn Send>) {
        self.held = Some(owner);
    }

    /// Names this end for [`Transport::describe`].
    pub fn set_description(&mut self, name: impl Into<String>) {
        self.name = name.into();
    }

    /// This end as a device's: it never closes the pipe when dropped
    /// (silence is a device's failure mode; the host's end going away is
    /// what [`DeviceEnd::peer_closed`] tells).
    pub fn into_device_end(mut self) -> DeviceEnd {
        let end = DeviceEnd {
            rx: self.rx.clone(),
            tx: self.tx.clone(),
        };
        // Replace the pipes so that Drop closes nothing shared.
        self.rx = Arc::new(Pipe::default());
        self.tx = Arc::new(Pipe::default());
        end
    }
}

impl Drop for InProcessTransport {
    fn drop(&mut self) {
        // Stop a simulator first so that it stops writing.
        self.held.take();
        self.tx.close_writer();
        self.rx.close_reader();
    }
}

impl Transport for InProcessTransport {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        self.rx.read(buf, self.read_timeout)
    }

    fn write_all(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.tx.write_all(bytes, self.write_timeout)
    }

    fn describe(&self) -> String {
        self.name.clone()
    }
}

/// Puts bytes into one end's receive direction (see
/// [`InProcessTransport::injector`]).
#[derive(Clone)]
pub struct Injector {
    pipe: Arc<Pipe>,
}

impl Injector {
    /// Queue `bytes` for the reader. Fails when the reader is gone or the
    /// pipe stays full for 50 ms.
    pub fn inject(&self, bytes: &[u8]) -> io::Result<()> {
        self.pipe.write_all(bytes, DEFAULT_WRITE_TIMEOUT)
    }
}

/// A device's end of an in-process pipe ([`InProcessTransport::into_device_end`]):
/// non-blocking reads and whole-or-nothing writes, for a device loop that
/// keeps its own time.
pub struct DeviceEnd {
    rx: Arc<Pipe>,
    tx: Arc<Pipe>,
}

impl DeviceEnd {
    /// Waits up to `timeout` for bytes from the host; false on timeout.
    pub fn wait_readable(&self, timeout: Duration) -> bool {
        self.rx.wait_readable(timeout)
    }

    /// The bytes there now, without waiting (0: none; an error once the
    /// host's end is gone).
    pub fn read_now(&self, buf: &mut [u8]) -> io::Result<usize> {
        self.rx.read(buf, Duration::ZERO)
    }

    /// Writes all of `bytes` if they fit now; false (nothing written) when
    /// the host is not reading (the pipe is full) or is gone.
    pub fn try_write(&self, bytes: &[u8]) -> bool {
        self.tx.try_write(bytes)
    }

    /// True once the host's end was dropped.
    pub fn peer_closed(&self) -> bool {
        self.rx.lock().writer_closed
    }
}
