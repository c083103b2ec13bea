//! Friction-compensated position controller (beyond the paper): a
//! position loop that asks for a slow, bounded approach speed, an inner
//! velocity loop on the drive side, and a feed-forward of the identified
//! dry friction (Coulomb while sliding, breakaway at rest), all switched
//! off inside a hold band of half an encoder count around the target.
//!
//! ```text
//! x̂    = x + c/2                  (c: one shaft-encoder count; the reading is floor-quantized)
//! e    = x_d − x̂
//! hold = ẋ_d = 0 and |e| ≤ c/2
//! v_d  = ẋ_d + clamp(Kp·e, ±v_a)  (0 in hold)
//! e_v  = v_d − v                  (v: the drive side's velocity, low-passed)
//! I    = ∫Ki·e_v dt               (cleared in hold and while the reference moves;
//!                                   kept of the sign of v_d: it only pushes the asked way)
//! u_f  = α·sgn(v_d)·(F_c + (F_s − F_c)·exp(−|v|/v_s)) + α·b·v_d
//! u    = Kv·e_v + I + u_f + J_ff·ẍ_d  (clamped to ±torque_limit_nm; 0 feed-forward in hold)
//! ```
//!
//! Why this and not an integrator alone, dither or a LuGre observer: the
//! dead zone of PD (eq. 15) and VS-PID (eq. 16) is the breakaway torque
//! over the loop's stiffness, and `loadrig characterize` identifies
//! exactly that breakaway and the Coulomb level, so feeding them forward
//! cancels the dead zone without an integrator's slow wind-up and
//! stick-slip hunting, without a dither's permanent ripple (the goal is a
//! quiet shaft), and without the LuGre model's bristle parameters, which
//! the characterization does not identify. Cancelling friction also
//! removes the damping it gave, and the loaded shaft sits behind the
//! reducer's backlash with almost no friction of its own: pushed fast, it
//! leaves the motor and coasts past a one-count band. Hence the bounded
//! approach speed `v_a` (a shaft arriving that slowly stops within a
//! fraction of a count once the motor stops), and the damping on the
//! drive side's velocity, collocated with the torque, not across the
//! backlash. In the hold band only the velocity loop's braking remains and
//! friction holds the shaft still. `α` (`compensation`) scales the
//! identified friction: below one it leaves a margin for a friction lower
//! than identified; `Ki` makes up for friction above it.

use serde::{Deserialize, Serialize};

use crate::error::{self, ConfigError};
use crate::filters::{LowPass, clamp_sym};
use crate::types::{LoopFeedback, LoopReference, LowerInternals};

fn default_velocity_cutoff_hz() -> f64 {
    50.0
}

fn default_compensation() -> f64 {
    1.0
}

fn default_breakaway_velocity_rad_s() -> f64 {
    0.05
}

fn default_approach_velocity_rad_s() -> f64 {
    0.05
}

/// Gains of the friction-compensated position loop (TOML table
/// `[lower.friction_comp]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionCompConfig {
    /// Kp: approach speed asked per radian of position error.
    pub kp_per_s: f64,
    /// v_a: the approach speed's limit (default 0.05 rad/s).
    #[serde(default = "default_approach_velocity_rad_s")]
    pub approach_velocity_rad_s: f64,
    /// Kv: torque per rad/s of velocity error.
    pub kv_nm_s_per_rad: f64,
    /// Ki: torque per radian of integrated velocity error (default 0).
    #[serde(default)]
    pub ki_nm_per_rad: f64,
    /// Cutoff of the low-pass on the measured velocity (default 50 Hz).
    #[serde(default = "default_velocity_cutoff_hz")]
    pub velocity_cutoff_hz: f64,
    /// Identified Coulomb (sliding) friction felt at the loop's output, N·m.
    pub coulomb_nm: f64,
    /// Identified breakaway (static) friction, N·m (≥ `coulomb_nm`).
    pub stiction_nm: f64,
    /// Identified viscous friction, N·m·s/rad (default 0).
    #[serde(default)]
    pub viscous_nm_s_per_rad: f64,
    /// The fraction α of the identified friction fed forward (default 1).
    #[serde(default = "default_compensation")]
    pub compensation: f64,
    /// Below about this speed the breakaway level applies, above it the
    /// Coulomb level (the exponential's scale; default 0.05 rad/s).
    #[serde(default = "default_breakaway_velocity_rad_s")]
    pub breakaway_velocity_rad_s: f64,
    /// One count of the feedback's encoder, rad: the reading is taken as
    /// the middle of its count and the hold band is half a count either
    /// side. 0: a continuous reading and no hold band.
    pub encoder_count_rad: f64,
    /// Acceleration feed-forward inertia: adds `J_ff·ẍ_d` (default 0).
    #[serde(default)]
    pub inertia_ff_kg_m2: f64,
    /// Output limit: the torque command is clamped to ±this.
    pub torque_limit_nm: f64,
}

impl FrictionCompConfig {
    /// Check every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        error::non_negative("kp_per_s", self.kp_per_s)?;
        error::positive("approach_velocity_rad_s", self.approach_velocity_rad_s)?;
        error::non_negative("kv_nm_s_per_rad", self.kv_nm_s_per_rad)?;
        error::non_negative("ki_nm_per_rad", self.ki_nm_per_rad)?;
        error::positive("velocity_cutoff_hz", self.velocity_cutoff_hz)?;
        error::non_negative("coulomb_nm", self.coulomb_nm)?;
        error::non_negative("stiction_nm", self.stiction_nm)?;
        if self.stiction_nm < self.coulomb_nm {
            return Err(ConfigError::OutOfRange {
                field: "stiction_nm",
                value: self.stiction_nm,
                requirement: ">= coulomb_nm (breakaway is not below sliding friction)",
            });
        }
        error::non_negative("viscous_nm_s_per_rad", self.viscous_nm_s_per_rad)?;
        error::non_negative("compensation", self.compensation)?;
        error::positive("breakaway_velocity_rad_s", self.breakaway_velocity_rad_s)?;
        error::non_negative("encoder_count_rad", self.encoder_count_rad)?;
        error::finite("inertia_ff_kg_m2", self.inertia_ff_kg_m2)?;
        error::positive("torque_limit_nm", self.torque_limit_nm)?;
        Ok(())
    }

    /// Half a count: the hold band's half width and the reading's offset.
    pub fn half_count_rad(&self) -> f64 {
        0.5 * self.encoder_count_rad
    }

    /// The friction feed-forward for the velocity asked `v_d` at the drive
    /// side's velocity `v` (N·m, before the output clamp): none when no
    /// motion is asked.
    pub fn friction_ff_nm(&self, v_d: f64, v: f64) -> f64 {
        if v_d == 0.0 {
            return 0.0;
        }
        let breakaway = (self.stiction_nm - self.coulomb_nm)
            * libm::exp(-libm::fabs(v) / self.breakaway_velocity_rad_s);
        self.compensation
            * (sign(v_d) * (self.coulomb_nm + breakaway) + self.viscous_nm_s_per_rad * v_d)
    }
}

fn sign(x: f64) -> f64 {
    if x > 0.0 {
        1.0
    } else if x < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The friction-compensated position loop. Output: a torque command.
#[derive(Debug, Clone)]
pub struct FrictionComp {
    config: FrictionCompConfig,
    velocity: LowPass,
    drive_velocity_rad_s: Option<f64>,
    integral_nm: f64,
    last: LowerInternals,
}

impl FrictionComp {
    /// A loop with these gains.
    pub fn new(config: FrictionCompConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(FrictionComp {
            config,
            velocity: LowPass::new(Some(config.velocity_cutoff_hz)),
            drive_velocity_rad_s: None,
            integral_nm: 0.0,
            last: LowerInternals::default(),
        })
    }

    /// The gains in use.
    pub fn config(&self) -> &FrictionCompConfig {
        &self.config
    }

    /// Change the gains, keeping the velocity filter (for live tuning).
    pub fn set_config(&mut self, config: FrictionCompConfig) -> Result<(), ConfigError> {
        config.validate()?;
        self.velocity.set_cutoff(Some(config.velocity_cutoff_hz));
        self.config = config;
        Ok(())
    }

    /// The velocity of the drive side (the reducer output, where the
    /// friction and the torque act) for the next [`FrictionComp::update`]:
    /// the damping and the breakaway test use it, so that the damping is
    /// collocated with the torque and not across the backlash. Not set: the
    /// feedback's velocity.
    pub fn set_drive_velocity(&mut self, velocity_rad_s: f64) {
        self.drive_velocity_rad_s = Some(velocity_rad_s).filter(|v| v.is_finite());
    }

    /// Start bumplessly: the filter at the present velocity.
    pub fn reset(&mut self, _reference: &LoopReference, feedback: &LoopFeedback) {
        self.velocity
            .reset(self.drive_velocity_rad_s.unwrap_or(feedback.velocity_rad_s));
        self.integral_nm = 0.0;
        self.last = LowerInternals::default();
    }

    /// One step; returns the torque command (N·m).
    pub fn update(&mut self, reference: &LoopReference, feedback: &LoopFeedback, dt_s: f64) -> f64 {
        let c = &self.config;
        let velocity = self.velocity.update(
            self.drive_velocity_rad_s
                .take()
                .unwrap_or(feedback.velocity_rad_s),
            dt_s,
        );
        let error_rad = reference.angle_rad - (feedback.angle_rad + c.half_count_rad());
        let hold = reference.velocity_rad_s == 0.0 && libm::fabs(error_rad) <= c.half_count_rad();
        let approach = if hold {
            0.0
        } else {
            (c.kp_per_s * error_rad).clamp(-c.approach_velocity_rad_s, c.approach_velocity_rad_s)
        };
        let v_d = reference.velocity_rad_s + approach;
        let e_v = v_d - velocity;
        let p = c.kv_nm_s_per_rad * e_v;
        let limit = c.torque_limit_nm;
        // The integral makes up for a friction above the feed-forward
        // where the loop would otherwise stick: on the approach to a still
        // target. While the reference moves the feed-forward carries the
        // friction; in the hold band nothing is asked.
        // It only ever pushes the way the motion is asked (braking is the
        // velocity loop's), so it cannot wind up against an overshoot.
        self.integral_nm = if hold || reference.velocity_rad_s != 0.0 {
            0.0
        } else {
            let i = self.integral_nm + c.ki_nm_per_rad * e_v * dt_s;
            if v_d > 0.0 {
                i.clamp(0.0, limit)
            } else if v_d < 0.0 {
                i.clamp(-limit, 0.0)
            } else {
                0.0
            }
        };
        let friction = c.friction_ff_nm(v_d, velocity);
        let ff = friction + c.inertia_ff_kg_m2 * reference.accel_rad_s2;
        let unclamped = p + self.integral_nm + ff;
        let (output, saturated) = clamp_sym(unclamped, limit);
        self.last = LowerInternals {
            reference_angle_rad: reference.angle_rad,
            reference_velocity_rad_s: reference.velocity_rad_s,
            reference_accel_rad_s2: reference.accel_rad_s2,
            measured_angle_rad: feedback.angle_rad,
            measured_velocity_rad_s: velocity,
            position_error_rad: error_rad,
            position_error_rate_rad_s: reference.velocity_rad_s - velocity,
            velocity_reference_rad_s: v_d,
            velocity_error_rad_s: e_v,
            p_term_nm: p,
            i_term_nm: self.integral_nm,
            d_term_nm: 0.0,
            ff_term_nm: ff,
            unclamped_output_nm: unclamped,
            output_nm: output,
            saturated,
        };
        output
    }

    /// Internals of the last step.
    pub fn internals(&self) -> LowerInternals {
        self.last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const COUNT_RAD: f64 = 0.0015339807878856412;
    const DT: f64 = 0.001;

    fn config() -> FrictionCompConfig {
        FrictionCompConfig {
            kp_per_s: 30.0,
            approach_velocity_rad_s: 0.07,
            kv_nm_s_per_rad: 0.3,
            ki_nm_per_rad: 4.0,
            velocity_cutoff_hz: 50.0,
            coulomb_nm: 0.22,
            stiction_nm: 0.33,
            viscous_nm_s_per_rad: 0.01,
            compensation: 0.9,
            breakaway_velocity_rad_s: 0.05,
            encoder_count_rad: COUNT_RAD,
            inertia_ff_kg_m2: 0.0,
            torque_limit_nm: 18.0,
        }
    }

    fn still(angle_rad: f64) -> LoopReference {
        LoopReference {
            angle_rad,
            ..LoopReference::default()
        }
    }

    fn at(angle_rad: f64) -> LoopFeedback {
        LoopFeedback {
            angle_rad,
            velocity_rad_s: 0.0,
        }
    }

    #[test]
    fn a_stuck_shaft_outside_its_count_gets_the_breakaway_the_way_of_its_error() {
        let mut fc = FrictionComp::new(config()).expect("valid");
        // Three counts short of the target, at rest: breakaway (α·F_s) plus
        // the velocity loop's push towards it.
        let u = fc.update(&still(0.1), &at(0.1 - 3.0 * COUNT_RAD), DT);
        let i = fc.internals();
        assert!(
            (i.ff_term_nm - 0.9 * 0.33 - 0.9 * 0.01 * 0.07).abs() < 1e-9,
            "{i:?}"
        );
        assert!(u > 0.9 * 0.33, "{u}");
        // The other side: the same the other way.
        let mut fc = FrictionComp::new(config()).expect("valid");
        let u = fc.update(&still(0.1), &at(0.1 + 3.0 * COUNT_RAD), DT);
        assert!(u < -0.9 * 0.33, "{u}");
    }

    #[test]
    fn within_the_target_count_nothing_is_asked() {
        let mut fc = FrictionComp::new(config()).expect("valid");
        // The reading is floor-quantized: the target lies 0.3 count above
        // the reading of its own count.
        let u = fc.update(&still(0.3 * COUNT_RAD), &at(0.0), DT);
        assert_eq!(u, 0.0);
        assert_eq!(fc.internals().velocity_reference_rad_s, 0.0);
        // One count lower the target is outside: the loop pushes.
        let u = fc.update(&still(1.3 * COUNT_RAD), &at(0.0), DT);
        assert!(u > 0.2, "{u}");
    }

    #[test]
    fn sliding_gets_the_coulomb_level_and_a_moving_reference_its_sign() {
        let c = config();
        // At rest: the breakaway level; sliding fast: the Coulomb level.
        assert!((c.friction_ff_nm(0.07, 0.0) - 0.9 * (0.33 + 0.01 * 0.07)).abs() < 1e-12);
        let sliding = c.friction_ff_nm(0.07, 2.0);
        assert!(
            (sliding - 0.9 * (0.22 + 0.01 * 0.07)).abs() < 1e-6,
            "{sliding}"
        );
        // A reference moving backwards: friction fed forward backwards.
        let mut fc = FrictionComp::new(c).expect("valid");
        let reference = LoopReference {
            angle_rad: 1.0,
            velocity_rad_s: -6.0,
            accel_rad_s2: 0.0,
            torque_ff_nm: 0.0,
        };
        fc.update(&reference, &at(1.0), DT);
        let i = fc.internals();
        assert!(i.ff_term_nm < -0.2, "{i:?}");
        assert_eq!(i.i_term_nm, 0.0, "no integral while the reference moves");
    }

    #[test]
    fn the_integral_pushes_the_asked_way_only_and_clears_in_the_band() {
        let mut fc = FrictionComp::new(config()).expect("valid");
        let target = 0.1;
        // Stuck three counts short: the integral grows towards the target.
        for _ in 0..200 {
            fc.update(&still(target), &at(target - 3.0 * COUNT_RAD), DT);
        }
        let grown = fc.internals().i_term_nm;
        assert!(grown > 0.05, "{grown}");
        // Still short of the target but arriving faster than the approach
        // speed: the velocity error is large and negative, yet the integral
        // does not turn against the motion asked (forwards): it comes down
        // to zero, not below, so no wound-up torque is left to unwind.
        let arriving = LoopFeedback {
            angle_rad: target - 3.0 * COUNT_RAD,
            velocity_rad_s: 1.0,
        };
        for _ in 0..50 {
            fc.update(&still(target), &arriving, DT);
        }
        assert_eq!(fc.internals().i_term_nm, 0.0);
        // In the band: cleared.
        fc.update(&still(target), &at(target - 0.5 * COUNT_RAD), DT);
        assert_eq!(fc.internals().i_term_nm, 0.0);
    }

    #[test]
    fn the_damping_uses_the_drive_side_velocity_when_given() {
        let mut a = FrictionComp::new(config()).expect("valid");
        let mut b = FrictionComp::new(config()).expect("valid");
        let fb = LoopFeedback {
            angle_rad: 0.0,
            velocity_rad_s: 0.0,
        };
        for _ in 0..100 {
            a.update(&still(1.0), &fb, DT);
            b.set_drive_velocity(1.0);
            b.update(&still(1.0), &fb, DT);
        }
        // The drive moving at 1 rad/s, far above the approach speed: b brakes.
        assert!(b.internals().output_nm < a.internals().output_nm - 0.2);
    }

    #[test]
    fn a_breakaway_below_the_sliding_friction_is_refused() {
        let mut c = config();
        c.stiction_nm = 0.1;
        let e = FrictionComp::new(c).expect_err("refused");
        assert!(
            matches!(
                e,
                ConfigError::OutOfRange {
                    field: "stiction_nm",
                    ..
                }
            ),
            "{e:?}"
        );
    }
}
