//! The device's messages: acknowledgements and refusals, faults, and each
//! telemetry frame's control step.

use std::time::Instant;

use loadrig_control::Controller;
use loadrig_proto::{DeviceMsg, DriveState, HostMsg, Telemetry, fault};

use super::super::command::{CommandError, reject_hint};
use super::super::records;
use super::super::reference::{ExternalTarget, SampleNote};
use super::super::state::{EventKind, LiveSample};
use super::{DISABLE_RETRY, Drive, EStopLatch, Io, PendingKind, Phase, SessionCore, StepOut};
use crate::control_io;

impl SessionCore {
    pub(super) fn on_device_msg(&mut self, now: Instant, msg: DeviceMsg, io: &mut dyn Io) {
        match msg {
            DeviceMsg::Ack { seq } => self.resolve(now, seq, Ok(()), io),
            DeviceMsg::Reject { seq, reason } => {
                if let Some(p) = self.requests.pending.iter().find(|p| p.seq == seq) {
                    let command = p.command;
                    self.resolve(
                        now,
                        seq,
                        Err(CommandError::Rejected {
                            command,
                            reason,
                            hint: reject_hint(reason),
                        }),
                        io,
                    );
                } else {
                    // Not a command awaiting an answer: a set point (or a
                    // heartbeat). While armed the device is then not
                    // following the controller: disarm, say why.
                    self.health.counters.setpoint_rejects += 1;
                    if self.is_armed() {
                        let detail = format!(
                            "the device refused set point #{seq} ({reason:?}: {}); disarmed",
                            reject_hint(reason)
                        );
                        self.health.last_error = Some(detail.as_str().into());
                        self.disarm(now, &detail, io);
                    }
                }
            }
            DeviceMsg::Fault { faults, .. } => {
                self.event(
                    now,
                    EventKind::Fault,
                    format!(
                        "the device raised a fault: {}",
                        records::fault_names(faults)
                    ),
                    io,
                );
            }
            DeviceMsg::Telemetry(t) => self.on_telemetry(now, t, &[], None, io),
            DeviceMsg::HelloReply(_) | DeviceMsg::HeartbeatEcho { .. } => {}
        }
    }

    fn resolve(
        &mut self,
        now: Instant,
        seq: u32,
        result: Result<(), CommandError>,
        io: &mut dyn Io,
    ) {
        let Some(index) = self.requests.pending.iter().position(|p| p.seq == seq) else {
            return;
        };
        let p = self.requests.pending.remove(index);
        match (&result, p.kind) {
            (Ok(()), PendingKind::Arm) => self.armed_now(now, io),
            (Ok(()), PendingKind::IdentArm) => self.ident_acked(),
            (Ok(()), PendingKind::IdentDriveMode) => {}
            (Ok(()), PendingKind::DriveMode) => self.device.drive_mode_ok = true,
            (Ok(()), PendingKind::ServoGains(g)) => {
                if g != self.control.servo_gains {
                    self.take_servo_gains(
                        now,
                        g,
                        "device servo gains changed (accepted by the device)",
                        io,
                    );
                }
            }
            (Ok(()), PendingKind::Clutch { engaged, torque_nm }) => {
                self.rig.clutch.engaged = engaged;
                self.rig.clutch.torque_nm = if engaged { torque_nm } else { 0.0 };
                self.rig.clutch_since = engaged.then_some(now);
                self.event(
                    now,
                    EventKind::Clutch,
                    if engaged {
                        format!("clutch engaged at {torque_nm:.2} N·m")
                    } else {
                        "clutch released".into()
                    },
                    io,
                );
            }
            (Ok(()), PendingKind::Tare) => {
                self.rig.tared = true;
                let reading = self
                    .device
                    .latest
                    .map_or(f64::NAN, |t| f64::from(t.torque_nm));
                self.event(
                    now,
                    EventKind::Tare,
                    format!("transducer tared (reading before: {reading:.4} N·m)"),
                    io,
                );
            }
            (Ok(()), PendingKind::ZeroMotor) => {
                let before = self
                    .device
                    .latest
                    .map_or(f64::NAN, |t| f64::from(t.motor_angle_rad));
                self.event(
                    now,
                    EventKind::Tare,
                    format!(
                        "motor zeroed at its present position (reported angle before: {:.2}°)",
                        before.to_degrees()
                    ),
                    io,
                );
            }
            (Ok(()), PendingKind::ClearFault) => {
                self.rig.estop = None;
                if !self.device.drive_mode_ok
                    && !self
                        .requests
                        .pending
                        .iter()
                        .any(|p| p.kind == PendingKind::DriveMode)
                {
                    // An identification run left its own mode on the device.
                    let _ = self.send_drive_mode(now, "clear_fault", None, io);
                }
                self.event(
                    now,
                    EventKind::FaultCleared,
                    "faults and e-stop cleared; the drive stays disarmed".into(),
                    io,
                );
            }
            (Err(e), kind) => {
                if kind == PendingKind::Arm && self.is_arming() {
                    self.phase = Phase::Linked(Drive::Disarmed);
                }
                let message = e.to_string();
                if matches!(kind, PendingKind::IdentArm | PendingKind::IdentDriveMode) {
                    self.ident_failed(now, &message, io);
                }
                self.error(now, message, io);
            }
        }
        if let Some(r) = p.reply {
            io.answer(r, result);
        }
    }

    /// One telemetry frame (and the stale ones queued before it): the
    /// control step first, then the bookkeeping.
    pub(super) fn on_telemetry(
        &mut self,
        now: Instant,
        t: Telemetry,
        stale: &[Telemetry],
        external: Option<ExternalTarget<'_>>,
        io: &mut dyn Io,
    ) {
        let t_s = self.t_s(now);
        let n_stale = stale.len() as u64;
        self.health.counters.telemetry_frames += 1 + n_stale;
        self.health.counters.stale_frames_skipped += n_stale;
        for s in stale {
            io.frame(s);
        }
        io.frame(&t);
        if std::mem::take(&mut self.link.check_faults) {
            self.after_connect_faults(now, &t, io);
        }
        self.ident_telemetry(now, &t, io);
        if self.is_armed() && t.state != DriveState::Enabled {
            self.drive_lost(now, &t, io);
        }
        if !self.drive_wanted()
            && t.state == DriveState::Enabled
            && self
                .requests
                .last_disable
                .is_none_or(|d| now.saturating_duration_since(d) >= DISABLE_RETRY)
        {
            // Enabled without the session's consent (a late ack, a
            // reconnect within the watchdog period): off.
            self.requests.last_disable = Some(now);
            self.send(now, HostMsg::Disable, io);
        }
        if t.faults & fault::ESTOP != 0 && self.rig.estop.is_none() {
            self.rig.estop = Some(EStopLatch {
                sent_at: None,
                confirmed: false,
            });
            self.event(
                now,
                EventKind::EStop,
                "the device reports its e-stop latched: clear it (ClearFault) when it is safe"
                    .into(),
                io,
            );
        }
        self.confirm_estop(now, &t, io);
        self.watch_device_status(now, &t, io);

        if self.config.catch_up && self.is_armed() {
            for old in stale {
                let mo = control_io::measurement(old);
                let dt_s = self
                    .control
                    .prev_time_s
                    .map_or(1e-3, |p| mo.time_s - p)
                    .max(1e-6);
                self.control.prev_time_s = Some(mo.time_s);
                if let Some(g) = self.target_mut() {
                    let (target, _) = g.sample(mo.time_s, dt_s, external);
                    // Stale: the command is not sent.
                    let _ = self.control.chain.step(&mo, &target, dt_s);
                }
            }
        }
        let m = control_io::measurement(&t);
        let dt_s = self
            .control
            .prev_time_s
            .map_or(1e-3, |p| m.time_s - p)
            .max(1e-6);
        self.control.prev_time_s = Some(m.time_s);
        let mut step = None;
        let sampled = self
            .target_mut()
            .map(|g| g.sample(m.time_s, dt_s, external));
        if let Some((target, note)) = sampled {
            let command = self.control.chain.step(&m, &target, dt_s);
            let setpoint = control_io::setpoint(&command);
            if !setpoint.is_finite() {
                self.send(now, HostMsg::Disable, io);
                self.phase = Phase::Linked(Drive::Disarmed);
                let detail =
                    "the controller produced a non-finite set point: disarmed, nothing sent"
                        .to_string();
                self.health.last_error = Some(detail.as_str().into());
                self.event(now, EventKind::Fault, detail, io);
            } else {
                let (setpoint, clamped) = match &self.link.limits {
                    Some(l) => l.clamp(setpoint),
                    None => (setpoint, false),
                };
                if let Some(seq) = self.send(now, HostMsg::SetPoint(setpoint), io) {
                    io.setpoint_sent();
                    self.health.counters.control_steps += 1;
                    self.health.counters.setpoints_sent += 1;
                    if clamped {
                        self.health.counters.setpoints_clamped += 1;
                        if !self.control.clamping {
                            self.event(
                                now,
                                EventKind::Clamp,
                                format!(
                                    "set point {setpoint:?} clamped into the rig's limits (counted; one event per run of clamped steps)"
                                ),
                                io,
                            );
                        }
                    }
                    self.control.clamping = clamped;
                    step = Some(StepOut {
                        target,
                        setpoint,
                        seq,
                        note,
                    });
                }
            }
        }

        // The set point is out: record, publish.
        self.device.latest = Some(t);
        self.device.latest_at = Some(now);
        self.device.latest_t_s = t_s;
        self.control.last_step = step;
        let internals = step.map(|_| self.control.chain.internals());
        if io.recording() {
            for s in stale {
                io.record(records::telemetry(t_s, s).into());
            }
            io.record(records::telemetry(t_s, &t).into());
            if let (Some(s), Some(internals)) = (step, internals) {
                io.record(records::setpoint(t_s, s.seq, &s.setpoint, &s.target).into());
                if let Some(a) = records::arc(t_s, &internals) {
                    io.record(a.into());
                }
                if let Some(o) = records::observer(t_s, &internals) {
                    io.record(o.into());
                }
                io.record(
                    records::lower_loop(t_s, &self.control.chain_config.lower, &internals).into(),
                );
            }
        }
        if step.is_some_and(|s| s.note == SampleNote::ProfileFinished) {
            self.event(
                now,
                EventKind::ProfileStop,
                "the profile finished; its end value holds".into(),
                io,
            );
        }
        let delivered = io.live(LiveSample {
            t_s,
            armed: self.is_armed(),
            telemetry: t,
            target: step.map(|s| s.target),
            setpoint: step.map(|s| s.setpoint),
            internals,
        });
        if !delivered {
            self.health.counters.live_dropped += 1;
        }
    }
}
