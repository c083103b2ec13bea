//! The fuzz driver shared by `tests/proto/fuzz_decoders.rs` (both decoders) and
//! `loadrig-device/tests/fuzz_device.rs` (the device core, which includes
//! this file by path): a seeded generator of valid, corrupted and foreign
//! frames, and a checker that feeds them to a [`Decoder`] and counts what it
//! makes of each kind.
//!
//! The stream is a sequence of cases, each one frame of some [`Kind`]
//! followed by probes (valid frames): one after a case that ends on a
//! delimiter, two after one that does not (the unterminated tail merges
//! with the first probe, which is lost: "resync within one frame"). Checked
//! for every case:
//! - a corrupted frame yields no message other than its original one (an
//!   `Ok` of anything else is an accepted corrupted frame, only possible by
//!   a CRC collision);
//! - the probe that must decode decodes to exactly itself (else a resync
//!   failure), and every valid frame decodes to exactly itself;
//! - the decoder's [`DecodeStats`] agree with the results it returned.
//!
//! `LOADRIG_FUZZ_FRAMES` sets the number of cases (default 10^5);
//! `LOADRIG_FUZZ_SEED` the seed.
#![allow(dead_code)]

use std::time::{Duration, Instant};

use loadrig_proto::{
    BoardHealth, CRC, Capabilities, DecodeError, DecodeStats, Decoder, DeviceMsg, DriveMode,
    DriveState, FirmwareVersion, HandshakeReply, HostFrame, HostMsg, MAX_FRAME_LEN,
    MAX_PAYLOAD_LEN, PROTOCOL_VERSION, RejectReason, ResetCause, ServoGains, SetPoint, Telemetry,
    WireMessage, cobs, encode_frame,
};
use proptest::prelude::RngExt;
use proptest::test_runner::{RngAlgorithm, TestRng};

/// Cases per run: `LOADRIG_FUZZ_FRAMES`, 10^5 by default.
pub fn frames_from_env() -> u64 {
    std::env::var("LOADRIG_FUZZ_FRAMES")
        .ok()
        .map(|s| {
            s.replace('_', "")
                .parse()
                .expect("LOADRIG_FUZZ_FRAMES is a number")
        })
        .unwrap_or(100_000)
}

/// `LOADRIG_FUZZ_SEED`, or `default`.
pub fn seed_from_env(default: u64) -> u64 {
    std::env::var("LOADRIG_FUZZ_SEED")
        .ok()
        .map(|s| s.parse().expect("LOADRIG_FUZZ_SEED is a number"))
        .unwrap_or(default)
}

/// A seeded random source (proptest's XorShift).
pub struct Gen {
    pub rng: TestRng,
}

impl Gen {
    pub fn new(seed: u64) -> Self {
        let mut s = [0u8; 16];
        s[..8].copy_from_slice(&seed.to_le_bytes());
        s[8..].copy_from_slice(&(seed ^ 0x9E37_79B9_7F4A_7C15).to_le_bytes());
        Self {
            rng: TestRng::from_seed(RngAlgorithm::XorShift, &s),
        }
    }

    pub fn below(&mut self, n: usize) -> usize {
        self.rng.random_range(0..n)
    }

    pub fn chance(&mut self, p: f64) -> bool {
        self.rng.random_bool(p)
    }

    pub fn byte(&mut self) -> u8 {
        self.rng.random()
    }

    pub fn nonzero_byte(&mut self) -> u8 {
        self.rng.random_range(1..=255)
    }

    /// Any f32: NaNs with any payload and sign, infinities, extremes,
    /// subnormals, any bit pattern, or an ordinary value.
    pub fn f32(&mut self) -> f32 {
        let sign = u32::from(self.rng.random::<bool>()) << 31;
        match self.below(10) {
            0 => f32::from_bits(sign | 0x7F80_0000 | (self.rng.random::<u32>() & 0x007F_FFFF | 1)),
            1 => f32::from_bits(sign | 0x7F80_0000), // ±inf
            2 => {
                const SPECIAL: [f32; 7] = [
                    0.0,
                    f32::MAX,
                    f32::MIN_POSITIVE,
                    f32::EPSILON,
                    1.0e-45, // the smallest subnormal
                    1.0e-40,
                    1.0e30,
                ];
                f32::from_bits(sign | SPECIAL[self.below(SPECIAL.len())].to_bits())
            }
            3 => f32::from_bits(self.rng.random()),
            _ => self.rng.random_range(-40.0f32..40.0),
        }
    }

    /// Integers of every magnitude, so that every varint length occurs.
    pub fn u64v(&mut self) -> u64 {
        self.rng.random::<u64>() >> self.below(64)
    }

    pub fn u32v(&mut self) -> u32 {
        self.rng.random::<u32>() >> self.below(32)
    }

    pub fn u16v(&mut self) -> u16 {
        self.rng.random::<u16>() >> self.below(16)
    }

    fn drive_mode(&mut self) -> DriveMode {
        [DriveMode::Torque, DriveMode::Velocity, DriveMode::Position][self.below(3)]
    }

    fn drive_state(&mut self) -> DriveState {
        [
            DriveState::Disabled,
            DriveState::Enabled,
            DriveState::Fault,
            DriveState::EStop,
        ][self.below(4)]
    }

    fn reset_cause(&mut self) -> ResetCause {
        use ResetCause::*;
        [
            PowerOn,
            Pin,
            Watchdog,
            Software,
            LowPower,
            Panic,
            HardFault,
            UnexpectedInterrupt,
            Unknown,
        ][self.below(9)]
    }

    fn reject_reason(&mut self) -> RejectReason {
        use RejectReason::*;
        [
            NotEnabled,
            NotDisabled,
            FaultLatched,
            WrongMode,
            NotFinite,
            OutOfRange,
            NoHandshake,
            Unsupported,
            MotorOffline,
        ][self.below(9)]
    }

    pub fn set_point(&mut self) -> SetPoint {
        match self.below(3) {
            0 => SetPoint::Torque {
                torque_nm: self.f32(),
            },
            1 => SetPoint::Velocity {
                velocity_rad_s: self.f32(),
            },
            _ => SetPoint::Position {
                angle_rad: self.f32(),
                velocity_rad_s: self.f32(),
                accel_rad_s2: self.f32(),
                torque_ff_nm: self.f32(),
            },
        }
    }

    /// A host message of any variant (tag `0..HostFrame::VARIANTS`); a
    /// `Hello` carries this protocol's version half of the time, so that a
    /// device completes the handshake now and then.
    pub fn host_msg(&mut self) -> HostMsg {
        match self.below(HostFrame::VARIANTS as usize) {
            0 => HostMsg::Hello {
                protocol_version: if self.chance(0.5) {
                    PROTOCOL_VERSION
                } else {
                    self.u16v()
                },
            },
            1 => HostMsg::Enable,
            2 => HostMsg::Disable,
            3 => HostMsg::EStop,
            4 => HostMsg::ClearFault,
            5 => HostMsg::SetDriveMode(self.drive_mode()),
            6 => HostMsg::SetPoint(self.set_point()),
            7 => HostMsg::SetServoGains(ServoGains {
                pos_kp_per_s: self.f32(),
                vel_kp_nm_s_per_rad: self.f32(),
                vel_ki_nm_per_rad: self.f32(),
                inertia_ff_kg_m2: self.f32(),
                dither_nm: self.f32(),
            }),
            8 => HostMsg::SetTelemetryRate {
                rate_hz: self.u16v(),
            },
            9 => HostMsg::TareTorque,
            10 => HostMsg::SetClutch {
                engaged: self.rng.random(),
                torque_nm: self.f32(),
            },
            11 => HostMsg::Heartbeat {
                host_time_us: self.u64v(),
            },
            _ => HostMsg::ZeroMotor,
        }
    }

    pub fn device_msg(&mut self) -> DeviceMsg {
        match self.below(DeviceMsg::VARIANTS as usize) {
            0 => DeviceMsg::HelloReply(HandshakeReply {
                protocol_version: self.u16v(),
                firmware: FirmwareVersion {
                    major: self.byte(),
                    minor: self.byte(),
                    patch: self.byte(),
                },
                device_id: self.u32v(),
                capabilities: Capabilities {
                    telemetry_rate_hz: self.u16v(),
                    max_telemetry_rate_hz: self.u16v(),
                    servo_rate_hz: self.u32v(),
                    watchdog_ms: self.u16v(),
                    torque_limit_nm: self.f32(),
                    torque_trip_nm: self.f32(),
                    angle_min_rad: self.f32(),
                    angle_max_rad: self.f32(),
                    velocity_limit_rad_s: self.f32(),
                    clutch_max_nm: self.f32(),
                    flags: self.u16v(),
                },
                board: BoardHealth {
                    reset_cause: self.reset_cause(),
                    boots: self.u32v(),
                    watchdog_resets: self.u32v(),
                    tick_overruns: self.u32v(),
                    tick_overruns_previous_boot: self.u32v(),
                    tick_cycles_max: self.u32v(),
                    tick_cycles_max_previous_boot: self.u32v(),
                },
            }),
            1 => DeviceMsg::Telemetry(Telemetry {
                time_us: self.u64v(),
                seq: self.u32v(),
                motor_angle_rad: self.f32(),
                shaft_angle_rad: self.f32(),
                motor_velocity_rad_s: self.f32(),
                shaft_velocity_rad_s: self.f32(),
                torque_nm: self.f32(),
                current_a: self.f32(),
                state: self.drive_state(),
                mode: self.drive_mode(),
                faults: self.u16v(),
                status: self.u16v(),
                last_setpoint_seq: self.u32v(),
            }),
            2 => DeviceMsg::Ack { seq: self.u32v() },
            3 => DeviceMsg::Reject {
                seq: self.u32v(),
                reason: self.reject_reason(),
            },
            4 => DeviceMsg::Fault {
                time_us: self.u64v(),
                faults: self.u16v(),
            },
            _ => DeviceMsg::HeartbeatEcho {
                seq: self.u32v(),
                host_time_us: self.u64v(),
            },
        }
    }
}

/// A top-level message the generator can make at random.
pub trait FuzzMessage: WireMessage + Copy + core::fmt::Debug {
    const NAME: &'static str;
    fn random(g: &mut Gen) -> Self;
}

impl FuzzMessage for HostFrame {
    const NAME: &'static str = "Decoder<HostFrame> (device side)";
    fn random(g: &mut Gen) -> Self {
        HostFrame {
            seq: g.u32v(),
            msg: g.host_msg(),
        }
    }
}

impl FuzzMessage for DeviceMsg {
    const NAME: &'static str = "Decoder<DeviceMsg> (host side)";
    fn random(g: &mut Gen) -> Self {
        g.device_msg()
    }
}

/// The frame of `msg`, delimiter included, appended to `out`.
pub fn push_frame<M: WireMessage>(msg: &M, out: &mut Vec<u8>) {
    let mut buf = [0u8; MAX_FRAME_LEN];
    out.extend_from_slice(encode_frame(msg, &mut buf).expect("every message fits"));
}

/// NaN-aware equality: the same frame bytes (postcard writes an f32 as its
/// exact bits).
pub fn same_message<M: WireMessage>(a: &M, b: &M) -> bool {
    let (mut x, mut y) = ([0u8; MAX_FRAME_LEN], [0u8; MAX_FRAME_LEN]);
    encode_frame(a, &mut x).expect("fits") == encode_frame(b, &mut y).expect("fits")
}

/// The postcard payload inside a valid frame (COBS undone, CRC dropped).
fn payload_of(frame: &[u8]) -> Vec<u8> {
    let mut block = frame[..frame.len() - 1].to_vec();
    let n = cobs::decode_in_place(&mut block).expect("a valid frame");
    block.truncate(n - loadrig_proto::CRC_LEN);
    block
}

/// `COBS(payload ‖ CRC-32) ‖ 0x00`, by hand (as `tests/common::frame_raw`).
pub fn push_frame_raw(payload: &[u8], out: &mut Vec<u8>) {
    let mut raw = payload.to_vec();
    raw.extend_from_slice(&CRC.checksum(payload).to_le_bytes());
    let mut enc = vec![0u8; cobs::max_encoded_len(raw.len())];
    let n = cobs::encode(&raw, &mut enc).expect("buffer sized by max_encoded_len");
    out.extend_from_slice(&enc[..n]);
    out.push(0);
}

/// The message tag of a valid frame of `M`.
pub fn tag_of<M: WireMessage>(frame: &[u8]) -> u32 {
    let p = payload_of(frame);
    let mut rest = &p[..];
    for _ in 0..M::VARINTS_BEFORE_TAG {
        rest = loadrig_proto::framing::read_varint_u32(rest)
            .expect("varint")
            .1;
    }
    loadrig_proto::framing::read_varint_u32(rest)
        .expect("tag")
        .0
}

/// What a case is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A valid frame of a random message.
    Valid,
    /// A valid frame with this many distinct bits flipped (1..=4).
    Flip(u8),
    /// 1-4 random bytes inserted into a valid frame.
    Insert,
    /// 1-4 bytes deleted from a valid frame.
    Delete,
    /// A strict prefix of a valid frame, then a 0x00.
    TruncatedTerminated,
    /// A strict prefix of a valid frame, no delimiter.
    TruncatedOpen,
    /// 1-200 random non-zero bytes, no delimiter.
    Garbage,
    /// 1-200 random bytes, about one in eight a 0x00, ending on a 0x00 or not.
    GarbageDelimited,
    /// `MAX_FRAME_LEN` to `MAX_FRAME_LEN + 499` non-zero bytes, then a 0x00
    /// (longer than any frame).
    Oversize,
    /// A valid CRC around a random postcard payload (random bytes, or a
    /// valid message's payload mutated): not corrupted on the line, so the
    /// decoder may accept it when it parses.
    RawCrc,
}

pub const KINDS: [Kind; 13] = [
    Kind::Valid,
    Kind::Flip(1),
    Kind::Flip(2),
    Kind::Flip(3),
    Kind::Flip(4),
    Kind::Insert,
    Kind::Delete,
    Kind::TruncatedTerminated,
    Kind::TruncatedOpen,
    Kind::Garbage,
    Kind::GarbageDelimited,
    Kind::Oversize,
    Kind::RawCrc,
];

impl Kind {
    pub fn index(self) -> usize {
        KINDS.iter().position(|k| *k == self).expect("listed")
    }

    pub fn name(self) -> String {
        match self {
            Kind::Flip(k) => format!("flip{k}"),
            other => format!("{other:?}"),
        }
    }

    /// Corrupted on the line: any message it yields other than its
    /// original is an accepted corrupted frame.
    pub fn corrupted(self) -> bool {
        !matches!(self, Kind::Valid | Kind::RawCrc)
    }

    /// Kinds with an original message.
    fn derived(self) -> bool {
        matches!(
            self,
            Kind::Flip(_)
                | Kind::Insert
                | Kind::Delete
                | Kind::TruncatedTerminated
                | Kind::TruncatedOpen
        )
    }

    /// A random kind: a tenth valid frames, four tenths bit flips, the rest
    /// the other corruptions and foreign frames.
    pub fn random(g: &mut Gen) -> Kind {
        match g.below(100) {
            0..10 => Kind::Valid,
            10..20 => Kind::Flip(1),
            20..30 => Kind::Flip(2),
            30..40 => Kind::Flip(3),
            40..50 => Kind::Flip(4),
            50..58 => Kind::Insert,
            58..66 => Kind::Delete,
            66..71 => Kind::TruncatedTerminated,
            71..76 => Kind::TruncatedOpen,
            76..81 => Kind::Garbage,
            81..87 => Kind::GarbageDelimited,
            87..90 => Kind::Oversize,
            _ => Kind::RawCrc,
        }
    }

    /// A random corrupted kind (no valid or foreign frames).
    pub fn random_corrupted(g: &mut Gen) -> Kind {
        loop {
            let k = Kind::random(g);
            if k.corrupted() {
                return k;
            }
        }
    }
}

/// True when the frame `good` still stands whole in `bytes`: its block
/// between delimiters (or the start), its own delimiter kept or lost at the
/// very end (where a later 0x00 would complete it). Such a "corruption" did
/// not damage it.
pub fn holds_intact(bytes: &[u8], good: &[u8]) -> bool {
    let body = &good[..good.len() - 1];
    bytes.windows(body.len()).enumerate().any(|(i, w)| {
        let end = i + body.len();
        w == body && (i == 0 || bytes[i - 1] == 0) && (end == bytes.len() || bytes[end] == 0)
    })
}

/// One generated case.
pub struct Case<M> {
    pub kind: Kind,
    /// The message the frame was made from (valid and derived kinds).
    pub original: Option<M>,
}

/// Generate a case of `kind` from `original` into `out` (cleared first).
/// A derived corruption never leaves the original frame whole (an
/// insertion of 0x00 before it, say): such cases are drawn again.
pub fn make_case<M: FuzzMessage>(g: &mut Gen, kind: Kind, original: M, out: &mut Vec<u8>) {
    let mut good = Vec::with_capacity(MAX_FRAME_LEN);
    push_frame(&original, &mut good);
    loop {
        out.clear();
        match kind {
            Kind::Valid => out.extend_from_slice(&good),
            Kind::Flip(k) => {
                out.extend_from_slice(&good);
                let bits = out.len() * 8;
                let mut chosen = [usize::MAX; 4];
                for i in 0..usize::from(k) {
                    let bit = loop {
                        let b = g.below(bits);
                        if !chosen.contains(&b) {
                            break b;
                        }
                    };
                    chosen[i] = bit;
                    out[bit / 8] ^= 1 << (bit % 8);
                }
            }
            Kind::Insert => {
                out.extend_from_slice(&good);
                for _ in 0..1 + g.below(4) {
                    let at = g.below(out.len() + 1);
                    let b = if g.chance(0.25) { 0 } else { g.byte() };
                    out.insert(at, b);
                }
            }
            Kind::Delete => {
                out.extend_from_slice(&good);
                for _ in 0..1 + g.below(4) {
                    let at = g.below(out.len());
                    out.remove(at);
                }
            }
            Kind::TruncatedTerminated | Kind::TruncatedOpen => {
                // 1..len-1 bytes of the block (the delimiter is byte len-1).
                let cut = 1 + g.below(good.len() - 2);
                out.extend_from_slice(&good[..cut]);
                if kind == Kind::TruncatedTerminated {
                    out.push(0);
                }
            }
            Kind::Garbage => {
                for _ in 0..1 + g.below(200) {
                    let b = g.nonzero_byte();
                    out.push(b);
                }
            }
            Kind::GarbageDelimited => {
                for _ in 0..1 + g.below(200) {
                    let b = if g.chance(0.125) { 0 } else { g.nonzero_byte() };
                    out.push(b);
                }
                if g.chance(0.5) {
                    out.push(0);
                }
            }
            Kind::Oversize => {
                for _ in 0..MAX_FRAME_LEN + g.below(500) {
                    let b = g.nonzero_byte();
                    out.push(b);
                }
                out.push(0);
            }
            Kind::RawCrc => {
                let payload = random_payload(g, &good);
                push_frame_raw(&payload, out);
            }
        }
        if !kind.derived() || !holds_intact(out, &good) {
            return;
        }
    }
}

/// A random postcard payload: random bytes, short or up to a little over
/// the payload limit, or the payload of a valid message mutated (bits
/// flipped, a byte replaced, cut short, extended, its tag replaced).
fn random_payload(g: &mut Gen, good: &[u8]) -> Vec<u8> {
    match g.below(4) {
        0 => (0..g.below(MAX_PAYLOAD_LEN + 9))
            .map(|_| g.byte())
            .collect(),
        1 => (0..g.below(17)).map(|_| g.byte()).collect(),
        _ => {
            let mut p = payload_of(good);
            match g.below(6) {
                0 | 1 => {
                    for _ in 0..1 + g.below(3) {
                        let bit = g.below(p.len() * 8);
                        p[bit / 8] ^= 1 << (bit % 8);
                    }
                }
                2 => {
                    let at = g.below(p.len());
                    p[at] = [0x00, 0x01, 0x02, 0x7F, 0x80, 0xFF][g.below(6)];
                }
                3 => p.truncate(g.below(p.len())),
                4 => {
                    for _ in 0..1 + g.below(8) {
                        let b = g.byte();
                        p.push(b);
                    }
                }
                _ => {
                    // A random tag: the first or second byte (after `seq`
                    // for a host frame, roughly).
                    let at = g.below(p.len().min(6));
                    p[at] = g.below(40) as u8;
                }
            }
            p
        }
    }
}

/// What the checker saw of one kind.
#[derive(Debug, Clone, Copy, Default)]
pub struct KindCounts {
    pub cases: u64,
    pub bytes: u64,
    /// Decoder counters over these cases (and the probes their unterminated
    /// tails merged with).
    pub stats: DecodeStats,
    /// `Ok` of exactly the original message (allowed).
    pub accepted_original: u64,
    /// `Ok` of any other message from a corrupted frame.
    pub accepted_corrupted: u64,
    /// Unterminated cases, each of which costs the probe after it.
    pub probes_lost: u64,
    /// The probe that had to decode did not decode to exactly itself.
    pub resync_failures: u64,
    /// Valid frames that did not decode to exactly themselves.
    pub valid_failures: u64,
    /// RawCrc frames accepted whose message re-encodes to another payload
    /// (postcard accepting a non-canonical encoding).
    pub non_canonical: u64,
}

fn stats_diff(a: &DecodeStats, b: &DecodeStats) -> DecodeStats {
    DecodeStats {
        frames_ok: a.frames_ok - b.frames_ok,
        bytes: a.bytes - b.bytes,
        oversize: a.oversize - b.oversize,
        cobs: a.cobs - b.cobs,
        crc: a.crc - b.crc,
        unknown: a.unknown - b.unknown,
        malformed: a.malformed - b.malformed,
    }
}

fn stats_add(a: &mut DecodeStats, d: &DecodeStats) {
    a.frames_ok += d.frames_ok;
    a.bytes += d.bytes;
    a.oversize += d.oversize;
    a.cobs += d.cobs;
    a.crc += d.crc;
    a.unknown += d.unknown;
    a.malformed += d.malformed;
}

/// Who else sees the stream: the device fuzz puts a `Device` here.
pub trait Observer<M> {
    /// A chunk of the stream, after the checker's decoder took it;
    /// `accepted` are the messages that decoder returned for it, `stats` its
    /// counters now.
    fn chunk(&mut self, _bytes: &[u8], _accepted: &[M], _stats: &DecodeStats) {}
}

/// Nobody else.
pub struct NoObserver;
impl<M> Observer<M> for NoObserver {}

/// The checker: one decoder fed the whole stream.
pub struct Fuzzer<M> {
    pub decoder: Decoder<M>,
    pub src: Gen,
    pub kinds: [KindCounts; KINDS.len()],
    /// Probes that had to decode.
    pub probes: KindCounts,
    /// Results returned, by kind (to check the decoder's own counters).
    results: DecodeStats,
    /// Tags seen among valid frames.
    pub tags_seen: Vec<u64>,
    results_buf: Vec<Result<M, DecodeError>>,
    accepted_buf: Vec<M>,
    bytes_buf: Vec<u8>,
    pub elapsed: Duration,
}

impl<M: FuzzMessage> Fuzzer<M> {
    pub fn new(seed: u64) -> Self {
        Self {
            decoder: Decoder::new(),
            src: Gen::new(seed),
            kinds: [KindCounts::default(); KINDS.len()],
            probes: KindCounts::default(),
            results: DecodeStats::default(),
            tags_seen: vec![0; M::VARIANTS as usize],
            results_buf: Vec::new(),
            accepted_buf: Vec::new(),
            bytes_buf: Vec::new(),
            elapsed: Duration::ZERO,
        }
    }

    /// Feed `bytes` to the decoder, byte by byte through `push` or in
    /// random chunks through `pull`; results into `self.results_buf`, every
    /// chunk to `obs`.
    fn feed(&mut self, bytes: &[u8], obs: &mut impl Observer<M>) {
        self.results_buf.clear();
        let bytewise = self.src.chance(0.25);
        let mut rest = bytes;
        while !rest.is_empty() {
            let n = if bytewise {
                1
            } else if self.src.chance(0.5) {
                rest.len()
            } else {
                1 + self.src.below(rest.len())
            };
            let (chunk, after) = rest.split_at(n);
            rest = after;
            let first = self.results_buf.len();
            if bytewise {
                if let Some(r) = self.decoder.push(chunk[0]) {
                    self.results_buf.push(r);
                }
            } else {
                let mut c = chunk;
                while let Some(r) = self.decoder.pull(&mut c) {
                    self.results_buf.push(r);
                }
                assert!(c.is_empty(), "pull left bytes unconsumed");
            }
            self.accepted_buf.clear();
            for r in &self.results_buf[first..] {
                match r {
                    Ok(m) => {
                        self.results.frames_ok += 1;
                        self.accepted_buf.push(*m);
                    }
                    Err(DecodeError::Oversize) => self.results.oversize += 1,
                    Err(DecodeError::Cobs) => self.results.cobs += 1,
                    Err(DecodeError::Crc) => self.results.crc += 1,
                    Err(DecodeError::UnknownMessage) => self.results.unknown += 1,
                    Err(DecodeError::Malformed) => self.results.malformed += 1,
                }
            }
            self.results.bytes += chunk.len() as u64;
            obs.chunk(chunk, &self.accepted_buf, self.decoder.stats());
        }
    }

    /// Feed one valid frame of `msg`; true when it decoded to exactly
    /// itself as the one result.
    fn feed_valid(&mut self, msg: &M, obs: &mut impl Observer<M>) -> bool {
        let mut bytes = std::mem::take(&mut self.bytes_buf);
        bytes.clear();
        push_frame(msg, &mut bytes);
        self.feed(&bytes, obs);
        self.bytes_buf = bytes;
        matches!(self.results_buf.as_slice(), [Ok(m)] if same_message(m, msg))
    }

    /// Run one case of `kind` and its probes.
    pub fn case(&mut self, kind: Kind, original: M, obs: &mut impl Observer<M>) {
        let mut bytes = Vec::with_capacity(2 * MAX_FRAME_LEN);
        make_case(&mut self.src, kind, original, &mut bytes);
        let before = *self.decoder.stats();
        self.feed(&bytes, obs);
        let k = kind.index();
        let counts = &mut self.kinds[k];
        counts.cases += 1;
        counts.bytes += bytes.len() as u64;
        match kind {
            Kind::Valid => {
                let ok =
                    matches!(self.results_buf.as_slice(), [Ok(m)] if same_message(m, &original));
                if ok {
                    let mut f = Vec::new();
                    push_frame(&original, &mut f);
                    self.tags_seen[tag_of::<M>(&f) as usize] += 1;
                } else {
                    counts.valid_failures += 1;
                }
            }
            Kind::RawCrc => {
                // One block: exactly one result.
                if self.results_buf.len() != 1 {
                    counts.valid_failures += 1;
                }
                if let Some(Ok(m)) = self.results_buf.first() {
                    // What was accepted is a message that frames and
                    // decodes back to itself.
                    let mut f = Vec::new();
                    push_frame(m, &mut f);
                    let (got, _) = decode_one::<M>(&f);
                    assert!(
                        matches!(got, Some(Ok(ref g)) if same_message(g, m)),
                        "accepted {m:?} does not survive a round trip"
                    );
                    let p = payload_of(&f);
                    let mut raw = bytes[..bytes.len() - 1].to_vec();
                    let n = cobs::decode_in_place(&mut raw).expect("built by hand");
                    if raw[..n - 4] != p[..] {
                        counts.non_canonical += 1;
                    }
                }
            }
            _ => {
                for m in self.results_buf.iter().flatten() {
                    if kind.derived() && same_message(m, &original) {
                        counts.accepted_original += 1;
                    } else {
                        counts.accepted_corrupted += 1;
                        eprintln!("accepted corrupted {kind:?} frame as {m:?}: {bytes:02x?}");
                    }
                }
            }
        }
        // Probes: the unterminated tail of this case merges with the first
        // one, which is lost (unless, improbably, it decodes as itself).
        let open = bytes.last().is_some_and(|&b| b != 0);
        if open {
            let p1 = M::random(&mut self.src);
            self.feed_valid(&p1, obs);
            let counts = &mut self.kinds[k];
            counts.probes_lost += 1;
            if self.results_buf.len() != 1 {
                counts.resync_failures += 1;
            }
            for r in &self.results_buf {
                if let Ok(m) = r
                    && !same_message(m, &p1)
                {
                    counts.accepted_corrupted += 1;
                    eprintln!("accepted a merged {kind:?} frame as {m:?}");
                }
            }
        }
        let after = *self.decoder.stats();
        stats_add(&mut self.kinds[k].stats, &stats_diff(&after, &before));
        let probe = M::random(&mut self.src);
        let before = *self.decoder.stats();
        let ok = self.feed_valid(&probe, obs);
        self.probes.cases += 1;
        self.probes.bytes += self.bytes_buf.len() as u64;
        stats_add(
            &mut self.probes.stats,
            &stats_diff(self.decoder.stats(), &before),
        );
        if !ok {
            self.kinds[k].resync_failures += 1;
            eprintln!(
                "no resync after a {kind:?} case {bytes:02x?}: probe {probe:?} gave {:?}",
                self.results_buf
            );
        }
    }

    /// `n` cases of random kinds from random messages.
    pub fn run(&mut self, n: u64, obs: &mut impl Observer<M>) {
        let start = Instant::now();
        for _ in 0..n {
            let kind = Kind::random(&mut self.src);
            let original = M::random(&mut self.src);
            self.case(kind, original, obs);
        }
        self.elapsed += start.elapsed();
    }

    pub fn total(&self) -> KindCounts {
        let mut t = KindCounts::default();
        for c in self.kinds.iter().chain([&self.probes]) {
            t.cases += c.cases;
            t.bytes += c.bytes;
            stats_add(&mut t.stats, &c.stats);
            t.accepted_original += c.accepted_original;
            t.accepted_corrupted += c.accepted_corrupted;
            t.probes_lost += c.probes_lost;
            t.resync_failures += c.resync_failures;
            t.valid_failures += c.valid_failures;
            t.non_canonical += c.non_canonical;
        }
        t
    }

    /// The table of counts, one row per kind.
    pub fn report(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let n: u64 = self.kinds.iter().map(|c| c.cases).sum();
        let _ = writeln!(
            s,
            "{}: {n} frames (+ {} probes), {:.1} s, {:.0} frames/s",
            M::NAME,
            self.probes.cases,
            self.elapsed.as_secs_f64(),
            n as f64 / self.elapsed.as_secs_f64().max(1e-9)
        );
        let _ = writeln!(
            s,
            "{:<20} {:>9} {:>10} {:>9} {:>8} {:>8} {:>9} {:>8} {:>9} {:>6} {:>6} {:>6} {:>6}",
            "kind",
            "frames",
            "bytes",
            "ok",
            "oversize",
            "cobs",
            "crc",
            "unknown",
            "malformed",
            "acc_or",
            "acc_cr",
            "lost",
            "resync"
        );
        let rows = KINDS
            .iter()
            .map(|k| (k.name(), self.kinds[k.index()]))
            .chain([
                ("probe".to_string(), self.probes),
                ("total".to_string(), self.total()),
            ]);
        for (name, c) in rows {
            let st = c.stats;
            let _ = writeln!(
                s,
                "{:<20} {:>9} {:>10} {:>9} {:>8} {:>8} {:>9} {:>8} {:>9} {:>6} {:>6} {:>6} {:>6}",
                name,
                c.cases,
                c.bytes,
                st.frames_ok,
                st.oversize,
                st.cobs,
                st.crc,
                st.unknown,
                st.malformed,
                c.accepted_original,
                c.accepted_corrupted,
                c.probes_lost,
                c.resync_failures
            );
        }
        let t = self.total();
        let _ = writeln!(
            s,
            "(ok: frames decoded; acc_or: a corrupted frame decoded to its own original; acc_cr: accepted corrupted frames; lost: probes lost to an unterminated case; resync: failures)\n\
             valid frames not decoded to themselves: {}; RawCrc accepted non-canonical: {}; tags seen: {:?}",
            t.valid_failures, t.non_canonical, self.tags_seen
        );
        s
    }

    /// Every check of the run; panics with the table on a failure.
    pub fn assert_clean(&self) {
        let report = self.report();
        let t = self.total();
        // The decoder's own counters match what it returned.
        assert_eq!(
            *self.decoder.stats(),
            self.results,
            "DecodeStats disagree with the results returned\n{report}"
        );
        assert_eq!(
            t.stats, self.results,
            "per-kind counts do not add up\n{report}"
        );
        assert_eq!(t.resync_failures, 0, "resync failures\n{report}");
        assert_eq!(t.valid_failures, 0, "valid frames not decoded\n{report}");
        // CRC-32 detects every error of up to 3 bits: none may be accepted.
        for k in 1..=3 {
            let c = &self.kinds[Kind::Flip(k).index()];
            assert_eq!(
                c.accepted_corrupted + c.accepted_original,
                0,
                "a {k}-bit flip was accepted\n{report}"
            );
        }
        // Elsewhere a CRC collision is possible, at about 2^-32 per
        // corrupted block: ~0.002 in 10^7 frames. Two would be a thousand
        // times that.
        assert!(
            t.accepted_corrupted <= 1,
            "{} corrupted frames accepted\n{report}",
            t.accepted_corrupted
        );
        // The generator made every variant.
        assert!(
            self.kinds[Kind::Valid.index()].cases < 20 * u64::from(M::VARIANTS)
                || self.tags_seen.iter().all(|&n| n > 0),
            "not every message variant was generated: {:?}",
            self.tags_seen
        );
    }
}

/// Decode one buffer with a fresh decoder; the first result.
pub fn decode_one<M: WireMessage>(bytes: &[u8]) -> (Option<Result<M, DecodeError>>, DecodeStats) {
    let mut d = Decoder::<M>::new();
    let mut first = None;
    d.feed(bytes, |r| {
        if first.is_none() {
            first = Some(r);
        }
    });
    (first, *d.stats())
}
