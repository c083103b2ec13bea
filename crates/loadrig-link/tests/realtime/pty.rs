//! The link to the simulated rig over a real pseudo-terminal, opened as a
//! serial port exactly as the station opens the STM32's.

use std::sync::MutexGuard;
use std::time::{Duration, Instant};

use loadrig_link::{ConnectOptions, Link, LinkError, PortEntry, SerialTransport, list_ports};
use loadrig_proto::{DeviceMsg, PROTOCOL_VERSION, Telemetry};
use loadrig_sim::{SimConfig, start_simulated_pty};

/// One pty at a time: the binary's one lock (`crate::realtime`), since
/// each simulated rig keeps a core busy in real time. Also gives the
/// calling test thread, which plays the station, the scheduling the
/// station's control thread asks for (the simulated rig's thread has it
/// too).
fn one_pty_at_a_time() -> MutexGuard<'static, ()> {
    let guard = crate::realtime();
    loadrig_link::priority::raise_this_thread();
    guard
}

const BAUD: u32 = 921_600;

/// The simulated rig's clock slips when a loaded machine starves it (tens
/// of milliseconds at a time while other builds run): tests that are not
/// about link loss must not fail on it.
fn patient() -> ConnectOptions {
    ConnectOptions {
        min_loss_timeout: Duration::from_secs(2),
        ..ConnectOptions::default()
    }
}

/// Telemetry received by [`run`].
struct Received {
    frames: u64,
    first: Option<Telemetry>,
    last: Option<Telemetry>,
}

/// Poll and heartbeat for `dur`. `LinkError::Lost` is tolerated (a starved
/// simulator), any other error fails the test.
fn run(link: &mut Link<SerialTransport>, dur: Duration) -> Received {
    let t0 = Instant::now();
    let mut r = Received {
        frames: 0,
        first: None,
        last: None,
    };
    while t0.elapsed() < dur {
        match link.poll() {
            Ok(Some(DeviceMsg::Telemetry(t))) => {
                r.frames += 1;
                r.first.get_or_insert(t);
                r.last = Some(t);
            }
            Ok(_) | Err(LinkError::Lost { .. }) => {}
            Err(e) => panic!("link failed: {e}"),
        }
        link.heartbeat_if_due(Instant::now()).expect("heartbeat");
    }
    r
}

#[test]
fn telemetry_at_1_khz_over_a_real_pty_with_the_round_trip_measured() {
    let _pty = one_pty_at_a_time();
    let sim = start_simulated_pty(SimConfig::ht04(), 1).expect("the simulated rig starts");
    let transport = SerialTransport::open(&sim.path_str(), BAUD).expect("the pty opens");
    let (mut link, reply) = Link::connect(transport, patient()).expect("handshake");
    assert_eq!(reply.protocol_version, PROTOCOL_VERSION);
    assert_eq!(reply.capabilities.telemetry_rate_hz, 1000);
    assert!(link.describe().contains(&sim.path_str()));

    run(&mut link, Duration::from_millis(300));
    let before = link.stats();
    let wall = Instant::now();
    let got = run(&mut link, Duration::from_secs(3));
    let wall_s = wall.elapsed().as_secs_f64();
    let s = link.stats();
    let n = got.frames;
    let rate = n as f64 / wall_s;
    let (first, last) = (got.first.expect("telemetry"), got.last.expect("telemetry"));
    let device_s = (last.time_us - first.time_us) as f64 * 1e-6;
    let device_rate = (last.seq - first.seq) as f64 / device_s;
    let rtt = s.rtt_ms.expect("round trips measured");
    let jitter = s.telemetry_jitter_host_ms.expect("jitter measured");
    let jitter_dev = s
        .telemetry_jitter_device_ms
        .expect("device jitter measured");
    println!(
        "{n} telemetry frames in {wall_s:.2} s = {rate:.0} Hz (window {:.0}/s; device clock {device_rate:.1} Hz over {device_s:.2} s); missing {}; decode errors {}\n\
         RTT ms p50 {:.3} p99 {:.3} max {:.3} over {} samples\n\
         host arrival jitter ms p50 {:.3} p99 {:.3} sd {:.3}; device jitter ms p99 {:.3}",
        s.telemetry_per_s,
        s.telemetry_missing - before.telemetry_missing,
        s.decode_errors(),
        rtt.p50,
        rtt.p99,
        rtt.max,
        rtt.samples,
        jitter.p50,
        jitter.p99,
        jitter.std_dev,
        jitter_dev.p99,
    );
    // The device sends at exactly 1 kHz by its clock; on the wall clock the
    // simulated rig loses what a loaded machine starves it of.
    assert!((device_rate - 1000.0).abs() < 1.0, "{device_rate} Hz");
    assert!(rate > 800.0, "telemetry at {rate:.0} Hz");
    assert!(rtt.samples >= 250, "heartbeats every 10 ms: {rtt:?}");
    assert!(rtt.p50 > 0.0 && rtt.p50 < 5.0, "{rtt:?}");
    assert_eq!(s.decode_errors(), 0);
    let lost = s.telemetry_missing - before.telemetry_missing;
    assert!(lost < n / 100, "{lost} of {n} frames missing");
    assert!(
        jitter_dev.p99 < 0.01,
        "the device's clock is exact: {jitter_dev:?}"
    );
    assert!(
        s.tx_frames_per_s > 70.0,
        "heartbeats at 100/s: {}",
        s.tx_frames_per_s
    );
}

#[test]
fn a_device_of_another_protocol_version_is_refused_with_both_versions_named() {
    let _pty = one_pty_at_a_time();
    let mut config = SimConfig::ht04();
    config.protocol_version = 99;
    let sim = start_simulated_pty(config, 2).expect("the simulated rig starts");
    let transport = SerialTransport::open(&sim.path_str(), BAUD).expect("the pty opens");
    let err = Link::connect(transport, ConnectOptions::default())
        .err()
        .expect("refused");
    let msg = err.to_string();
    println!("{msg}");
    assert!(
        matches!(
            err,
            LinkError::VersionMismatch {
                host: PROTOCOL_VERSION,
                device: 99
            }
        ),
        "{err:?}"
    );
    assert!(
        msg.contains(&format!("protocol version {PROTOCOL_VERSION}")),
        "{msg}"
    );
    assert!(msg.contains("version 99"), "{msg}");
    assert!(
        msg.contains("update the device firmware or the station"),
        "{msg}"
    );
    assert!(!err.is_transient());
}

#[test]
fn a_stopped_device_is_reported_lost_within_100_ms() {
    let _pty = one_pty_at_a_time();
    let sim = start_simulated_pty(SimConfig::ht04(), 3).expect("the simulated rig starts");
    let transport = SerialTransport::open(&sim.path_str(), BAUD).expect("the pty opens");
    let (mut link, _) = Link::connect(transport, ConnectOptions::default()).expect("handshake");
    run(&mut link, Duration::from_millis(500));
    assert!(sim.is_serving());

    sim.stop_serving();
    let stopped = Instant::now();
    let err = loop {
        match link.poll() {
            Ok(_) => {
                link.heartbeat_if_due(Instant::now())
                    .expect("writes still go out");
                assert!(
                    stopped.elapsed() < Duration::from_secs(2),
                    "never reported lost"
                );
            }
            Err(e) => break e,
        }
    };
    let after = stopped.elapsed();
    println!(
        "lost {:.1} ms after the stop: {err}",
        after.as_secs_f64() * 1e3
    );
    let LinkError::Lost { silent_for_ms } = err else {
        panic!("expected Lost, got {err:?}");
    };
    assert!(silent_for_ms >= link.loss_timeout().as_millis() as u64);
    assert!(after < Duration::from_millis(100), "{after:?}");
    assert!(err_is_transient(&LinkError::Lost { silent_for_ms }));
}

fn err_is_transient(e: &LinkError) -> bool {
    e.is_transient()
}

#[test]
fn a_closed_pty_is_an_io_error_naming_the_port() {
    let _pty = one_pty_at_a_time();
    let sim = start_simulated_pty(SimConfig::ht04(), 4).expect("the simulated rig starts");
    let path = sim.path_str();
    let transport = SerialTransport::open(&path, BAUD).expect("the pty opens");
    let (mut link, _) = Link::connect(transport, ConnectOptions::default()).expect("handshake");
    run(&mut link, Duration::from_millis(200));

    let stats = sim.close().expect("the server stops cleanly");
    assert!(stats.bytes_out > 0 && stats.bytes_in > 0, "{stats:?}");
    let closed = Instant::now();
    let err = loop {
        match link.poll() {
            Ok(_) => assert!(closed.elapsed() < Duration::from_secs(2), "no error"),
            Err(e) => break e,
        }
    };
    let msg = err.to_string();
    println!(
        "{:.1} ms after the close: {msg}",
        closed.elapsed().as_secs_f64() * 1e3
    );
    assert!(matches!(err, LinkError::Io { .. }), "{err:?}");
    assert!(msg.contains(&path), "{msg}");
    assert!(closed.elapsed() < Duration::from_millis(100));
}

#[test]
fn opening_a_port_twice_says_it_is_busy_and_a_missing_port_says_so() {
    let _pty = one_pty_at_a_time();
    let sim = start_simulated_pty(SimConfig::ht04(), 5).expect("the simulated rig starts");
    let first = SerialTransport::open(&sim.path_str(), BAUD).expect("the pty opens");
    let err = SerialTransport::open(&sim.path_str(), BAUD)
        .err()
        .expect("the second open is refused");
    let msg = err.to_string();
    println!("{msg}");
    assert!(matches!(err, LinkError::PortBusy { .. }), "{err:?}");
    assert!(
        msg.contains(&sim.path_str()) && msg.contains("busy"),
        "{msg}"
    );
    drop(first);

    let err = SerialTransport::open("/dev/loadrig-no-such-port", BAUD)
        .err()
        .expect("no such port");
    let msg = err.to_string();
    println!("{msg}");
    assert!(matches!(err, LinkError::PortNotFound { .. }), "{err:?}");
    assert!(msg.contains("/dev/loadrig-no-such-port") && msg.contains("does not exist"));
}

#[test]
fn the_simulated_rig_is_listed_first_and_opens_through_its_path() {
    let ports = list_ports();
    println!("{ports:#?}");
    assert_eq!(ports.first(), Some(&PortEntry::Simulated));
    assert_eq!(
        ports.iter().filter(|p| p.is_simulated()).count(),
        1,
        "{ports:?}"
    );
    assert!(ports[0].label().contains("Simulated"));

    let _pty = one_pty_at_a_time();
    let sim = start_simulated_pty(SimConfig::ht04(), 6).expect("the simulated rig starts");
    assert!(sim.path().starts_with("/dev/"), "{}", sim.path().display());
    let transport = SerialTransport::open(&sim.path_str(), BAUD).expect("the pty opens");
    Link::connect(transport, ConnectOptions::default()).expect("handshake");
}
