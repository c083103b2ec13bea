//! Arming and its checks, disarming, the e-stop latch, the device's faults
//! and status, and the recording gate.

use std::time::Instant;

use loadrig_control::{Controller, Quantity};
use loadrig_proto::{DriveState, HostMsg, Telemetry, fault, status};

use super::super::command::CommandError;
use super::super::records;
use super::super::reference::TargetGen;
use super::super::state::EventKind;
use super::{
    Drive, ESTOP_RETRY, EStopLatch, HEALTHY_SPOILT_FRACTION, HEALTHY_TELEMETRY_AGE, Io,
    PendingKind, Phase, Reply, SessionCore,
};
use crate::control_io;

impl SessionCore {
    pub(super) fn arm(
        &mut self,
        now: Instant,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        if self.is_armed() {
            return Ok(());
        }
        if self.is_arming() {
            return Err(CommandError::Invalid(
                "already arming: wait for the device's answer".into(),
            ));
        }
        if self.drive_wanted() {
            return Err(CommandError::MustDisarm {
                command: "arm while an identification runs",
            });
        }
        let t = self.ready_to_arm(now, io)?;
        if !self.device.drive_mode_ok {
            return Err(CommandError::NotReady {
                reason: "the device has not acknowledged the drive mode yet: wait a moment, or set the mode again".into(),
            });
        }
        if self.control.mode.is_torque() {
            if !(self.rig.clutch.engaged && t.status & status::CLUTCH_ENGAGED != 0) {
                return Err(CommandError::NotReady {
                    reason: "torque loading needs the clutch engaged (SetClutch), and about 1.5 s for it to excite".into(),
                });
            }
            if !self.rig.tared {
                return Err(CommandError::NotReady {
                    reason:
                        "torque loading needs the transducer tared at rest (Tare) after connecting"
                            .into(),
                });
            }
        }
        self.send_pending(
            now,
            HostMsg::Enable,
            PendingKind::Arm,
            "arm",
            reply.take(),
            io,
        )?;
        if let Phase::Linked(drive) = &mut self.phase {
            *drive = Drive::Arming;
        }
        Ok(())
    }

    /// What every arming needs (an identification run's too): no e-stop, a
    /// working recording where one is required, a link with fresh telemetry
    /// that spoils few frames, no latched fault. The latest telemetry.
    pub(super) fn ready_to_arm(
        &mut self,
        now: Instant,
        io: &mut dyn Io,
    ) -> Result<Telemetry, CommandError> {
        if self.rig.estop.is_some() {
            return Err(CommandError::EStopLatched);
        }
        if self.config.require_recording {
            if let Some(e) = &self.health.recording_error {
                return Err(CommandError::NotReady {
                    reason: format!("the session is not being recorded ({e})"),
                });
            }
            if !io.recording() {
                return Err(CommandError::NotReady {
                    reason: "nothing is being recorded yet: connect first".into(),
                });
            }
            if io.opening_recording() {
                return Err(CommandError::NotReady {
                    reason: "a new recording is being opened: arm again in a moment".into(),
                });
            }
        }
        self.require_link("arm")?;
        let age = self
            .device
            .latest_at
            .map(|at| now.saturating_duration_since(at))
            .ok_or_else(|| CommandError::NotReady {
                reason: "no telemetry from the device yet: wait for the link to settle".into(),
            })?;
        if age > HEALTHY_TELEMETRY_AGE {
            return Err(CommandError::NotReady {
                reason: format!(
                    "no telemetry for {} ms: the link is not healthy, check it",
                    age.as_millis()
                ),
            });
        }
        self.check_link_quality(io)?;
        let Some(t) = self.device.latest else {
            return Err(CommandError::NotConnected { command: "arm" });
        };
        match t.state {
            DriveState::Fault | DriveState::EStop => {
                return Err(CommandError::NotReady {
                    reason: format!(
                        "the device reports a latched fault ({}): clear it (ClearFault) when it is safe",
                        records::fault_names(t.faults)
                    ),
                });
            }
            DriveState::Enabled | DriveState::Disabled => {}
        }
        Ok(t)
    }

    /// Refuse to arm on a link that spoilt more than
    /// [`HEALTHY_SPOILT_FRACTION`] of its frames over the last second.
    fn check_link_quality(&self, io: &mut dyn Io) -> Result<(), CommandError> {
        let Some(now) = io.link_stats() else {
            // No statistics (the lockstep harness's in-memory link): no
            // frame can be spoilt on it.
            return Ok(());
        };
        let (ok_then, bad_then) = self
            .health
            .link_quality
            .front()
            .map(|&(_, ok, bad)| (ok, bad))
            .unwrap_or((0, 0));
        let ok = now.rx_frames.saturating_sub(ok_then);
        let bad = now.decode_errors().saturating_sub(bad_then);
        let total = ok + bad;
        if total > 0 && bad as f64 > HEALTHY_SPOILT_FRACTION * total as f64 {
            return Err(CommandError::NotReady {
                reason: format!(
                    "{bad} of the last {total} frames from the device were spoilt (CRC {}, COBS {}, other {} since connecting): the link is not healthy; check the cable, its shielding and the baud rate",
                    now.crc_errors, now.cobs_errors, now.other_decode_errors
                ),
            });
        }
        Ok(())
    }

    /// The device acknowledged Enable: start controlling.
    pub(super) fn armed_now(&mut self, now: Instant, io: &mut dyn Io) {
        let Some(t) = self.device.latest else {
            self.phase = Phase::Linked(Drive::Disarmed);
            self.send(now, HostMsg::Disable, io);
            return;
        };
        let m = control_io::measurement(&t);
        self.control.chain.reset(&m);
        let quantity = self.control.mode.quantity();
        let present = match quantity {
            Quantity::Angle => self.angle_feedback(&t),
            Quantity::Torque => f64::from(t.torque_nm),
        };
        let mut target = TargetGen::hold(quantity, present, self.config.torque_slew_nm_per_s);
        let pending = self.control.pending_target.take();
        let what = match (quantity, pending) {
            (Quantity::Angle, Some(to)) => match target.move_to(to, &self.config.angle_motion) {
                Ok(()) => format!("moving to {:.2}°", to.to_degrees()),
                Err(e) => format!("holding {:.2}° ({e})", present.to_degrees()),
            },
            (Quantity::Angle, None) => format!("holding {:.2}°", present.to_degrees()),
            (Quantity::Torque, v) => {
                let v = v.unwrap_or(0.0);
                target.set_hold(v);
                format!("torque target {v:.3} N·m")
            }
        };
        if self.config.external_target {
            target.follow_external();
        }
        self.phase = Phase::Linked(Drive::Armed(Box::new(target)));
        self.control.clamping = false;
        self.event(
            now,
            EventKind::Arm,
            format!("{}: {what}", self.control.mode.describe()),
            io,
        );
    }

    pub(crate) fn disarm(&mut self, now: Instant, why: &str, io: &mut dyn Io) {
        let was = self.drive_wanted();
        for p in self.take_pending(|p| matches!(p.kind, PendingKind::Arm | PendingKind::IdentArm)) {
            if let Some(r) = p.reply {
                io.answer(
                    r,
                    Err(CommandError::NotReady {
                        reason: "disarmed before the device acknowledged".into(),
                    }),
                );
            }
        }
        let drive = self.take_drive();
        if drive.is_some() {
            self.send(now, HostMsg::Disable, io);
        }
        self.profile_stopped(now, drive, ", disarmed", io);
        if was {
            self.event(now, EventKind::Disarm, why.to_string(), io);
        }
    }

    pub(crate) fn do_estop(&mut self, now: Instant, why: &str, io: &mut dyn Io) {
        let drive = self.take_drive();
        let sent = drive.is_some() && self.send(now, HostMsg::EStop, io).is_some();
        self.rig.estop = Some(EStopLatch {
            sent_at: sent.then_some(now),
            confirmed: false,
        });
        // An Enable or a ClearFault still unanswered is void: a late ack
        // of either must not arm the drive or undo this latch.
        for p in self.take_pending(|p| {
            matches!(
                p.kind,
                PendingKind::Arm | PendingKind::IdentArm | PendingKind::ClearFault
            )
        }) {
            if let Some(r) = p.reply {
                io.answer(r, Err(CommandError::EStopLatched));
            }
        }
        self.profile_stopped(now, drive, " by the e-stop", io);
        let detail = if sent {
            format!("{why}: sent to the device, latched until ClearFault")
        } else {
            format!("{why}: latched in the session (no link); sent on the next connect")
        };
        self.event(now, EventKind::EStop, detail, io);
    }

    /// While the session's e-stop is latched, the device must show it: until
    /// its telemetry says `EStop`, send it again every [`ESTOP_RETRY`].
    pub(super) fn confirm_estop(&mut self, now: Instant, t: &Telemetry, io: &mut dyn Io) {
        let Some(latch) = self.rig.estop else {
            return;
        };
        if t.state == DriveState::EStop {
            if !latch.confirmed {
                self.rig.estop = Some(EStopLatch {
                    confirmed: true,
                    ..latch
                });
                self.event(
                    now,
                    EventKind::EStop,
                    "the device confirms the e-stop (state EStop, drive off)".into(),
                    io,
                );
            }
            return;
        }
        let due = latch
            .sent_at
            .is_none_or(|at| now.saturating_duration_since(at) >= ESTOP_RETRY);
        self.rig.estop = Some(EStopLatch {
            confirmed: false,
            ..latch
        });
        if due && self.send(now, HostMsg::EStop, io).is_some() {
            if latch.sent_at.is_some() {
                self.health.counters.estop_resends += 1;
            }
            if let Some(l) = self.rig.estop.as_mut() {
                l.sent_at = Some(now);
            }
        }
    }

    /// The device's own account of the set points: holding on its own
    /// (`SETPOINT_STALE`) or clamping them (`LIMIT_CLAMPED`). Shown in the
    /// snapshot, and an event when either starts.
    pub(super) fn watch_device_status(&mut self, now: Instant, t: &Telemetry, io: &mut dyn Io) {
        let armed = self.is_armed() || self.is_identifying();
        let holding = armed && t.status & status::SETPOINT_STALE != 0;
        if holding && !self.device.device_holding {
            self.health.counters.device_holds += 1;
            self.event(
                now,
                EventKind::Error,
                "the device holds the drive on its own: its set points are late (SETPOINT_STALE); the controller is not in charge until they arrive again".into(),
                io,
            );
        }
        self.device.device_holding = holding;
        let clamping = armed && t.status & status::LIMIT_CLAMPED != 0;
        if clamping && !self.device.device_clamping {
            self.event(
                now,
                EventKind::Clamp,
                "the device clamped a set point into its own limits (LIMIT_CLAMPED): the station's and the device's limits differ".into(),
                io,
            );
        }
        self.device.device_clamping = clamping;
    }

    pub(super) fn clear_fault(
        &mut self,
        now: Instant,
        reply: &mut Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<(), CommandError> {
        self.require_disarmed("clear faults")?;
        self.require_link("clear faults")?;
        if self
            .device
            .latest
            .is_some_and(|t| t.status & status::HANDSHAKE_DONE == 0)
        {
            // The device dropped the handshake (its watchdog tripped while
            // the link stayed up): shake hands again first, or it refuses
            // the ClearFault with NoHandshake. Frames are taken in order.
            self.send(
                now,
                HostMsg::Hello {
                    protocol_version: loadrig_proto::PROTOCOL_VERSION,
                },
                io,
            );
        }
        self.send_pending(
            now,
            HostMsg::ClearFault,
            PendingKind::ClearFault,
            "clear_fault",
            reply.take(),
            io,
        )
        .map(|_| ())
    }

    /// The drive left the enabled state while armed.
    pub(super) fn drive_lost(&mut self, now: Instant, t: &Telemetry, io: &mut dyn Io) {
        let drive = self.take_drive();
        self.profile_stopped(now, drive, ", drive lost", io);
        match t.state {
            DriveState::Fault | DriveState::EStop => {
                let detail = format!(
                    "the device disabled the drive: state {:?}, faults {}; disarmed (clear the fault when it is safe)",
                    t.state,
                    records::fault_names(t.faults)
                );
                self.health.last_error = Some(detail.as_str().into());
                self.event(now, EventKind::Fault, detail, io);
            }
            _ => self.event(
                now,
                EventKind::Disarm,
                format!("the device reported the drive {:?}; disarmed", t.state),
                io,
            ),
        }
    }

    /// The first telemetry after a connect: a latched fault (a watchdog
    /// trip left by the link loss included) is shown and waits for the
    /// operator; the drive stays disarmed.
    pub(super) fn after_connect_faults(&mut self, now: Instant, t: &Telemetry, io: &mut dyn Io) {
        if t.faults == 0 {
            return;
        }
        if t.faults == fault::WATCHDOG && self.rig.estop.is_none() {
            // Not cleared here: the operator decides, having seen it.
            self.event(
                now,
                EventKind::Fault,
                "the device's watchdog disabled the drive while the link was down: clear the fault (ClearFault) when it is safe, then arm again".into(),
                io,
            );
        } else {
            self.event(
                now,
                EventKind::Fault,
                format!(
                    "the device reports a latched fault ({}), state {:?}: clear it (ClearFault) when it is safe",
                    records::fault_names(t.faults),
                    t.state
                ),
                io,
            );
        }
    }

    /// A recording that failed (disk full, folder gone, file too large) is
    /// reported at once, and the drive is not left armed without one: the
    /// session disarms, and refuses to arm until a new recording works.
    pub(super) fn recording_failed(&mut self, now: Instant, e: String, io: &mut dyn Io) {
        // `e` says what failed and what to do.
        if self.health.recording_error.is_some() {
            return;
        }
        let message = e;
        self.health.recording_error = Some(message.as_str().into());
        self.error(now, message.clone(), io);
        if self.drive_wanted() {
            self.disarm(
                now,
                &format!("disarmed: the drive may not run unrecorded ({message})"),
                io,
            );
        }
    }
}
