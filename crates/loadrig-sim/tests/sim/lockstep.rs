//! The simulated STM32 (physics + device core) in virtual time, driven
//! through real frames.

use loadrig_proto::{
    Decoder, DeviceMsg, DriveMode, DriveState, HostFrame, HostMsg, PROTOCOL_VERSION, SetPoint,
    Telemetry, encode_frame_vec,
};
use loadrig_sim::{SimConfig, SimRig};

struct Host {
    rig: SimRig,
    seq: u32,
    rx: Decoder<DeviceMsg>,
    latest: Option<Telemetry>,
    others: Vec<DeviceMsg>,
}

impl Host {
    fn new(config: &SimConfig, seed: u64) -> Self {
        Self {
            rig: SimRig::new(config, seed).expect("the HT04 rig is consistent"),
            seq: 0,
            rx: Decoder::new(),
            latest: None,
            others: Vec::new(),
        }
    }

    fn send(&mut self, msg: HostMsg) {
        self.seq += 1;
        let bytes = encode_frame_vec(&HostFrame { seq: self.seq, msg }).expect("frame fits");
        self.rig.host_write(&bytes);
    }

    /// Advance to the next telemetry frame and decode everything sent.
    fn next_telemetry(&mut self) -> Telemetry {
        assert!(self.rig.run_until_telemetry(10_000), "telemetry flows");
        let bytes = self.rig.take_output();
        let (latest, others) = (&mut self.latest, &mut self.others);
        self.rx
            .feed(&bytes, |m| match m.expect("device frames decode") {
                DeviceMsg::Telemetry(t) => *latest = Some(t),
                other => others.push(other),
            });
        self.latest.expect("a telemetry frame was decoded")
    }

    fn start_position_mode(&mut self) {
        self.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        // The motor answers within a tick; before that the device refuses
        // Enable (MotorOffline).
        self.next_telemetry();
        self.next_telemetry();
        self.send(HostMsg::SetDriveMode(DriveMode::Position));
        self.send(HostMsg::Enable);
        self.next_telemetry();
    }

    /// Hold a device position set point for `seconds`, one per telemetry frame.
    fn hold(&mut self, angle_rad: f32, seconds: f64) -> Telemetry {
        let frames = (seconds * 1000.0) as usize;
        let mut t = self.next_telemetry();
        for _ in 0..frames {
            self.send(HostMsg::SetPoint(SetPoint::Position {
                angle_rad,
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
                torque_ff_nm: 0.0,
            }));
            t = self.next_telemetry();
        }
        t
    }
}

fn uncoupled() -> SimConfig {
    let mut c = SimConfig::ht04();
    c.rig.clutch.mounted = false;
    c
}

#[test]
fn device_position_loop_moves_the_shaft_to_its_targets() {
    let mut h = Host::new(&uncoupled(), 5);
    h.start_position_mode();
    let started = std::time::Instant::now();
    for target in [1.0_f32, 2.5, -0.7] {
        let t = h.hold(target, 1.5);
        assert_eq!(t.state, DriveState::Enabled, "faults {:#x}", t.faults);
        let truth = h.rig.truth();
        assert!(
            (truth.shaft_angle_rad - f64::from(target)).abs() < 0.01,
            "true shaft angle {} for target {target}",
            truth.shaft_angle_rad
        );
        assert!((t.shaft_angle_rad - target).abs() < 0.01);
    }
    let wall = started.elapsed().as_secs_f64();
    println!(
        "lockstep: 4.5 s simulated in {wall:.3} s wall = {:.0}x real time",
        4.5 / wall
    );
}

#[test]
fn same_seed_same_run_other_seed_other_noise() {
    let run = |seed| {
        let mut h = Host::new(&uncoupled(), seed);
        h.start_position_mode();
        let mut torques = Vec::new();
        for _ in 0..200 {
            h.send(HostMsg::SetPoint(SetPoint::Position {
                angle_rad: 0.5,
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
                torque_ff_nm: 0.0,
            }));
            torques.push(h.next_telemetry().torque_nm);
        }
        torques
    };
    assert_eq!(run(9), run(9));
    assert_ne!(run(9), run(10));
}

#[test]
fn a_servo_rate_that_does_not_divide_the_physics_step_is_refused() {
    let mut c = SimConfig::ht04();
    c.device.servo_rate_hz = 3000;
    let err = SimRig::new(&c, 1)
        .err()
        .expect("3 kHz does not divide 10 kHz");
    assert!(err.to_string().contains("servo_rate_hz"), "{err}");
}

#[test]
fn the_default_rig_file_parses_with_its_device_table() {
    let c = SimConfig::ht04();
    assert_eq!(c.device.watchdog_ms, 50);
    assert_eq!(c.device.telemetry_rate_hz, 1000);
    let bad = loadrig_sim::params::RigParams::ht04_toml()
        .replace("watchdog_ms = 50", "watchdog_ms = \"soon\"");
    let err = SimConfig::from_toml_str(&bad).expect_err("a string is no watchdog period");
    assert!(err.to_string().contains("device"), "{err}");
}
