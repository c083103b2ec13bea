//! The CPU budget of the device core on a Cortex-M3 (QEMU mps2-an385).
//!
//! Runs the firmware's servo step (`loadrig_device::Firmware::servo_tick`)
//! over a fake board at the bench's rates, with the host's frames fed as
//! real protocol bytes and the telemetry encoded, and counts the
//! instructions of each call (see `meter`). Prints what the counts belong
//! to over semihosting; the QEMU plugin prints the counts;
//! `scripts/m3-budget.sh` puts the two together. One channel per kind of
//! call (the `CH_*` constants); README.md beside Cargo.toml has the rest.
#![no_std]
#![no_main]

mod meter;
mod rig;

use core::arch::asm;
use core::hint::black_box;

use cortex_m as _;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use loadrig_device::{BoardConfig, DeviceConfig, Firmware, LowerLoop};
use loadrig_proto::{
    Decoder, DeviceMsg, DriveMode, DriveState, HostFrame, HostMsg, MAX_FRAME_LEN, PROTOCOL_VERSION,
    SetPoint, encode_frame,
};

use meter::Meter;
use rig::{FakeBoard, Motor};

/// Rate of `servo_tick` (the motor bus's command rate).
const SERVO_RATE_HZ: u32 = 2000;
const TELEMETRY_RATE_HZ: u16 = 1000;
/// Host set points, one per host control period.
const SETPOINT_PERIOD_US: u64 = 1000;
/// Simulated time of each run.
const RUN_US: u64 = 5_000_000;
/// The host stalls (sends nothing) for this long from `STALL_AT_US`: the
/// set point goes stale after 5 ms and the device holds.
const STALL_AT_US: u64 = 2_000_000;
const STALL_US: u64 = 20_000;
const SETPOINT_TIMEOUT_US: u32 = 5000;

// Channels.
const CH_EMPTY: usize = 0;
const CH_LOOP_ASM: usize = 1;
const CH_PD_TICK_TEL: usize = 2;
const CH_PD_TICK: usize = 3;
const CH_RX_SETPOINT: usize = 4;
const CH_TX_TELEMETRY: usize = 5;
const CH_RX_OTHER: usize = 6;
const CH_TX_OTHER: usize = 7;
const CH_TX_NONE: usize = 8;
const CH_DECODE_ONLY: usize = 9;
const CH_TICK_DISABLED: usize = 10;
const CH_CASCADE_TICK_TEL: usize = 11;
const CH_CASCADE_TICK: usize = 12;
const CH_LOOP_10: usize = 13;
const CH_LOOP_1000: usize = 14;
const CH_PD_TICK_STALE: usize = 15;
const CH_CASCADE_TICK_STALE: usize = 16;

/// The firmware's own settings, so that the budget measures what ships.
#[path = "../../stm32f103/src/config.rs"]
#[allow(dead_code)]
mod fw_config;

/// The firmware's device settings with `lower_loop`; the run's rates must
/// be the firmware's (checked).
fn device_config(lower_loop: LowerLoop) -> DeviceConfig {
    let cfg = DeviceConfig {
        lower_loop,
        ..fw_config::device_config()
    };
    assert!(
        cfg.servo_rate_hz == SERVO_RATE_HZ
            && cfg.telemetry_rate_hz == TELEMETRY_RATE_HZ
            && cfg.setpoint_timeout_us == SETPOINT_TIMEOUT_US,
        "the budget run's rates differ from firmware/stm32f103/src/config.rs"
    );
    cfg
}

fn board_config() -> BoardConfig {
    fw_config::board_config()
}

#[entry]
fn main() -> ! {
    let mut m = Meter::new();
    name_channels(&mut m);

    calibrate(&mut m);
    validate(&mut m);

    let pd = run(
        &mut m,
        LowerLoop::MotorPd,
        [CH_PD_TICK_TEL, CH_PD_TICK, CH_PD_TICK_STALE],
    );
    let cascade = run(
        &mut m,
        LowerLoop::Cascade,
        [CH_CASCADE_TICK_TEL, CH_CASCADE_TICK, CH_CASCADE_TICK_STALE],
    );

    hprintln!(
        "m3b-info servo_rate_hz={} telemetry_rate_hz={} setpoint_rate_hz={} run_s={} firmware_bytes={} insns_per_systick={} stack_window_bytes={}",
        SERVO_RATE_HZ,
        TELEMETRY_RATE_HZ,
        1_000_000 / SETPOINT_PERIOD_US,
        RUN_US / 1_000_000,
        core::mem::size_of::<Firmware>(),
        meter::INSNS_PER_SYSTICK,
        meter::STACK_WINDOW
    );
    pd.print("MotorPd");
    cascade.print("Cascade");
    for ch in 0..meter::CHANNELS {
        let s = &m.systick[ch];
        if s.n == 0 {
            continue;
        }
        hprintln!(
            "m3b-guest ch={} name={} systick_n={} systick_min={} systick_max={} systick_sum={} stack_bytes={}",
            ch,
            m.names[ch],
            s.n,
            s.min,
            s.max,
            s.sum,
            m.stack[ch]
        );
    }
    let ok = pd.ok() && cascade.ok();
    hprintln!("m3b-done ok={}", ok);
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::wfi();
    }
}

fn name_channels(m: &mut Meter) {
    m.name(CH_EMPTY, "empty_region");
    m.name(CH_LOOP_ASM, "validation_asm_loop_1000x10");
    m.name(CH_LOOP_10, "validation_spin_10x10");
    m.name(CH_LOOP_1000, "validation_spin_1000x10");
    m.name(CH_PD_TICK_TEL, "servo_tick_motorpd_with_telemetry");
    m.name(CH_PD_TICK, "servo_tick_motorpd");
    m.name(CH_CASCADE_TICK_TEL, "servo_tick_cascade_with_telemetry");
    m.name(CH_CASCADE_TICK, "servo_tick_cascade");
    m.name(CH_PD_TICK_STALE, "servo_tick_motorpd_setpoint_stale");
    m.name(CH_CASCADE_TICK_STALE, "servo_tick_cascade_setpoint_stale");
    m.name(CH_TICK_DISABLED, "servo_tick_disabled");
    m.name(CH_RX_SETPOINT, "uart_receive_setpoint_frame");
    m.name(CH_RX_OTHER, "uart_receive_other_frame");
    m.name(CH_DECODE_ONLY, "decoder_push_setpoint_frame");
    m.name(CH_TX_TELEMETRY, "uart_transmit_telemetry_frame");
    m.name(CH_TX_OTHER, "uart_transmit_other_frame");
    m.name(CH_TX_NONE, "uart_transmit_empty_queue");
}

/// The empty region: the markers' own cost, subtracted from every channel.
fn calibrate(m: &mut Meter) {
    for _ in 0..100 {
        measure!(m, _r => CH_EMPTY, ());
    }
}

/// Loops of known length. `asm_loop` has its markers inside the assembly:
/// exactly 1 (BEGIN) + 1 (movw) + 1000 × 10 = 10002 instructions. `spin(n)`
/// runs 10·n + a few through the `measure!` path; its 10 and 1000
/// iteration channels must differ by exactly 9900.
fn validate(m: &mut Meter) {
    for _ in 0..10 {
        let t0 = Meter::systick_now();
        asm_loop();
        let t1 = Meter::systick_now();
        meter::commit(CH_LOOP_ASM);
        m.record(CH_LOOP_ASM, t0, t1, 0);
    }
    for _ in 0..10 {
        measure!(m, _r => CH_LOOP_10, spin(black_box(10)));
        measure!(m, _r => CH_LOOP_1000, spin(black_box(1000)));
    }
}

#[inline(never)]
fn asm_loop() {
    unsafe {
        asm!(
            ".inst.w 0xf3af80a0",
            "movw {n}, #1000",
            "2:",
            "adds {a}, {a}, #1",
            "eors {b}, {b}, {a}",
            "adds {c}, {c}, {b}",
            "lsls {c}, {c}, #1",
            "orrs {a}, {a}, {c}",
            "ands {b}, {b}, {a}",
            "adds {c}, {c}, #3",
            "mvns {b}, {b}",
            "subs {n}, {n}, #1",
            "bne 2b",
            ".inst.w 0xf3af80a1",
            n = out(reg) _,
            a = inout(reg) 0u32 => _,
            b = inout(reg) 0u32 => _,
            c = inout(reg) 0u32 => _,
        );
    }
}

/// 8 NOPs + subs + bne per iteration.
#[inline(never)]
fn spin(n: u32) {
    unsafe {
        asm!(
            "2:",
            "nop", "nop", "nop", "nop", "nop", "nop", "nop", "nop",
            "subs {n}, {n}, #1",
            "bne 2b",
            n = inout(reg) n => _,
            options(nomem, nostack),
        );
    }
}

/// The host's side: frame numbering and encoding.
struct Host {
    seq: u32,
    buf: [u8; MAX_FRAME_LEN],
}

impl Host {
    fn frame(&mut self, msg: HostMsg) -> &[u8] {
        let frame = HostFrame { seq: self.seq, msg };
        self.seq = self.seq.wrapping_add(1);
        encode_frame(&frame, &mut self.buf).unwrap()
    }
}

/// What a run did, to check it was the realistic run it claims to be.
struct RunSummary {
    state: DriveState,
    faults: u16,
    ticks: u32,
    telemetry_received: u32,
    acks: u32,
    rejects: u32,
    hello_replies: u32,
    setpoints_sent: u32,
    setpoint_timeouts: u64,
    motor_replies: u64,
    motor_reply_misses: u64,
    host_frames_ok: u64,
    /// Largest |motor angle − set point| after the first second, µrad.
    max_tracking_error_urad: u32,
    max_angle_mrad: u32,
}

impl RunSummary {
    fn ok(&self) -> bool {
        self.state == DriveState::Enabled
            && self.faults == 0
            && self.rejects == 0
            && self.hello_replies == 1
            && self.acks == 3
            && self.setpoint_timeouts == 1
    }

    fn print(&self, name: &str) {
        hprintln!(
            "m3b-run lower_loop={} state={:?} faults={:#x} ticks={} telemetry_received={} hello_replies={} acks={} rejects={} setpoints_sent={} host_frames_decoded={} setpoint_timeouts={} motor_replies={} motor_reply_misses={} max_tracking_error_mrad={}.{:03} max_angle_mrad={} ok={}",
            name,
            self.state,
            self.faults,
            self.ticks,
            self.telemetry_received,
            self.hello_replies,
            self.acks,
            self.rejects,
            self.setpoints_sent,
            self.host_frames_ok,
            self.setpoint_timeouts,
            self.motor_replies,
            self.motor_reply_misses,
            self.max_tracking_error_urad / 1000,
            self.max_tracking_error_urad % 1000,
            self.max_angle_mrad,
            self.ok()
        );
    }
}

/// A sine of the position set point, by rotation (no libm in the harness).
struct Sine {
    s: f32,
    c: f32,
    cos_w: f32,
    sin_w: f32,
    amplitude: f32,
    omega: f32,
}

impl Sine {
    fn new(amplitude: f32, freq_hz: f32, step_s: f32) -> Self {
        let omega = core::f32::consts::TAU * freq_hz;
        let w = omega * step_s;
        let w2 = w * w;
        Self {
            s: 0.0,
            c: 1.0,
            cos_w: 1.0 - w2 / 2.0 + w2 * w2 / 24.0,
            sin_w: w - w * w2 / 6.0 + w * w2 * w2 / 120.0,
            amplitude,
            omega,
        }
    }

    /// Angle, velocity, acceleration now; then one step on.
    fn next(&mut self) -> (f32, f32, f32) {
        let a = self.amplitude;
        let out = (
            a * self.s,
            a * self.omega * self.c,
            -a * self.omega * self.omega * self.s,
        );
        let s = self.s * self.cos_w + self.c * self.sin_w;
        self.c = self.c * self.cos_w - self.s * self.sin_w;
        self.s = s;
        out
    }
}

/// One realistic run: handshake, mode, tare and enable as protocol bytes,
/// then position set points at 1 kHz (with one host stall), servo ticks at
/// `SERVO_RATE_HZ`, every telemetry frame encoded.
/// `tick_channels`: servo ticks that queued telemetry, that did not, and
/// those while the set point was stale.
fn run(m: &mut Meter, lower: LowerLoop, tick_channels: [usize; 3]) -> RunSummary {
    let [ch_tick_tel, ch_tick, ch_tick_stale] = tick_channels;
    let mut fw = Firmware::new(device_config(lower), board_config()).unwrap();
    let mut board = FakeBoard::new();
    let mut motor = Motor::new(1, board_config().motor.limits);
    let mut host = Host {
        seq: 0,
        buf: [0; MAX_FRAME_LEN],
    };
    let mut host_rx = Decoder::<DeviceMsg>::new();
    let mut probe_decoder = Decoder::<HostFrame>::new();
    let mut out = [0u8; MAX_FRAME_LEN];
    let mut sine = Sine::new(1.5, 1.0, SETPOINT_PERIOD_US as f32 * 1e-6);

    let tick_us = 1_000_000 / u64::from(SERVO_RATE_HZ);
    let dt_s = 1.0 / SERVO_RATE_HZ as f32;
    let mut s = RunSummary {
        state: DriveState::Disabled,
        faults: 0,
        ticks: 0,
        telemetry_received: 0,
        acks: 0,
        rejects: 0,
        hello_replies: 0,
        setpoints_sent: 0,
        setpoint_timeouts: 0,
        motor_replies: 0,
        motor_reply_misses: 0,
        host_frames_ok: 0,
        max_tracking_error_urad: 0,
        max_angle_mrad: 0,
    };
    let mut last_setpoint_us: Option<u64> = None;
    let mut angle_ref = 0.0f32;
    let mut now_us = 0u64;
    let mut next_host_us = 0u64;
    while now_us < RUN_US {
        board.now_us = now_us;

        // The host's frame of this millisecond, as UART bytes.
        if now_us >= next_host_us {
            next_host_us += SETPOINT_PERIOD_US;
            let ms = now_us / 1000;
            let msg = match ms {
                5 => Some(HostMsg::Hello {
                    protocol_version: PROTOCOL_VERSION,
                }),
                6 => Some(HostMsg::SetDriveMode(DriveMode::Position)),
                7 => Some(HostMsg::TareTorque),
                8 => Some(HostMsg::Enable),
                _ if ms >= 10 && !(STALL_AT_US..STALL_AT_US + STALL_US).contains(&now_us) => {
                    let (angle_rad, velocity_rad_s, accel_rad_s2) = sine.next();
                    angle_ref = angle_rad;
                    Some(HostMsg::SetPoint(SetPoint::Position {
                        angle_rad,
                        velocity_rad_s,
                        accel_rad_s2,
                        // The torque loading's feed-forward: a load of the
                        // rig's range, so the sum and clamp are exercised.
                        torque_ff_nm: 10.0,
                    }))
                }
                _ => None,
            };
            if let Some(msg) = msg {
                let is_setpoint = matches!(msg, HostMsg::SetPoint(_));
                let bytes = host.frame(msg);
                if is_setpoint {
                    s.setpoints_sent += 1;
                    last_setpoint_us = Some(now_us);
                    // The decoder alone (COBS, CRC, postcard), for comparison.
                    let mut frame = None;
                    measure!(m, _r => CH_DECODE_ONLY, {
                        for &b in bytes {
                            if let Some(r) = probe_decoder.push(b) {
                                frame = Some(r);
                            }
                        }
                    });
                    if !matches!(frame, Some(Ok(_))) {
                        panic!("probe decoder");
                    }
                }
                let ch = if is_setpoint {
                    CH_RX_SETPOINT
                } else {
                    CH_RX_OTHER
                };
                measure!(m, _r => ch, fw.uart_receive(now_us, bytes));
            }
        }

        // The servo step.
        let sent_before = fw.device().stats().telemetry_sent;
        measure!(m, _r => {
            let d = fw.device();
            let stale = last_setpoint_us
                .is_some_and(|t| now_us - t > u64::from(SETPOINT_TIMEOUT_US));
            if d.state() != DriveState::Enabled {
                CH_TICK_DISABLED
            } else if stale {
                ch_tick_stale
            } else if d.stats().telemetry_sent != sent_before {
                ch_tick_tel
            } else {
                ch_tick
            }
        }, fw.servo_tick(&mut board));
        s.ticks += 1;

        // Drain the UART queue, decoding on the host's side.
        loop {
            let mut kind = CH_TX_NONE;
            let frame = measure!(m, r => {
                if let Some(bytes) = r {
                    kind = CH_TX_OTHER;
                    for &b in bytes.iter() {
                        if let Some(msg) = host_rx.push(b) {
                            match msg {
                                Ok(DeviceMsg::Telemetry(_)) => {
                                    s.telemetry_received += 1;
                                    kind = CH_TX_TELEMETRY;
                                }
                                Ok(DeviceMsg::Ack { .. }) => s.acks += 1,
                                Ok(DeviceMsg::Reject { .. }) => s.rejects += 1,
                                Ok(DeviceMsg::HelloReply(_)) => s.hello_replies += 1,
                                _ => {}
                            }
                        }
                    }
                }
                kind
            }, fw.uart_transmit(&mut out));
            if frame.is_none() {
                break;
            }
        }

        motor.step(&mut board, dt_s);
        if now_us >= 1_000_000 && last_setpoint_us == Some(now_us - now_us % 1000) {
            let e = ((motor.angle_rad - angle_ref) * 1e6) as i32;
            s.max_tracking_error_urad = s.max_tracking_error_urad.max(e.unsigned_abs());
        }
        s.max_angle_mrad = s
            .max_angle_mrad
            .max(((motor.angle_rad * 1000.0) as i32).unsigned_abs());
        now_us += tick_us;
    }
    let d = fw.device();
    let st = d.stats();
    s.state = d.state();
    s.faults = d.faults();
    s.setpoint_timeouts = st.setpoint_timeouts;
    s.motor_replies = st.motor_replies;
    s.motor_reply_misses = st.motor_reply_misses;
    s.host_frames_ok = st.rx.frames_ok;
    s
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo) -> ! {
    hprintln!("m3b-panic {}", info);
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
