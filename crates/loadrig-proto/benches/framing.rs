//! Encode and decode time of one frame: a telemetry frame (the 1 kHz
//! device -> host stream) and a position set point (the host's reply).
//!
//! `cargo bench -p loadrig-proto --bench framing`

// `criterion_group!` defines `pub fn benches()`, which no doc comment can
// reach (an attribute on the macro call is ignored).
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use loadrig_proto::{
    Decoder, DeviceMsg, DriveMode, DriveState, HostFrame, HostMsg, MAX_FRAME_LEN, SetPoint,
    Telemetry, WireMessage, encode_frame, status,
};

fn telemetry() -> DeviceMsg {
    DeviceMsg::Telemetry(Telemetry {
        time_us: 754_213_000,
        seq: 754_213,
        motor_angle_rad: std::f32::consts::FRAC_PI_6,
        shaft_angle_rad: 0.518_2,
        motor_velocity_rad_s: 1.25,
        shaft_velocity_rad_s: 1.21,
        torque_nm: 12.4,
        current_a: 3.1,
        state: DriveState::Enabled,
        mode: DriveMode::Position,
        faults: 0,
        status: status::HANDSHAKE_DONE,
        last_setpoint_seq: 754_180,
    })
}

fn set_point() -> HostFrame {
    HostFrame {
        seq: 754_181,
        msg: HostMsg::SetPoint(SetPoint::Position {
            angle_rad: 0.53,
            velocity_rad_s: 1.25,
            accel_rad_s2: 0.1,
            torque_ff_nm: 0.0,
        }),
    }
}

fn bench_message<M: WireMessage>(c: &mut Criterion, name: &str, msg: &M) {
    let mut buf = [0u8; MAX_FRAME_LEN];
    let frame = encode_frame(msg, &mut buf).expect("fits").to_vec();
    let mut group = c.benchmark_group(name);
    group.throughput(Throughput::Bytes(frame.len() as u64));

    group.bench_function("encode", |b| {
        let mut out = [0u8; MAX_FRAME_LEN];
        b.iter(|| {
            let f = encode_frame(black_box(msg), &mut out).expect("fits");
            black_box(f.len())
        })
    });

    group.bench_function("decode", |b| {
        let mut dec = Decoder::<M>::new();
        b.iter(|| {
            let mut last = None;
            for &byte in black_box(&frame[..]) {
                if let Some(r) = dec.push(byte) {
                    last = Some(r.is_ok());
                }
            }
            assert_eq!(last, Some(true));
            black_box(last)
        })
    });
    group.finish();
}

fn framing(c: &mut Criterion) {
    bench_message(c, "telemetry_frame", &telemetry());
    bench_message(c, "setpoint_frame", &set_point());
}

criterion_group!(benches, framing);
criterion_main!(benches);
