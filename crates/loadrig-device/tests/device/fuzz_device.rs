//! The device core fed random and mutated host frames, interleaved with
//! servo ticks: no panic, only the documented state transitions, and a
//! corrupted frame never changes what the device does. The generator and
//! the per-frame checks are loadrig-proto's fuzz driver
//! (`crates/loadrig-proto/tests/fuzzing/mod.rs`).
//!
//! 10^5 frames by default; the long run:
//! `LOADRIG_FUZZ_FRAMES=10000000 cargo test --release -p loadrig-device --test device fuzz_device -- --nocapture`

use crate::common;
use crate::fuzzing;

use common::{config, motor_config};

use std::time::Instant;

use fuzzing::{
    FuzzMessage, Fuzzer, Gen, Kind, Observer, frames_from_env, holds_intact, make_case, push_frame,
    seed_from_env,
};
use loadrig_device::{Device, DeviceStats, Inputs, MotorFeedback, Outputs};
use loadrig_proto::{
    DecodeStats, DriveState, HostFrame, HostMsg, MAX_FRAME_LEN, PROTOCOL_VERSION, encode_frame_vec,
};

fn device() -> Device {
    Device::new(config(), motor_config()).expect("a valid configuration")
}

/// A motor that answers every tick, at rest, with no load.
fn quiet_inputs() -> Inputs {
    Inputs {
        motor: Some(MotorFeedback::default()),
        ..Inputs::default()
    }
}

fn state_index(s: DriveState) -> usize {
    match s {
        DriveState::Disabled => 0,
        DriveState::Enabled => 1,
        DriveState::Fault => 2,
        DriveState::EStop => 3,
    }
}

/// The state changes one host frame may cause (docs/protocol.md, the
/// device's state machine): Enable from Disabled, Disable from Enabled,
/// ClearFault from Fault or EStop, EStop from anywhere; nothing else.
fn frame_transition_allowed(from: DriveState, to: DriveState, msg: &HostMsg) -> bool {
    use DriveState::*;
    from == to
        || match (from, to) {
            (_, EStop) => *msg == HostMsg::EStop,
            (Disabled, Enabled) => *msg == HostMsg::Enable,
            (Enabled, Disabled) => *msg == HostMsg::Disable,
            (Fault | EStop, Disabled) => *msg == HostMsg::ClearFault,
            _ => false,
        }
}

/// A servo tick may only raise a fault, from Disabled or Enabled.
fn tick_transition_allowed(from: DriveState, to: DriveState) -> bool {
    use DriveState::*;
    from == to || (matches!(from, Disabled | Enabled) && to == Fault)
}

fn same_outputs(a: &Outputs, b: &Outputs) -> bool {
    a.motor_frame == b.motor_frame
        && std::mem::discriminant(&a.motor) == std::mem::discriminant(&b.motor)
        && a.clutch_engaged == b.clutch_engaged
        && a.clutch_torque_nm.to_bits() == b.clutch_torque_nm.to_bits()
        && a.clutch_duty.to_bits() == b.clutch_duty.to_bits()
}

fn without_rx(s: DeviceStats) -> DeviceStats {
    DeviceStats {
        rx: DecodeStats::default(),
        ..s
    }
}

/// Two devices: `whole` gets the whole stream as it comes, chunk by chunk;
/// `accepted` only the frames the checker's decoder accepted, one at a
/// time, at the same instants. Both are ticked alike and must behave
/// alike: whatever was rejected changed nothing.
struct Twin {
    whole: Device,
    accepted: Device,
    now_us: u64,
    src: Gen,
    ticks: u64,
    ticks_in: [u64; 4],
    entered: [u64; 4],
    frames_to_accepted: u64,
}

impl Twin {
    fn new(seed: u64) -> Self {
        Self {
            whole: device(),
            accepted: device(),
            now_us: 0,
            src: Gen::new(seed),
            ticks: 0,
            ticks_in: [0; 4],
            entered: [0; 4],
            frames_to_accepted: 0,
        }
    }

    fn compare(&mut self, what: &str) {
        let (a, b) = (&self.whole, &self.accepted);
        assert_eq!(a.state(), b.state(), "drive state differs {what}");
        assert_eq!(a.mode(), b.mode(), "drive mode differs {what}");
        assert_eq!(a.faults(), b.faults(), "faults differ {what}");
        assert_eq!(
            without_rx(a.stats()),
            without_rx(b.stats()),
            "counters differ {what}"
        );
        let (mut x, mut y) = ([0u8; MAX_FRAME_LEN], [0u8; MAX_FRAME_LEN]);
        loop {
            let fa = self.whole.poll_transmit(&mut x).map(<[u8]>::to_vec);
            let fb = self.accepted.poll_transmit(&mut y).map(<[u8]>::to_vec);
            assert_eq!(fa, fb, "transmitted frames differ {what}");
            if fa.is_none() {
                break;
            }
        }
    }

    fn tick(&mut self) {
        // Mostly on the servo grid; now and then a stall long enough for
        // the watchdog, a reading over the trip or not a number, a silent
        // motor: the fault paths.
        self.now_us += if self.src.chance(0.0005) { 60_000 } else { 500 };
        let mut inputs = quiet_inputs();
        match self.src.below(4000) {
            0 => inputs.torque_raw_nm = 30.0,
            1 => inputs.shaft_angle_rad = f32::NAN,
            2..=5 => inputs.motor = None,
            _ => {}
        }
        let (sa, sb) = (self.whole.state(), self.accepted.state());
        let oa = self.whole.tick(self.now_us, &inputs);
        let ob = self.accepted.tick(self.now_us, &inputs);
        assert!(
            tick_transition_allowed(sa, self.whole.state()),
            "a tick took the drive from {sa:?} to {:?}",
            self.whole.state()
        );
        assert!(tick_transition_allowed(sb, self.accepted.state()));
        assert!(same_outputs(&oa, &ob), "outputs differ: {oa:?} vs {ob:?}");
        self.compare("after a tick");
        let s = self.whole.state();
        self.ticks += 1;
        self.ticks_in[state_index(s)] += 1;
        if s != sa {
            self.entered[state_index(s)] += 1;
        }
    }
}

impl Observer<HostFrame> for Twin {
    fn chunk(&mut self, bytes: &[u8], accepted: &[HostFrame], stats: &DecodeStats) {
        let before = self.whole.state();
        self.whole.receive(self.now_us, bytes);
        assert_eq!(
            self.whole.stats().rx,
            *stats,
            "the device's decoder and the checker's disagree"
        );
        for frame in accepted {
            let from = self.accepted.state();
            let bytes = encode_frame_vec(frame).expect("fits");
            self.accepted.receive(self.now_us, &bytes);
            self.frames_to_accepted += 1;
            let to = self.accepted.state();
            assert!(
                frame_transition_allowed(from, to, &frame.msg),
                "{:?} took the drive from {from:?} to {to:?}",
                frame.msg
            );
        }
        self.compare("after a chunk");
        let s = self.whole.state();
        if s != before {
            self.entered[state_index(s)] += 1;
        }
        if self.src.chance(0.4) {
            self.tick();
        }
    }
}

#[test]
fn the_device_core_survives_random_and_mutated_frames() {
    let n = frames_from_env();
    let start = Instant::now();
    let mut f = Fuzzer::<HostFrame>::new(seed_from_env(0x10AD_0003));
    let mut twin = Twin::new(0x10AD_0004);
    f.run(n, &mut twin);
    let secs = start.elapsed().as_secs_f64();
    eprintln!("{}", f.report());
    eprintln!(
        "device core: {n} frames, {} accepted, {} servo ticks in {secs:.1} s ({:.0} frames/s); \
         ticks in Disabled/Enabled/Fault/EStop {:?}, entries {:?}",
        twin.frames_to_accepted,
        twin.ticks,
        n as f64 / secs,
        twin.ticks_in,
        twin.entered,
    );
    f.assert_clean();
    if n >= 10_000 {
        // The stream drove the device through every state, and enabled it
        // many times: the comparisons above covered them all.
        assert!(
            twin.ticks_in.iter().all(|&t| t > 0),
            "not every drive state was reached: {:?}",
            twin.ticks_in
        );
        assert!(twin.entered[state_index(DriveState::Enabled)] >= 10);
    }
}

/// Corrupted frames of `Enable` (half of them) and of any other message,
/// garbage and oversize runs, after a valid handshake with a motor that
/// answers: the drive is never enabled. At the end one valid `Enable`
/// enables it, so the device could have been enabled all along.
#[test]
fn corrupted_frames_alone_never_enable_the_drive() {
    let n = frames_from_env();
    let start = Instant::now();
    let mut g = Gen::new(seed_from_env(0x10AD_0005));
    let mut dev = device();
    let mut now_us = 0;
    let tick = |dev: &mut Device, now_us: &mut u64| {
        *now_us += 500;
        dev.tick(*now_us, &quiet_inputs());
        let mut buf = [0u8; MAX_FRAME_LEN];
        while dev.poll_transmit(&mut buf).is_some() {}
    };
    for _ in 0..10 {
        tick(&mut dev, &mut now_us);
    }
    let hello = HostFrame {
        seq: 1,
        msg: HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        },
    };
    dev.receive(now_us, &encode_frame_vec(&hello).expect("fits"));
    tick(&mut dev, &mut now_us);
    let mut bytes = Vec::new();
    let mut kinds = [0u64; fuzzing::KINDS.len()];
    let (mut tail, mut prev_frame, mut redrawn) = (Vec::new(), None::<Vec<u8>>, 0u64);
    for i in 0..n {
        let kind = Kind::random_corrupted(&mut g);
        kinds[kind.index()] += 1;
        let original = if g.chance(0.5) {
            HostFrame {
                seq: 2 + i as u32,
                msg: HostMsg::Enable,
            }
        } else {
            HostFrame::random(&mut g)
        };
        // The stream must not hold a whole frame across cases either: an
        // unterminated tail ending in the one byte a deletion took off the
        // front of the next frame would give that frame back intact.
        let mut frame = Vec::new();
        push_frame(&original, &mut frame);
        loop {
            make_case(&mut g, kind, original, &mut bytes);
            let joined = [&tail[..], &bytes[..]].concat();
            if !holds_intact(&joined, &frame)
                && !prev_frame
                    .as_ref()
                    .is_some_and(|p| holds_intact(&joined, p))
            {
                break;
            }
            redrawn += 1;
        }
        prev_frame = Some(frame);
        match bytes.iter().rposition(|&b| b == 0) {
            Some(i) => tail = bytes[i + 1..].to_vec(),
            None => tail.extend_from_slice(&bytes),
        }
        if tail.len() > 2 * MAX_FRAME_LEN {
            // Past the longest frame: the decoder drops it (Oversize).
            tail.drain(..tail.len() - 2 * MAX_FRAME_LEN);
        }
        let mut rest = &bytes[..];
        while !rest.is_empty() {
            let (chunk, after) = rest.split_at(1 + g.below(rest.len()));
            rest = after;
            dev.receive(now_us, chunk);
            assert_ne!(
                dev.state(),
                DriveState::Enabled,
                "enabled by {kind:?} bytes {bytes:02x?}"
            );
            if g.chance(0.3) {
                tick(&mut dev, &mut now_us);
                assert_ne!(dev.state(), DriveState::Enabled);
            }
        }
    }
    let rx = dev.stats().rx;
    eprintln!(
        "corrupted only: {n} frames ({redrawn} redrawn: whole across cases) in {:.1} s, by kind {:?}: {:?}; state at the end {:?}",
        start.elapsed().as_secs_f64(),
        fuzzing::KINDS.map(|k| k.name()),
        kinds,
        dev.state()
    );
    eprintln!("{rx:?}");
    // The Hello, and at most one CRC collision (as in the decoder fuzz).
    assert!(rx.frames_ok <= 2, "{} frames accepted", rx.frames_ok - 1);
    assert_eq!(dev.state(), DriveState::Disabled);
    // The control: a valid Enable (after a delimiter, in case the last
    // case left a partial block) enables the drive.
    let enable = HostFrame {
        seq: 3 + n as u32,
        msg: HostMsg::Enable,
    };
    dev.receive(now_us, &[0]);
    dev.receive(now_us, &encode_frame_vec(&enable).expect("fits"));
    assert_eq!(
        dev.state(),
        DriveState::Enabled,
        "the harness cannot enable the drive"
    );
}
