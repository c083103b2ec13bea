//! The supervised link: handshake, sequence numbers, heartbeats, loss
//! detection and statistics over any [`Transport`].

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use loadrig_proto::{
    Decoder, DeviceMsg, HandshakeReply, HostFrame, HostMsg, MAX_FRAME_LEN, PROTOCOL_VERSION,
    encode_frame,
};

use crate::error::LinkError;
use crate::stats::{LinkStats, StatsCollector};
use crate::transport::Transport;

/// Bytes taken from the transport per read.
const READ_CHUNK: usize = 4096;

/// Heartbeat echoes claiming a round trip longer than this are ignored.
const MAX_PLAUSIBLE_RTT_US: u64 = 10_000_000;

/// How [`Link::connect`] sets up and supervises the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ConnectOptions {
    /// How long to wait for the device's `HelloReply`.
    pub handshake_timeout: Duration,
    /// `Hello` is sent again at this interval until the reply comes.
    pub hello_interval: Duration,
    /// [`Link::heartbeat_if_due`] sends a heartbeat when nothing was sent
    /// for this long (the device's watchdog is 50 ms).
    pub heartbeat_period: Duration,
    /// [`Link::heartbeat_if_due`] also sends a heartbeat when the last one
    /// is older than this, even while other frames flow, so that the round
    /// trip stays measured during control (`None`: never).
    pub rtt_probe_period: Option<Duration>,
    /// The link is lost when no valid frame arrives for this many telemetry
    /// periods...
    pub loss_periods: u32,
    /// ...or for this long, whichever is longer (default 50 ms, the
    /// device's watchdog period). A floor against false alarms: USB-serial
    /// adapters batch bytes (an FTDI chip's latency timer is 16 ms by
    /// default), a loaded PC stalls threads, and the simulated rig's clock
    /// slips when it is starved of CPU. Declaring the link lost before the
    /// device's own watchdog has disabled the drive buys no safety. Set it
    /// to zero for the bare `loss_periods` rule.
    pub min_loss_timeout: Duration,
}

impl Default for ConnectOptions {
    fn default() -> Self {
        Self {
            handshake_timeout: Duration::from_secs(2),
            hello_interval: Duration::from_millis(100),
            heartbeat_period: Duration::from_millis(10),
            rtt_probe_period: Some(Duration::from_millis(100)),
            loss_periods: 5,
            min_loss_timeout: Duration::from_millis(50),
        }
    }
}

/// A connected, supervised link to the device over transport `T`.
///
/// Synchronous and owned by one thread: the control loop calls
/// [`Link::poll`] for telemetry, computes, and calls [`Link::send`] with
/// the set point, with no channel hop in between.
pub struct Link<T: Transport> {
    transport: T,
    name: String,
    options: ConnectOptions,
    decoder: Decoder<DeviceMsg>,
    rx_buf: Box<[u8; READ_CHUNK]>,
    queue: VecDeque<DeviceMsg>,
    seq: u32,
    handshake: HandshakeReply,
    telemetry_period: Duration,
    /// `SetTelemetryRate` sent and not yet acknowledged: (seq, rate).
    pending_rate: Option<(u32, u16)>,
    last_rx: Instant,
    last_tx: Instant,
    last_heartbeat: Instant,
    stats: StatsCollector,
}

impl<T: Transport> Link<T> {
    /// Handshake with the device on `transport`: send `Hello` (again every
    /// `hello_interval`) until a `HelloReply` arrives or
    /// `handshake_timeout` passes. A device of another protocol version is
    /// refused with [`LinkError::VersionMismatch`]. Frames that arrive
    /// before the reply (left over from an earlier session) are dropped;
    /// when a resent `Hello` is answered too, that second `HelloReply`
    /// comes out of [`Link::poll`] (ignore it).
    pub fn connect(
        transport: T,
        options: ConnectOptions,
    ) -> Result<(Link<T>, HandshakeReply), LinkError> {
        Self::connect_watching_estop(transport, options, None)
    }

    /// [`Link::connect`], watching `estop` while it waits for the reply:
    /// once the flag is set, `EStop` goes out at once (the device takes it
    /// before any handshake) and the wait goes on. The flag is left set for
    /// the caller to handle.
    pub fn connect_watching_estop(
        transport: T,
        options: ConnectOptions,
        estop: Option<&AtomicBool>,
    ) -> Result<(Link<T>, HandshakeReply), LinkError> {
        let mut link = Link::new(transport, options);
        let start = Instant::now();
        let deadline = start + options.handshake_timeout;
        let mut next_hello = start;
        let mut estop_sent = false;
        loop {
            if !estop_sent && estop.is_some_and(|f| f.load(Ordering::SeqCst)) {
                link.send(HostMsg::EStop)?;
                estop_sent = true;
            }
            let now = Instant::now();
            if now >= next_hello {
                link.send(HostMsg::Hello {
                    protocol_version: PROTOCOL_VERSION,
                })?;
                next_hello = now + options.hello_interval.max(Duration::from_millis(1));
            }
            link.read_once()?;
            while let Some(msg) = link.queue.pop_front() {
                if let DeviceMsg::HelloReply(reply) = msg {
                    if reply.protocol_version != PROTOCOL_VERSION {
                        return Err(LinkError::VersionMismatch {
                            host: PROTOCOL_VERSION,
                            device: reply.protocol_version,
                        });
                    }
                    check_capabilities(&reply.capabilities)?;
                    link.handshake = reply;
                    link.last_rx = Instant::now();
                    tracing::info!(
                        "connected to device {:#010x} (firmware {}.{}.{}, protocol {}) on {}, telemetry at {} Hz",
                        reply.device_id,
                        reply.firmware.major,
                        reply.firmware.minor,
                        reply.firmware.patch,
                        reply.protocol_version,
                        link.name,
                        reply.capabilities.telemetry_rate_hz
                    );
                    return Ok((link, reply));
                }
            }
            if Instant::now() >= deadline {
                let d = *link.decoder.stats();
                let hint = if d.bytes == 0 {
                    "the device sent nothing: check that it is powered, runs the loadrig firmware and is on this port"
                } else if d.frames_ok == 0 {
                    "bytes arrived but no valid frame: check the baud rate and that the device runs the loadrig firmware"
                } else {
                    "the device sends frames but does not answer Hello: update its firmware"
                };
                return Err(LinkError::HandshakeTimeout {
                    port: link.name.clone(),
                    timeout_ms: options.handshake_timeout.as_millis() as u64,
                    bytes_received: d.bytes,
                    frames_ok: d.frames_ok,
                    decode_errors: d.errors(),
                    hint,
                });
            }
        }
    }

    fn new(transport: T, options: ConnectOptions) -> Self {
        let now = Instant::now();
        let name = transport.describe();
        Self {
            transport,
            name,
            options,
            decoder: Decoder::new(),
            rx_buf: Box::new([0; READ_CHUNK]),
            queue: VecDeque::with_capacity(64),
            seq: 0,
            handshake: NO_HANDSHAKE,
            telemetry_period: period_of(loadrig_proto::DEFAULT_TELEMETRY_RATE_HZ),
            pending_rate: None,
            last_rx: now,
            last_tx: now,
            last_heartbeat: now,
            stats: StatsCollector::new(now),
        }
    }

    /// Frame `msg` with the next sequence number and write it; returns that
    /// sequence number (+1 per frame, wrapping).
    pub fn send(&mut self, msg: HostMsg) -> Result<u32, LinkError> {
        let seq = self.seq.wrapping_add(1);
        let mut buf = [0u8; MAX_FRAME_LEN];
        let frame = encode_frame(&HostFrame { seq, msg }, &mut buf)?;
        self.transport
            .write_all(frame)
            .map_err(|e| LinkError::io(format!("writing to {}", self.name), e))?;
        let now = Instant::now();
        self.seq = seq;
        self.last_tx = now;
        self.stats.tx_frames += 1;
        self.stats.tx_bytes += frame.len() as u64;
        self.stats.tx_rate.record(now);
        match msg {
            HostMsg::Heartbeat { .. } => self.last_heartbeat = now,
            HostMsg::SetTelemetryRate { rate_hz } => self.pending_rate = Some((seq, rate_hz)),
            _ => {}
        }
        Ok(seq)
    }

    /// The next message from the device, or `None` when nothing arrived
    /// within the transport's read timeout (about 1 ms). Messages decoded
    /// from one read are queued and returned one per call; the transport is
    /// read only when the queue is empty.
    ///
    /// Returns [`LinkError::Lost`] while no valid frame has arrived for
    /// [`Link::loss_timeout`] (not latched: frames arriving again end it),
    /// and [`LinkError::Io`] when the transport fails.
    pub fn poll(&mut self) -> Result<Option<DeviceMsg>, LinkError> {
        if let Some(m) = self.queue.pop_front() {
            return Ok(Some(m));
        }
        // Silence is proven only up to the start of a read that found
        // nothing: a stall of this thread after that read must not count.
        let read_started = Instant::now();
        self.read_once()?;
        if let Some(m) = self.queue.pop_front() {
            return Ok(Some(m));
        }
        if read_started.saturating_duration_since(self.last_rx) > self.loss_timeout() {
            return Err(LinkError::Lost {
                silent_for_ms: self.last_rx.elapsed().as_millis() as u64,
            });
        }
        Ok(None)
    }

    /// Messages already decoded and queued, that the next polls return
    /// without reading the transport. After a stall the queue holds a
    /// backlog: a control loop should step on the newest telemetry only
    /// (answering each stale frame sends a burst the device may not queue).
    pub fn pending(&self) -> usize {
        self.queue.len()
    }

    /// [`Link::poll`] until a message arrives or `timeout` passes.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<DeviceMsg>, LinkError> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(m) = self.poll()? {
                return Ok(Some(m));
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
        }
    }

    /// Send a `Heartbeat` when nothing was sent for a heartbeat period, or
    /// when the last heartbeat is older than the RTT probe period; true when
    /// one was sent. Call it once per loop iteration with the present time.
    pub fn heartbeat_if_due(&mut self, now: Instant) -> Result<bool, LinkError> {
        let idle = now.saturating_duration_since(self.last_tx) >= self.options.heartbeat_period;
        let probe = self
            .options
            .rtt_probe_period
            .is_some_and(|p| now.saturating_duration_since(self.last_heartbeat) >= p);
        if !(idle || probe) {
            return Ok(false);
        }
        self.send_heartbeat()?;
        Ok(true)
    }

    /// Send a `Heartbeat` stamped with the present host time now; returns
    /// its sequence number.
    pub fn send_heartbeat(&mut self) -> Result<u32, LinkError> {
        let host_time_us = self.host_time_us(Instant::now());
        self.send(HostMsg::Heartbeat { host_time_us })
    }

    /// Record how long one control step took (telemetry in to set point
    /// out); summarised in [`LinkStats::control_step_ms`].
    pub fn record_control_step(&mut self, latency: Duration) {
        self.stats.control_step_us.push(latency.as_secs_f64() * 1e6);
    }

    /// A snapshot of the statistics.
    pub fn stats(&self) -> LinkStats {
        let now = Instant::now();
        let s = &self.stats;
        let d = *self.decoder.stats();
        LinkStats {
            uptime: now.saturating_duration_since(s.epoch),
            rx_frames_per_s: s.rx_rate.rate(now),
            tx_frames_per_s: s.tx_rate.rate(now),
            telemetry_per_s: s.telemetry_rate.rate(now),
            rx_bytes: d.bytes,
            tx_bytes: s.tx_bytes,
            rx_frames: d.frames_ok,
            tx_frames: s.tx_frames,
            telemetry_frames: s.telemetry_frames,
            crc_errors: d.crc,
            cobs_errors: d.cobs,
            other_decode_errors: d.oversize + d.unknown + d.malformed,
            decode: d,
            telemetry_seq_gaps: s.seq_gaps,
            telemetry_missing: s.missing,
            telemetry_period: self.telemetry_period,
            rtt_ms: s.rtt_us.summary(1000.0),
            telemetry_jitter_host_ms: s.jitter_host_us.summary(1000.0),
            telemetry_jitter_device_ms: s.jitter_device_us.summary(1000.0),
            control_step_ms: s.control_step_us.summary(1000.0),
            since_last_rx: now.saturating_duration_since(self.last_rx),
        }
    }

    /// The device's handshake reply.
    pub fn handshake(&self) -> &HandshakeReply {
        &self.handshake
    }

    /// The nominal telemetry period: from the handshake, updated when the
    /// device acknowledges a `SetTelemetryRate`.
    pub fn telemetry_period(&self) -> Duration {
        self.telemetry_period
    }

    /// No valid frame for this long is a lost link:
    /// max(`loss_periods` × telemetry period, `min_loss_timeout`).
    pub fn loss_timeout(&self) -> Duration {
        (self.telemetry_period * self.options.loss_periods).max(self.options.min_loss_timeout)
    }

    /// The options it was connected with.
    pub fn options(&self) -> &ConnectOptions {
        &self.options
    }

    /// Sequence number of the last frame sent (0 before any).
    pub fn last_seq(&self) -> u32 {
        self.seq
    }

    /// Microseconds from the link's creation to `t`: the clock of
    /// `Heartbeat::host_time_us`.
    pub fn host_time_us(&self, t: Instant) -> u64 {
        t.saturating_duration_since(self.stats.epoch).as_micros() as u64
    }

    /// The transport's description, for example `serial port /dev/pts/3 at 921600 baud`.
    pub fn describe(&self) -> &str {
        &self.name
    }

    /// The transport under the link.
    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// The transport under the link, mutable; bytes read or written
    /// through it bypass the link's framing and statistics.
    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Give the transport back (to reconnect on it).
    pub fn into_transport(self) -> T {
        self.transport
    }

    /// One transport read; decode, account and queue what arrived.
    fn read_once(&mut self) -> Result<(), LinkError> {
        let n = self
            .transport
            .read(&mut self.rx_buf[..])
            .map_err(|e| LinkError::io(format!("reading from {}", self.name), e))?;
        if n == 0 {
            return Ok(());
        }
        let now = Instant::now();
        let end = n.min(READ_CHUNK);
        let mut pos = 0;
        while pos < end {
            let mut rest = &self.rx_buf[pos..end];
            let Some(result) = self.decoder.pull(&mut rest) else {
                break;
            };
            pos = end - rest.len();
            match result {
                Ok(msg) => {
                    self.account(now, &msg);
                    self.queue.push_back(msg);
                }
                Err(e) => tracing::debug!("dropped a frame from {}: {e}", self.name),
            }
        }
        Ok(())
    }

    fn account(&mut self, now: Instant, msg: &DeviceMsg) {
        self.last_rx = now;
        self.stats.rx_rate.record(now);
        match *msg {
            DeviceMsg::Telemetry(t) => {
                self.stats
                    .telemetry(now, t.time_us, t.seq, self.telemetry_period);
            }
            DeviceMsg::HeartbeatEcho { host_time_us, .. } => {
                let now_us = self.host_time_us(now);
                if let Some(rtt) = now_us.checked_sub(host_time_us)
                    && rtt < MAX_PLAUSIBLE_RTT_US
                {
                    self.stats.rtt_us.push(rtt as f64);
                }
            }
            DeviceMsg::HelloReply(r) => {
                // The device restarts its telemetry grid on every Hello.
                self.telemetry_period = period_of(r.capabilities.telemetry_rate_hz);
                self.stats.last_telemetry = None;
            }
            DeviceMsg::Ack { seq } => {
                if let Some((pending, rate)) = self.pending_rate
                    && pending == seq
                {
                    self.telemetry_period = period_of(rate);
                    self.pending_rate = None;
                    self.stats.last_telemetry = None;
                }
            }
            DeviceMsg::Reject { seq, .. } => {
                if self.pending_rate.is_some_and(|(pending, _)| pending == seq) {
                    self.pending_rate = None;
                }
            }
            DeviceMsg::Fault { .. } => {}
        }
    }
}

/// Stands in for the reply during the handshake; a `Link` is only handed
/// out after the real one replaced it.
const NO_HANDSHAKE: HandshakeReply = HandshakeReply {
    protocol_version: 0,
    firmware: loadrig_proto::FirmwareVersion {
        major: 0,
        minor: 0,
        patch: 0,
    },
    device_id: 0,
    capabilities: loadrig_proto::Capabilities {
        telemetry_rate_hz: loadrig_proto::DEFAULT_TELEMETRY_RATE_HZ,
        max_telemetry_rate_hz: loadrig_proto::DEFAULT_TELEMETRY_RATE_HZ,
        servo_rate_hz: 0,
        watchdog_ms: loadrig_proto::DEFAULT_WATCHDOG_MS,
        torque_limit_nm: 0.0,
        torque_trip_nm: 0.0,
        angle_min_rad: 0.0,
        angle_max_rad: 0.0,
        velocity_limit_rad_s: 0.0,
        clutch_max_nm: 0.0,
        flags: 0,
    },
    board: loadrig_proto::BoardHealth::POWER_ON,
};

fn period_of(rate_hz: u16) -> Duration {
    Duration::from_micros(1_000_000 / u64::from(rate_hz.max(1)))
}

/// Refuse a handshake whose limits the station would clamp with or check
/// against: a NaN or an inverted range there would make `f32::clamp` panic
/// or a limit check pass everything.
pub fn check_capabilities(c: &loadrig_proto::Capabilities) -> Result<(), LinkError> {
    let bad = |field: &'static str, value: String, requirement: &'static str| {
        Err(LinkError::BadCapabilities {
            field,
            value,
            requirement,
        })
    };
    let positive = [
        ("torque_limit_nm", c.torque_limit_nm),
        ("torque_trip_nm", c.torque_trip_nm),
        ("velocity_limit_rad_s", c.velocity_limit_rad_s),
    ];
    for (field, v) in positive {
        if !(v.is_finite() && v > 0.0) {
            return bad(field, v.to_string(), "a finite positive number");
        }
    }
    if !(c.clutch_max_nm.is_finite() && c.clutch_max_nm >= 0.0) {
        return bad(
            "clutch_max_nm",
            c.clutch_max_nm.to_string(),
            "a finite number, not negative",
        );
    }
    if !(c.angle_min_rad.is_finite()
        && c.angle_max_rad.is_finite()
        && c.angle_min_rad < c.angle_max_rad)
    {
        return bad(
            "angle range",
            format!("[{}, {}] rad", c.angle_min_rad, c.angle_max_rad),
            "finite with its minimum below its maximum",
        );
    }
    if c.telemetry_rate_hz == 0 || c.watchdog_ms == 0 || c.servo_rate_hz == 0 {
        return bad(
            "rate or watchdog",
            format!(
                "telemetry {} Hz, servo {} Hz, watchdog {} ms",
                c.telemetry_rate_hz, c.servo_rate_hz, c.watchdog_ms
            ),
            "non-zero",
        );
    }
    Ok(())
}
