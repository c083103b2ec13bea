//! Closed-loop runs on the simulated rig in virtual time.
//!
//! A [`LockstepHost`] plays the station against a [`SimRig`]: real frames
//! both ways, one control step per telemetry frame, exactly the path the
//! live session takes, with the device clock instead of the wall clock.

use loadrig_control::{Chain, ChainConfig, Controller, Internals, Target};
use loadrig_proto::{
    Decoder, DeviceMsg, DriveState, HostFrame, HostMsg, MAX_FRAME_LEN, PROTOCOL_VERSION,
    RejectReason, Telemetry, encode_frame,
};
use loadrig_sim::{SimConfig, SimRig, Truth};

use crate::control_io;

/// What a run needs besides the controller.
#[derive(Debug, Clone)]
pub struct RunSetup {
    pub sim: SimConfig,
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

/// A host that is now and then late, the way the live session is on this
/// machine: while it is stalled the device keeps the last set point; when
/// it wakes it steps once, on the newest frame, with the whole gap as the
/// step (the session skips stale frames the same way).
///
/// The defaults are what `loadrig run --sim` recordings showed on the 2-core
/// VM this project is developed on (72 s armed over ten torque runs: a set
/// point held for 3 ms or more about 3 times a second; of those 72 % for
/// 3-4 ms, 20 % for 5-9 ms, 5 % for 10-19 ms, 3 % for 20-39 ms).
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
    pub target: Target,
    pub telemetry: Telemetry,
    pub truth: Truth,
    pub internals: Internals,
}

/// A whole run.
#[derive(Debug, Clone, Default)]
pub struct Trace {
    pub samples: Vec<Sample>,
    /// Commands the device refused during the run.
    pub rejects: Vec<RejectReason>,
    /// Telemetry frames lost (sequence gaps).
    pub telemetry_gaps: u64,
}

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("the simulated rig cannot be built: {0}")]
    Rig(#[from] loadrig_sim::LockstepError),
    #[error("the controller configuration is invalid: {0}")]
    Controller(#[from] loadrig_control::ConfigError),
    #[error("{job}")]
    Job {
        job: String,
        #[source]
        source: Box<RunError>,
    },
    #[error("the target cannot be built: {0}")]
    Target(String),
    #[error("the simulated device sent no telemetry for 10 ms")]
    NoTelemetry,
    #[error(
        "the device answered the handshake with protocol {0}, the station speaks {PROTOCOL_VERSION}"
    )]
    Version(u16),
    #[error(
        "the drive left the enabled state at t = {t_s:.3} s (state {state:?}, faults {faults:#06x})"
    )]
    DriveLost {
        t_s: f64,
        state: DriveState,
        faults: u16,
    },
}

/// The station's side of a lockstep run.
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
}

impl LockstepHost {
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
        })
    }

    /// The device's last handshake reply.
    pub fn handshake_reply(&self) -> Option<&loadrig_proto::HandshakeReply> {
        self.handshake_reply.as_ref()
    }

    pub fn rig(&self) -> &SimRig {
        &self.rig
    }

    pub fn send(&mut self, msg: HostMsg) {
        self.seq = self.seq.wrapping_add(1);
        // HostFrame always fits the payload limit (a proto test checks the
        // worst case), so this cannot fail.
        let mut buf = [0u8; MAX_FRAME_LEN];
        if let Ok(bytes) = encode_frame(&HostFrame { seq: self.seq, msg }, &mut buf) {
            self.rig.host_write(bytes);
        }
    }

    /// Advance to the next telemetry frame.
    pub fn next_telemetry(&mut self) -> Result<Telemetry, RunError> {
        if !self.rig.run_until_telemetry(10_000) {
            return Err(RunError::NoTelemetry);
        }
        self.rx_bytes.clear();
        self.rig.drain_output_into(&mut self.rx_bytes);
        let mut fresh = None;
        let mut hello = None;
        let rejects = &mut self.rejects;
        self.rx.feed(&self.rx_bytes, |m| match m {
            Ok(DeviceMsg::Telemetry(t)) => fresh = Some(t),
            Ok(DeviceMsg::Reject { reason, .. }) => rejects.push(reason),
            Ok(DeviceMsg::HelloReply(r)) => hello = Some(r),
            _ => {}
        });
        self.handshake_reply = hello.or(self.handshake_reply);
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

/// Run `config` against the simulated rig, the target a function of the
/// time since enabling.
pub fn run(
    setup: &RunSetup,
    config: &ChainConfig,
    target: impl Fn(f64) -> Target,
) -> Result<Trace, RunError> {
    let mut chain = Chain::new(config)?;
    let mut host = LockstepHost::new(&setup.sim, setup.seed)?;
    host.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION,
    });
    host.next_telemetry()?;
    if let Some(v) = host.handshake_reply.map(|r| r.protocol_version)
        && v != PROTOCOL_VERSION
    {
        return Err(RunError::Version(v));
    }
    host.send(HostMsg::SetDriveMode(control_io::drive_mode(
        chain.drive_kind(),
    )));
    if let Some(clutch_nm) = setup.clutch_nm {
        host.send(HostMsg::SetClutch {
            engaged: true,
            torque_nm: clutch_nm as f32,
        });
    }
    if let Some(g) = setup.servo_gains {
        host.send(HostMsg::SetServoGains(g));
    }
    // Let the clutch excite and the transducer settle, then tare at rest,
    // as an operator does before a run.
    host.idle(setup.settle_s)?;
    host.send(HostMsg::TareTorque);
    host.idle(0.05)?;
    host.send(HostMsg::Enable);
    let first = host.next_telemetry()?;
    let t0_s = first.time_us as f64 * 1e-6;
    chain.reset(&control_io::measurement(&first));

    let frames = (setup.duration_s * 1000.0).round() as usize;
    let mut trace = Trace {
        samples: Vec::with_capacity(frames),
        ..Trace::default()
    };
    let mut telemetry = first;
    let mut prev_time_s = t0_s - 1e-3;
    let mut stalls = setup.host_stalls.as_ref().map(StallDraws::new);
    // Frames still to miss, the present one included.
    let mut stalled = 0usize;
    let catch_up = setup.host_stalls.is_some_and(|s| s.catch_up);
    let mut missed: Vec<Telemetry> = Vec::new();
    for _ in 0..frames {
        let m = control_io::measurement(&telemetry);
        let t_s = m.time_s - t0_s;
        if telemetry.state != DriveState::Enabled {
            return Err(RunError::DriveLost {
                t_s,
                state: telemetry.state,
                faults: telemetry.faults,
            });
        }
        let tgt = target(t_s);
        if stalled == 0
            && let Some(d) = stalls.as_mut()
        {
            stalled = d.stall_frames();
        }
        if stalled > 0 {
            // Late: this frame waits in the port; the device keeps the
            // last set point.
            stalled -= 1;
            if catch_up {
                missed.push(telemetry);
            }
        } else {
            for old in missed.drain(..) {
                let mo = control_io::measurement(&old);
                let dt_s = mo.time_s - prev_time_s;
                prev_time_s = mo.time_s;
                let _stale = chain.step(&mo, &target(mo.time_s - t0_s), dt_s);
            }
            let dt_s = m.time_s - prev_time_s;
            prev_time_s = m.time_s;
            let cmd = chain.step(&m, &tgt, dt_s);
            host.send(HostMsg::SetPoint(control_io::setpoint(&cmd)));
        }
        trace.samples.push(Sample {
            t_s,
            target: tgt,
            telemetry,
            truth: host
                .rig()
                .truth_at_telemetry()
                .unwrap_or_else(|| host.rig().truth()),
            internals: chain.internals(),
        });
        telemetry = host.next_telemetry()?;
    }
    host.send(HostMsg::Disable);
    trace.rejects = std::mem::take(&mut host.rejects);
    trace.telemetry_gaps = host.gaps;
    Ok(trace)
}
