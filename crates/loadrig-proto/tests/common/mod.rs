//! Shared by the integration tests: sample messages of every variant,
//! proptest strategies for every type, and small helpers.
//!
//! Each test binary uses a different part of this module.
#![allow(dead_code)]

pub mod layout;

use loadrig_proto::{
    BoardHealth, Capabilities, Decoder, DeviceMsg, DriveMode, DriveState, FirmwareVersion,
    HandshakeReply, HostFrame, HostMsg, MAX_FRAME_LEN, MAX_PAYLOAD_LEN, RejectReason, ResetCause,
    ServoGains, SetPoint, Telemetry, WireMessage, encode_frame, fault, status,
};
use proptest::prelude::*;
use serde::{Serialize, de::DeserializeOwned};

// ---------------------------------------------------------------------------
// Encoding helpers

/// The framed bytes of `msg`, delimiter included.
pub fn frame<M: WireMessage>(msg: &M) -> Vec<u8> {
    let mut buf = [0u8; MAX_FRAME_LEN];
    encode_frame(msg, &mut buf)
        .expect("every message fits a MAX_FRAME_LEN buffer")
        .to_vec()
}

/// The postcard bytes of `value` (no CRC, no COBS).
pub fn payload<T: Serialize>(value: &T) -> Vec<u8> {
    let mut buf = [0u8; 4 * MAX_PAYLOAD_LEN];
    postcard::to_slice(value, &mut buf)
        .expect("value fits the scratch buffer")
        .to_vec()
}

/// A frame built by hand from an arbitrary payload: COBS(payload ‖ CRC) ‖ 0x00.
/// Lets tests send payloads that are not valid messages, with a valid CRC.
pub fn frame_raw(payload: &[u8]) -> Vec<u8> {
    let mut raw = payload.to_vec();
    raw.extend_from_slice(&loadrig_proto::CRC.checksum(payload).to_le_bytes());
    let mut out = vec![0u8; loadrig_proto::cobs::max_encoded_len(raw.len()) + 1];
    let n = loadrig_proto::cobs::encode(&raw, &mut out).expect("buffer sized by max_encoded_len");
    out.truncate(n);
    out.push(0);
    out
}

/// Feed `bytes` to a fresh decoder and collect every result.
pub fn decode_all<M: WireMessage>(
    bytes: &[u8],
) -> (Vec<Result<M, loadrig_proto::DecodeError>>, Decoder<M>) {
    let mut dec = Decoder::<M>::new();
    let mut out = Vec::new();
    dec.feed(bytes, |r| out.push(r));
    (out, dec)
}

/// NaN-aware equality: two messages are the same when their payloads are
/// the same bytes (postcard writes an f32 as its exact bits).
pub fn same_bits<T: Serialize>(a: &T, b: &T) -> bool {
    payload(a) == payload(b)
}

// ---------------------------------------------------------------------------
// Every variant, derived from the types themselves

/// Every variant of enum `T`, each with all-zero fields, straight from its
/// `Deserialize` impl: tag `i` followed by zero bytes decodes exactly when
/// `i` is a variant index (every field type of this protocol accepts zero
/// bytes: varint 0, `false`, variant 0, 0.0). Adding a variant extends
/// this list without anyone touching the tests.
pub fn all_variants<T: DeserializeOwned>() -> Vec<T> {
    let mut out = Vec::new();
    let mut bytes = [0u8; 2 * MAX_PAYLOAD_LEN];
    for tag in 0u8..128 {
        bytes[0] = tag;
        match postcard::take_from_bytes::<T>(&bytes) {
            Ok((v, _)) => out.push(v),
            Err(_) => break,
        }
    }
    // No gap: the tag after the last variant is rejected, and so is every
    // one after it.
    for tag in out.len() as u8..128 {
        bytes[0] = tag;
        assert!(
            postcard::take_from_bytes::<T>(&bytes).is_err(),
            "variant indices are not contiguous"
        );
    }
    out
}

/// The number of variants of enum `T`, as its `Deserialize` impl sees it.
pub fn variant_count<T: DeserializeOwned>() -> u32 {
    all_variants::<T>().len() as u32
}

/// The variant index of a top-level message, read back from its encoding.
pub fn tag_of<M: WireMessage>(msg: &M) -> u32 {
    let p = payload(msg);
    let mut rest = &p[..];
    for _ in 0..M::VARINTS_BEFORE_TAG {
        rest = loadrig_proto::framing::read_varint_u32(rest)
            .expect("leading varint")
            .1;
    }
    loadrig_proto::framing::read_varint_u32(rest)
        .expect("tag varint")
        .0
}

// ---------------------------------------------------------------------------
// Hand-picked samples

pub fn telemetry_example() -> Telemetry {
    Telemetry {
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
    }
}

/// A board reset by its watchdog after its previous boot overran ticks.
pub fn board_health_example() -> BoardHealth {
    BoardHealth {
        reset_cause: ResetCause::Watchdog,
        boots: 2,
        watchdog_resets: 1,
        tick_overruns: 0,
        tick_overruns_previous_boot: 3,
        tick_cycles_max: 14_210,
        tick_cycles_max_previous_boot: 41_870,
    }
}

pub fn capabilities_example() -> Capabilities {
    Capabilities {
        telemetry_rate_hz: 1000,
        max_telemetry_rate_hz: 2000,
        servo_rate_hz: 10_000,
        watchdog_ms: 50,
        torque_limit_nm: 50.0,
        torque_trip_nm: 60.0,
        angle_min_rad: -3.1,
        angle_max_rad: 3.1,
        velocity_limit_rad_s: 10.0,
        clutch_max_nm: 40.0,
        flags: 0b1110,
    }
}

/// Every host message variant with the largest encoding each field can
/// have (varints at their maximum).
pub fn worst_case_host() -> Vec<HostFrame> {
    let f = f32::MAX;
    let msgs = [
        HostMsg::Hello {
            protocol_version: u16::MAX,
        },
        HostMsg::Enable,
        HostMsg::Disable,
        HostMsg::EStop,
        HostMsg::ClearFault,
        HostMsg::SetDriveMode(DriveMode::Position),
        HostMsg::SetPoint(SetPoint::Position {
            angle_rad: f,
            velocity_rad_s: f,
            accel_rad_s2: f,
            torque_ff_nm: f,
        }),
        HostMsg::SetServoGains(ServoGains {
            pos_kp_per_s: f,
            vel_kp_nm_s_per_rad: f,
            vel_ki_nm_per_rad: f,
            inertia_ff_kg_m2: f,
            dither_nm: f,
        }),
        HostMsg::SetTelemetryRate { rate_hz: u16::MAX },
        HostMsg::TareTorque,
        HostMsg::SetClutch {
            engaged: true,
            torque_nm: f,
        },
        HostMsg::Heartbeat {
            host_time_us: u64::MAX,
        },
        HostMsg::ZeroMotor,
    ];
    msgs.into_iter()
        .map(|msg| HostFrame { seq: u32::MAX, msg })
        .collect()
}

/// Every device message variant with the largest encoding each field can
/// have.
pub fn worst_case_device() -> Vec<DeviceMsg> {
    let f = f32::MAX;
    vec![
        DeviceMsg::HelloReply(HandshakeReply {
            protocol_version: u16::MAX,
            firmware: FirmwareVersion {
                major: u8::MAX,
                minor: u8::MAX,
                patch: u8::MAX,
            },
            device_id: u32::MAX,
            capabilities: Capabilities {
                telemetry_rate_hz: u16::MAX,
                max_telemetry_rate_hz: u16::MAX,
                servo_rate_hz: u32::MAX,
                watchdog_ms: u16::MAX,
                torque_limit_nm: f,
                torque_trip_nm: f,
                angle_min_rad: f,
                angle_max_rad: f,
                velocity_limit_rad_s: f,
                clutch_max_nm: f,
                flags: u16::MAX,
            },
            board: BoardHealth {
                reset_cause: ResetCause::Unknown,
                boots: u32::MAX,
                watchdog_resets: u32::MAX,
                tick_overruns: u32::MAX,
                tick_overruns_previous_boot: u32::MAX,
                tick_cycles_max: u32::MAX,
                tick_cycles_max_previous_boot: u32::MAX,
            },
        }),
        DeviceMsg::Telemetry(Telemetry {
            time_us: u64::MAX,
            seq: u32::MAX,
            motor_angle_rad: f,
            shaft_angle_rad: f,
            motor_velocity_rad_s: f,
            shaft_velocity_rad_s: f,
            torque_nm: f,
            current_a: f,
            state: DriveState::EStop,
            mode: DriveMode::Position,
            faults: u16::MAX,
            status: u16::MAX,
            last_setpoint_seq: u32::MAX,
        }),
        DeviceMsg::Ack { seq: u32::MAX },
        DeviceMsg::Reject {
            seq: u32::MAX,
            reason: RejectReason::Unsupported,
        },
        DeviceMsg::Fault {
            time_us: u64::MAX,
            faults: u16::MAX,
        },
        DeviceMsg::HeartbeatEcho {
            seq: u32::MAX,
            host_time_us: u64::MAX,
        },
    ]
}

/// Representative host frames: every variant with zero fields, with
/// worst-case fields, and a few realistic ones.
pub fn representative_host() -> Vec<HostFrame> {
    let mut v: Vec<HostFrame> = all_variants::<HostMsg>()
        .into_iter()
        .map(|msg| HostFrame { seq: 0, msg })
        .collect();
    v.extend(worst_case_host());
    for sp in all_variants::<SetPoint>() {
        v.push(HostFrame {
            seq: 1000,
            msg: HostMsg::SetPoint(sp),
        });
    }
    for mode in all_variants::<DriveMode>() {
        v.push(HostFrame {
            seq: 77,
            msg: HostMsg::SetDriveMode(mode),
        });
    }
    v.extend([
        HostFrame {
            seq: 1,
            msg: HostMsg::Hello {
                protocol_version: 1,
            },
        },
        HostFrame {
            seq: 42,
            msg: HostMsg::SetPoint(SetPoint::Position {
                angle_rad: 1.745_329_3,
                velocity_rad_s: 0.0,
                accel_rad_s2: 0.0,
                torque_ff_nm: 0.0,
            }),
        },
        HostFrame {
            seq: 300_000,
            msg: HostMsg::Heartbeat {
                host_time_us: 1_234_567_890,
            },
        },
        HostFrame {
            seq: 9,
            msg: HostMsg::SetClutch {
                engaged: true,
                torque_nm: 5.5,
            },
        },
    ]);
    v
}

/// Representative device messages, as [`representative_host`].
pub fn representative_device() -> Vec<DeviceMsg> {
    let mut v = all_variants::<DeviceMsg>();
    v.extend(worst_case_device());
    for reason in all_variants::<RejectReason>() {
        v.push(DeviceMsg::Reject { seq: 5, reason });
    }
    for state in all_variants::<DriveState>() {
        v.push(DeviceMsg::Telemetry(Telemetry {
            state,
            ..telemetry_example()
        }));
    }
    v.extend([
        DeviceMsg::Telemetry(telemetry_example()),
        DeviceMsg::HelloReply(HandshakeReply {
            protocol_version: 1,
            firmware: FirmwareVersion {
                major: 0,
                minor: 3,
                patch: 1,
            },
            device_id: 0x00C0_FFEE,
            capabilities: capabilities_example(),
            board: board_health_example(),
        }),
        DeviceMsg::Fault {
            time_us: 5_000_000,
            faults: fault::WATCHDOG,
        },
        DeviceMsg::Ack { seq: 128 },
    ]);
    v
}

// ---------------------------------------------------------------------------
// Strategies

/// Any f32 bit pattern (NaNs, infinities, subnormals included) half of the
/// time, an ordinary finite value otherwise.
pub fn any_f32() -> impl Strategy<Value = f32> {
    prop_oneof![-1.0e4f32..1.0e4, any::<f32>()]
}

/// Finite values only.
pub fn finite_f32() -> BoxedStrategy<f32> {
    prop_oneof![
        -1.0e4f32..1.0e4,
        proptest::num::f32::POSITIVE
            | proptest::num::f32::NEGATIVE
            | proptest::num::f32::NORMAL
            | proptest::num::f32::SUBNORMAL
            | proptest::num::f32::ZERO
    ]
    .boxed()
}

/// Integers of every magnitude, so that every varint length is exercised.
pub fn var_u64() -> impl Strategy<Value = u64> {
    (0u32..64, any::<u64>()).prop_map(|(shift, v)| v >> shift)
}

pub fn var_u32() -> impl Strategy<Value = u32> {
    (0u32..32, any::<u32>()).prop_map(|(shift, v)| v >> shift)
}

pub fn var_u16() -> impl Strategy<Value = u16> {
    (0u32..16, any::<u16>()).prop_map(|(shift, v)| v >> shift)
}

pub fn drive_mode() -> impl Strategy<Value = DriveMode> {
    proptest::sample::select(all_variants::<DriveMode>())
}

pub fn drive_state() -> impl Strategy<Value = DriveState> {
    proptest::sample::select(all_variants::<DriveState>())
}

pub fn reject_reason() -> impl Strategy<Value = RejectReason> {
    proptest::sample::select(all_variants::<RejectReason>())
}

pub fn set_point(f: BoxedStrategy<f32>) -> impl Strategy<Value = SetPoint> {
    prop_oneof![
        f.clone()
            .prop_map(|torque_nm| SetPoint::Torque { torque_nm }),
        f.clone()
            .prop_map(|velocity_rad_s| SetPoint::Velocity { velocity_rad_s }),
        (f.clone(), f.clone(), f.clone(), f).prop_map(
            |(angle_rad, velocity_rad_s, accel_rad_s2, torque_ff_nm)| SetPoint::Position {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
                torque_ff_nm,
            }
        ),
    ]
}

pub fn servo_gains(f: BoxedStrategy<f32>) -> impl Strategy<Value = ServoGains> {
    (f.clone(), f.clone(), f.clone(), f.clone(), f).prop_map(|(a, b, c, d, e)| ServoGains {
        pos_kp_per_s: a,
        vel_kp_nm_s_per_rad: b,
        vel_ki_nm_per_rad: c,
        inertia_ff_kg_m2: d,
        dither_nm: e,
    })
}

pub fn host_msg(f: BoxedStrategy<f32>) -> impl Strategy<Value = HostMsg> {
    prop_oneof![
        var_u16().prop_map(|protocol_version| HostMsg::Hello { protocol_version }),
        Just(HostMsg::Enable),
        Just(HostMsg::Disable),
        Just(HostMsg::EStop),
        Just(HostMsg::ClearFault),
        drive_mode().prop_map(HostMsg::SetDriveMode),
        set_point(f.clone()).prop_map(HostMsg::SetPoint),
        servo_gains(f.clone()).prop_map(HostMsg::SetServoGains),
        var_u16().prop_map(|rate_hz| HostMsg::SetTelemetryRate { rate_hz }),
        Just(HostMsg::TareTorque),
        (any::<bool>(), f)
            .prop_map(|(engaged, torque_nm)| HostMsg::SetClutch { engaged, torque_nm }),
        var_u64().prop_map(|host_time_us| HostMsg::Heartbeat { host_time_us }),
        Just(HostMsg::ZeroMotor),
    ]
}

pub fn host_frame(f: BoxedStrategy<f32>) -> impl Strategy<Value = HostFrame> {
    (var_u32(), host_msg(f)).prop_map(|(seq, msg)| HostFrame { seq, msg })
}

pub fn capabilities(f: BoxedStrategy<f32>) -> impl Strategy<Value = Capabilities> {
    (
        (var_u16(), var_u16(), var_u32(), var_u16()),
        (f.clone(), f.clone(), f.clone(), f.clone(), f.clone(), f),
        var_u16(),
    )
        .prop_map(
            |((tr, mtr, sr, wd), (tl, tt, amin, amax, vl, cm), flags)| Capabilities {
                telemetry_rate_hz: tr,
                max_telemetry_rate_hz: mtr,
                servo_rate_hz: sr,
                watchdog_ms: wd,
                torque_limit_nm: tl,
                torque_trip_nm: tt,
                angle_min_rad: amin,
                angle_max_rad: amax,
                velocity_limit_rad_s: vl,
                clutch_max_nm: cm,
                flags,
            },
        )
}

pub fn board_health() -> impl Strategy<Value = BoardHealth> {
    (
        proptest::sample::select(all_variants::<ResetCause>()),
        (var_u32(), var_u32(), var_u32()),
        (var_u32(), var_u32(), var_u32()),
    )
        .prop_map(
            |(reset_cause, (boots, watchdog_resets, tick_overruns), (prev, max, prev_max))| {
                BoardHealth {
                    reset_cause,
                    boots,
                    watchdog_resets,
                    tick_overruns,
                    tick_overruns_previous_boot: prev,
                    tick_cycles_max: max,
                    tick_cycles_max_previous_boot: prev_max,
                }
            },
        )
}

pub fn handshake_reply(f: BoxedStrategy<f32>) -> impl Strategy<Value = HandshakeReply> {
    (
        var_u16(),
        any::<[u8; 3]>(),
        var_u32(),
        capabilities(f),
        board_health(),
    )
        .prop_map(
            |(protocol_version, [major, minor, patch], device_id, capabilities, board)| {
                HandshakeReply {
                    protocol_version,
                    firmware: FirmwareVersion {
                        major,
                        minor,
                        patch,
                    },
                    device_id,
                    capabilities,
                    board,
                }
            },
        )
}

pub fn telemetry(f: BoxedStrategy<f32>) -> impl Strategy<Value = Telemetry> {
    (
        (var_u64(), var_u32()),
        (f.clone(), f.clone(), f.clone(), f.clone(), f.clone(), f),
        (drive_state(), drive_mode(), var_u16(), var_u16(), var_u32()),
    )
        .prop_map(
            |((time_us, seq), (ma, sa, mv, sv, t, i), (state, mode, faults, status, lsp))| {
                Telemetry {
                    time_us,
                    seq,
                    motor_angle_rad: ma,
                    shaft_angle_rad: sa,
                    motor_velocity_rad_s: mv,
                    shaft_velocity_rad_s: sv,
                    torque_nm: t,
                    current_a: i,
                    state,
                    mode,
                    faults,
                    status,
                    last_setpoint_seq: lsp,
                }
            },
        )
}

pub fn device_msg(f: BoxedStrategy<f32>) -> impl Strategy<Value = DeviceMsg> {
    prop_oneof![
        handshake_reply(f.clone()).prop_map(DeviceMsg::HelloReply),
        telemetry(f).prop_map(DeviceMsg::Telemetry),
        var_u32().prop_map(|seq| DeviceMsg::Ack { seq }),
        (var_u32(), reject_reason()).prop_map(|(seq, reason)| DeviceMsg::Reject { seq, reason }),
        (var_u64(), var_u16()).prop_map(|(time_us, faults)| DeviceMsg::Fault { time_us, faults }),
        (var_u32(), var_u64())
            .prop_map(|(seq, host_time_us)| DeviceMsg::HeartbeatEcho { seq, host_time_us }),
    ]
}

/// Host frames with any float bit patterns.
pub fn any_host_frame() -> impl Strategy<Value = HostFrame> {
    host_frame(any_f32().boxed())
}

/// Device messages with any float bit patterns.
pub fn any_device_msg() -> impl Strategy<Value = DeviceMsg> {
    device_msg(any_f32().boxed())
}

// ---------------------------------------------------------------------------
// The layout of the whole protocol

/// A value of `T` with every field zero (decoded from zero bytes).
pub fn zeroed<T: DeserializeOwned>() -> T {
    postcard::take_from_bytes::<T>(&[0u8; 2 * MAX_PAYLOAD_LEN])
        .expect("zero bytes decode")
        .0
}

/// The layout of every type of the protocol, traced from one value of
/// every variant of every enum. Panics when an enum is incomplete or when a
/// new enum type appears that this function does not know yet.
pub fn protocol_registry() -> layout::Registry {
    let mut reg = layout::Registry::default();
    for msg in all_variants::<HostMsg>() {
        reg.add_value(&HostFrame { seq: 0, msg });
    }
    for mode in all_variants::<DriveMode>() {
        reg.add_value(&HostFrame {
            seq: 0,
            msg: HostMsg::SetDriveMode(mode),
        });
    }
    for sp in all_variants::<SetPoint>() {
        reg.add_value(&HostFrame {
            seq: 0,
            msg: HostMsg::SetPoint(sp),
        });
    }
    for msg in all_variants::<DeviceMsg>() {
        reg.add_value(&msg);
    }
    for state in all_variants::<DriveState>() {
        reg.add_value(&DeviceMsg::Telemetry(Telemetry { state, ..zeroed() }));
    }
    for reason in all_variants::<RejectReason>() {
        reg.add_value(&DeviceMsg::Reject { seq: 0, reason });
    }
    for reset_cause in all_variants::<ResetCause>() {
        let Some(DeviceMsg::HelloReply(h)) = all_variants::<DeviceMsg>().into_iter().next() else {
            panic!("HelloReply is variant 0 of DeviceMsg");
        };
        reg.add_value(&DeviceMsg::HelloReply(HandshakeReply {
            board: BoardHealth {
                reset_cause,
                ..h.board
            },
            ..h
        }));
    }
    for (name, def) in &reg.types {
        if let layout::TypeDef::Enum(variants) = def {
            let count = match *name {
                "HostMsg" => variant_count::<HostMsg>(),
                "DriveMode" => variant_count::<DriveMode>(),
                "SetPoint" => variant_count::<SetPoint>(),
                "DeviceMsg" => variant_count::<DeviceMsg>(),
                "DriveState" => variant_count::<DriveState>(),
                "RejectReason" => variant_count::<RejectReason>(),
                "ResetCause" => variant_count::<ResetCause>(),
                other => panic!(
                    "enum {other} is new: trace all its variants in protocol_registry() (tests/common/mod.rs)"
                ),
            };
            assert_eq!(
                variants.keys().copied().collect::<Vec<_>>(),
                (0..count).collect::<Vec<_>>(),
                "not every variant of {name} was traced"
            );
        }
    }
    reg
}
