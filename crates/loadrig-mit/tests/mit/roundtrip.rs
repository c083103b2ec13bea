//! Property tests: pack -> unpack returns every field within one LSB, for
//! the HT04's ranges and for arbitrary valid ranges.

use loadrig_mit::{
    Command, ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, KD_BITS, KP_BITS, Limits, MotorFrame,
    POSITION_BITS, Range, Reply, ReplyFilter, SET_ZERO, TORQUE_BITS, VELOCITY_BITS, float_to_uint,
    pack_command, pack_reply, parse_to_motor, uint_to_float, unpack_command, unpack_reply,
};
use proptest::prelude::*;

/// One LSB of `bits` bits over `r`, plus the f32 rounding of coding and
/// decoding (a few ulps of the span and of the range's magnitude).
fn one_lsb(r: Range, bits: u32) -> f32 {
    r.lsb(bits) + 8.0 * f32::EPSILON * ((r.max - r.min) + r.min.abs().max(r.max.abs()))
}

/// A valid range: symmetric, or asymmetric (possibly not containing 0).
fn range_strategy() -> impl Strategy<Value = Range> {
    prop_oneof![
        (1.0e-2f32..1.0e3).prop_map(Range::symmetric),
        (-1.0e3f32..1.0e3, 1.0e-2f32..2.0e3).prop_map(|(min, span)| Range::new(min, min + span)),
        (0.0f32..1.0e3).prop_map(|max| Range::new(0.0, max.max(1.0e-2))),
    ]
}

fn limits_strategy() -> impl Strategy<Value = Limits> {
    prop_oneof![
        // The HT04's ranges with some torque range.
        (1.0f32..100.0).prop_map(Limits::ht04),
        (
            range_strategy(),
            range_strategy(),
            range_strategy(),
            range_strategy(),
            range_strategy()
        )
            .prop_map(|(p, v, kp, kd, t)| Limits {
                p_rad: p,
                v_rad_s: v,
                kp_nm_per_rad: kp,
                kd_nm_s_per_rad: kd,
                t_nm: t,
            }),
    ]
}

/// A value in `r` (ends included) from a fraction of its span.
fn in_range(r: Range, fraction: f32) -> f32 {
    (r.min + fraction * (r.max - r.min)).clamp(r.min, r.max)
}

/// A fraction of a range's span, with the ends and the middle over-weighted.
fn fraction_strategy() -> impl Strategy<Value = f32> {
    prop_oneof![
        6 => 0.0f32..=1.0,
        1 => Just(0.0f32),
        1 => Just(1.0f32),
        1 => Just(0.5f32),
    ]
}

fn assert_within(
    got: f32,
    want: f32,
    r: Range,
    bits: u32,
    what: &str,
) -> Result<(), TestCaseError> {
    let tol = one_lsb(r, bits);
    prop_assert!(
        (got - want).abs() <= tol,
        "{what}: sent {want}, got {got}, error {} > {tol} (range {r:?})",
        (got - want).abs()
    );
    Ok(())
}

proptest! {
    #[test]
    fn command_round_trip_within_one_lsb_and_not_clamped(
        lim in limits_strategy(),
        f in [fraction_strategy(), fraction_strategy(), fraction_strategy(), fraction_strategy(), fraction_strategy()],
    ) {
        prop_assert_eq!(lim.validate(), Ok(()));
        let cmd = Command {
            p_des_rad: in_range(lim.p_rad, f[0]),
            v_des_rad_s: in_range(lim.v_rad_s, f[1]),
            kp_nm_per_rad: in_range(lim.kp_nm_per_rad, f[2]),
            kd_nm_s_per_rad: in_range(lim.kd_nm_s_per_rad, f[3]),
            t_ff_nm: in_range(lim.t_nm, f[4]),
        };
        let packed = pack_command(&cmd, &lim).unwrap();
        prop_assert!(!packed.clamped);
        let back = unpack_command(&packed.data, &lim);
        assert_within(back.p_des_rad, cmd.p_des_rad, lim.p_rad, POSITION_BITS, "position")?;
        assert_within(back.v_des_rad_s, cmd.v_des_rad_s, lim.v_rad_s, VELOCITY_BITS, "velocity")?;
        assert_within(back.kp_nm_per_rad, cmd.kp_nm_per_rad, lim.kp_nm_per_rad, KP_BITS, "kp")?;
        assert_within(back.kd_nm_s_per_rad, cmd.kd_nm_s_per_rad, lim.kd_nm_s_per_rad, KD_BITS, "kd")?;
        assert_within(back.t_ff_nm, cmd.t_ff_nm, lim.t_nm, TORQUE_BITS, "torque")?;
        // The driver reads it as that command, never as a special frame.
        prop_assert_eq!(parse_to_motor(&packed.data, &lim), Ok(MotorFrame::Command(back)));
        for special in [ENTER_MOTOR_MODE, EXIT_MOTOR_MODE, SET_ZERO] {
            prop_assert_ne!(packed.data, special);
        }
    }

    #[test]
    fn reply_round_trip_within_one_lsb_and_keeps_motor_id(
        lim in limits_strategy(),
        motor_id in any::<u8>(),
        f in [fraction_strategy(), fraction_strategy(), fraction_strategy()],
    ) {
        let reply = Reply {
            motor_id,
            position_rad: in_range(lim.p_rad, f[0]),
            velocity_rad_s: in_range(lim.v_rad_s, f[1]),
            torque_nm: in_range(lim.t_nm, f[2]),
        };
        let data = pack_reply(&reply, &lim);
        let back = unpack_reply(&data, &lim);
        prop_assert_eq!(back.motor_id, motor_id);
        assert_within(back.position_rad, reply.position_rad, lim.p_rad, POSITION_BITS, "position")?;
        assert_within(back.velocity_rad_s, reply.velocity_rad_s, lim.v_rad_s, VELOCITY_BITS, "velocity")?;
        assert_within(back.torque_nm, reply.torque_nm, lim.t_nm, TORQUE_BITS, "torque")?;
        // Through the filter of that motor: the same reply, counted.
        let mut filter = ReplyFilter::new(motor_id, lim);
        prop_assert_eq!(filter.accept(&data), Some(back));
        prop_assert_eq!(filter.stats().accepted, 1);
        let mut other = ReplyFilter::new(motor_id.wrapping_add(1), lim);
        prop_assert_eq!(other.accept(&data), None);
        prop_assert_eq!(other.stats().wrong_id, 1);
    }

    #[test]
    fn out_of_range_command_field_is_clamped_to_range_end(
        lim in limits_strategy(),
        field in 0usize..5,
        high in any::<bool>(),
        excess_spans in prop_oneof![1.0e-4f32..10.0, 10.0f32..1.0e6],
    ) {
        let ranges = [lim.p_rad, lim.v_rad_s, lim.kp_nm_per_rad, lim.kd_nm_s_per_rad, lim.t_nm];
        let bits = [POSITION_BITS, VELOCITY_BITS, KP_BITS, KD_BITS, TORQUE_BITS];
        let r = ranges[field];
        let excess = excess_spans * (r.max - r.min);
        let (x, end) = if high { (r.max + excess, r.max) } else { (r.min - excess, r.min) };
        prop_assume!(x.is_finite() && x != end);
        let mut v = ranges.map(|r| in_range(r, 0.5));
        v[field] = x;
        let cmd = Command {
            p_des_rad: v[0],
            v_des_rad_s: v[1],
            kp_nm_per_rad: v[2],
            kd_nm_s_per_rad: v[3],
            t_ff_nm: v[4],
        };
        let packed = pack_command(&cmd, &lim).unwrap();
        prop_assert!(packed.clamped);
        let back = unpack_command(&packed.data, &lim);
        let got = [back.p_des_rad, back.v_des_rad_s, back.kp_nm_per_rad, back.kd_nm_s_per_rad, back.t_ff_nm];
        assert_within(got[field], end, r, bits[field], "clamped field")?;
    }

    #[test]
    fn float_to_uint_codes_max_to_all_ones_and_min_to_zero(
        r in range_strategy(),
        bits in 1u32..=16,
    ) {
        let top = (1u32 << bits) - 1;
        let (u_max, clamped_max) = float_to_uint(r.max, r, bits);
        prop_assert!(u32::from(u_max) <= top, "code {u_max} > {top}");
        prop_assert_eq!(u32::from(u_max), top);
        prop_assert!(!clamped_max);
        prop_assert_eq!(float_to_uint(r.min, r, bits), (0, false));
        // Above max (including just above) saturates at the top code too.
        prop_assert_eq!(float_to_uint(r.max.next_up(), r, bits), (top as u16, true));
        prop_assert_eq!(float_to_uint(f32::MAX, r, bits), (top as u16, true));
        prop_assert_eq!(float_to_uint(f32::MIN, r, bits), (0, true));
        // Every in-range value codes to at most the top code.
        let (u, _) = float_to_uint(r.max.next_down().max(r.min), r, bits);
        prop_assert!(u32::from(u) <= top);
        prop_assert_eq!(uint_to_float(0, r, bits), r.min);
    }
}
