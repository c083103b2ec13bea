//! The rig's limits as the device states them in its handshake: targets and
//! profiles are checked against them before they may start, and every set
//! point is clamped into them before it is sent.

use loadrig_control::{MotionLimits, ProfileLimits, Quantity};
use loadrig_proto::{Capabilities, SetPoint};

use super::command::CommandError;

/// Limits at the reducer output, SI units (from [`Capabilities`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigLimits {
    /// Torque command limit, N·m (magnitude).
    pub torque_limit_nm: f64,
    /// Measured torque beyond this trips the device (`OVER_TORQUE`), N·m
    /// (magnitude).
    pub torque_trip_nm: f64,
    /// Lowest angle allowed, rad.
    pub angle_min_rad: f64,
    /// Highest angle allowed, rad.
    pub angle_max_rad: f64,
    /// Velocity limit, rad/s (magnitude).
    pub velocity_limit_rad_s: f64,
    /// Highest clutch set torque, N·m (magnitude).
    pub clutch_max_nm: f64,
}

impl RigLimits {
    /// From the handshake's capabilities; the torque, velocity and clutch
    /// limits taken as magnitudes.
    pub fn from_capabilities(c: &Capabilities) -> RigLimits {
        RigLimits {
            torque_limit_nm: f64::from(c.torque_limit_nm).abs(),
            torque_trip_nm: f64::from(c.torque_trip_nm).abs(),
            angle_min_rad: f64::from(c.angle_min_rad),
            angle_max_rad: f64::from(c.angle_max_rad),
            velocity_limit_rad_s: f64::from(c.velocity_limit_rad_s).abs(),
            clutch_max_nm: f64::from(c.clutch_max_nm).abs(),
        }
    }

    /// Highest |torque target|: the command limit, and below the trip level.
    pub fn torque_target_max_nm(&self) -> f64 {
        self.torque_limit_nm.min(self.torque_trip_nm)
    }

    /// An angle target must lie in the rig's angle range.
    pub fn check_angle_target(&self, angle_rad: f64) -> Result<(), CommandError> {
        if !angle_rad.is_finite() {
            return Err(CommandError::OutOfLimits(format!(
                "the angle target {angle_rad} is not a finite number: give a number of degrees"
            )));
        }
        if angle_rad < self.angle_min_rad || angle_rad > self.angle_max_rad {
            return Err(CommandError::OutOfLimits(format!(
                "the angle target {:.2}° is outside the rig's range [{:.2}°, {:.2}°] (from the device's handshake): choose a target inside it",
                angle_rad.to_degrees(),
                self.angle_min_rad.to_degrees(),
                self.angle_max_rad.to_degrees()
            )));
        }
        Ok(())
    }

    /// A torque target must lie within ±[`Self::torque_target_max_nm`].
    pub fn check_torque_target(&self, torque_nm: f64) -> Result<(), CommandError> {
        let max = self.torque_target_max_nm();
        if !torque_nm.is_finite() {
            return Err(CommandError::OutOfLimits(format!(
                "the torque target {torque_nm} is not a finite number: give a number of N·m"
            )));
        }
        if torque_nm.abs() > max {
            return Err(CommandError::OutOfLimits(format!(
                "the torque target {torque_nm:.3} N·m is beyond the rig's limit ±{max:.3} N·m (from the device's handshake): choose a smaller target"
            )));
        }
        Ok(())
    }

    /// The limits a profile of `quantity` must respect. Angle profiles may
    /// not jump (every step needs a rate limit) and move at most at the
    /// session's motion rate; torque profiles may jump (the session slews
    /// them) but ramp at most at the slew rate.
    pub fn profile_limits(
        &self,
        quantity: Quantity,
        angle_motion: &MotionLimits,
        torque_slew_nm_per_s: f64,
    ) -> ProfileLimits {
        match quantity {
            Quantity::Angle => ProfileLimits {
                max_rate_per_s: Some(
                    angle_motion
                        .max_rate_per_s
                        .unwrap_or(self.velocity_limit_rad_s)
                        .min(self.velocity_limit_rad_s),
                ),
                allow_jumps: false,
                ..ProfileLimits::angle(self.angle_min_rad, self.angle_max_rad)
            },
            Quantity::Torque => {
                let max = self.torque_target_max_nm();
                ProfileLimits {
                    max_rate_per_s: Some(torque_slew_nm_per_s),
                    ..ProfileLimits::torque(-max, max)
                }
            }
        }
    }

    /// Clamp a set point into the limits; true when anything was clamped.
    pub fn clamp(&self, sp: SetPoint) -> (SetPoint, bool) {
        let t = self.torque_limit_nm as f32;
        let v = self.velocity_limit_rad_s as f32;
        let (lo, hi) = (self.angle_min_rad as f32, self.angle_max_rad as f32);
        match sp {
            SetPoint::Torque { torque_nm } => {
                let c = torque_nm.clamp(-t, t);
                (SetPoint::Torque { torque_nm: c }, c != torque_nm)
            }
            SetPoint::Velocity { velocity_rad_s } => {
                let c = velocity_rad_s.clamp(-v, v);
                (
                    SetPoint::Velocity { velocity_rad_s: c },
                    c != velocity_rad_s,
                )
            }
            SetPoint::Position {
                angle_rad,
                velocity_rad_s,
                accel_rad_s2,
                torque_ff_nm,
            } => {
                let a = angle_rad.clamp(lo.min(hi), hi.max(lo));
                let w = velocity_rad_s.clamp(-v, v);
                let f = torque_ff_nm.clamp(-t, t);
                (
                    SetPoint::Position {
                        angle_rad: a,
                        velocity_rad_s: w,
                        accel_rad_s2,
                        torque_ff_nm: f,
                    },
                    a != angle_rad || w != velocity_rad_s || f != torque_ff_nm,
                )
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn limits() -> RigLimits {
        RigLimits {
            torque_limit_nm: 18.0,
            torque_trip_nm: 19.5,
            angle_min_rad: -1.0,
            angle_max_rad: 1.0,
            velocity_limit_rad_s: 25.0,
            clutch_max_nm: 25.0,
        }
    }

    #[test]
    fn set_points_are_clamped_into_the_limits() {
        let l = limits();
        let (sp, c) = l.clamp(SetPoint::Torque { torque_nm: 30.0 });
        assert!(c);
        assert_eq!(sp, SetPoint::Torque { torque_nm: 18.0 });
        let (sp, c) = l.clamp(SetPoint::Torque { torque_nm: -3.0 });
        assert!(!c);
        assert_eq!(sp, SetPoint::Torque { torque_nm: -3.0 });
        let (sp, c) = l.clamp(SetPoint::Position {
            angle_rad: 2.0,
            velocity_rad_s: -40.0,
            accel_rad_s2: 5.0,
            torque_ff_nm: 20.0,
        });
        assert!(c);
        assert_eq!(
            sp,
            SetPoint::Position {
                angle_rad: 1.0,
                velocity_rad_s: -25.0,
                accel_rad_s2: 5.0,
                torque_ff_nm: 18.0,
            }
        );
    }

    #[test]
    fn targets_outside_the_limits_are_refused_with_the_range() {
        let l = limits();
        assert!(l.check_angle_target(0.5).is_ok());
        let e = l.check_angle_target(1.5).unwrap_err().to_string();
        assert!(e.contains("outside the rig's range"), "{e}");
        assert!(e.contains("57.30°"), "{e}");
        assert!(l.check_torque_target(-18.0).is_ok());
        let e = l.check_torque_target(18.5).unwrap_err().to_string();
        assert!(e.contains("±18.000 N·m"), "{e}");
        assert!(l.check_torque_target(f64::NAN).is_err());
    }
}
