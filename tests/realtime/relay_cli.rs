//! `loadrig relay` as a user runs it: in front of the simulated rig, with
//! bit flips; a station opens the printed pty, shakes hands through the
//! flips and counts the spoilt frames; the relay prints its counters every
//! second and once more at Ctrl-C.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use loadrig_link::{ConnectOptions, Link, SerialTransport};

const BIN: &str = env!("CARGO_BIN_EXE_loadrig");

/// Kills the relay when the test ends, however it ends.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn lines(child: &mut Child) -> Receiver<String> {
    let stdout = child.stdout.take().expect("stdout");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

#[test]
fn the_relay_corrupts_a_live_link_and_counts() {
    let _rt = crate::realtime();
    let child = Command::new(BIN)
        .args(["relay", "--sim", "--flip-rate", "1e-3", "--seed", "4"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("start loadrig relay");
    let mut relay = Guard(child);
    let out = lines(&mut relay.0);
    let path = out
        .recv_timeout(Duration::from_secs(10))
        .expect("the relay prints its pty path first");
    assert!(path.starts_with("/dev/"), "{path}");

    let transport = SerialTransport::open(&path, 921_600).expect("the relay's pty opens");
    let options = ConnectOptions {
        min_loss_timeout: Duration::from_secs(2),
        ..ConnectOptions::default()
    };
    let (mut link, reply) = Link::connect(transport, options).expect("handshake through the relay");
    assert!(reply.capabilities.telemetry_rate_hz > 0);
    let end = Instant::now() + Duration::from_secs(2);
    while Instant::now() < end {
        link.poll()
            .expect("the link stays up through flips at 1e-3");
        link.heartbeat_if_due(Instant::now()).expect("heartbeat");
    }
    let stats = link.stats();
    let spoilt = stats.crc_errors + stats.cobs_errors + stats.other_decode_errors;
    println!(
        "through `loadrig relay --flip-rate 1e-3`: {} frames ok, {spoilt} spoilt",
        stats.rx_frames
    );
    assert!(stats.rx_frames > 1000, "{stats:?}");
    assert!(spoilt > 0, "{stats:?}");

    let counters = out
        .recv_timeout(Duration::from_secs(3))
        .expect("a counters line every second");
    assert!(
        counters.contains("to device:") && counters.contains("flipped"),
        "{counters}"
    );
    let status = Command::new("kill")
        .args(["-INT", &relay.0.id().to_string()])
        .status()
        .expect("kill -INT");
    assert!(status.success());
    let last = std::iter::from_fn(|| out.recv_timeout(Duration::from_secs(5)).ok())
        .last()
        .expect("the final counters");
    assert!(last.starts_with("final "), "{last}");
    let exit = relay.0.wait().expect("the relay ends");
    assert!(exit.success(), "{exit:?}");
}
