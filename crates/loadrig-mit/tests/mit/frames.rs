//! Fixed vectors and edge cases of the HT04 (MIT Mini Cheetah) frames.

use loadrig_mit::{
    COMMAND_LEN, Command, ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, Field, FrameError, InvalidLimits,
    KD_BITS, KP_BITS, Limits, MotorFrame, POSITION_BITS, PackError, REPLY_LEN, Range, Reply,
    ReplyFilter, ReplyStats, SET_ZERO, TORQUE_BITS, VELOCITY_BITS, command_codes, float_to_uint,
    pack_command, pack_reply, parse_to_motor, uint_to_float, unpack_command,
};

const FIELDS: [Field; 5] = [
    Field::Position,
    Field::Velocity,
    Field::Kp,
    Field::Kd,
    Field::Torque,
];

fn bits(field: Field) -> u32 {
    match field {
        Field::Position => POSITION_BITS,
        Field::Velocity => VELOCITY_BITS,
        Field::Kp => KP_BITS,
        Field::Kd => KD_BITS,
        Field::Torque => TORQUE_BITS,
    }
}

fn range(lim: &Limits, field: Field) -> Range {
    match field {
        Field::Position => lim.p_rad,
        Field::Velocity => lim.v_rad_s,
        Field::Kp => lim.kp_nm_per_rad,
        Field::Kd => lim.kd_nm_s_per_rad,
        Field::Torque => lim.t_nm,
    }
}

fn range_mut(lim: &mut Limits, field: Field) -> &mut Range {
    match field {
        Field::Position => &mut lim.p_rad,
        Field::Velocity => &mut lim.v_rad_s,
        Field::Kp => &mut lim.kp_nm_per_rad,
        Field::Kd => &mut lim.kd_nm_s_per_rad,
        Field::Torque => &mut lim.t_nm,
    }
}

fn get(cmd: &Command, field: Field) -> f32 {
    match field {
        Field::Position => cmd.p_des_rad,
        Field::Velocity => cmd.v_des_rad_s,
        Field::Kp => cmd.kp_nm_per_rad,
        Field::Kd => cmd.kd_nm_s_per_rad,
        Field::Torque => cmd.t_ff_nm,
    }
}

fn set(cmd: &mut Command, field: Field, x: f32) {
    match field {
        Field::Position => cmd.p_des_rad = x,
        Field::Velocity => cmd.v_des_rad_s = x,
        Field::Kp => cmd.kp_nm_per_rad = x,
        Field::Kd => cmd.kd_nm_s_per_rad = x,
        Field::Torque => cmd.t_ff_nm = x,
    }
}

/// One LSB of `bits` bits over `r`, plus the f32 rounding of coding and
/// decoding (a few ulps of the span and of the range's magnitude).
fn one_lsb(r: Range, bits: u32) -> f32 {
    r.lsb(bits) + 8.0 * f32::EPSILON * ((r.max - r.min) + r.min.abs().max(r.max.abs()))
}

/// A command with every field in the middle of its range.
fn mid_command(lim: &Limits) -> Command {
    let mut cmd = Command::default();
    for field in FIELDS {
        let r = range(lim, field);
        set(&mut cmd, field, 0.5 * (r.min + r.max));
    }
    cmd
}

// ---- 1. Golden vector and special frames -----------------------------------

#[test]
fn golden_all_zero_command_t_max_18_nm_packs_to_7f_ff_7f_f0_00_00_07_ff() {
    let packed = pack_command(&Command::ZERO_TORQUE, &Limits::ht04(18.0)).unwrap();
    assert_eq!(
        packed.data,
        [0x7F, 0xFF, 0x7F, 0xF0, 0x00, 0x00, 0x07, 0xFF]
    );
    assert!(!packed.clamped);
    // Same vector from `Default`, and the codes as the driver reads them.
    assert_eq!(
        pack_command(&Command::default(), &Limits::ht04(18.0)).unwrap(),
        packed
    );
    assert_eq!(
        command_codes(&packed.data),
        [0x7FFF, 0x7FF, 0x000, 0x000, 0x7FF]
    );
}

#[test]
fn golden_all_zero_command_torque_code_independent_of_symmetric_t_max_nm() {
    // Zero torque is the middle of any symmetric range: same bytes for the
    // ±18, ±35 and ±40 N·m firmwares.
    for t_max_nm in [18.0, 35.0, 40.0] {
        let packed = pack_command(&Command::ZERO_TORQUE, &Limits::ht04(t_max_nm)).unwrap();
        assert_eq!(
            packed.data,
            [0x7F, 0xFF, 0x7F, 0xF0, 0x00, 0x00, 0x07, 0xFF],
            "t_max {t_max_nm} N·m"
        );
    }
}

#[test]
fn special_frames_have_the_reference_bytes() {
    assert_eq!(
        ENTER_MOTOR_MODE,
        [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFC]
    );
    assert_eq!(
        EXIT_MOTOR_MODE,
        [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFD]
    );
    assert_eq!(SET_ZERO, [0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0xFE]);
    assert_eq!(COMMAND_LEN, 8);
    assert_eq!(REPLY_LEN, 6);
}

#[test]
fn golden_reply_at_zero_state_packs_to_id_7f_ff_7f_f7_ff() {
    let reply = Reply {
        motor_id: 3,
        ..Reply::default()
    };
    assert_eq!(
        pack_reply(&reply, &Limits::ht04(18.0)),
        [0x03, 0x7F, 0xFF, 0x7F, 0xF7, 0xFF]
    );
}

// ---- 3. Clamping, non-finite refusal, Limits::validate ---------------------

#[test]
fn in_range_command_including_range_ends_is_not_clamped() {
    let lim = Limits::ht04(18.0);
    assert!(!pack_command(&mid_command(&lim), &lim).unwrap().clamped);
    for field in FIELDS {
        let r = range(&lim, field);
        for x in [r.min, r.max] {
            let mut cmd = mid_command(&lim);
            set(&mut cmd, field, x);
            let packed = pack_command(&cmd, &lim).unwrap();
            assert!(!packed.clamped, "{} = {x}", field.name());
        }
    }
}

#[test]
fn out_of_range_finite_field_is_clamped_to_the_range_end_within_one_lsb() {
    for lim in [
        Limits::ht04(18.0),
        Limits::ht04(40.0),
        Limits {
            p_rad: Range::new(-3.0, 10.0),
            v_rad_s: Range::new(5.0, 7.5),
            kp_nm_per_rad: Range::new(-1.0, 0.0),
            kd_nm_s_per_rad: Range::new(0.1, 0.2),
            t_nm: Range::new(-40.0, 12.0),
        },
    ] {
        for field in FIELDS {
            let r = range(&lim, field);
            let lsb = r.lsb(bits(field));
            let tol = one_lsb(r, bits(field));
            let span = r.max - r.min;
            let highs = [r.max + lsb, r.max + span, r.max.next_up(), 1.0e30, f32::MAX];
            let lows = [
                r.min - lsb,
                r.min - span,
                r.min.next_down(),
                -1.0e30,
                f32::MIN,
            ];
            for (xs, end) in [(highs, r.max), (lows, r.min)] {
                for x in xs {
                    let mut cmd = mid_command(&lim);
                    set(&mut cmd, field, x);
                    let packed = pack_command(&cmd, &lim).unwrap();
                    assert!(packed.clamped, "{} = {x} not flagged", field.name());
                    let back = get(&unpack_command(&packed.data, &lim), field);
                    assert!(
                        (back - end).abs() <= tol,
                        "{} = {x}: unpacked {back}, range end {end}, lsb {lsb}",
                        field.name()
                    );
                    // The other fields are untouched by the clamping.
                    let mid = mid_command(&lim);
                    for other in FIELDS.into_iter().filter(|&f| f != field) {
                        let got = get(&unpack_command(&packed.data, &lim), other);
                        let want = get(&mid, other);
                        let other_tol = one_lsb(range(&lim, other), bits(other));
                        assert!((got - want).abs() <= other_tol, "{}", other.name());
                    }
                }
            }
        }
    }
}

#[test]
fn clamped_high_value_codes_to_all_ones_and_low_value_to_zero() {
    let lim = Limits::ht04(18.0);
    let mut high = Command::default();
    let mut low = Command::default();
    for field in FIELDS {
        set(&mut high, field, 1.0e9);
        set(&mut low, field, -1.0e9);
    }
    let high = pack_command(&high, &lim).unwrap();
    let low = pack_command(&low, &lim).unwrap();
    assert!(high.clamped && low.clamped);
    assert_eq!(high.data, [0xFF; 8]);
    assert_eq!(low.data, [0x00; 8]);
}

#[test]
fn non_finite_field_is_refused_naming_that_field() {
    let lim = Limits::ht04(18.0);
    for field in FIELDS {
        for x in [f32::NAN, -f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
            let mut cmd = mid_command(&lim);
            set(&mut cmd, field, x);
            assert_eq!(
                pack_command(&cmd, &lim),
                Err(PackError { field }),
                "{} = {x}",
                field.name()
            );
        }
    }
}

#[test]
fn pack_error_message_names_the_field() {
    for field in FIELDS {
        let msg = PackError { field }.to_string();
        assert!(msg.contains(field.name()), "{msg}");
    }
    let names: Vec<&str> = FIELDS.iter().map(|f| f.name()).collect();
    assert_eq!(names, ["position", "velocity", "kp", "kd", "torque"]);
}

#[test]
fn ht04_limits_for_18_35_40_nm_are_valid() {
    for t_max_nm in [18.0, 35.0, 40.0] {
        let lim = Limits::ht04(t_max_nm);
        assert_eq!(lim.validate(), Ok(()));
        assert_eq!(lim.t_nm, Range::new(-t_max_nm, t_max_nm));
        assert_eq!(lim.p_rad, Range::new(-95.5, 95.5));
        assert_eq!(lim.v_rad_s, Range::new(-45.0, 45.0));
        assert_eq!(lim.kp_nm_per_rad, Range::new(0.0, 500.0));
        assert_eq!(lim.kd_nm_s_per_rad, Range::new(0.0, 5.0));
    }
}

#[test]
fn ht04_limits_with_zero_negative_or_nan_t_max_nm_are_rejected() {
    for t_max_nm in [0.0, -18.0, f32::NAN, f32::INFINITY] {
        assert_eq!(
            Limits::ht04(t_max_nm).validate(),
            Err(InvalidLimits {
                field: Field::Torque
            }),
            "t_max {t_max_nm} N·m"
        );
    }
}

#[test]
fn validate_rejects_nan_infinite_and_empty_or_inverted_range_per_field() {
    let bad = [
        Range::new(f32::NAN, 1.0),
        Range::new(0.0, f32::NAN),
        Range::new(f32::NAN, f32::NAN),
        Range::new(f32::NEG_INFINITY, 1.0),
        Range::new(0.0, f32::INFINITY),
        Range::new(f32::NEG_INFINITY, f32::INFINITY),
        Range::new(1.0, 1.0),
        Range::new(0.0, -0.0),
        Range::new(2.0, 1.0),
        Range::symmetric(-5.0),
    ];
    for field in FIELDS {
        for r in bad {
            let mut lim = Limits::ht04(18.0);
            *range_mut(&mut lim, field) = r;
            let err = lim.validate();
            assert_eq!(err, Err(InvalidLimits { field }), "{} {r:?}", field.name());
            let msg = InvalidLimits { field }.to_string();
            assert!(msg.contains(field.name()), "{msg}");
        }
    }
}

#[test]
fn validate_rejects_a_finite_range_too_wide_for_the_fixed_point_arithmetic() {
    // Finite ends, max > min, but `span * (2^16 - 1)` overflows f32: packing
    // would code NaN/∞ and unpacking would return NaN.
    for field in FIELDS {
        for r in [
            Range::new(f32::MIN, f32::MAX),
            Range::symmetric(1.0e34),
            Range::new(0.0, 1.0e34),
        ] {
            let mut lim = Limits::ht04(18.0);
            *range_mut(&mut lim, field) = r;
            assert_eq!(
                lim.validate(),
                Err(InvalidLimits { field }),
                "{} {r:?}",
                field.name()
            );
        }
    }
}

#[test]
fn widest_accepted_range_round_trips_without_nan() {
    // The largest spans validate accepts still code and decode to finite
    // values within one LSB.
    let r = Range::symmetric(1.0e33);
    let lim = Limits {
        p_rad: r,
        v_rad_s: r,
        kp_nm_per_rad: r,
        kd_nm_s_per_rad: r,
        t_nm: r,
    };
    assert_eq!(lim.validate(), Ok(()));
    for x in [r.min, -1.0e32, 0.0, 3.0e32, r.max] {
        let cmd = Command {
            p_des_rad: x,
            v_des_rad_s: x,
            kp_nm_per_rad: x,
            kd_nm_s_per_rad: x,
            t_ff_nm: x,
        };
        let packed = pack_command(&cmd, &lim).unwrap();
        let back = unpack_command(&packed.data, &lim);
        for field in FIELDS {
            let got = get(&back, field);
            assert!(got.is_finite(), "{} = {x}: {got}", field.name());
            let tol = one_lsb(r, bits(field));
            assert!((got - x).abs() <= tol, "{} = {x}: {got}", field.name());
        }
    }
}

// ---- Special-frame collision ------------------------------------------------

/// A command at the maxima of p, v, kp, kd with the torque giving `t_code`.
fn saturated_command(lim: &Limits, t_code: u16) -> Command {
    let t_lsb = lim.t_nm.lsb(TORQUE_BITS);
    let t_ff_nm = lim.t_nm.min + (f32::from(t_code) + 0.5) * t_lsb;
    assert_eq!(float_to_uint(t_ff_nm, lim.t_nm, TORQUE_BITS).0, t_code);
    Command {
        p_des_rad: lim.p_rad.max,
        v_des_rad_s: lim.v_rad_s.max,
        kp_nm_per_rad: lim.kp_nm_per_rad.max,
        kd_nm_s_per_rad: lim.kd_nm_s_per_rad.max,
        t_ff_nm,
    }
}

#[test]
fn command_never_packs_to_a_special_frame() {
    // p, v, kp, kd at their maxima and t one to three codes below its
    // maximum would be bit-identical to enter/exit motor mode or set zero:
    // the driver would re-zero the motor instead of obeying the command.
    let lim = Limits::ht04(18.0);
    for t_code in [0xFFC, 0xFFD, 0xFFE] {
        let cmd = saturated_command(&lim, t_code);
        let packed = pack_command(&cmd, &lim).unwrap();
        assert!(!packed.clamped, "t code {t_code:#x}");
        for special in [ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO] {
            assert_ne!(packed.data, special, "t code {t_code:#x}");
        }
        match parse_to_motor(&packed.data, &lim) {
            Ok(MotorFrame::Command(back)) => {
                for field in FIELDS {
                    let tol = one_lsb(range(&lim, field), bits(field));
                    let err = (get(&back, field) - get(&cmd, field)).abs();
                    assert!(err <= tol, "{}: error {err} > {tol}", field.name());
                }
                // The torque itself is sent exactly as asked.
                assert_eq!(command_codes(&packed.data)[4], t_code);
            }
            other => panic!("t code {t_code:#x} read by the driver as {other:?}"),
        }
    }
    // Neighbours of the special frames are sent unchanged.
    for t_code in [0xFFB, 0xFFF] {
        let packed = pack_command(&saturated_command(&lim, t_code), &lim).unwrap();
        assert_eq!(
            command_codes(&packed.data),
            [0xFFFF, 0xFFF, 0xFFF, 0xFFF, t_code]
        );
    }
}

// ---- 4. ReplyFilter and parse_to_motor -------------------------------------

#[test]
fn reply_filter_counts_wrong_length_and_wrong_id_and_accepts_its_motor() {
    let lim = Limits::ht04(18.0);
    let mut filter = ReplyFilter::new(2, lim);
    assert_eq!(filter.stats(), ReplyStats::default());

    let ours = Reply {
        motor_id: 2,
        position_rad: 1.25,
        velocity_rad_s: -3.0,
        torque_nm: 4.5,
    };
    let frame = pack_reply(&ours, &lim);

    for len in [0usize, 5, 7, 8] {
        let mut data = [0u8; 8];
        data[..len.min(REPLY_LEN)].copy_from_slice(&frame[..len.min(REPLY_LEN)]);
        assert_eq!(filter.accept(&data[..len]), None, "{len} bytes");
    }
    assert_eq!(
        filter.stats(),
        ReplyStats {
            accepted: 0,
            wrong_length: 4,
            wrong_id: 0
        }
    );

    for other_id in [0u8, 1, 3, 0xFF] {
        let other = pack_reply(
            &Reply {
                motor_id: other_id,
                ..ours
            },
            &lim,
        );
        assert_eq!(filter.accept(&other), None, "motor id {other_id}");
    }
    assert_eq!(
        filter.stats(),
        ReplyStats {
            accepted: 0,
            wrong_length: 4,
            wrong_id: 4
        }
    );

    let got = filter.accept(&frame).unwrap();
    assert_eq!(got.motor_id, 2);
    assert!((got.position_rad - 1.25).abs() <= one_lsb(lim.p_rad, POSITION_BITS));
    assert!((got.velocity_rad_s + 3.0).abs() <= one_lsb(lim.v_rad_s, VELOCITY_BITS));
    assert!((got.torque_nm - 4.5).abs() <= one_lsb(lim.t_nm, TORQUE_BITS));
    assert!(filter.accept(&frame).is_some());
    assert_eq!(
        filter.stats(),
        ReplyStats {
            accepted: 2,
            wrong_length: 4,
            wrong_id: 4
        }
    );
}

#[test]
fn reply_filter_for_motor_id_0_rejects_other_ids() {
    let lim = Limits::ht04(35.0);
    let mut filter = ReplyFilter::new(0, lim);
    let reply = Reply::default();
    assert!(filter.accept(&pack_reply(&reply, &lim)).is_some());
    let other = Reply {
        motor_id: 1,
        ..reply
    };
    assert!(filter.accept(&pack_reply(&other, &lim)).is_none());
    assert_eq!(
        filter.stats(),
        ReplyStats {
            accepted: 1,
            wrong_length: 0,
            wrong_id: 1
        }
    );
}

#[test]
fn parse_to_motor_recognises_the_special_frames() {
    let lim = Limits::ht04(18.0);
    assert_eq!(
        parse_to_motor(&ENTER_MOTOR_MODE, &lim),
        Ok(MotorFrame::EnterMotorMode)
    );
    assert_eq!(
        parse_to_motor(&EXIT_MOTOR_MODE, &lim),
        Ok(MotorFrame::ExitMotorMode)
    );
    assert_eq!(parse_to_motor(&SET_ZERO, &lim), Ok(MotorFrame::SetZero));
    // All ones and FB are commands, not special frames.
    for last in [0xFB, 0xFF] {
        let mut data = [0xFF; 8];
        data[7] = last;
        assert!(
            matches!(parse_to_motor(&data, &lim), Ok(MotorFrame::Command(_))),
            "last byte {last:#x}"
        );
    }
}

#[test]
fn parse_to_motor_unpacks_a_command_frame() {
    let lim = Limits::ht04(18.0);
    let packed = pack_command(&Command::ZERO_TORQUE, &lim).unwrap();
    let Ok(MotorFrame::Command(cmd)) = parse_to_motor(&packed.data, &lim) else {
        panic!("not a command");
    };
    assert_eq!(cmd, unpack_command(&packed.data, &lim));
    assert!(cmd.p_des_rad.abs() <= one_lsb(lim.p_rad, POSITION_BITS));
    assert!(cmd.t_ff_nm.abs() <= one_lsb(lim.t_nm, TORQUE_BITS));
    assert_eq!(cmd.kp_nm_per_rad, 0.0);
    assert_eq!(cmd.kd_nm_s_per_rad, 0.0);
}

#[test]
fn parse_to_motor_refuses_a_frame_that_is_not_8_bytes() {
    let lim = Limits::ht04(18.0);
    let long = [0xFF; 9];
    for len in [0usize, 1, 6, 7, 9] {
        assert_eq!(
            parse_to_motor(&long[..len], &lim),
            Err(FrameError::Length(len)),
            "{len} bytes"
        );
    }
    // Seven bytes of a special frame are not a special frame.
    assert_eq!(
        parse_to_motor(&SET_ZERO[..7], &lim),
        Err(FrameError::Length(7))
    );
}

// ---- 5. float_to_uint at the range ends ------------------------------------

#[test]
fn float_to_uint_codes_range_max_to_all_ones_and_min_to_zero_for_ht04_fields() {
    for t_max_nm in [18.0, 35.0, 40.0] {
        let lim = Limits::ht04(t_max_nm);
        for field in FIELDS {
            let r = range(&lim, field);
            let b = bits(field);
            let top = ((1u32 << b) - 1) as u16;
            assert_eq!(float_to_uint(r.max, r, b), (top, false), "{}", field.name());
            assert_eq!(float_to_uint(r.min, r, b), (0, false), "{}", field.name());
            assert_eq!(uint_to_float(0, r, b), r.min, "{}", field.name());
            assert!((uint_to_float(top, r, b) - r.max).abs() <= one_lsb(r, b));
        }
    }
}

#[test]
fn float_to_uint_codes_range_max_to_all_ones_where_f32_rounding_falls_short() {
    // For this span, `span * 4095 / span` rounds to 4094.9998 in f32: a
    // plain truncation codes the range's top as 4094.
    let r = Range::new(0.0, 7.814_487e-3);
    assert!(r.max * 4095.0 / r.max < 4095.0);
    assert_eq!(float_to_uint(r.max, r, 12), (4095, false));
    assert_eq!(float_to_uint(1.0, r, 12), (4095, true));
    assert_eq!(float_to_uint(r.min, r, 12), (0, false));
}
