//! End to end: `loadrig sim` on a real pseudo-terminal, driven through the
//! `serialport` crate exactly as the station drives the STM32's UART.

use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use loadrig_proto::{
    Decoder, DeviceMsg, DriveMode, DriveState, HostFrame, HostMsg, PROTOCOL_VERSION, SetPoint,
    Telemetry, encode_frame_vec, fault,
};

/// Kills the simulator when the test ends, however it ends.
struct SimProcess(Child);

impl Drop for SimProcess {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn start_sim(seed: u64) -> (SimProcess, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_loadrig"))
        .args(["sim", "--seed", &seed.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("loadrig sim starts");
    let stdout = child.stdout.take().expect("stdout is piped");
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .expect("the simulator prints its pty path");
    let path = line.trim().to_string();
    assert!(
        path.starts_with("/dev/"),
        "first line is a device path, got {path:?}"
    );
    (SimProcess(child), path)
}

struct Host {
    port: Box<dyn serialport::SerialPort>,
    seq: u32,
    rx: Decoder<DeviceMsg>,
    buf: [u8; 4096],
    telemetry: Vec<Telemetry>,
    others: Vec<DeviceMsg>,
}

impl Host {
    fn open(path: &str) -> Self {
        // This test plays the station, whose control thread asks for the
        // real-time scheduling the simulated rig gets: with the rig ahead of
        // a normal-priority host, a starved test thread trips the watchdog.
        loadrig_link::priority::raise_this_thread();
        let port = serialport::new(path, 921_600)
            .timeout(Duration::from_millis(2))
            .open()
            .expect("the pty opens as a serial port");
        Self {
            port,
            seq: 0,
            rx: Decoder::new(),
            buf: [0; 4096],
            telemetry: Vec::new(),
            others: Vec::new(),
        }
    }

    fn send(&mut self, msg: HostMsg) -> u32 {
        self.seq += 1;
        let frame = encode_frame_vec(&HostFrame { seq: self.seq, msg }).expect("frame fits");
        self.port.write_all(&frame).expect("write to the pty");
        self.seq
    }

    /// Read whatever arrives for `dur`.
    fn pump(&mut self, dur: Duration) {
        let end = Instant::now() + dur;
        while Instant::now() < end {
            match self.port.read(&mut self.buf) {
                Ok(n) => {
                    let (telemetry, others) = (&mut self.telemetry, &mut self.others);
                    self.rx.feed(&self.buf[..n], |m| match m {
                        Ok(DeviceMsg::Telemetry(t)) => telemetry.push(t),
                        Ok(other) => others.push(other),
                        Err(_) => {}
                    });
                }
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => panic!("reading the pty failed: {e}"),
            }
        }
    }

    fn latest(&self) -> Telemetry {
        *self.telemetry.last().expect("telemetry has arrived")
    }

    /// Stream a position set point every 2 ms for `dur`.
    fn hold_position(&mut self, angle_rad: f32, dur: Duration) {
        let end = Instant::now() + dur;
        while Instant::now() < end {
            self.send(HostMsg::SetPoint(SetPoint::Position {
                angle_rad,
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
                torque_ff_nm: 0.0,
            }));
            self.pump(Duration::from_millis(2));
        }
    }
}

#[test]
fn handshake_move_to_set_points_then_watchdog_disables() {
    let _rt = crate::realtime();
    let (_sim, path) = start_sim(11);
    let mut host = Host::open(&path);

    host.send(HostMsg::Hello {
        protocol_version: PROTOCOL_VERSION,
    });
    host.pump(Duration::from_millis(100));
    let reply = host
        .others
        .iter()
        .find_map(|m| match m {
            DeviceMsg::HelloReply(r) => Some(*r),
            _ => None,
        })
        .expect("the simulator answers the handshake");
    assert_eq!(reply.protocol_version, PROTOCOL_VERSION);
    assert_eq!(reply.capabilities.watchdog_ms, 50);

    host.send(HostMsg::SetDriveMode(DriveMode::Position));
    host.send(HostMsg::Enable);
    host.pump(Duration::from_millis(20));
    assert_eq!(host.latest().state, DriveState::Enabled);

    let start_count = host.telemetry.len();
    let started = Instant::now();
    for target_rad in [1.0_f32, -0.5, 2.0] {
        host.hold_position(target_rad, Duration::from_millis(1500));
        let t = host.latest();
        assert_eq!(t.state, DriveState::Enabled, "faults: {:#x}", t.faults);
        assert!(
            (t.shaft_angle_rad - target_rad).abs() < 0.02,
            "shaft at {} rad, target {target_rad} rad",
            t.shaft_angle_rad
        );
    }
    let wall_s = started.elapsed().as_secs_f64();
    let received = host.telemetry.len() - start_count;
    let seqs = &host.telemetry[start_count..];
    let expected = (seqs[seqs.len() - 1].seq - seqs[0].seq + 1) as usize;
    let rate_hz = received as f64 / wall_s;
    let device_s = (seqs[seqs.len() - 1].time_us - seqs[0].time_us) as f64 * 1e-6;
    let device_rate_hz = (received - 1) as f64 / device_s;
    let stats = *host.rx.stats();
    let valid_share = stats.frames_ok as f64 / (stats.frames_ok + stats.errors()) as f64;
    println!(
        "telemetry: {received} frames in {wall_s:.2} s wall = {rate_hz:.0} Hz wall, {device_rate_hz:.1} Hz device clock; \
         {expected} sent by sequence number; {} lost; valid share {:.5}; decoder {stats:?}",
        expected - received,
        valid_share
    );
    assert!(
        (device_rate_hz - 1000.0).abs() < 1.0,
        "telemetry at {device_rate_hz} Hz"
    );
    // The simulator's clock may slip when this 2-core machine is loaded,
    // which lowers the wall-clock rate; far below 1 kHz means it is broken.
    assert!(rate_hz > 500.0, "telemetry at {rate_hz:.0} Hz of wall time");
    assert_eq!(expected, received, "no telemetry frame lost");
    assert!(valid_share > 0.999);

    // Go silent: the device must disable its drive within its watchdog period.
    let last_before = host.latest();
    let silent_from = host.telemetry.len();
    host.pump(Duration::from_millis(150));
    let tripped = host.telemetry[silent_from..]
        .iter()
        .find(|t| t.state != DriveState::Enabled)
        .copied()
        .expect("the drive is disabled after the host goes silent");
    assert_eq!(tripped.state, DriveState::Fault);
    assert_ne!(tripped.faults & fault::WATCHDOG, 0);
    let after_ms = (tripped.time_us - last_before.time_us) as f64 / 1000.0;
    println!("watchdog: drive off {after_ms:.1} ms after the last host frame");
    assert!(
        after_ms <= 50.0 + 3.0,
        "drive off {after_ms} ms after the last frame (watchdog 50 ms)"
    );
    // The current sensor has 0.05 A rms noise: average the last 50 frames.
    let tail = &host.telemetry[host.telemetry.len() - 50..];
    let mean_abs_a = tail.iter().map(|t| t.current_a.abs()).sum::<f32>() / 50.0;
    assert!(
        mean_abs_a < 0.15,
        "current decays to zero, mean |i| = {mean_abs_a} A"
    );
}
