//! The simulated rig in real time on a pseudo-terminal
//! ([`loadrig_link::pty::Pty`]): any program that opens the pty's path as a
//! serial port talks to the simulated STM32.

use std::io::{self, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

pub use loadrig_link::pty::Pty;

use crate::lockstep::SimRig;

/// Counters of a real-time run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ServeStats {
    /// Bytes read from the client (host to device).
    pub bytes_in: u64,
    /// Bytes written to the client (device to host).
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
                write_frames(pty, &tx, &mut stats)?;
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
        match pty.read(rx) {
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
fn write_frames(master: &mut Pty, bytes: &[u8], stats: &mut ServeStats) -> io::Result<()> {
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
