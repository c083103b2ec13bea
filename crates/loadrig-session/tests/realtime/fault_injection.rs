//! The live session through a corrupting relay (`loadrig_link::
//! CorruptingTransport`) in front of the in-process simulated rig: bit
//! flips are counted and recorded, a badly corrupted link never gets the
//! drive enabled, and a stall of the host's frames longer than the device's
//! watchdog drops the drive and the session says so. Never a panic.
//!
//! Real time, a few seconds each: one at a time (each simulated rig keeps
//! a core busy), and each prints its figures (`--nocapture` to see them).

use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use loadrig_link::{Corruption, CorruptionHandle, Direction, Transport};
use loadrig_proto::{DriveState, fault};
use loadrig_session::gains::GainSets;
use loadrig_session::{
    Command, CommandError, ControlMode, CoreCommand, EventKind, Opener, Port, Session,
    SessionConfig, SessionEvent,
};
use loadrig_sim::SimConfig;

// Every test runs under the binary's one lock (`crate::realtime`).
use crate::realtime;

const WAIT: Duration = Duration::from_secs(5);
/// The device's watchdog period (`watchdog_ms` in configs/rig/ht04.toml).
const WATCHDOG: Duration = Duration::from_millis(50);

/// A position-PD session recording into a temporary folder.
fn start(min_loss_timeout: Duration) -> (tempfile::TempDir, Session, Receiver<SessionEvent>) {
    let dir = tempfile::tempdir().expect("temp dir");
    let gains = GainSets::shipped().expect("gains");
    let mut config = SessionConfig::new(ControlMode::PositionPd, gains);
    config.recording.log_dir = dir.path().to_path_buf();
    config.recording.options.sync_to_disk = false;
    config.connect.min_loss_timeout = min_loss_timeout;
    let mut session = Session::start(config).expect("start");
    let events = session.take_events().expect("events");
    (dir, session, events)
}

/// The in-process simulated rig (noise seed 5) behind `handle`'s corruptors.
fn connect(session: &Session, handle: &CorruptionHandle) -> Result<(), CommandError> {
    let handle = handle.clone();
    let open: Opener = Box::new(move || {
        let rig = loadrig_sim::in_process_transport(SimConfig::ht04(), 5)?;
        Ok(Box::new(handle.wrap(rig)) as Box<dyn Transport>)
    });
    session.request(
        Command::Connect(Port::Opener {
            name: "in-process rig through a corrupting relay".into(),
            open,
        }),
        WAIT,
    )
}

/// Arm, asking again while the session is not ready (telemetry and the
/// drive mode's acknowledgement arrive just after the connect).
fn arm(session: &Session, within: Duration) -> Result<(), CommandError> {
    let end = Instant::now() + within;
    loop {
        match session.request(CoreCommand::Arm, WAIT) {
            Ok(()) => return Ok(()),
            Err(e) if Instant::now() >= end => return Err(e),
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

fn decode_errors(s: &loadrig_link::LinkStats) -> u64 {
    s.crc_errors + s.cobs_errors + s.other_decode_errors
}

/// Flip about one byte in a thousand each way, armed for 4 s: the link
/// stays up, the session stays armed, the decode errors are counted (in
/// proportion to the bytes flipped towards the host) and recorded, and the
/// control thread ends cleanly.
#[test]
fn bit_flips_at_1e_3_are_counted_and_recorded_without_losing_the_link() {
    let _rt = realtime();
    const FLIP_RATE: f64 = 1e-3;
    // Tolerate a loaded test machine: this test is not about loss.
    let (_dir, session, events) = start(Duration::from_secs(2));
    let handle = CorruptionHandle::symmetric(Corruption::flips(FLIP_RATE), 11).expect("valid");
    connect(&session, &handle).expect("connect through flips at 1e-3");
    arm(&session, Duration::from_secs(3)).expect("arm through flips at 1e-3");
    let end = Instant::now() + Duration::from_secs(4);
    let mut disarmed = None;
    while Instant::now() < end {
        let s = session.snapshot();
        if !s.state.is_armed() && disarmed.is_none() {
            disarmed = Some(s.state);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    // Stop corrupting, then let the snapshot's link statistics catch up
    // so that they cover every flipped byte.
    for d in [Direction::ToDevice, Direction::ToHost] {
        handle.set(d, Corruption::none()).expect("valid");
    }
    session
        .request(CoreCommand::Disarm, WAIT)
        .expect("disarm through the relay");
    std::thread::sleep(Duration::from_millis(300));
    let s = session.snapshot();
    let link = s.link.expect("link statistics");
    let k = handle.counters();
    let errors = decode_errors(&link);
    println!(
        "flip rate {FLIP_RATE}: to host {} bytes, {} flipped; to device {} bytes, {} flipped; \
         station: {} frames ok, {errors} decode errors (crc {}, cobs {}, other {}), \
         {} telemetry missing; link losses {}",
        k.to_host.bytes_in,
        k.to_host.flipped,
        k.to_device.bytes_in,
        k.to_device.flipped,
        link.rx_frames,
        link.crc_errors,
        link.cobs_errors,
        link.other_decode_errors,
        link.telemetry_missing,
        s.counters.link_losses
    );
    assert_eq!(disarmed, None, "stayed armed for 4 s");
    assert_eq!(s.counters.link_losses, 0, "{:?}", s.last_error);
    assert!(k.to_host.flipped > 50, "{k:?}");
    // One flip spoils one frame; a flip that makes or unmakes a delimiter
    // spoils two (or merges two into one error); two flips in one frame
    // are one error.
    assert!(
        errors >= k.to_host.flipped / 3 && errors <= 2 * k.to_host.flipped,
        "{errors} decode errors for {} flipped bytes",
        k.to_host.flipped
    );
    assert!(link.telemetry_missing > 0);
    let report = session
        .shutdown()
        .expect("the control thread ended cleanly");
    let summary = report.recording.expect("recorded").expect("finished");
    let r = loadrig_record::Recording::open(&summary.path).expect("open");
    let recorded = r
        .link
        .iter()
        .map(|l| l.value.crc_errors + l.value.cobs_errors + l.value.other_errors)
        .max()
        .unwrap_or(0);
    assert!(
        recorded > 0 && recorded <= errors,
        "recorded {recorded} of {errors}"
    );
    let kinds: Vec<EventKind> = events.try_iter().map(|e| e.kind).collect();
    assert!(!kinds.contains(&EventKind::LinkLoss), "{kinds:?}");
}

/// One byte in twenty flipped each way: most frames are spoilt. Whether or
/// not the handshake gets through, the drive is never enabled: arming is
/// refused (the spoilt frames are over the session's 10 % bound), and the
/// device's telemetry never says Enabled.
#[test]
fn a_badly_corrupted_link_never_gets_the_drive_enabled() {
    let _rt = realtime();
    const FLIP_RATE: f64 = 0.05;
    let (_dir, session, events) = start(Duration::from_millis(250));
    let handle = CorruptionHandle::symmetric(Corruption::flips(FLIP_RATE), 12).expect("valid");
    let connected = connect(&session, &handle);
    let end = Instant::now() + Duration::from_secs(3);
    let mut next_arm = Instant::now();
    let mut arm_results = Vec::new();
    let mut enabled_seen = false;
    let mut armed_seen = false;
    while Instant::now() < end {
        let s = session.snapshot();
        armed_seen |= s.state.is_armed();
        enabled_seen |= s
            .latest
            .is_some_and(|l| l.telemetry.state == DriveState::Enabled);
        if Instant::now() >= next_arm {
            // Requests fail at once while not connected.
            arm_results.push(session.request(CoreCommand::Arm, Duration::from_secs(1)));
            next_arm = Instant::now() + Duration::from_millis(200);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let s = session.snapshot();
    let k = handle.counters();
    let refused: Vec<String> = arm_results
        .iter()
        .filter_map(|r| r.as_ref().err().map(|e| e.to_string()))
        .collect();
    println!(
        "flip rate {FLIP_RATE}: connect {connected:?}; to host {} bytes, {} flipped; \
         to device {} bytes, {} flipped; station: {:?}; state {:?}; {} arm attempts, {} refused, \
         first refusal: {:?}",
        k.to_host.bytes_in,
        k.to_host.flipped,
        k.to_device.bytes_in,
        k.to_device.flipped,
        s.link.map(|l| (l.rx_frames, decode_errors(&l))),
        s.state,
        arm_results.len(),
        refused.len(),
        refused.first()
    );
    assert!(
        !armed_seen,
        "the session armed on a link that spoils most frames"
    );
    assert!(!enabled_seen, "the drive was enabled");
    assert!(arm_results.iter().all(Result::is_err), "{arm_results:?}");
    if connected.is_ok() {
        // Refused for what the link does, not only for want of telemetry.
        assert!(refused.iter().any(|r| r.contains("spoilt")), "{refused:?}");
    }
    session
        .shutdown()
        .expect("the control thread ended cleanly");
    let kinds: Vec<EventKind> = events.try_iter().map(|e| e.kind).collect();
    assert!(!kinds.contains(&EventKind::Arm), "{kinds:?}");
}

/// Armed, the host's frames stop for 200 ms (a stall towards the device,
/// four watchdog periods): the device disables the drive with `WATCHDOG`
/// about one watchdog period after the last frame, its telemetry (which
/// keeps flowing) says so, and the session disarms with a fault event.
#[test]
fn a_stall_longer_than_the_watchdog_drops_the_drive_and_the_session_reports_it() {
    let _rt = realtime();
    const STALL_S: f64 = 0.2;
    let (_dir, session, events) = start(Duration::from_secs(2));
    let handle = CorruptionHandle::symmetric(Corruption::none(), 13).expect("valid");
    connect(&session, &handle).expect("connect");
    arm(&session, Duration::from_secs(3)).expect("arm");
    std::thread::sleep(Duration::from_millis(300));
    assert!(session.snapshot().state.is_armed());
    let _ = events.try_iter().count();

    let stall_at = Instant::now();
    handle
        .stall_now(Direction::ToDevice, STALL_S)
        .expect("valid");
    let mut fault_at = None;
    let mut fault_telemetry = None;
    let end = stall_at + Duration::from_secs(1);
    while Instant::now() < end && (fault_at.is_none() || fault_telemetry.is_none()) {
        for e in events.try_iter() {
            if e.kind == EventKind::Fault && fault_at.is_none() {
                fault_at = Some((e.at, e.detail));
            }
        }
        if let Some(l) = session.snapshot().latest
            && l.telemetry.state == DriveState::Fault
        {
            fault_telemetry = Some(l.telemetry);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(Duration::from_millis(300));
    let s = session.snapshot();
    let k = handle.counters();
    let (at, detail) = fault_at.expect("a fault event");
    let after = at.saturating_duration_since(stall_at);
    println!(
        "stall of {:.0} ms towards the device: fault event {:.1} ms after its start ({detail}); \
         {} host bytes stalled; state after: {:?}; last error {:?}",
        STALL_S * 1e3,
        after.as_secs_f64() * 1e3,
        k.to_device.stalled,
        s.state,
        s.last_error
    );
    let t = fault_telemetry.expect("telemetry showing the fault");
    assert_ne!(t.faults & fault::WATCHDOG, 0, "{t:?}");
    assert!(detail.contains("watchdog"), "{detail}");
    // The last frame through was at most a heartbeat period (10 ms) before
    // the stall; telemetry takes a millisecond or two; allow 50 ms for a
    // loaded machine.
    assert!(
        after >= WATCHDOG - Duration::from_millis(12) && after <= 2 * WATCHDOG,
        "the drive dropped {after:?} after the stall began"
    );
    assert!(!s.state.is_armed(), "{:?}", s.state);
    assert!(k.to_device.stalled > 0, "{k:?}");
    assert_eq!(s.counters.link_losses, 0, "telemetry kept flowing");
    session
        .shutdown()
        .expect("the control thread ended cleanly");
}
