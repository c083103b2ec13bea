//! Identification runs (characterization): their arming and its checks,
//! the confirmation by the device's telemetry, the client's set points
//! checked against the arming's maxima, and the end of a run.

use std::time::Instant;

use loadrig_proto::{DriveMode, DriveState, HostMsg, Telemetry, status};

use super::super::command::CommandError;
use super::super::records;
use super::super::state::EventKind;
use super::{Drive, Io, PendingKind, Phase, Reply, SessionCore};
use crate::ident::{IdentArm, IdentStep};
use crate::limits::RigLimits;

/// An identification run in progress.
#[derive(Debug)]
pub(crate) struct IdentRun {
    /// Its drive mode and maxima.
    pub arm: IdentArm,
    /// The device acknowledged the Enable.
    pub acked: bool,
    /// A frame showed the drive enabled and the motor in motor mode after
    /// the acknowledgement: the run is armed.
    pub confirmed: bool,
}

/// A clutch that holds the shaft must hold this much more than the run's
/// maximum torque.
const CLUTCH_HOLD_MARGIN: f64 = 1.2;

impl SessionCore {
    /// An identification run is armed (confirmed by the device's telemetry).
    pub fn is_identifying(&self) -> bool {
        matches!(
            &self.phase,
            Phase::Linked(Drive::Identifying(IdentRun {
                confirmed: true,
                ..
            }))
        )
    }

    /// An identification run is armed or arming.
    pub(crate) fn in_ident_run(&self) -> bool {
        matches!(&self.phase, Phase::Linked(Drive::Identifying(_)))
    }

    fn ident_run_mut(&mut self) -> Option<&mut IdentRun> {
        match &mut self.phase {
            Phase::Linked(Drive::Identifying(run)) => Some(run),
            _ => None,
        }
    }

    pub(super) fn arm_identification(
        &mut self,
        now: Instant,
        arm: IdentArm,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        if self.drive_wanted() {
            return Err(CommandError::MustDisarm {
                command: "arm an identification run",
            });
        }
        let t = self.ready_to_arm(now, io)?;
        let limits: RigLimits = self
            .link
            .limits
            .ok_or(CommandError::NotConnected { command: "arm" })?;
        arm.check(&limits)?;
        let clutch_engaged = self.rig.clutch.engaged
            || t.status & status::CLUTCH_ENGAGED != 0
            || self.rig.clutch_wanted.is_some_and(|(e, _)| e);
        if clutch_engaged {
            if arm.drive_mode == DriveMode::Velocity {
                return Err(CommandError::NotReady {
                    reason: "identification in velocity mode needs the clutch released: its velocity loop would drive against it (release the clutch)".into(),
                });
            }
            let held_nm = self.rig.clutch.torque_nm;
            if held_nm < CLUTCH_HOLD_MARGIN * arm.max_torque_nm {
                return Err(CommandError::NotReady {
                    reason: format!(
                        "the clutch holds {held_nm:.1} N·m, less than {CLUTCH_HOLD_MARGIN} × the identification's maximum torque {} N·m: the shaft would slip (engage it harder, or release it)",
                        arm.max_torque_nm
                    ),
                });
            }
        }
        // The device's mode is the run's from now until the run ends (then
        // the session's is sent again).
        self.device.drive_mode_ok = false;
        self.send_pending(
            now,
            HostMsg::SetDriveMode(arm.drive_mode),
            PendingKind::IdentDriveMode,
            "arm_identification",
            None,
            io,
        )?;
        self.send_pending(
            now,
            HostMsg::Enable,
            PendingKind::IdentArm,
            "arm_identification",
            reply.take(),
            io,
        )?;
        if let Phase::Linked(drive) = &mut self.phase {
            *drive = Drive::Identifying(IdentRun {
                arm,
                acked: false,
                confirmed: false,
            });
        }
        Ok(())
    }

    /// The device acknowledged the run's Enable.
    pub(super) fn ident_acked(&mut self) {
        if let Some(run) = self.ident_run_mut() {
            run.acked = true;
        }
    }

    /// The run could not arm: disarmed, with the reason.
    pub(super) fn ident_failed(&mut self, now: Instant, why: &str, io: &mut dyn Io) {
        if matches!(
            self.phase,
            Phase::Linked(Drive::Identifying(IdentRun {
                confirmed: false,
                ..
            }))
        ) {
            self.disarm(now, &format!("identification not armed: {why}"), io);
        }
    }

    /// A telemetry frame during a run: the arming confirmed (drive enabled,
    /// motor mode), or the drive lost.
    pub(super) fn ident_telemetry(&mut self, now: Instant, t: &Telemetry, io: &mut dyn Io) {
        let Some(run) = self.ident_run_mut() else {
            return;
        };
        if run.confirmed {
            if t.state != DriveState::Enabled {
                self.drive_lost(now, t, io);
            }
            return;
        }
        if matches!(t.state, DriveState::Fault | DriveState::EStop) {
            let why = format!(
                "the device shows state {:?}, faults {}",
                t.state,
                records::fault_names(t.faults)
            );
            self.ident_failed(now, &why, io);
            return;
        }
        if run.acked && t.state == DriveState::Enabled && t.status & status::MOTOR_MODE != 0 {
            run.confirmed = true;
            let arm = run.arm;
            self.event(
                now,
                EventKind::Arm,
                format!(
                    "identification in {:?} mode (motor mode confirmed): set points from its client, within {} N·m and {} rad/s",
                    arm.drive_mode, arm.max_torque_nm, arm.max_velocity_rad_s
                ),
                io,
            );
        }
    }

    /// The client's set point for the latest frame: checked, clamped, sent.
    pub(super) fn ident_setpoint(&mut self, now: Instant, step: IdentStep, io: &mut dyn Io) {
        // None armed or arming (it ended a frame ago, say): nothing is sent.
        let Some(run) = self.ident_run_mut() else {
            return;
        };
        let arm = run.arm;
        let sp = step.applied();
        if let Some(why) = arm.refuse(&sp) {
            let detail = format!("identification set point refused: {why}; disarmed");
            self.health.last_error = Some(detail.as_str().into());
            self.disarm(now, &detail, io);
            return;
        }
        let (sp, clamped) = match &self.link.limits {
            Some(l) => l.clamp(sp),
            None => (sp, false),
        };
        if let Some(seq) = self.send(now, HostMsg::SetPoint(sp), io) {
            io.setpoint_sent();
            self.health.counters.setpoints_sent += 1;
            if clamped {
                self.health.counters.setpoints_clamped += 1;
            }
            if io.recording() {
                io.record(records::bare_setpoint(self.device.latest_t_s, seq, &sp).into());
            }
        }
    }

    /// A run ended (disarm, drive lost, e-stop): the session's drive mode
    /// goes back to the device.
    pub(super) fn ident_ended(&mut self, now: Instant, io: &mut dyn Io) {
        if self.is_linked() {
            let _ = self.send_drive_mode(now, "end of identification", None, io);
        }
    }
}
