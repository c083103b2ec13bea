//! The link over the in-process transport: scripted devices for exact
//! counts, and the simulated rig on its own thread for the whole stack.

use std::time::{Duration, Instant};

use loadrig_link::{ConnectOptions, InProcessTransport, Link, LinkError, Transport};
use loadrig_proto::{
    Capabilities, Decoder, DeviceMsg, DriveMode, DriveState, FirmwareVersion, HandshakeReply,
    HostFrame, HostMsg, PROTOCOL_VERSION, Telemetry, encode_frame_vec,
};
use loadrig_sim::SimConfig;

// Every test runs under the binary's one lock (`crate::realtime`).
use crate::realtime;

fn reply(protocol_version: u16, telemetry_rate_hz: u16) -> HandshakeReply {
    HandshakeReply {
        protocol_version,
        firmware: FirmwareVersion {
            major: 1,
            minor: 2,
            patch: 3,
        },
        device_id: 0xABCD,
        capabilities: Capabilities {
            telemetry_rate_hz,
            max_telemetry_rate_hz: 2000,
            servo_rate_hz: 10_000,
            watchdog_ms: 50,
            torque_limit_nm: 10.0,
            torque_trip_nm: 12.0,
            angle_min_rad: -3.0,
            angle_max_rad: 3.0,
            velocity_limit_rad_s: 20.0,
            clutch_max_nm: 5.0,
            flags: 0,
        },
        board: loadrig_proto::BoardHealth::POWER_ON,
    }
}

fn telemetry(seq: u32, time_us: u64) -> DeviceMsg {
    DeviceMsg::Telemetry(Telemetry {
        time_us,
        seq,
        motor_angle_rad: 0.0,
        shaft_angle_rad: 0.0,
        motor_velocity_rad_s: 0.0,
        shaft_velocity_rad_s: 0.0,
        torque_nm: 0.0,
        current_a: 0.0,
        state: DriveState::Disabled,
        mode: DriveMode::Torque,
        faults: 0,
        status: 0,
        last_setpoint_seq: 0,
    })
}

fn frame(msg: &DeviceMsg) -> Vec<u8> {
    encode_frame_vec(msg).expect("every DeviceMsg fits a frame")
}

/// Scripted devices send nothing unless told: never call that a loss.
fn patient() -> ConnectOptions {
    ConnectOptions {
        min_loss_timeout: Duration::from_secs(60),
        ..ConnectOptions::default()
    }
}

/// The simulated rig's clock slips when a loaded machine starves it (tens
/// of milliseconds at a time while other builds run): tests that are not
/// about link loss must not fail on it.
fn patient_sim() -> ConnectOptions {
    ConnectOptions {
        min_loss_timeout: Duration::from_secs(2),
        ..ConnectOptions::default()
    }
}

/// A link to a scripted device whose handshake reply is already waiting.
fn scripted_link(
    rate_hz: u16,
    options: ConnectOptions,
) -> (Link<InProcessTransport>, InProcessTransport) {
    let (host, mut device) = InProcessTransport::pair();
    device
        .write_all(&frame(&DeviceMsg::HelloReply(reply(
            PROTOCOL_VERSION,
            rate_hz,
        ))))
        .expect("queue the reply");
    let (link, r) = Link::connect(host, options).expect("handshake with the scripted device");
    assert_eq!(
        link.telemetry_period().as_micros(),
        1_000_000 / u128::from(rate_hz)
    );
    assert_eq!(r.device_id, 0xABCD);
    (link, device)
}

/// Poll until nothing arrives for `quiet`, collecting everything.
fn drain(link: &mut Link<InProcessTransport>, quiet: Duration) -> Vec<DeviceMsg> {
    let mut out = Vec::new();
    let mut last = Instant::now();
    while last.elapsed() < quiet {
        if let Some(m) = link.poll().expect("link healthy") {
            out.push(m);
            last = Instant::now();
        }
    }
    out
}

/// Host frames the device end received.
fn host_frames(device: &mut InProcessTransport) -> Vec<HostFrame> {
    let mut dec = Decoder::<HostFrame>::new();
    let mut buf = [0u8; 4096];
    let mut out = Vec::new();
    loop {
        // Ends on timeout, or when the host end is gone and all was read.
        let n = device.read(&mut buf).unwrap_or(0);
        if n == 0 {
            return out;
        }
        dec.feed(&buf[..n], |r| {
            if let Ok(f) = r {
                out.push(f)
            }
        });
    }
}

#[test]
fn handshake_sends_hello_with_our_version_and_sequence_numbers_count_up() {
    let _rt = realtime();
    let (mut link, mut device) = scripted_link(1000, patient());
    let s1 = link.send(HostMsg::Enable).unwrap();
    let s2 = link.send(HostMsg::Disable).unwrap();
    assert_eq!(s2, s1.wrapping_add(1));
    assert_eq!(link.last_seq(), s2);
    let frames = host_frames(&mut device);
    assert_eq!(
        frames[0].msg,
        HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION
        }
    );
    let seqs: Vec<u32> = frames.iter().map(|f| f.seq).collect();
    for w in seqs.windows(2) {
        assert_eq!(w[1], w[0] + 1, "seq +1 per frame: {seqs:?}");
    }
    assert_eq!(*seqs.last().unwrap(), s2);
    assert_eq!(link.handshake().firmware.minor, 2);
}

#[test]
fn hello_is_resent_every_100_ms_until_the_timeout_and_the_error_says_why() {
    let _rt = realtime();
    let (host, mut device) = InProcessTransport::pair();
    let options = ConnectOptions {
        handshake_timeout: Duration::from_millis(350),
        ..ConnectOptions::default()
    };
    let t0 = Instant::now();
    let err = Link::connect(host, options).err().expect("nobody answers");
    let took = t0.elapsed();
    assert!(
        took >= Duration::from_millis(350) && took < Duration::from_millis(600),
        "{took:?}"
    );
    let hellos = host_frames(&mut device)
        .iter()
        .filter(|f| matches!(f.msg, HostMsg::Hello { .. }))
        .count();
    // At 0, 100, 200 and 300 ms (3 if this thread was starved meanwhile).
    assert!((3..=4).contains(&hellos), "{hellos} hellos");
    let msg = err.to_string();
    println!("{msg}");
    assert!(matches!(err, LinkError::HandshakeTimeout { .. }));
    assert!(msg.contains("in-process pipe"), "names the port: {msg}");
    assert!(msg.contains("sent nothing"), "says what happened: {msg}");
}

#[test]
fn an_estop_during_the_handshake_goes_out_at_once() {
    let _rt = realtime();
    let (host, mut device) = InProcessTransport::pair();
    let options = ConnectOptions {
        handshake_timeout: Duration::from_millis(350),
        ..ConnectOptions::default()
    };
    let estop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = estop.clone();
    let operator = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(50));
        flag.store(true, std::sync::atomic::Ordering::SeqCst);
    });
    let err = Link::connect_watching_estop(host, options, Some(&estop))
        .err()
        .expect("nobody answers");
    operator.join().expect("the operator thread");
    assert!(matches!(err, LinkError::HandshakeTimeout { .. }), "{err}");
    let frames = host_frames(&mut device);
    let kinds: Vec<&str> = frames
        .iter()
        .map(|f| match f.msg {
            HostMsg::Hello { .. } => "hello",
            HostMsg::EStop => "estop",
            _ => "other",
        })
        .collect();
    // Hellos at 0, 100, 200, 300 ms; the e-stop once, right after 50 ms:
    // before the later hellos, not after the wait.
    assert_eq!(
        kinds.iter().filter(|k| **k == "estop").count(),
        1,
        "{kinds:?}"
    );
    let at = kinds.iter().position(|k| *k == "estop").expect("an EStop");
    let hellos_after = kinds[at..].iter().filter(|k| **k == "hello").count();
    assert!(hellos_after >= 2, "the EStop went out late: {kinds:?}");
    assert!(
        estop.load(std::sync::atomic::Ordering::SeqCst),
        "left for the caller"
    );
}

#[test]
fn version_mismatch_names_both_versions() {
    let _rt = realtime();
    let (host, mut device) = InProcessTransport::pair();
    device
        .write_all(&frame(&DeviceMsg::HelloReply(reply(7, 1000))))
        .unwrap();
    let err = Link::connect(host, ConnectOptions::default())
        .err()
        .expect("refused");
    assert!(matches!(
        err,
        LinkError::VersionMismatch {
            host: PROTOCOL_VERSION,
            device: 7
        }
    ));
    let msg = err.to_string();
    assert!(
        msg.contains(&format!("version {PROTOCOL_VERSION}")),
        "{msg}"
    );
    assert!(msg.contains("version 7"), "{msg}");
    assert!(msg.contains("firmware") && msg.contains("station"), "{msg}");
}

#[test]
fn garbage_is_counted_and_does_not_break_the_link() {
    let _rt = realtime();
    let (mut link, mut device) = scripted_link(1000, patient());
    let mut bytes = Vec::new();
    bytes.extend(frame(&telemetry(0, 0)));
    // Random-looking bytes ended by a delimiter: bad COBS or bad CRC.
    bytes.extend([0x13, 0x37, 0xFF, 0x01, 0x02, 0x00]);
    bytes.extend(frame(&telemetry(1, 1000)));
    // A valid frame with one payload byte flipped: CRC mismatch.
    let mut bad = frame(&telemetry(2, 2000));
    bad[3] ^= 0x40;
    if bad[3] == 0 {
        bad[3] = 0x41;
    }
    bytes.extend(&bad);
    // Bad COBS: a code byte pointing past the block's end.
    bytes.extend([0x09, 0x01, 0x02, 0x00]);
    // A run with no delimiter, longer than any frame: oversize.
    bytes.extend(std::iter::repeat_n(0x55u8, 500));
    bytes.push(0x00);
    // A frame cut in half, then the rest of the stream carries on.
    let half = frame(&telemetry(3, 3000));
    bytes.extend(&half[..half.len() / 2]);
    bytes.push(0x00);
    for seq in 4..10 {
        bytes.extend(frame(&telemetry(seq, u64::from(seq) * 1000)));
    }
    device.write_all(&bytes).unwrap();

    let got = drain(&mut link, Duration::from_millis(30));
    let seqs: Vec<u32> = got
        .iter()
        .filter_map(|m| match m {
            DeviceMsg::Telemetry(t) => Some(t.seq),
            _ => None,
        })
        .collect();
    assert_eq!(seqs, vec![0, 1, 4, 5, 6, 7, 8, 9]);
    let s = link.stats();
    println!("{s:#?}");
    assert_eq!(s.decode.oversize, 1);
    assert!(s.cobs_errors >= 2, "two blocks with runs past their end");
    assert_eq!(s.cobs_errors + s.crc_errors, 4);
    assert_eq!(s.decode_errors(), 5);
    assert_eq!(s.telemetry_seq_gaps, 1);
    assert_eq!(s.telemetry_missing, 2);
    assert_eq!(s.telemetry_frames, 8);

    // Still alive: a heartbeat echo gives a round trip.
    link.send_heartbeat().unwrap();
    let hb = host_frames(&mut device)
        .into_iter()
        .find_map(|f| match f.msg {
            HostMsg::Heartbeat { host_time_us } => Some((f.seq, host_time_us)),
            _ => None,
        })
        .expect("heartbeat sent");
    device
        .write_all(&frame(&DeviceMsg::HeartbeatEcho {
            seq: hb.0,
            host_time_us: hb.1,
        }))
        .unwrap();
    let got = drain(&mut link, Duration::from_millis(20));
    assert!(matches!(got[..], [DeviceMsg::HeartbeatEcho { .. }]));
    let rtt = link.stats().rtt_ms.expect("one round trip");
    assert_eq!(rtt.samples, 1);
    assert!(rtt.p50 >= 0.0 && rtt.p50 < 20.0, "{rtt:?}");
}

#[test]
fn silence_is_lost_after_loss_periods_and_not_before() {
    let _rt = realtime();
    // At 50 Hz, 5 periods (100 ms) are above the 50 ms floor.
    let (mut link, mut device) = scripted_link(50, ConnectOptions::default());
    assert_eq!(link.loss_timeout(), Duration::from_millis(100));
    let t0 = Instant::now();
    // Frames every 10 ms for 200 ms: never lost.
    let mut seq = 0;
    let mut last_write = Instant::now();
    while t0.elapsed() < Duration::from_millis(200) {
        device.write_all(&frame(&telemetry(seq, 0))).unwrap();
        last_write = Instant::now();
        seq += 1;
        let tick = Instant::now();
        while tick.elapsed() < Duration::from_millis(10) {
            link.poll().expect("frames flow: not lost");
        }
    }
    let silent_from = last_write;
    let err = loop {
        match link.poll() {
            Ok(_) => assert!(silent_from.elapsed() < Duration::from_secs(1)),
            Err(e) => break e,
        }
    };
    let after = silent_from.elapsed();
    let LinkError::Lost { silent_for_ms } = err else {
        panic!("expected Lost, got {err}");
    };
    println!("lost after {after:?} (silent for {silent_for_ms} ms)");
    // Never before the timeout; soon after it (the bound is loose because a
    // loaded machine may starve this thread: the within-100 ms requirement
    // at 1 kHz is checked by the simulated-rig tests).
    assert!(after >= Duration::from_millis(100) && after < Duration::from_millis(300));
    assert!(silent_for_ms >= 100);
    // Not latched: a frame ends it.
    device.write_all(&frame(&telemetry(seq, 0))).unwrap();
    assert!(matches!(link.poll(), Ok(Some(DeviceMsg::Telemetry(_)))));
    assert!(matches!(link.poll(), Ok(None)));
}

#[test]
fn loss_timeout_is_loss_periods_with_a_floor() {
    let _rt = realtime();
    let (link, _device) = scripted_link(1000, ConnectOptions::default());
    assert_eq!(link.loss_timeout(), Duration::from_millis(50));
    let strict = ConnectOptions {
        min_loss_timeout: Duration::ZERO,
        ..ConnectOptions::default()
    };
    let (link, _device) = scripted_link(1000, strict);
    assert_eq!(link.loss_timeout(), Duration::from_millis(5));
    let (link, _device) = scripted_link(20, ConnectOptions::default());
    assert_eq!(link.loss_timeout(), Duration::from_millis(250));
}

#[test]
fn heartbeat_when_idle_for_a_period_and_rtt_probe_while_busy() {
    let _rt = realtime();
    let (mut link, mut device) = scripted_link(1000, patient());
    let _ = host_frames(&mut device);
    // Idle: one heartbeat per 10 ms.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(105) {
        link.heartbeat_if_due(Instant::now()).unwrap();
        std::thread::sleep(Duration::from_micros(200));
    }
    let hb = host_frames(&mut device)
        .iter()
        .filter(|f| matches!(f.msg, HostMsg::Heartbeat { .. }))
        .count();
    // Every 10 ms: at most 11 in 105 ms (fewer if this thread is starved).
    assert!((5..=11).contains(&hb), "{hb} heartbeats in 105 ms");
    // Busy (a frame every ms): only the 100 ms RTT probe.
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(350) {
        link.send(HostMsg::Disable).unwrap();
        link.heartbeat_if_due(Instant::now()).unwrap();
        std::thread::sleep(Duration::from_millis(1));
    }
    let hb = host_frames(&mut device)
        .iter()
        .filter(|f| matches!(f.msg, HostMsg::Heartbeat { .. }))
        .count();
    assert!((2..=4).contains(&hb), "{hb} probes in 350 ms");
}

#[test]
fn dropped_peer_is_an_io_error_naming_the_transport() {
    let _rt = realtime();
    let (mut link, device) = scripted_link(1000, patient());
    drop(device);
    let err = link.poll().expect_err("broken pipe");
    let msg = err.to_string();
    assert!(matches!(err, LinkError::Io { .. }), "{msg}");
    assert!(msg.contains("reading from in-process pipe"), "{msg}");
    assert!(matches!(
        link.send(HostMsg::Disable),
        Err(LinkError::Io { .. })
    ));
}

#[test]
fn control_step_latency_percentiles() {
    let _rt = realtime();
    let (mut link, _device) = scripted_link(1000, patient());
    assert!(link.stats().control_step_ms.is_none());
    for i in 1..=10_000u64 {
        link.record_control_step(Duration::from_micros(i % 100 + 1));
    }
    let s = link.stats().control_step_ms.unwrap();
    assert_eq!(s.samples, loadrig_link::SAMPLE_RING_LEN);
    assert_eq!(s.total, 10_000);
    assert!((s.p50 - 0.050).abs() < 0.002, "{s:?}");
    assert!((s.p99 - 0.099).abs() < 0.002, "{s:?}");
    assert!((s.max - 0.100).abs() < 1e-9, "{s:?}");
}

// ---- The simulated rig on its own thread -------------------------------

#[test]
fn simulated_rig_in_process_streams_telemetry_and_echoes_heartbeats() {
    let _rt = realtime();
    let transport = loadrig_sim::in_process_transport(SimConfig::ht04(), 3).expect("sim starts");
    let (mut link, reply) = Link::connect(transport, patient_sim()).expect("handshake");
    assert_eq!(reply.protocol_version, PROTOCOL_VERSION);
    assert_ne!(
        reply.capabilities.flags & loadrig_proto::capability::SIMULATED,
        0
    );
    let t0 = Instant::now();
    let mut n = 0u64;
    while t0.elapsed() < Duration::from_secs(1) {
        if let Some(DeviceMsg::Telemetry(_)) = link.poll().expect("healthy") {
            n += 1;
        }
        link.heartbeat_if_due(Instant::now()).unwrap();
    }
    let s = link.stats();
    println!("{n} telemetry frames in 1 s; {s:#?}");
    // 1 kHz by the device's clock (exact intervals, nothing missing); on
    // the wall clock a starved simulator slips, and this VM stalls for up
    // to a few hundred ms at a time, so only "it streams" is asked of it.
    assert!(n > 500, "{n}");
    assert_eq!(s.decode_errors(), 0);
    assert_eq!(s.telemetry_missing, 0);
    assert!(s.telemetry_per_s > 500.0, "{}", s.telemetry_per_s);
    let dev = s.telemetry_jitter_device_ms.expect("device intervals");
    assert!(dev.max < 0.01, "the device's clock is exact: {dev:?}");
    let rtt = s.rtt_ms.expect("round trips measured");
    assert!(rtt.samples > 50, "{rtt:?}");
}

#[test]
fn telemetry_rate_change_updates_the_nominal_period() {
    let _rt = realtime();
    let transport = loadrig_sim::in_process_transport(SimConfig::ht04(), 4).expect("sim starts");
    let (mut link, _) = Link::connect(transport, patient_sim()).expect("handshake");
    assert_eq!(link.telemetry_period(), Duration::from_millis(1));
    let seq = link
        .send(HostMsg::SetTelemetryRate { rate_hz: 250 })
        .unwrap();
    let t0 = Instant::now();
    loop {
        assert!(t0.elapsed() < Duration::from_secs(1), "no ack");
        link.heartbeat_if_due(Instant::now()).unwrap();
        if let Some(DeviceMsg::Ack { seq: s }) = link.poll().unwrap()
            && s == seq
        {
            break;
        }
    }
    assert_eq!(link.telemetry_period(), Duration::from_millis(4));
}

#[test]
fn stopped_simulated_rig_in_process_is_lost_within_100_ms() {
    let _rt = realtime();
    let (transport, control) = loadrig_sim::in_process(SimConfig::ht04(), 5).expect("sim starts");
    let (mut link, _) = Link::connect(transport, ConnectOptions::default()).expect("handshake");
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(300) {
        // A starved simulator may look lost for a moment: not the point here.
        let _ = link.poll();
        link.heartbeat_if_due(Instant::now()).unwrap();
    }
    control.stop();
    assert!(!control.is_running());
    let stopped = Instant::now();
    let err = loop {
        match link.poll() {
            Ok(_) => {
                link.heartbeat_if_due(Instant::now())
                    .expect("writes still work");
                assert!(stopped.elapsed() < Duration::from_secs(1), "never lost");
            }
            Err(e) => break e,
        }
    };
    let after = stopped.elapsed();
    println!("lost {after:?} after the stop: {err}");
    assert!(matches!(err, LinkError::Lost { .. }), "{err}");
    assert!(after < Duration::from_millis(100), "{after:?}");
    assert!(control.counters().bytes_out > 0);
}

#[test]
fn garbage_into_the_simulated_stream_is_counted_and_telemetry_goes_on() {
    let _rt = realtime();
    let transport = loadrig_sim::in_process_transport(SimConfig::ht04(), 6).expect("sim starts");
    let injector = transport.injector();
    let (mut link, _) = Link::connect(transport, patient_sim()).expect("handshake");
    let run = |link: &mut Link<InProcessTransport>, d: Duration| {
        let t0 = Instant::now();
        let mut n = 0;
        while t0.elapsed() < d {
            if let Some(DeviceMsg::Telemetry(_)) = link.poll().expect("healthy") {
                n += 1;
            }
            link.heartbeat_if_due(Instant::now()).unwrap();
        }
        n
    };
    run(&mut link, Duration::from_millis(200));
    let before = link.stats();
    for i in 0..50u8 {
        injector
            .inject(&[0x00, 0xDE, 0xAD, i | 1, 0xEF, 0x07, 0x00])
            .unwrap();
    }
    let mut long = vec![0x42; 1000];
    long.push(0x00);
    injector.inject(&long).unwrap();
    let n = run(&mut link, Duration::from_millis(300));
    let after = link.stats();
    println!("{after:#?}");
    assert!(after.decode_errors() >= before.decode_errors() + 51);
    assert!(after.decode.oversize > before.decode.oversize);
    // Garbage lands between the rig's frames: not one of them is lost, and
    // they keep coming (fewer than 300 when a loaded machine starves the rig).
    assert_eq!(after.telemetry_missing, before.telemetry_missing);
    assert!(n > 150, "telemetry goes on: {n} frames in 300 ms");
}

#[test]
fn a_handshake_with_unusable_limits_is_refused() {
    let _rt = realtime();
    type Spoil = fn(&mut HandshakeReply);
    let spoils: [(&str, Spoil); 5] = [
        ("torque_limit_nm", |r| {
            r.capabilities.torque_limit_nm = f32::NAN
        }),
        ("torque_trip_nm", |r| r.capabilities.torque_trip_nm = -1.0),
        ("velocity_limit_rad_s", |r| {
            r.capabilities.velocity_limit_rad_s = f32::INFINITY
        }),
        ("angle range", |r| {
            r.capabilities.angle_min_rad = 3.0;
            r.capabilities.angle_max_rad = -3.0;
        }),
        ("rate or watchdog", |r| r.capabilities.watchdog_ms = 0),
    ];
    for (field, spoil) in spoils {
        let (host, mut device) = InProcessTransport::pair();
        let mut r = reply(PROTOCOL_VERSION, 1000);
        spoil(&mut r);
        device
            .write_all(&frame(&DeviceMsg::HelloReply(r)))
            .expect("pipe open");
        match Link::connect(host, ConnectOptions::default()) {
            Err(LinkError::BadCapabilities { field: f, .. }) => assert_eq!(f, field),
            Err(other) => panic!("{field}: refused for another reason: {other}"),
            Ok(_) => panic!("{field}: a handshake with unusable limits was accepted"),
        }
    }
}
