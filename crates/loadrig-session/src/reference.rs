//! The target the controller tracks, one sample per control step: a held
//! value, a planned move to a new angle, or a profile; torque targets pass
//! through a slew limiter.

use std::sync::Arc;

use loadrig_control::{
    MotionLimits, MotionPlan, Profile, ProfileSample, Quantity, Reference, Target,
};

/// Where the reference comes from.
#[derive(Debug, Clone)]
enum Source {
    Hold(f64),
    Move {
        plan: MotionPlan,
        t0_s: Option<f64>,
    },
    Profile {
        profile: Box<Profile>,
        name: Arc<str>,
        t0_s: Option<f64>,
    },
    /// A function of the time since the first step, given with each step
    /// (the lockstep harness's experiments); `last` holds when none is.
    External {
        t0_s: Option<f64>,
        last: Target,
    },
}

/// The angle (rad) or torque (N·m) of a target.
fn target_value(t: &Target) -> f64 {
    match *t {
        Target::Angle { angle_rad, .. } => angle_rad,
        Target::Torque { torque_nm } => torque_nm,
    }
}

/// A target as a function of the time since the first armed step, s.
pub(crate) type ExternalTarget<'a> = &'a dyn Fn(f64) -> Target;

/// A profile that is running: for the published state.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileStatus {
    /// The profile's name (its file's stem).
    pub name: Arc<str>,
    /// Time since it started, s (0 until its first step).
    pub elapsed_s: f64,
    /// Its whole length, s.
    pub duration_s: f64,
}

/// What [`TargetGen::sample`] reports besides the target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum SampleNote {
    None,
    /// The profile just ended (it holds its end value from now on).
    ProfileFinished,
}

/// The reference generator of a session.
#[derive(Debug, Clone)]
pub(crate) struct TargetGen {
    quantity: Quantity,
    source: Source,
    /// Last raw sample (before the slew limiter).
    last: ProfileSample,
    /// Torque only: the slew-limited output.
    output: f64,
    slew_per_s: f64,
    /// Time of the last sample (device clock).
    last_time_s: Option<f64>,
}

impl TargetGen {
    /// Hold `value` (the present angle, or a torque), starting at it.
    pub fn hold(quantity: Quantity, value: f64, slew_per_s: f64) -> Self {
        TargetGen {
            quantity,
            source: Source::Hold(value),
            last: ProfileSample::constant(value),
            output: value,
            slew_per_s,
            last_time_s: None,
        }
    }

    /// The present reference value (torque: after the slew limiter).
    pub fn value(&self) -> f64 {
        if let Source::External { last, .. } = &self.source {
            return target_value(last);
        }
        match self.quantity {
            Quantity::Angle => self.last.value,
            Quantity::Torque => self.output,
        }
    }

    /// Hold `value` from now on (torque: reached at the slew rate).
    pub fn set_hold(&mut self, value: f64) {
        self.source = Source::Hold(value);
        if self.quantity == Quantity::Angle {
            self.last = ProfileSample::constant(value);
        }
    }

    /// Move from the present reference to `to` under `limits` (angles).
    pub fn move_to(&mut self, to: f64, limits: &MotionLimits) -> Result<(), String> {
        let plan = MotionPlan::new(self.last.value, to, limits).map_err(|e| e.to_string())?;
        self.source = Source::Move { plan, t0_s: None };
        Ok(())
    }

    /// Run `profile` from the next sample on.
    pub fn start_profile(&mut self, profile: Box<Profile>, name: Arc<str>) {
        self.source = Source::Profile {
            profile,
            name,
            t0_s: None,
        };
    }

    /// Stop a running profile, holding the present value; its name if one ran.
    pub fn stop_profile(&mut self) -> Option<Arc<str>> {
        let Source::Profile { name, .. } = &self.source else {
            return None;
        };
        let name = name.clone();
        self.source = Source::Hold(self.last.value);
        self.last = ProfileSample::constant(self.last.value);
        Some(name)
    }

    /// The running profile, if any.
    pub fn profile_status(&self) -> Option<ProfileStatus> {
        match &self.source {
            Source::Profile {
                profile,
                name,
                t0_s,
            } => Some(ProfileStatus {
                name: name.clone(),
                elapsed_s: match (t0_s, self.last_time_s) {
                    (Some(t0), Some(t)) => (t - t0).max(0.0),
                    _ => 0.0,
                },
                duration_s: profile.duration_s(),
            }),
            _ => None,
        }
    }

    /// Follow an [`ExternalTarget`] from the next step on, starting at
    /// the present value.
    pub fn follow_external(&mut self) {
        let last = match self.quantity {
            Quantity::Angle => Target::from_angle_sample(ProfileSample::constant(self.value())),
            Quantity::Torque => Target::torque(self.output),
        };
        self.source = Source::External { t0_s: None, last };
    }

    /// The target at device time `time_s`, `dt_s` after the previous step;
    /// `external` is the function an external source follows (ignored by
    /// the others). An external target is passed as it is: no slew limit.
    pub fn sample(
        &mut self,
        time_s: f64,
        dt_s: f64,
        external: Option<ExternalTarget<'_>>,
    ) -> (Target, SampleNote) {
        self.last_time_s = Some(time_s);
        if let Source::External { t0_s, last } = &mut self.source {
            let t0 = *t0_s.get_or_insert(time_s);
            if let Some(f) = external {
                *last = f(time_s - t0);
            }
            return (*last, SampleNote::None);
        }
        let mut note = SampleNote::None;
        let sample = match &mut self.source {
            Source::Hold(v) => ProfileSample::constant(*v),
            Source::External { last, .. } => ProfileSample::constant(target_value(last)),
            Source::Move { plan, t0_s } => {
                let t0 = *t0_s.get_or_insert(time_s);
                let s = plan.sample(time_s - t0);
                if time_s - t0 >= plan.duration_s() {
                    self.source = Source::Hold(plan.to());
                }
                s
            }
            Source::Profile { profile, t0_s, .. } => {
                let t0 = *t0_s.get_or_insert(time_s);
                let s = profile.sample(time_s - t0);
                if time_s - t0 >= profile.duration_s() {
                    let end = profile.end_value();
                    self.source = Source::Hold(end);
                    note = SampleNote::ProfileFinished;
                }
                s
            }
        };
        self.last = sample;
        let target = match self.quantity {
            Quantity::Angle => Target::from_angle_sample(sample),
            Quantity::Torque => {
                let step = self.slew_per_s * dt_s.max(0.0);
                let delta = (sample.value - self.output).clamp(-step, step);
                self.output += delta;
                Target::torque(self.output)
            }
        };
        (target, note)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use loadrig_control::{ProfileLimits, Segment};

    #[test]
    fn torque_targets_are_slewed() {
        let mut g = TargetGen::hold(Quantity::Torque, 0.0, 50.0);
        g.set_hold(2.5);
        let mut last = 0.0;
        for i in 0..100 {
            let (t, _) = g.sample(f64::from(i) * 1e-3, 1e-3, None);
            let Target::Torque { torque_nm } = t else {
                panic!("torque")
            };
            assert!(torque_nm - last <= 0.05 + 1e-12);
            last = torque_nm;
        }
        assert!((last - 2.5).abs() < 1e-12, "reached in 50 ms: {last}");
    }

    #[test]
    fn a_move_ends_holding_its_target() {
        let mut g = TargetGen::hold(Quantity::Angle, 0.0, 50.0);
        g.move_to(1.0, &MotionLimits::trapezoidal(6.0, 60.0))
            .expect("plan");
        let mut t = Target::angle(0.0);
        for i in 0..1000 {
            t = g.sample(f64::from(i) * 1e-3, 1e-3, None).0;
        }
        assert_eq!(t, Target::angle(1.0));
    }

    #[test]
    fn a_profile_finishes_once_and_holds_its_end() {
        let limits = ProfileLimits::torque(-10.0, 10.0);
        let profile: Profile = Profile::new(
            0.0,
            &[
                Segment::Hold { duration_s: 0.01 },
                Segment::Step {
                    to: 1.0,
                    duration_s: 0.01,
                    limits: MotionLimits::none(),
                },
            ],
            &limits,
        )
        .expect("profile");
        let mut g = TargetGen::hold(Quantity::Torque, 0.0, 1000.0);
        g.start_profile(Box::new(profile), "p".into());
        let mut finished = 0;
        for i in 0..100 {
            if g.sample(f64::from(i) * 1e-3, 1e-3, None).1 == SampleNote::ProfileFinished {
                finished += 1;
            }
        }
        assert_eq!(finished, 1);
        assert!(g.profile_status().is_none());
        assert!((g.value() - 1.0).abs() < 1e-12);
    }
}
