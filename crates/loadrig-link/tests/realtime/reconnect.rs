//! Reconnecting with backoff, against openers that fail a given number of
//! times.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use loadrig_link::{
    Backoff, ConnectOptions, InProcessTransport, Link, LinkError, Reconnector, Retry,
};
use loadrig_proto::DeviceMsg;
use loadrig_sim::SimConfig;

// Every test runs under the binary's one lock (`crate::realtime`).
use crate::realtime;

fn not_found() -> LinkError {
    LinkError::PortNotFound {
        port: "/dev/ttyACM0".into(),
        detail: "No such file or directory".into(),
    }
}

/// A port that is missing for its first `failures` opens, then leads to
/// the simulated rig.
struct FlakyPort {
    failures: u32,
    opens: Vec<Instant>,
}

impl FlakyPort {
    fn open(&mut self) -> Result<InProcessTransport, LinkError> {
        self.opens.push(Instant::now());
        if self.opens.len() as u32 <= self.failures {
            return Err(not_found());
        }
        loadrig_sim::in_process_transport(SimConfig::ht04(), 9)
    }
}

#[test]
fn backoff_doubles_from_100_ms_up_to_2_s() {
    let _rt = realtime();
    let b = Backoff::default();
    let ms: Vec<u128> = (1..=8).map(|n| b.delay(n).as_millis()).collect();
    assert_eq!(ms, [100, 200, 400, 800, 1600, 2000, 2000, 2000]);
    assert_eq!(b.delay(0), Duration::from_millis(100));
    assert_eq!(b.delay(u32::MAX), Duration::from_secs(2));
    let flat = Backoff {
        initial: Duration::from_millis(30),
        max: Duration::from_millis(50),
        factor: 1,
    };
    assert_eq!(flat.delay(5), Duration::from_millis(30));
}

#[test]
fn reconnects_after_four_failures_waiting_100_200_400_800_ms() {
    let _rt = realtime();
    let mut port = FlakyPort {
        failures: 4,
        opens: Vec::new(),
    };
    let mut reported = Vec::new();
    let mut r = Reconnector::default();
    let (mut link, reply) = r
        .run(
            || Link::connect(port.open()?, ConnectOptions::default()),
            |a| {
                assert!(matches!(a.error, LinkError::PortNotFound { .. }));
                reported.push((a.number, a.retry_in));
                Retry::Continue
            },
        )
        .expect("connected on the fifth attempt");
    assert_eq!(r.last_attempts(), 5);
    assert_eq!(port.opens.len(), 5);
    let expected = [100u64, 200, 400, 800];
    assert_eq!(
        reported,
        expected
            .iter()
            .enumerate()
            .map(|(i, ms)| (i as u32 + 1, Duration::from_millis(*ms)))
            .collect::<Vec<_>>()
    );
    let gaps: Vec<Duration> = port.opens.windows(2).map(|w| w[1] - w[0]).collect();
    println!("gaps between attempts: {gaps:?}");
    for (gap, ms) in gaps.iter().zip(expected) {
        let want = Duration::from_millis(ms);
        assert!(
            *gap >= want && *gap < want + Duration::from_millis(100),
            "waited {gap:?}, backoff {want:?}"
        );
    }
    assert_eq!(reply.protocol_version, loadrig_proto::PROTOCOL_VERSION);
    // And the link works.
    let t0 = Instant::now();
    let got = loop {
        assert!(t0.elapsed() < Duration::from_secs(1));
        if let Ok(Some(DeviceMsg::Telemetry(t))) = link.poll() {
            break t;
        }
    };
    assert!(got.seq < 1000);
}

#[test]
fn a_silent_transport_times_out_the_handshake_n_times_then_the_rig_answers() {
    let _rt = realtime();
    let mut opens = 0;
    let mut errors = Vec::new();
    let options = ConnectOptions {
        handshake_timeout: Duration::from_millis(150),
        ..ConnectOptions::default()
    };
    let mut r = Reconnector::new(Backoff {
        initial: Duration::from_millis(10),
        max: Duration::from_millis(40),
        factor: 2,
    });
    let keep_peers = std::cell::RefCell::new(Vec::new());
    let (_link, _) = r
        .run(
            || {
                opens += 1;
                let transport = if opens <= 3 {
                    // Nobody at the other end: the handshake times out.
                    let (host, device) = InProcessTransport::pair();
                    keep_peers.borrow_mut().push(device);
                    host
                } else {
                    loadrig_sim::in_process_transport(SimConfig::ht04(), 10)?
                };
                Link::connect(transport, options)
            },
            |a| {
                errors.push(a.error.to_string());
                if a.error.is_transient() {
                    Retry::Continue
                } else {
                    Retry::GiveUp
                }
            },
        )
        .expect("the fourth attempt connects");
    assert_eq!(r.last_attempts(), 4);
    assert_eq!(errors.len(), 3);
    for e in &errors {
        assert!(e.contains("no handshake reply"), "{e}");
    }
}

#[test]
fn a_version_mismatch_is_not_retried_when_the_callback_gives_up() {
    let _rt = realtime();
    let mut config = SimConfig::ht04();
    config.protocol_version = 42;
    let t0 = Instant::now();
    let mut r = Reconnector::default();
    let err = r
        .run(
            || {
                Link::connect(
                    loadrig_sim::in_process_transport(config.clone(), 1)?,
                    ConnectOptions::default(),
                )
            },
            |a| {
                if a.error.is_transient() {
                    Retry::Continue
                } else {
                    Retry::GiveUp
                }
            },
        )
        .err()
        .expect("gave up");
    assert!(
        matches!(err, LinkError::VersionMismatch { device: 42, .. }),
        "{err}"
    );
    assert_eq!(r.last_attempts(), 1);
    assert!(t0.elapsed() < Duration::from_millis(500), "no backoff wait");
}

#[test]
fn max_attempts_returns_the_last_error() {
    let _rt = realtime();
    let t0 = Instant::now();
    let mut r = Reconnector::default().with_max_attempts(3);
    let mut n = 0;
    let err = r
        .run(
            || -> Result<(), LinkError> {
                n += 1;
                Err(not_found())
            },
            |_| Retry::Continue,
        )
        .expect_err("gave up");
    let took = t0.elapsed();
    assert!(matches!(err, LinkError::PortNotFound { .. }));
    assert_eq!(n, 3);
    assert!(
        took >= Duration::from_millis(300) && took < Duration::from_millis(500),
        "100 + 200 ms of backoff, took {took:?}"
    );
}

#[test]
fn cancel_stops_the_wait_at_once() {
    let _rt = realtime();
    let cancel = Arc::new(AtomicBool::new(false));
    let mut r = Reconnector::default().with_cancel(cancel.clone());
    let setter = {
        let cancel = cancel.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(250));
            cancel.store(true, Ordering::SeqCst);
            Instant::now()
        })
    };
    let err = r
        .run(
            || -> Result<(), LinkError> { Err(not_found()) },
            |_| Retry::Continue,
        )
        .expect_err("cancelled");
    let done = Instant::now();
    let set_at = setter.join().expect("setter thread");
    let LinkError::Cancelled { attempts } = err else {
        panic!("expected Cancelled, got {err}");
    };
    // Attempts at 0 and 100 ms; cancelled at 250 ms, during the 200 ms
    // wait before the third.
    assert_eq!(attempts, 2);
    assert!(
        done - set_at < Duration::from_millis(100),
        "{:?}",
        done - set_at
    );
    assert!(err.to_string().contains("cancelled after 2 attempts"));
}
