//! The station's safety rules against the real device core behind an
//! in-process pipe, with a filter between them that drops or holds chosen
//! host frames (what a bad cable, a lost frame or a late ack does).
//!
//! Real threads and real time (the session runtime has no injected clock
//! yet): the tests are short and run one at a time.
// Unsafe here only for a resource limit set in a child process before exec.
#![allow(unsafe_code)]

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use loadrig_device::{Device, DeviceConfig, Inputs, MotorFeedback};
use loadrig_link::{InProcessTransport, Transport};
use loadrig_proto::{
    Decoder, DriveState, HostFrame, HostMsg, MAX_FRAME_LEN, PROTOCOL_VERSION, SetPoint, capability,
    encode_frame, encode_frame_vec, fault,
};
use loadrig_session::gains::GainSets;
use loadrig_session::{
    Command, ControlMode, CoreCommand, EventKind, Opener, Port, Session, SessionConfig,
    SessionEvent, SessionState,
};
use loadrig_sim::{Physics, SimConfig};

// Every test runs under the binary's one lock (`crate::realtime`).
use crate::realtime;

/// The simulated HT04 rig's firmware settings (configs/rig/ht04.toml), but
/// reporting itself as hardware, so that the station treats it as a bench.
fn device_config() -> DeviceConfig {
    let sim = SimConfig::ht04();
    let kt_nm_per_a = Physics::new(&sim.rig, 0).torque_constant_nm_per_a();
    let mut c = sim.device_config(kt_nm_per_a);
    c.flags &= !capability::SIMULATED;
    c
}

/// What the filter does to host frames on their way to the device.
#[derive(Debug, Default)]
struct Policy {
    /// Drop this many more `EStop` frames.
    drop_estops: u32,
    /// Hold each `ClearFault` this long before passing it on.
    hold_clear_fault: Option<Duration>,
    /// Drop every host frame until then (a stall of the host).
    drop_all_until: Option<Instant>,
    /// Drop every set point.
    drop_setpoints: bool,
    /// Pass set points on in another drive mode (what a host and a device
    /// that disagree would exchange).
    wrong_mode_setpoints: bool,
}

/// The device core in real time on its own thread behind a pipe.
struct FakeRig {
    policy: Arc<Mutex<Policy>>,
    state: Arc<Mutex<(DriveState, u16)>>,
    /// Host frames that reached the device core, by kind.
    delivered: Arc<Mutex<Vec<&'static str>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

fn kind(msg: &HostMsg) -> &'static str {
    match msg {
        HostMsg::EStop => "estop",
        HostMsg::ClearFault => "clear_fault",
        HostMsg::SetPoint(_) => "setpoint",
        HostMsg::Enable => "enable",
        HostMsg::Disable => "disable",
        HostMsg::Hello { .. } => "hello",
        HostMsg::Heartbeat { .. } => "heartbeat",
        _ => "other",
    }
}

impl FakeRig {
    /// A rig whose device has been left with `preset` applied (e.g. a
    /// watchdog trip) and an opener for the station's end of the pipe.
    fn start(preset: impl FnOnce(&mut Device, &mut u64) + Send + 'static) -> (FakeRig, Opener) {
        let (host_end, mut dev_end) = InProcessTransport::pair();
        dev_end.set_read_timeout(Duration::from_millis(1));
        let policy = Arc::new(Mutex::new(Policy::default()));
        let state = Arc::new(Mutex::new((DriveState::Disabled, 0u16)));
        let delivered = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let (p, st, dl, sp) = (
            policy.clone(),
            state.clone(),
            delivered.clone(),
            stop.clone(),
        );
        let motor = SimConfig::ht04().board_config().motor;
        let thread = std::thread::spawn(move || {
            let Ok(mut dev) = Device::new(device_config(), motor) else {
                return;
            };
            let inputs = Inputs {
                motor: Some(MotorFeedback::default()),
                ..Inputs::default()
            };
            let mut now_us = 0u64;
            preset(&mut dev, &mut now_us);
            let start = Instant::now();
            let offset_us = now_us;
            let mut decoder = Decoder::<HostFrame>::new();
            let mut held: VecDeque<(Instant, HostFrame)> = VecDeque::new();
            let mut buf = [0u8; 512];
            let mut out = [0u8; MAX_FRAME_LEN];
            while !sp.load(Ordering::SeqCst) {
                let n = match dev_end.read(&mut buf) {
                    Ok(n) => n,
                    Err(e) if e.kind() == std::io::ErrorKind::TimedOut => 0,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => 0,
                    Err(_) => return,
                };
                let now_real_us = offset_us + start.elapsed().as_micros() as u64;
                let mut frames = Vec::new();
                decoder.feed(&buf[..n], |r| {
                    if let Ok(f) = r {
                        frames.push(f);
                    }
                });
                let mut pass = Vec::new();
                {
                    let mut pol = p.lock().unwrap_or_else(|e| e.into_inner());
                    let stalled = pol.drop_all_until.is_some_and(|t| Instant::now() < t);
                    for f in frames.into_iter().filter(|_| !stalled) {
                        match f.msg {
                            HostMsg::EStop if pol.drop_estops > 0 => pol.drop_estops -= 1,
                            HostMsg::SetPoint(_) if pol.drop_setpoints => {}
                            HostMsg::SetPoint(sp) if pol.wrong_mode_setpoints => {
                                let other = match sp {
                                    SetPoint::Torque { .. } => SetPoint::Velocity {
                                        velocity_rad_s: 0.0,
                                    },
                                    _ => SetPoint::Torque { torque_nm: 0.0 },
                                };
                                pass.push(HostFrame {
                                    seq: f.seq,
                                    msg: HostMsg::SetPoint(other),
                                });
                            }
                            HostMsg::ClearFault if pol.hold_clear_fault.is_some() => {
                                let hold = pol.hold_clear_fault.unwrap_or_default();
                                held.push_back((Instant::now() + hold, f));
                            }
                            _ => pass.push(f),
                        }
                    }
                }
                while held.front().is_some_and(|(at, _)| *at <= Instant::now()) {
                    if let Some((_, f)) = held.pop_front() {
                        pass.push(f);
                    }
                }
                for f in pass {
                    dl.lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .push(kind(&f.msg));
                    if let Ok(bytes) = encode_frame(&f, &mut out) {
                        dev.receive(now_real_us, bytes);
                    }
                }
                while now_us + 500 <= now_real_us {
                    now_us += 500;
                    dev.tick(now_us, &inputs);
                }
                // The state first: a write fails once the station has
                // closed its end, and the test still looks at the device.
                *st.lock().unwrap_or_else(|e| e.into_inner()) = (dev.state(), dev.faults());
                let mut wire = Vec::new();
                while let Some(frame) = dev.poll_transmit(&mut out) {
                    wire.extend_from_slice(frame);
                }
                if !wire.is_empty() && dev_end.write_all(&wire).is_err() {
                    return;
                }
            }
        });
        let slot = Mutex::new(Some(host_end));
        let open: Opener = Box::new(move || {
            let t = slot
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .take()
                .ok_or_else(|| loadrig_link::LinkError::PortNotFound {
                    port: "the fake rig's pipe".into(),
                    detail: "already taken: a fake rig serves one connection".into(),
                })?;
            Ok(Box::new(t) as Box<dyn Transport>)
        });
        (
            FakeRig {
                policy,
                state,
                delivered,
                stop,
                thread: Some(thread),
            },
            open,
        )
    }

    fn policy(&self) -> MutexGuard<'_, Policy> {
        self.policy.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn device(&self) -> (DriveState, u16) {
        *self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn delivered(&self, what: &str) -> usize {
        self.delivered
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .iter()
            .filter(|k| **k == what)
            .count()
    }
}

impl Drop for FakeRig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn session(mode: ControlMode, dir: &std::path::Path) -> Session {
    let gains = GainSets::shipped().expect("shipped gains parse");
    let mut config = SessionConfig::new(mode, gains);
    config.recording.log_dir = dir.to_path_buf();
    config.recording.options.sync_to_disk = false;
    Session::start(config).expect("session starts")
}

const WAIT: Duration = Duration::from_secs(5);

fn connect(s: &Session, open: Opener) {
    s.request(
        Command::Connect(Port::Opener {
            name: "fake rig".into(),
            open,
        }),
        WAIT,
    )
    .expect("connects to the fake rig");
}

/// Poll `f` until it is true or `within` passes.
fn eventually(within: Duration, mut f: impl FnMut() -> bool) -> bool {
    let until = Instant::now() + within;
    while Instant::now() < until {
        if f() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    f()
}

fn events_of(rx: &std::sync::mpsc::Receiver<SessionEvent>) -> Vec<SessionEvent> {
    rx.try_iter().collect()
}

#[test]
fn an_estop_that_is_lost_is_sent_again_until_the_device_shows_it() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (rig, open) = FakeRig::start(|_, _| {});
    let s = session(ControlMode::PositionPd, dir.path());
    connect(&s, open);
    rig.policy().drop_estops = 3;
    s.estop();
    assert!(
        eventually(Duration::from_secs(1), || rig.device().0
            == DriveState::EStop),
        "the device never got the e-stop: {:?}",
        rig.device()
    );
    assert!(eventually(Duration::from_secs(2), || s
        .snapshot()
        .estop_confirmed));
    let snap = s.snapshot();
    assert!(snap.estop_latched);
    assert!(
        snap.counters.estop_resends >= 3,
        "{} resends",
        snap.counters.estop_resends
    );
    assert_eq!(snap.state, SessionState::Faulted);
    s.shutdown().expect("shutdown");
}

#[test]
fn a_late_clear_fault_ack_does_not_undo_an_estop() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (rig, open) = FakeRig::start(|_, _| {});
    let mut s = session(ControlMode::PositionPd, dir.path());
    let events = s.take_events().expect("events");
    connect(&s, open);
    // A first e-stop, confirmed.
    s.estop();
    assert!(eventually(Duration::from_secs(1), || s
        .snapshot()
        .estop_confirmed));
    // The operator clears it; the ClearFault is slow to reach the device,
    // and the operator e-stops again meanwhile; that e-stop is lost.
    rig.policy().hold_clear_fault = Some(Duration::from_millis(60));
    s.send(CoreCommand::ClearFault).expect("queued");
    std::thread::sleep(Duration::from_millis(10));
    rig.policy().drop_estops = 1;
    s.estop();
    // The ClearFault reaches the device and is acked after the e-stop.
    assert!(eventually(Duration::from_secs(1), || rig
        .delivered("clear_fault")
        == 1));
    std::thread::sleep(Duration::from_millis(200));
    let snap = s.snapshot();
    assert!(snap.estop_latched, "the late ack undid the e-stop latch");
    assert_eq!(
        rig.device().0,
        DriveState::EStop,
        "the device must end e-stopped"
    );
    assert!(snap.estop_confirmed);
    let cleared = events_of(&events)
        .iter()
        .filter(|e| e.kind == EventKind::FaultCleared)
        .count();
    assert_eq!(cleared, 0, "no 'cleared' event for a void ClearFault");
    s.shutdown().expect("shutdown");
}

#[test]
fn a_watchdog_trip_found_at_connect_waits_for_the_operator() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    // Before the station connects, a previous host enabled the drive and
    // went silent: the device's watchdog tripped.
    let (rig, open) = FakeRig::start(|dev, now_us| {
        let mut seq = 0;
        let mut send = |dev: &mut Device, now_us: u64, msg: HostMsg| {
            seq += 1;
            if let Ok(b) = encode_frame_vec(&HostFrame { seq, msg }) {
                dev.receive(now_us, &b);
            }
        };
        let inputs = Inputs {
            motor: Some(MotorFeedback::default()),
            ..Inputs::default()
        };
        dev.tick(500, &inputs);
        send(
            dev,
            500,
            HostMsg::Hello {
                protocol_version: PROTOCOL_VERSION,
            },
        );
        send(dev, 500, HostMsg::Enable);
        for k in 2..200 {
            dev.tick(k * 500, &inputs);
            while dev.poll_transmit(&mut [0u8; MAX_FRAME_LEN]).is_some() {}
        }
        *now_us = 200 * 500;
    });
    assert!(
        eventually(Duration::from_secs(2), || rig.device().1 & fault::WATCHDOG
            != 0),
        "preset: the watchdog tripped"
    );
    let s = session(ControlMode::PositionPd, dir.path());
    connect(&s, open);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        rig.delivered("clear_fault"),
        0,
        "cleared without the operator"
    );
    assert_ne!(rig.device().1 & fault::WATCHDOG, 0);
    assert_eq!(s.snapshot().state, SessionState::Faulted);
    s.request(CoreCommand::ClearFault, WAIT)
        .expect("the operator clears it");
    assert!(eventually(Duration::from_secs(2), || s.snapshot().state
        == SessionState::Connected { armed: false }));
    s.shutdown().expect("shutdown");
}

/// A PD position session connected to a fresh fake rig and armed.
fn armed_on_a_fake_rig(
    dir: &std::path::Path,
) -> (FakeRig, Session, std::sync::mpsc::Receiver<SessionEvent>) {
    let (rig, open) = FakeRig::start(|_, _| {});
    let mut s = session(ControlMode::PositionPd, dir);
    let events = s.take_events().expect("events");
    connect(&s, open);
    std::thread::sleep(Duration::from_millis(100));
    s.request(CoreCommand::Arm, WAIT).expect("arms");
    std::thread::sleep(Duration::from_millis(50));
    (rig, s, events)
}

#[test]
fn set_points_that_do_not_arrive_show_as_the_device_holding() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (rig, s, events) = armed_on_a_fake_rig(dir.path());
    assert!(!s.snapshot().device_holding);
    rig.policy().drop_setpoints = true;
    assert!(
        eventually(Duration::from_secs(2), || s.snapshot().device_holding),
        "the window would show ARMED while the device holds on its own"
    );
    assert!(
        events_of(&events)
            .iter()
            .any(|e| e.detail.contains("SETPOINT_STALE"))
    );
    rig.policy().drop_setpoints = false;
    assert!(eventually(Duration::from_secs(2), || !s
        .snapshot()
        .device_holding));
    assert!(s.snapshot().state.is_armed());
    s.shutdown().expect("shutdown");
}

#[test]
fn a_refused_set_point_disarms() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (rig, s, events) = armed_on_a_fake_rig(dir.path());
    assert!(s.snapshot().state.is_armed());
    rig.policy().wrong_mode_setpoints = true;
    assert!(
        eventually(Duration::from_secs(2), || !s.snapshot().state.is_armed()),
        "still armed while the device refuses every set point"
    );
    let snap = s.snapshot();
    assert!(snap.counters.setpoint_rejects >= 1);
    assert!(
        snap.last_error
            .as_deref()
            .is_some_and(|e| e.contains("WrongMode")),
        "{:?}",
        snap.last_error
    );
    assert!(
        events_of(&events)
            .iter()
            .any(|e| e.kind == EventKind::Disarm)
    );
    assert!(eventually(Duration::from_secs(2), || rig.device().0
        == DriveState::Disabled));
    s.shutdown().expect("shutdown");
}

/// The file-size limit the child process below runs under, bytes.
const FSIZE_LIMIT_BYTES: u64 = 48 * 1024;

/// A recording that fails while armed (here: the process's file-size limit,
/// as a full disk would) is reported at once and disarms; arming is refused
/// until a recording works again. Runs in a child process of this test
/// binary, because the limit applies to the whole process.
#[cfg(target_os = "linux")]
#[test]
fn a_recording_that_fails_while_armed_disarms() {
    use std::os::unix::process::CommandExt;
    if std::env::var_os("LOADRIG_FSIZE_CHILD").is_some() {
        recording_fails_while_armed();
        return;
    }
    let _rt = realtime();
    let exe = std::env::current_exe().expect("the test binary's path");
    let mut child = std::process::Command::new(exe);
    child
        .args([
            "--exact",
            "safety::a_recording_that_fails_while_armed_disarms",
            "--nocapture",
        ])
        .env("LOADRIG_FSIZE_CHILD", "1");
    // SAFETY: between fork and exec only async-signal-safe calls (setrlimit,
    // signal) on the child's own process.
    unsafe {
        child.pre_exec(|| {
            let limit = libc::rlimit {
                rlim_cur: FSIZE_LIMIT_BYTES,
                rlim_max: FSIZE_LIMIT_BYTES,
            };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &limit) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            // A write past the limit then fails with EFBIG instead of
            // killing the process with SIGXFSZ.
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            Ok(())
        });
    }
    let out = child.output().expect("the child test runs");
    let text =
        String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "child failed:\n{text}");
    assert!(
        text.contains("1 passed"),
        "the child did not run the scenario:\n{text}"
    );
}

#[cfg(target_os = "linux")]
fn recording_fails_while_armed() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (_rig, s, events) = armed_on_a_fake_rig(dir.path());
    assert!(s.snapshot().state.is_armed());
    assert!(
        eventually(Duration::from_secs(10), || !s.snapshot().state.is_armed()),
        "still armed with a recording that cannot be written: {:?}",
        s.snapshot().recording
    );
    let snap = s.snapshot();
    let e = snap
        .recording
        .error
        .expect("the recording's error is shown");
    assert!(e.contains("recording stopped"), "{e}");
    assert!(
        events_of(&events)
            .iter()
            .any(|e| e.kind == EventKind::Disarm && e.detail.contains("unrecorded"))
    );
    match s.request(CoreCommand::Arm, WAIT) {
        Err(loadrig_session::CommandError::NotReady { reason }) => {
            assert!(reason.contains("not being recorded"), "{reason}")
        }
        other => panic!("arming without a recording: {other:?}"),
    }
    let _ = s.shutdown();
}

#[test]
fn a_panic_of_the_control_thread_estops_the_drive_and_says_so() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (rig, s, _events) = armed_on_a_fake_rig(dir.path());
    assert!(s.snapshot().state.is_armed());
    assert!(s.is_running());
    s.send(Command::InjectPanic).expect("queued");
    assert!(
        eventually(Duration::from_secs(2), || rig.device().0
            == DriveState::EStop),
        "the drive was left to the watchdog: {:?}; the session says {:?}; delivered e-stops {}",
        rig.device(),
        s.snapshot().last_error,
        rig.delivered("estop")
    );
    assert!(eventually(Duration::from_secs(2), || !s.is_running()));
    let snap = s.snapshot();
    assert!(snap.control_failed);
    assert!(!snap.state.is_armed());
    let e = snap.last_error.expect("the window is told");
    assert!(
        e.contains("control thread failed") && e.contains("e-stop"),
        "{e}"
    );
    assert!(
        !s.estop(),
        "an e-stop after the failure must not claim it was sent"
    );
    // The recording was finished as at a shutdown.
    let report = s.shutdown();
    assert!(report.is_ok(), "{report:?}");
}

#[test]
fn servo_gains_the_device_refuses_are_neither_shown_nor_recorded() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (_rig, open) = FakeRig::start(|_, _| {});
    let s = session(ControlMode::PositionPd, dir.path());
    connect(&s, open);
    let before = s.snapshot().servo_gains;
    let mut bad = before;
    bad.vel_ki_nm_per_rad = -1.0;
    match s.request(
        CoreCommand::SetGains(Box::new(loadrig_session::GainUpdate {
            chain: None,
            device_servo: Some(bad),
        })),
        WAIT,
    ) {
        Err(loadrig_session::CommandError::Rejected { reason, .. }) => {
            assert_eq!(reason, loadrig_proto::RejectReason::OutOfRange)
        }
        other => panic!("negative gains were not refused: {other:?}"),
    }
    assert_eq!(
        s.snapshot().servo_gains,
        before,
        "shown before the device took them"
    );
    let mut good = before;
    good.vel_ki_nm_per_rad = before.vel_ki_nm_per_rad + 1.0;
    s.request(
        CoreCommand::SetGains(Box::new(loadrig_session::GainUpdate {
            chain: None,
            device_servo: Some(good),
        })),
        WAIT,
    )
    .expect("accepted");
    assert!(
        eventually(Duration::from_secs(2), || s.snapshot().servo_gains == good),
        "the accepted gains are shown"
    );
    let path = s.recording_path();
    s.shutdown().expect("shutdown");
    let r = loadrig_record::Recording::open(&path).expect("the recording opens");
    let recorded: Vec<f64> = r
        .gains
        .iter()
        .filter(|g| g.value.controller == "device_servo")
        .filter_map(|g| g.value.gains["vel_ki_nm_per_rad"].as_f64())
        .collect();
    assert!(
        !recorded.contains(&-1.0),
        "refused gains recorded as applied: {recorded:?}"
    );
    assert_eq!(
        recorded.last(),
        Some(&good.vel_ki_nm_per_rad),
        "{recorded:?}"
    );
}

#[test]
fn the_arcs_position_command_is_bounded_to_the_rigs_angle_range() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (_rig, open) = FakeRig::start(|_, _| {});
    let s = session(
        ControlMode::TorqueArc {
            lower: loadrig_session::ArcLower::Device,
        },
        dir.path(),
    );
    let unbounded = s.snapshot().chain_config.upper.expect("the ARC");
    assert_eq!((unbounded.q_c_min_rad, unbounded.q_c_max_rad), (None, None));
    connect(&s, open);
    let arc = s.snapshot().chain_config.upper.expect("the ARC");
    let cfg = device_config();
    assert_eq!(
        (arc.q_c_min_rad, arc.q_c_max_rad),
        (
            Some(f64::from(cfg.angle_min_rad)),
            Some(f64::from(cfg.angle_max_rad))
        ),
        "q_c bounded by the handshake's angle range"
    );
    s.shutdown().expect("shutdown");
}

#[test]
fn after_a_watchdog_trip_on_a_live_link_the_operator_can_clear_it() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (rig, s, _events) = armed_on_a_fake_rig(dir.path());
    // The host's frames stop reaching the device for 120 ms (the link
    // stays up: telemetry flows the other way).
    rig.policy().drop_all_until = Some(Instant::now() + Duration::from_millis(120));
    assert!(
        eventually(Duration::from_secs(2), || rig.device().1 & fault::WATCHDOG
            != 0),
        "the device's watchdog never tripped"
    );
    assert!(eventually(Duration::from_secs(2), || s.snapshot().state
        == SessionState::Faulted));
    std::thread::sleep(Duration::from_millis(150));
    // The device dropped the handshake; ClearFault still works.
    s.request(CoreCommand::ClearFault, WAIT)
        .expect("the operator clears the trip");
    assert!(eventually(Duration::from_secs(2), || s.snapshot().state
        == SessionState::Connected { armed: false }));
    assert_eq!(rig.device(), (DriveState::Disabled, 0));
    s.request(CoreCommand::Arm, WAIT).expect("and arms again");
    s.shutdown().expect("shutdown");
}

/// A session that records from its first connect (the window) and whose
/// recordings' folder cannot be made: the connect goes through, says why
/// nothing is recorded, and arming is refused, so the drive is never armed
/// without a recording.
#[test]
fn a_session_recording_from_connect_refuses_to_arm_when_the_file_cannot_be_made() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    // A file where the folder should be.
    let blocked = dir.path().join("not-a-folder");
    std::fs::write(&blocked, b"x").expect("write");
    let gains = GainSets::shipped().expect("shipped gains parse");
    let mut config = SessionConfig::new(ControlMode::PositionPd, gains);
    config.recording.log_dir = blocked.join("logs");
    config.recording.options.sync_to_disk = false;
    config.recording.from_connect = true;
    let s = Session::start(config).expect("starts: nothing is created before connecting");
    assert!(s.recording_path().as_os_str().is_empty());
    let (rig, open) = FakeRig::start(|_, _| {});
    connect(&s, open);
    let snap = s.snapshot();
    let error = snap.recording.error.as_deref().unwrap_or_default();
    assert!(error.contains("cannot start the recording"), "{error:?}");
    let refused = s.request(CoreCommand::Arm, WAIT);
    let reason = format!("{refused:?}");
    assert!(
        refused.is_err() && reason.contains("not being recorded"),
        "{reason}"
    );
    assert_ne!(rig.device().0, DriveState::Enabled);
}

/// A change of mode opens its new file off the control thread: on a slow
/// disk (the open held 400 ms) the loop goes on taking telemetry the whole
/// time, arming waits for the file, and the file takes over once open.
#[test]
fn a_new_recording_on_a_slow_disk_does_not_stall_the_control_thread() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let gains = GainSets::shipped().expect("shipped gains parse");
    let mut config = SessionConfig::new(ControlMode::PositionPd, gains);
    config.recording.log_dir = dir.path().to_path_buf();
    config.recording.options.sync_to_disk = false;
    config.recording.open_delay = Duration::from_millis(400);
    let s = Session::start(config).expect("session starts");
    let (_rig, open) = FakeRig::start(|_, _| {});
    connect(&s, open);
    std::thread::sleep(Duration::from_millis(100));
    let first = s.recording_path();

    let asked = Instant::now();
    s.request(CoreCommand::SetMode(ControlMode::PositionVsPid), WAIT)
        .expect("the mode changes");
    let answered_in = asked.elapsed();
    let refused = format!("{:?}", s.request(CoreCommand::Arm, WAIT));
    assert!(refused.contains("being opened"), "{refused}");
    // Watch the telemetry the loop publishes while the file is opened.
    let mut last_t = s.snapshot().latest.map(|l| l.t_s);
    let mut last_change = Instant::now();
    let mut longest_gap = Duration::ZERO;
    while s.recording_path() == first && asked.elapsed() < Duration::from_secs(3) {
        let t = s.snapshot().latest.map(|l| l.t_s);
        if t != last_t {
            longest_gap = longest_gap.max(last_change.elapsed());
            last_change = Instant::now();
            last_t = t;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let took_over_after = asked.elapsed();
    assert!(
        answered_in < Duration::from_millis(150),
        "the mode change waited {answered_in:?} for the file"
    );
    assert!(
        longest_gap < Duration::from_millis(150),
        "telemetry stopped for {longest_gap:?} while the file was opened"
    );
    assert!(
        took_over_after >= Duration::from_millis(350) && s.recording_path() != first,
        "the new file took over after {took_over_after:?}"
    );
    assert!(
        s.recording_path()
            .to_string_lossy()
            .contains("position-vspid"),
        "{:?}",
        s.recording_path()
    );
    s.request(CoreCommand::Arm, WAIT)
        .expect("arms once the file is open");
}

/// A characterization's frame client on a thread of its own: it arms an
/// identification run in torque mode with its first turn and then answers
/// every frame with zero torque, until `stop`; the frames it saw.
fn ident_client(
    client: loadrig_session::client::FrameClient,
    stop: Arc<AtomicBool>,
) -> JoinHandle<u64> {
    use loadrig_session::client::ClientTurn;
    use loadrig_session::ident::{IdentArm, IdentStep};
    std::thread::spawn(move || {
        let mut frames = 0u64;
        while !stop.load(Ordering::SeqCst) {
            let Ok(f) = client.next_frame(Duration::from_secs(1)) else {
                break;
            };
            let mut commands = Vec::new();
            if frames == 0 {
                let (tx, _answer) = std::sync::mpsc::sync_channel(1);
                let arm = IdentArm {
                    drive_mode: loadrig_proto::DriveMode::Torque,
                    max_torque_nm: 5.0,
                    max_velocity_rad_s: 6.0,
                };
                commands.push((CoreCommand::ArmIdentification(arm), tx));
            }
            frames += 1;
            let turn = ClientTurn {
                answers_seq: f.telemetry.seq,
                commands,
                step: Some(IdentStep::new(SetPoint::Torque { torque_nm: 0.0 })),
            };
            if client.answer(turn).is_err() {
                break;
            }
        }
        frames
    })
}

#[test]
fn a_characterization_whose_client_goes_away_or_is_e_stopped_leaves_the_drive_off() {
    let _rt = realtime();
    let dir = tempfile::tempdir().expect("temp dir");
    let (rig, open) = FakeRig::start(|_, _| {});
    let s = session(ControlMode::PositionPd, dir.path());
    connect(&s, open);
    let client = s.attach_client().expect("a client attaches");
    assert!(s.attach_client().is_err(), "one client at a time");
    let stop = Arc::new(AtomicBool::new(false));
    let worker = ident_client(client, stop.clone());
    assert!(
        eventually(Duration::from_secs(2), || rig.device().0
            == DriveState::Enabled),
        "the identification run did not enable the drive: {:?}",
        rig.device()
    );
    // While the client answers, the run goes on.
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(rig.device().0, DriveState::Enabled);
    // The client stops answering and goes: the session disables the drive.
    stop.store(true, Ordering::SeqCst);
    let frames = worker.join().expect("the client ran");
    assert!(frames > 50, "{frames} frames");
    assert!(
        eventually(Duration::from_secs(1), || rig.device().0
            == DriveState::Disabled),
        "{:?}",
        rig.device()
    );
    assert_eq!(s.snapshot().state, SessionState::Connected { armed: false });

    // Again, and the operator's e-stop ends it.
    let client = s.attach_client().expect("a new client attaches");
    let stop = Arc::new(AtomicBool::new(false));
    let worker = ident_client(client, stop.clone());
    assert!(eventually(Duration::from_secs(2), || rig.device().0
        == DriveState::Enabled));
    s.estop();
    assert!(
        eventually(Duration::from_secs(1), || rig.device().0
            == DriveState::EStop),
        "{:?}",
        rig.device()
    );
    stop.store(true, Ordering::SeqCst);
    let _ = worker.join();
    assert_eq!(s.snapshot().state, SessionState::Faulted);
    s.shutdown().expect("shutdown");
}
