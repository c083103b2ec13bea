//! The mode, the gains, targets and profiles, the clutch and the tare.

use std::sync::Arc;
use std::time::Instant;

use loadrig_control::{Chain, ChainConfig, Controller, ProfileDefinition, Quantity, Reference};
use loadrig_proto::HostMsg;

use super::super::command::CommandError;
use super::super::config::{ControlMode, GainUpdate};
use super::super::limits::RigLimits;
use super::super::state::EventKind;
use super::{Io, PROFILE_START_TOLERANCE_RAD, PendingKind, Reply, SessionCore};
use crate::gains::ServoGainsToml;

impl SessionCore {
    pub(super) fn set_mode(
        &mut self,
        now: Instant,
        mode: ControlMode,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        self.require_disarmed("change the mode")?;
        let config = mode.chain_config(&self.config.gains);
        let chain = Chain::new(&config).map_err(|e| CommandError::Gains(e.to_string()))?;
        let quantity_changed = mode.quantity() != self.control.mode.quantity();
        let previous = self.control.mode;
        self.control.mode = mode;
        self.control.chain_config = config;
        self.control.chain = chain;
        self.bound_arc_to_rig(now, io);
        if quantity_changed {
            self.control.pending_target = None;
        }
        self.device.drive_mode_ok = false;
        let changed = mode != previous;
        self.event(now, EventKind::Mode, mode.describe(), io);
        self.record_gains(now, io);
        if changed
            && let Err(e) = io.split_recording(
                &format!("the mode changed to {}", mode.describe()),
                self.control.mode,
                &self.control.chain_config,
                &self.control.servo_gains,
            )
        {
            self.error(
                now,
                format!("{e}; the recording goes on in the same file"),
                io,
            );
        }
        if self.is_linked() {
            self.configure_device(now, reply.take(), io);
        }
        Ok(())
    }

    pub(super) fn set_angle_target(
        &mut self,
        now: Instant,
        angle_rad: f64,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        if self.control.mode.is_torque() {
            return Err(CommandError::Invalid(format!(
                "the session runs {}: give a torque target (N·m), or change to a position mode",
                self.control.mode.describe()
            )));
        }
        self.target_limits()?.check_angle_target(angle_rad)?;
        self.retarget(now, angle_rad, io)
    }

    pub(super) fn set_torque_target(
        &mut self,
        now: Instant,
        torque_nm: f64,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        if !self.control.mode.is_torque() {
            return Err(CommandError::Invalid(format!(
                "the session runs {}: give an angle target (degrees), or change to torque-arc",
                self.control.mode.describe()
            )));
        }
        self.target_limits()?.check_torque_target(torque_nm)?;
        self.retarget(now, torque_nm, io)
    }

    /// The rig's limits targets are checked against.
    fn target_limits(&self) -> Result<RigLimits, CommandError> {
        self.link.limits.ok_or(CommandError::Invalid(
            "connect first: targets are checked against the rig's limits from its handshake".into(),
        ))
    }

    /// A checked target (SI, in the mode's quantity): the armed target moves
    /// to it (a running profile is replaced), or it waits for the next arm.
    fn retarget(&mut self, now: Instant, value: f64, io: &mut dyn Io) -> Result<(), CommandError> {
        let (quantity, motion) = (self.control.mode.quantity(), self.config.angle_motion);
        let Some(target) = self.target_mut() else {
            self.control.pending_target = Some(value);
            return Ok(());
        };
        let stopped = target.stop_profile();
        match quantity {
            Quantity::Angle => target
                .move_to(value, &motion)
                .map_err(CommandError::Invalid)?,
            Quantity::Torque => target.set_hold(value),
        }
        if let Some(name) = stopped {
            self.event(
                now,
                EventKind::ProfileStop,
                format!("{name}: replaced by a target"),
                io,
            );
        }
        Ok(())
    }

    pub(super) fn start_profile(
        &mut self,
        now: Instant,
        name: String,
        definition: &ProfileDefinition,
        text: String,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        let refuse = |reason: String| CommandError::Profile {
            name: name.clone(),
            reason,
        };
        if !self.is_armed() {
            return Err(CommandError::NotArmed {
                command: "start a profile",
            });
        }
        let limits = self
            .link
            .limits
            .ok_or_else(|| refuse("no handshake limits: connect first".into()))?;
        let quantity = self.control.mode.quantity();
        let plimits = limits.profile_limits(
            quantity,
            &self.config.angle_motion,
            self.config.torque_slew_nm_per_s,
        );
        let Some(target) = self.target_mut() else {
            return Err(CommandError::NotArmed {
                command: "start a profile",
            });
        };
        let present = target.value();
        let profile: loadrig_control::Profile = definition
            .build(present, &plimits)
            .map_err(|e| refuse(e.to_string()))?;
        if quantity == Quantity::Angle
            && (profile.start_value() - present).abs() > PROFILE_START_TOLERANCE_RAD
        {
            return Err(refuse(format!(
                "it starts at {:.2}° but the target is at {:.2}°: move there first (SetTargetDeg) or leave `start` out of the file",
                profile.start_value().to_degrees(),
                present.to_degrees()
            )));
        }
        let replaced = target.stop_profile();
        let (segments, duration_s) = (profile.len(), profile.duration_s());
        let name: Arc<str> = name.as_str().into();
        target.start_profile(Box::new(profile), name.clone());
        if let Some(old) = replaced {
            self.event(
                now,
                EventKind::ProfileStop,
                format!("{old}: replaced by {name}"),
                io,
            );
        }
        self.event(
            now,
            EventKind::ProfileStart,
            format!(
                "{name}: {} profile, {segments} segments, {duration_s:.3} s",
                quantity.name()
            ),
            io,
        );
        if !text.is_empty() && io.recording() {
            let csv = name.to_ascii_lowercase().ends_with(".csv");
            let attached = io.attach(loadrig_record::FileAttachment {
                name: format!("profile {name}"),
                media_type: if csv {
                    "text/csv".into()
                } else {
                    loadrig_record::TOML_MEDIA_TYPE.into()
                },
                t_s: self.t_s(now),
                data: text.into_bytes(),
            });
            if let Err(e) = attached {
                tracing::warn!("the profile {name} was not attached to the recording: {e}");
            }
        }
        Ok(())
    }

    pub(super) fn set_gains(
        &mut self,
        now: Instant,
        update: GainUpdate,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        if let Some(config) = update.chain {
            config
                .validate()
                .map_err(|e| CommandError::Gains(e.to_string()))?;
            let kind_changes = config.lower.drive_kind() != self.control.chain.drive_kind();
            if kind_changes && self.drive_wanted() {
                return Err(CommandError::MustDisarm {
                    command: "change the lower loop's drive mode",
                });
            }
            self.control
                .chain
                .retune(&config)
                .map_err(|e| CommandError::Gains(e.to_string()))?;
            self.control.chain_config = config;
            self.control
                .mode
                .store_chain_config(&mut self.config.gains, config);
            self.bound_arc_to_rig(now, io);
            self.record_gain_change(now, "chain", &config, io);
            self.event(now, EventKind::Gains, "controller gains changed".into(), io);
            if kind_changes && self.is_linked() {
                self.send_drive_mode(now, "set_gains", None, io)?;
            }
        }
        if let Some(servo) = update.device_servo {
            if self.is_linked() {
                // Taken (shown, recorded) when the device accepts them.
                return self
                    .send_pending(
                        now,
                        HostMsg::SetServoGains(servo.to_wire()),
                        PendingKind::ServoGains(servo),
                        "set_gains",
                        reply.take(),
                        io,
                    )
                    .map(|_| ());
            }
            self.take_servo_gains(
                now,
                servo,
                "device servo gains changed (sent at the next connect)",
                io,
            );
        }
        Ok(())
    }

    /// The ARC's position command `q_c` may not leave the rig's angle range
    /// (from the handshake): where the set point would be clamped anyway,
    /// the ARC's own clamp stops its integration and adaptation
    /// (anti-windup) instead of letting them run on against a clamp it
    /// does not see. Narrower bounds in the gains are kept.
    pub(super) fn bound_arc_to_rig(&mut self, now: Instant, io: &mut dyn Io) {
        let (Some(limits), Some(mut arc)) = (self.link.limits, self.control.chain_config.upper)
        else {
            return;
        };
        let lo = arc
            .q_c_min_rad
            .map_or(limits.angle_min_rad, |q| q.max(limits.angle_min_rad));
        let hi = arc
            .q_c_max_rad
            .map_or(limits.angle_max_rad, |q| q.min(limits.angle_max_rad));
        if arc.q_c_min_rad == Some(lo) && arc.q_c_max_rad == Some(hi) {
            return;
        }
        arc.q_c_min_rad = Some(lo);
        arc.q_c_max_rad = Some(hi);
        let config = ChainConfig {
            upper: Some(arc),
            ..self.control.chain_config
        };
        match self.control.chain.retune(&config) {
            Ok(()) => self.control.chain_config = config,
            Err(e) => self.error(
                now,
                format!(
                    "cannot bound the ARC's q_c to the rig's angle range [{lo}, {hi}] rad: {e}"
                ),
                io,
            ),
        }
    }

    /// The device servo gains the session now runs with: shown, recorded.
    pub(super) fn take_servo_gains(
        &mut self,
        now: Instant,
        servo: ServoGainsToml,
        what: &str,
        io: &mut dyn Io,
    ) {
        self.control.servo_gains = servo;
        self.record_gain_change(now, "device_servo", &servo, io);
        self.event(now, EventKind::Gains, what.to_string(), io);
    }

    pub(super) fn tare(
        &mut self,
        now: Instant,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        self.require_disarmed("tare")?;
        self.require_link("tare")?;
        self.send_pending(
            now,
            HostMsg::TareTorque,
            PendingKind::Tare,
            "tare",
            reply.take(),
            io,
        )
        .map(|_| ())
    }

    pub(super) fn set_clutch(
        &mut self,
        now: Instant,
        engaged: bool,
        torque_nm: f64,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        let max = self.link.limits.map_or(f64::INFINITY, |l| l.clutch_max_nm);
        if !torque_nm.is_finite() || torque_nm < 0.0 || torque_nm > max {
            return Err(CommandError::OutOfLimits(format!(
                "the clutch torque {torque_nm} N·m is outside [0, {max}] N·m (the clutch's rating from the handshake): choose one inside"
            )));
        }
        if !engaged && self.control.mode.is_torque() && self.drive_wanted() {
            return Err(CommandError::MustDisarm {
                command: "release the clutch under torque loading",
            });
        }
        self.rig.clutch_wanted = Some((engaged, torque_nm));
        if !self.is_linked() {
            // Applied at the next connect.
            return Ok(());
        }
        self.send_clutch(now, engaged, torque_nm, reply.take(), io)
            .map(|_| ())
    }
}
