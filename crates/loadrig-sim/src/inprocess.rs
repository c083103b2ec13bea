//! The simulated rig in real time on its own thread, behind an in-process
//! pipe ([`loadrig_link::InProcessTransport`]): the whole stack without a pty.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use loadrig_link::{DeviceEnd, InProcessTransport, LinkError};

use crate::config::SimConfig;
use crate::lockstep::SimRig;

/// [`in_process`] without its control: the transport only.
pub fn in_process_transport(config: SimConfig, seed: u64) -> Result<InProcessTransport, LinkError> {
    in_process(config, seed).map(|(transport, _)| transport)
}

/// The simulated rig, in real time on its own thread, at the other end of
/// an in-process pipe. The rig is advanced to the wall clock as
/// [`serve`](crate::serve) does on a pty; host bytes reach it as soon as
/// they are written. With it, a [`SimControl`] to silence it and read its
/// counters.
///
/// Dropping the transport stops the thread.
pub fn in_process(
    config: SimConfig,
    seed: u64,
) -> Result<(InProcessTransport, SimControl), LinkError> {
    let rig = SimRig::new(&config, seed).map_err(|e| LinkError::Simulator {
        detail: e.to_string(),
    })?;
    let (mut host, device) = InProcessTransport::pair();
    let control = SimControl {
        inner: Arc::new(SimShared::default()),
    };
    let thread_control = control.clone();
    let end = device.into_device_end();
    let thread = std::thread::Builder::new()
        .name("loadrig-sim-inprocess".into())
        .spawn(move || run_sim(rig, &end, thread_control))
        .map_err(|e| LinkError::Simulator {
            detail: format!("cannot spawn its thread: {e}"),
        })?;
    host.set_description(format!("in-process simulated rig (seed {seed})"));
    host.hold(Box::new(SimThread {
        control: control.clone(),
        thread: Some(thread),
    }));
    Ok((host, control))
}

#[derive(Default)]
struct SimShared {
    /// Set by the host's drop: the thread exits.
    exit: AtomicBool,
    /// Set by [`SimControl::stop`]: the device goes silent.
    silent: AtomicBool,
    bytes_in: AtomicU64,
    bytes_out: AtomicU64,
    frames_dropped: AtomicU64,
    slips: AtomicU64,
    slipped_us: AtomicU64,
}

/// Controls the simulated rig behind an [`in_process`] transport.
#[derive(Clone)]
pub struct SimControl {
    inner: Arc<SimShared>,
}

/// Counters of the in-process simulated rig.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SimCounters {
    /// Bytes the host wrote to the device.
    pub bytes_in: u64,
    /// Bytes the device sent to the host.
    pub bytes_out: u64,
    /// Frames not delivered because the host was not reading (pipe full).
    pub frames_dropped: u64,
    /// Times the thread was starved for more than 5 ms and the simulated
    /// clock slipped behind the wall clock.
    pub slips: u64,
    /// Total slipped time.
    pub slipped_us: u64,
}

impl SimControl {
    /// Stop the simulated device: it stops reading and sending at once, as
    /// a hung firmware would, but the pipe stays open (the host sees
    /// silence, not a broken pipe).
    pub fn stop(&self) {
        self.inner.silent.store(true, Ordering::SeqCst);
    }

    /// True until [`SimControl::stop`] or the transport's drop.
    pub fn is_running(&self) -> bool {
        !self.inner.silent.load(Ordering::SeqCst) && !self.inner.exit.load(Ordering::SeqCst)
    }

    /// The rig's counters so far.
    pub fn counters(&self) -> SimCounters {
        SimCounters {
            bytes_in: self.inner.bytes_in.load(Ordering::Relaxed),
            bytes_out: self.inner.bytes_out.load(Ordering::Relaxed),
            frames_dropped: self.inner.frames_dropped.load(Ordering::Relaxed),
            slips: self.inner.slips.load(Ordering::Relaxed),
            slipped_us: self.inner.slipped_us.load(Ordering::Relaxed),
        }
    }
}

struct SimThread {
    control: SimControl,
    thread: Option<JoinHandle<()>>,
}

impl Drop for SimThread {
    fn drop(&mut self) {
        self.control.inner.exit.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            // The thread wakes at least every millisecond.
            let _ = t.join();
        }
    }
}

/// Longest the simulation may fall behind the wall clock before its clock
/// slips instead of catching up in a burst (as [`serve`](crate::serve) does).
const MAX_CATCH_UP_US: u64 = 5_000;

/// The real-time loop, as [`serve`](crate::serve) runs it on a pty.
fn run_sim(mut rig: SimRig, end: &DeviceEnd, control: SimControl) {
    let shared = &control.inner;
    let start = Instant::now();
    // Wall time (µs since start) that corresponds to the rig's clock at t0.
    let mut origin_us: u64 = 0;
    let t0_us = rig.now_us();
    let period_us = rig.servo_period_us().max(1);
    let mut buf = vec![0u8; 4096];
    let mut out: Vec<u8> = Vec::with_capacity(4096);
    while !shared.exit.load(Ordering::Relaxed) && !end.peer_closed() {
        if shared.silent.load(Ordering::Relaxed) {
            // A hung device's UART still takes bytes off the wire: discard
            // them so that the host never sees back-pressure.
            if end.wait_readable(Duration::from_millis(1)) {
                while let Ok(n) = end.read_now(&mut buf) {
                    if n == 0 {
                        break;
                    }
                }
            }
            continue;
        }
        let sim_us = rig.now_us() - t0_us + origin_us;
        let wall_us = start.elapsed().as_micros() as u64;
        let wait_us = (sim_us + period_us).saturating_sub(wall_us);
        if end.wait_readable(Duration::from_micros(wait_us.min(1000))) {
            loop {
                match end.read_now(&mut buf) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        shared.bytes_in.fetch_add(n as u64, Ordering::Relaxed);
                        rig.host_write(&buf[..n]);
                    }
                }
            }
        }
        let wall_us = start.elapsed().as_micros() as u64;
        let sim_us = rig.now_us() - t0_us + origin_us;
        if wall_us > sim_us + MAX_CATCH_UP_US {
            let slip = wall_us - sim_us - period_us;
            origin_us += slip;
            shared.slips.fetch_add(1, Ordering::Relaxed);
            shared.slipped_us.fetch_add(slip, Ordering::Relaxed);
        }
        while rig.now_us() - t0_us + origin_us + period_us <= wall_us {
            rig.step_servo();
            rig.drain_output_into(&mut out);
            if !out.is_empty() {
                if end.try_write(&out) {
                    shared
                        .bytes_out
                        .fetch_add(out.len() as u64, Ordering::Relaxed);
                } else {
                    let frames = out.iter().filter(|&&b| b == 0).count() as u64;
                    shared.frames_dropped.fetch_add(frames, Ordering::Relaxed);
                }
                out.clear();
            }
        }
    }
}
