//! Closed-loop runs on the simulated rig in virtual time: [`run`] plays
//! the live station's own [`SessionCore`] against a [`SimRig`] (real frames
//! both ways, the same handshake consequences, clutch, tare and arming
//! checks, one control step per telemetry frame, the rig's limits on every
//! set point), the core fed the device's clock instead of the wall clock. A
//! [`LockstepHost`] is the simulated link (characterization drives it
//! directly).

use std::sync::Arc;
use std::time::{Duration, Instant};

use loadrig_control::{Chain, ChainConfig, Internals, Target};
use loadrig_link::{LinkError, LinkStats};
use loadrig_proto::{
    Decoder, DeviceMsg, DriveState, HostFrame, HostMsg, MAX_FRAME_LEN, PROTOCOL_VERSION,
    RejectReason, Telemetry, encode_frame,
};
use loadrig_sim::{SimConfig, SimRig, Truth};

use loadrig_session::core::{
    Connected, CoreConfig, Input, LinkSink, PublishSink, RecordSink, SessionCore,
};
use loadrig_session::gains::{GainSets, ServoGainsToml};
use loadrig_session::{CommandError, ControlMode, CoreCommand, LiveSample, SessionEvent};

/// What a run needs besides the controller.
#[derive(Debug, Clone)]
pub struct RunSetup {
    /// The simulated rig.
    pub sim: SimConfig,
    /// The simulator's noise seed.
    pub seed: u64,
    /// Engage the clutch at this torque before enabling (None: uncoupled).
    pub clutch_nm: Option<f64>,
    /// Wait this long before enabling (clutch excitation, tare).
    pub settle_s: f64,
    /// Closed-loop time after enabling.
    pub duration_s: f64,
    /// Gains for the device's own servo loops, sent before enabling.
    pub servo_gains: Option<loadrig_proto::ServoGains>,
    /// The station's thread now and then late, as it is on a real PC (None:
    /// a host that answers every frame at once).
    pub host_stalls: Option<HostStalls>,
}

/// A host that is now and then late, the way a live session on a busy PC
/// is: while it is stalled the device keeps the last set point; when it
/// wakes it steps once, on the newest frame, with the whole gap as the step
/// (the session skips stale frames the same way).
///
/// [`HostStalls::measured`] draws the stalls seen in `loadrig run --sim`
/// recordings: a set point held 3-40 ms about 3 times a second
/// (the distribution: `docs/reproduction.md`, "Gains").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HostStalls {
    /// Seed of the stall draws (independent of the rig's noise seed).
    pub seed: u64,
    /// Chance that a stall starts at any one frame.
    pub per_frame_probability: f64,
    /// After a stall, step the controller once per frame missed (oldest
    /// first, their commands not sent: they are stale) before the step on
    /// the newest frame, instead of one step with the whole gap. The
    /// session does the latter; `examples/stall_policy.rs` compares the two.
    pub catch_up: bool,
}

impl HostStalls {
    /// The measured stalls, seeded.
    pub fn measured(seed: u64) -> Self {
        Self {
            seed,
            per_frame_probability: 0.003,
            catch_up: false,
        }
    }
}

/// The draws of a [`HostStalls`] (SplitMix64: small, deterministic).
struct StallDraws {
    state: u64,
    p: f64,
}

impl StallDraws {
    fn new(s: &HostStalls) -> Self {
        Self {
            state: s.seed ^ 0x9E37_79B9_7F4A_7C15,
            p: s.per_frame_probability,
        }
    }

    fn uniform(&mut self) -> f64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Frames (1 kHz: ms) the host misses from this frame on, 0 for none.
    fn stall_frames(&mut self) -> usize {
        if self.uniform() >= self.p {
            return 0;
        }
        let (kind, within) = (self.uniform(), self.uniform());
        let (lo, hi) = if kind < 0.72 {
            (3.0, 5.0)
        } else if kind < 0.92 {
            (5.0, 10.0)
        } else if kind < 0.97 {
            (10.0, 20.0)
        } else {
            (20.0, 40.0)
        };
        (lo + within * (hi - lo)) as usize
    }
}

/// One control step's worth of data.
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    /// Time since the drive was enabled.
    pub t_s: f64,
    /// The target the controller followed at this step.
    pub target: Target,
    /// The device's frame the step took.
    pub telemetry: Telemetry,
    /// The simulator's ground truth at the sensors' instant.
    pub truth: Truth,
    /// The controller's internals after the step.
    pub internals: Internals,
}

/// A whole run.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    /// One sample per control step, in order.
    pub samples: Vec<Sample>,
    /// Commands the device refused during the run.
    pub rejects: Vec<RejectReason>,
    /// Telemetry frames lost (sequence gaps).
    pub telemetry_gaps: u64,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The rig file describes no rig the simulator can build.
    #[error("the simulated rig cannot be built: {0}")]
    Rig(#[from] loadrig_sim::LockstepError),
    /// The controller's gains are not usable.
    #[error("the controller configuration is invalid: {0}")]
    Controller(#[from] loadrig_control::ConfigError),
    /// One job of a list failed (its description, and why).
    #[error("{job}")]
    Job {
        /// The job ([`Job::describe`](crate::experiments::paper::Job::describe)).
        job: String,
        /// Why it failed.
        #[source]
        source: Box<RunError>,
    },
    /// The target over time cannot be built (or a figure of the run cannot be computed).
    #[error("the target cannot be built: {0}")]
    Target(String),
    /// The simulated device went silent.
    #[error("the simulated device sent no telemetry for 10 ms")]
    NoTelemetry,
    /// The session core refused a command of the run (its arming checks included).
    #[error("the session refused to {command}: {source}")]
    Refused {
        /// The command, in words.
        command: &'static str,
        /// The core's reason.
        #[source]
        source: CommandError,
    },
    #[error(
        "the device answered the handshake with protocol {0}, the station speaks {PROTOCOL_VERSION}"
    )]
    /// The device speaks another protocol version (the one given).
    Version(u16),
    #[error(
        "the drive left the enabled state at t = {t_s:.3} s (state {state:?}, faults {faults:#06x})"
    )]
    /// The device stopped the drive during the run (a trip, a refused Enable).
    DriveLost {
        /// When, since the drive was enabled, s.
        t_s: f64,
        /// The drive's state then.
        state: DriveState,
        /// The device's fault bits then.
        faults: u16,
    },
}

/// The station's side of a lockstep run: the simulated link.
pub struct LockstepHost {
    rig: SimRig,
    seq: u32,
    rx: Decoder<DeviceMsg>,
    latest: Option<Telemetry>,
    rejects: Vec<RejectReason>,
    last_seq: Option<u32>,
    gaps: u64,
    handshake_reply: Option<loadrig_proto::HandshakeReply>,
    /// The device's bytes since the last telemetry (kept, so that the loop
    /// does not allocate per frame).
    rx_bytes: Vec<u8>,
    /// Every message of the last [`LockstepHost::next_telemetry`], in order.
    inbox: Vec<DeviceMsg>,
}

impl LockstepHost {
    /// The simulated rig of `sim` with noise `seed`, not yet connected.
    pub fn new(sim: &SimConfig, seed: u64) -> Result<Self, RunError> {
        Ok(Self {
            rig: SimRig::new(sim, seed)?,
            seq: 0,
            rx: Decoder::new(),
            latest: None,
            rejects: Vec::new(),
            last_seq: None,
            gaps: 0,
            handshake_reply: None,
            rx_bytes: Vec::with_capacity(4096),
            inbox: Vec::with_capacity(8),
        })
    }

    /// Every message of the last [`LockstepHost::next_telemetry`], in
    /// order (the acknowledgements a session core waits for among them).
    pub fn messages(&self) -> &[DeviceMsg] {
        &self.inbox
    }

    /// The messages of the latest batch other than telemetry (replies,
    /// faults), in order: what a host hands its session core beside the
    /// telemetry frame itself.
    pub fn replies(&self) -> Vec<DeviceMsg> {
        self.inbox
            .iter()
            .filter(|m| !matches!(m, DeviceMsg::Telemetry(_)))
            .copied()
            .collect()
    }

    /// The device's last handshake reply.
    pub fn handshake_reply(&self) -> Option<&loadrig_proto::HandshakeReply> {
        self.handshake_reply.as_ref()
    }

    /// The simulated rig (its device's state, its truth).
    pub fn rig(&self) -> &SimRig {
        &self.rig
    }

    /// Frame and write `msg`; its sequence number.
    pub fn send(&mut self, msg: HostMsg) -> u32 {
        self.seq = self.seq.wrapping_add(1);
        // HostFrame always fits the payload limit (a proto test checks the
        // worst case), so this cannot fail.
        let mut buf = [0u8; MAX_FRAME_LEN];
        if let Ok(bytes) = encode_frame(&HostFrame { seq: self.seq, msg }, &mut buf) {
            self.rig.host_write(bytes);
        }
        self.seq
    }

    /// Advance to the next telemetry frame.
    pub fn next_telemetry(&mut self) -> Result<Telemetry, RunError> {
        if !self.rig.run_until_telemetry(10_000) {
            return Err(RunError::NoTelemetry);
        }
        self.rx_bytes.clear();
        self.rig.drain_output_into(&mut self.rx_bytes);
        self.inbox.clear();
        let inbox = &mut self.inbox;
        self.rx.feed(&self.rx_bytes, |m| {
            if let Ok(m) = m {
                inbox.push(m);
            }
        });
        let mut fresh = None;
        for m in &self.inbox {
            match m {
                DeviceMsg::Telemetry(t) => fresh = Some(*t),
                DeviceMsg::Reject { reason, .. } => self.rejects.push(*reason),
                DeviceMsg::HelloReply(r) => self.handshake_reply = Some(*r),
                _ => {}
            }
        }
        let t = fresh.ok_or(RunError::NoTelemetry)?;
        if let Some(prev) = self.last_seq {
            self.gaps += u64::from(t.seq.wrapping_sub(prev).saturating_sub(1));
        }
        self.last_seq = Some(t.seq);
        self.latest = Some(t);
        Ok(t)
    }

    /// Handshake and wait `seconds` of device time, feeding the watchdog.
    pub fn idle(&mut self, seconds: f64) -> Result<Telemetry, RunError> {
        let frames = (seconds * 1000.0).ceil().max(1.0) as usize;
        let mut t = self.next_telemetry()?;
        for i in 0..frames {
            if i % 10 == 0 {
                self.send(HostMsg::Heartbeat {
                    host_time_us: t.time_us,
                });
            }
            t = self.next_telemetry()?;
        }
        Ok(t)
    }
}

/// The session core's world in a lockstep run: frames go to the simulated
/// rig; nothing is recorded; the last live sample is kept for the trace.
struct LockstepIo<'a> {
    host: &'a mut LockstepHost,
    live: Option<LiveSample>,
}

impl LinkSink for LockstepIo<'_> {
    fn send(&mut self, msg: HostMsg) -> Result<u32, LinkError> {
        Ok(self.host.send(msg))
    }

    fn link_stats(&mut self) -> Option<LinkStats> {
        None
    }
}

/// A lockstep run records nothing (the trace is kept instead).
impl RecordSink for LockstepIo<'_> {}

impl PublishSink for LockstepIo<'_> {
    fn event(&mut self, _event: SessionEvent) -> bool {
        true
    }

    fn live(&mut self, sample: LiveSample) -> bool {
        self.live = Some(sample);
        true
    }
}

/// The session core with the simulated link, on the device's clock.
struct Lockstep<'f> {
    core: SessionCore,
    host: LockstepHost,
    /// The run's target, handed to the core with every frame.
    target: &'f dyn Fn(f64) -> Target,
    /// Session time zero: device time 0.
    epoch: Instant,
    /// Device time of the last telemetry frame.
    now: Instant,
    /// The live sample of the last control step not yet taken.
    last_live: Option<LiveSample>,
    /// Frames since the host last sent anything (a heartbeat goes out
    /// after 10, as the live link's does when it is idle).
    idle_frames: u32,
    seq_seen: u32,
}

impl Lockstep<'_> {
    fn at(&self, time_us: u64) -> Instant {
        self.epoch + Duration::from_micros(time_us)
    }

    /// Hand `input` to the core at the present device time.
    fn feed(&mut self, input: Input<'_>) {
        let mut io = LockstepIo {
            host: &mut self.host,
            live: None,
        };
        self.core.handle(self.now, input, &mut io);
        if let Some(l) = io.live {
            self.last_live = Some(l);
        }
    }

    fn command(&mut self, command: CoreCommand) -> Result<(), RunError> {
        let name = command.name();
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        self.feed(Input::Command(command, Some(tx)));
        // Commands the device acknowledges are answered when the ack comes.
        for _ in 0..1000 {
            if let Ok(result) = rx.try_recv() {
                return result.map_err(|source| RunError::Refused {
                    command: name,
                    source,
                });
            }
            self.step(&[])?;
        }
        Err(RunError::NoTelemetry)
    }

    /// Take the next telemetry frame from the rig (and the messages that
    /// came with it: those go to the core at once); the frame.
    fn receive(&mut self) -> Result<Telemetry, RunError> {
        let t = self.host.next_telemetry()?;
        self.now = self.at(t.time_us);
        let inbox = std::mem::take(&mut self.host.inbox);
        for m in &inbox {
            if !matches!(m, DeviceMsg::Telemetry(_)) {
                self.feed(Input::Device(*m));
            }
        }
        self.host.inbox = inbox;
        Ok(t)
    }

    /// The next telemetry frame handed to the core, with `stale` (frames
    /// that queued up behind it during a stall); the frame.
    fn step(&mut self, stale: &[Telemetry]) -> Result<Telemetry, RunError> {
        let t = self.receive()?;
        let external = self.target;
        self.feed(Input::Telemetry {
            newest: t,
            stale,
            external: Some(external),
        });
        self.feed(Input::Tick);
        if self.host.seq == self.seq_seen {
            self.idle_frames += 1;
        } else {
            self.idle_frames = 0;
            self.seq_seen = self.host.seq;
        }
        if self.idle_frames >= 10 {
            self.seq_seen = self.host.send(HostMsg::Heartbeat {
                host_time_us: t.time_us,
            });
            self.idle_frames = 0;
        }
        Ok(t)
    }

    fn idle(&mut self, seconds: f64) -> Result<(), RunError> {
        let frames = (seconds * 1000.0).ceil().max(1.0) as usize;
        for _ in 0..frames {
            self.step(&[])?;
        }
        Ok(())
    }
}

/// Run `config` against the simulated rig, the target a function of the
/// time since the first armed step, through the live station's session
/// core: handshake, drive mode, clutch and servo gains, settle, tare at
/// rest, arm, then one control step per telemetry frame.
pub fn run(
    setup: &RunSetup,
    config: &ChainConfig,
    target: impl Fn(f64) -> Target,
) -> Result<Trace, RunError> {
    let chain = Chain::new(config)?;
    let mode = ControlMode::of_chain(config);
    let servo = setup.servo_gains.as_ref().map_or(
        ServoGainsToml::from_wire(&DEFAULT_SERVO),
        ServoGainsToml::from_wire,
    );
    let session = loadrig_session::SessionConfig::new(mode, GainSets::one_chain(*config, servo));
    let core_config = CoreConfig {
        mode,
        gains: session.gains,
        backoff: session.backoff,
        auto_reconnect: false,
        angle_motion: session.angle_motion,
        torque_slew_nm_per_s: session.torque_slew_nm_per_s,
        ack_timeout: session.ack_timeout,
        require_recording: false,
        catch_up: setup.host_stalls.is_some_and(|s| s.catch_up),
        external_target: true,
    };
    let epoch = Instant::now();
    let mut ls = Lockstep {
        core: SessionCore::new(epoch, core_config, *config, chain),
        host: LockstepHost::new(&setup.sim, setup.seed)?,
        target: &target,
        epoch,
        now: epoch,
        last_live: None,
        idle_frames: 0,
        seq_seen: 0,
    };
    ls.host.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION,
    });
    let first = ls.host.next_telemetry()?;
    ls.now = ls.at(first.time_us);
    let handshake = ls.host.handshake_reply.ok_or(RunError::NoTelemetry)?;
    if handshake.protocol_version != PROTOCOL_VERSION {
        return Err(RunError::Version(handshake.protocol_version));
    }
    ls.feed(Input::Connected(Connected {
        handshake,
        port: Arc::from("the lockstep rig"),
        reconnect: false,
        reply: None,
        note: String::new(),
    }));
    if let Some(clutch_nm) = setup.clutch_nm {
        ls.command(CoreCommand::SetClutch {
            engaged: true,
            torque_nm: clutch_nm,
        })?;
    }
    // Let the clutch excite and the transducer settle, then tare at rest,
    // as an operator does before a run.
    ls.idle(setup.settle_s)?;
    ls.command(CoreCommand::Tare)?;
    ls.idle(0.05)?;
    ls.last_live = None;
    ls.command(CoreCommand::Arm)?;

    let frames = (setup.duration_s * 1000.0).round() as usize;
    let mut trace = Trace {
        samples: Vec::with_capacity(frames),
        ..Trace::default()
    };
    let mut stalls = setup.host_stalls.as_ref().map(StallDraws::new);
    // Frames still to miss, the present one included.
    let mut stalled = 0usize;
    let mut missed: Vec<Telemetry> = Vec::new();
    let mut t0_us: Option<u64> = None;
    let mut internals = Internals::default();
    // The frame the arm's acknowledgement came with was the first step.
    let mut carried = ls.host.latest.filter(|_| ls.last_live.is_some());
    while trace.samples.len() < frames {
        let telemetry = if let Some(t) = carried.take() {
            t
        } else {
            if stalled == 0
                && let Some(d) = stalls.as_mut()
            {
                stalled = d.stall_frames();
            }
            if stalled > 0 {
                // Late: this frame waits in the port; the device keeps the
                // last set point.
                stalled -= 1;
                let t = ls.receive()?;
                missed.push(t);
                t
            } else {
                let t = ls.step(&missed)?;
                missed.clear();
                t
            }
        };
        let live = ls.last_live.take();
        if let Some(l) = live.filter(|l| l.target.is_some()) {
            t0_us.get_or_insert(telemetry.time_us);
            if let Some(i) = l.internals {
                internals = i;
            }
        }
        // From whole microseconds: a frame 3 s after the first is at
        // exactly 3.0 s.
        let t_s = t0_us.map_or(0.0, |t0| telemetry.time_us.saturating_sub(t0) as f64 / 1e6);
        if !ls.core.is_armed() || t0_us.is_none() {
            return Err(drive_lost(t_s, &telemetry));
        }
        trace.samples.push(Sample {
            t_s,
            target: live.and_then(|l| l.target).unwrap_or_else(|| target(t_s)),
            telemetry,
            truth: ls
                .host
                .rig()
                .truth_at_telemetry()
                .unwrap_or_else(|| ls.host.rig().truth()),
            internals,
        });
    }
    ls.feed(Input::Command(CoreCommand::Disarm, None));
    trace.rejects = std::mem::take(&mut ls.host.rejects);
    trace.telemetry_gaps = ls.host.gaps;
    Ok(trace)
}

/// The drive is no longer under control at `t_s`.
fn drive_lost(t_s: f64, t: &Telemetry) -> RunError {
    RunError::DriveLost {
        t_s,
        state: t.state,
        faults: t.faults,
    }
}

/// Servo gains for a run that names none. The core sends servo gains only
/// to a chain that uses the device's servo loops, and every such run names
/// its own (`torque_job`, replay), so these are never sent.
const DEFAULT_SERVO: loadrig_proto::ServoGains = loadrig_proto::ServoGains {
    pos_kp_per_s: 0.0,
    vel_kp_nm_s_per_rad: 0.0,
    vel_ki_nm_per_rad: 0.0,
    inertia_ff_kg_m2: 0.0,
    dither_nm: 0.0,
};
