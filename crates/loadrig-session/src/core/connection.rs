//! Connecting, the handshake's consequences, link loss and reconnecting.

use std::collections::BTreeMap;
use std::time::Instant;

use loadrig_control::Controller;
use loadrig_link::LinkError;
use loadrig_proto::{HostMsg, capability};

use super::super::command::CommandError;
use super::super::config::uses_device_servo;
use super::super::limits::RigLimits;
use super::super::state::{ClutchStatus, EventKind};
use super::{Connected, Drive, EStopLatch, Io, Pending, PendingKind, Phase, Reply, SessionCore};
use crate::control_io;

impl SessionCore {
    /// A connect attempt starts.
    pub(super) fn connecting(
        &mut self,
        now: Instant,
        reconnect: bool,
        port: &str,
        io: &mut dyn Io,
    ) {
        if reconnect {
            let attempt = self.next_attempt();
            self.event(
                now,
                EventKind::Reconnecting,
                format!("attempt {attempt} to reconnect to {port}"),
                io,
            );
            self.phase = Phase::Connecting {
                attempt: Some(attempt),
            };
        } else {
            self.phase = Phase::Connecting { attempt: None };
        }
    }

    /// The handshake succeeded: disarmed, with the device configured as
    /// the session wants it.
    pub(super) fn connected(&mut self, now: Instant, c: Connected, io: &mut dyn Io) {
        let Connected {
            handshake: reply,
            port,
            reconnect,
            reply: connect_reply,
            note,
        } = c;
        self.link.port_name = Some(port.clone());
        self.phase = Phase::Linked(Drive::Disarmed);
        self.health.link_quality.clear();
        self.link.handshake = Some(reply);
        self.link.limits = Some(RigLimits::from_capabilities(&reply.capabilities));
        self.bound_arc_to_rig(now, io);
        self.device.drive_mode_ok = false;
        self.rig.tared = false;
        self.link.check_faults = true;
        self.device.latest = None;
        self.device.latest_at = None;
        self.control.prev_time_s = None;
        self.rig.clutch = ClutchStatus::default();
        self.rig.clutch_since = None;
        self.health.last_link_refresh = None;
        if reconnect {
            self.health.counters.reconnects += 1;
        }
        let f = reply.firmware;
        self.event(
            now,
            EventKind::Connect,
            format!(
                "device {:#010x}, firmware {}.{}.{}, protocol {}, telemetry {} Hz, on {port}{}{note}",
                reply.device_id,
                f.major,
                f.minor,
                f.patch,
                reply.protocol_version,
                reply.capabilities.telemetry_rate_hz,
                if reconnect {
                    " (reconnected; the drive stays disarmed)"
                } else {
                    ""
                },
            ),
            io,
        );
        let handshake = serde_json::to_string(&reply).unwrap_or_default();
        let meta: BTreeMap<String, String> = [
            ("format".to_string(), "json".to_string()),
            ("handshake".to_string(), handshake),
            ("port".to_string(), port.to_string()),
        ]
        .into();
        io.metadata(loadrig_record::metadata_names::DEVICE, meta.clone());
        self.link.device_metadata = Some(meta);
        if self.rig.estop.is_some() && self.send(now, HostMsg::EStop, io).is_some() {
            self.rig.estop = Some(EStopLatch {
                sent_at: Some(now),
                confirmed: false,
            });
        }
        self.configure_device(now, connect_reply, io);
    }

    /// Drive mode, servo gains and clutch as the session wants them.
    pub(super) fn configure_device(&mut self, now: Instant, reply: Option<Reply>, io: &mut dyn Io) {
        let _ = self.send_drive_mode(now, "set_mode", reply, io);
        if uses_device_servo(&self.control.chain_config)
            && self.has_capability(capability::SERVO_LOOPS)
        {
            let _ = self.send_pending(
                now,
                HostMsg::SetServoGains(self.control.servo_gains.to_wire()),
                PendingKind::ServoGains(self.control.servo_gains),
                "set_gains",
                None,
                io,
            );
        }
        if let Some((engaged, torque_nm)) = self.rig.clutch_wanted
            && self.has_capability(capability::CLUTCH)
        {
            let _ = self.send_clutch(now, engaged, torque_nm, None, io);
        }
    }

    /// The drive mode the chain's lower loop needs, awaiting its ack (arming
    /// waits for it).
    pub(super) fn send_drive_mode(
        &mut self,
        now: Instant,
        command: &'static str,
        reply: Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<u32, CommandError> {
        self.device.drive_mode_ok = false;
        let mode = control_io::drive_mode(self.control.chain.drive_kind());
        self.send_pending(
            now,
            HostMsg::SetDriveMode(mode),
            PendingKind::DriveMode,
            command,
            reply,
            io,
        )
    }

    /// The clutch as asked, awaiting its ack (taken when acknowledged).
    pub(super) fn send_clutch(
        &mut self,
        now: Instant,
        engaged: bool,
        torque_nm: f64,
        reply: Option<Reply>,
        io: &mut dyn Io,
    ) -> Result<u32, CommandError> {
        self.send_pending(
            now,
            HostMsg::SetClutch {
                engaged,
                torque_nm: torque_nm as f32,
            },
            PendingKind::Clutch { engaged, torque_nm },
            "set_clutch",
            reply,
            io,
        )
    }

    /// A connect attempt failed. A reconnect is planned again after the
    /// backoff while the error is transient; otherwise it needs a person.
    pub(super) fn connect_failed(
        &mut self,
        now: Instant,
        error: &LinkError,
        reconnect: bool,
        io: &mut dyn Io,
    ) {
        self.health.last_error = Some(error.to_string().into());
        if !reconnect {
            self.phase = Phase::Disconnected;
            return;
        }
        let failures = match self.phase {
            Phase::Connecting { attempt: Some(n) } => n,
            _ => 1,
        };
        if error.is_transient() {
            self.phase = Phase::Retrying {
                failures,
                next_at: now + self.config.backoff.delay(failures),
            };
        } else {
            self.phase = Phase::Disconnected;
            self.error(
                now,
                format!("reconnecting gave up: {error}; connect again when it is fixed"),
                io,
            );
        }
    }

    /// The link failed: record it, disarm, and plan the reconnect.
    pub(crate) fn link_lost(&mut self, now: Instant, err: LinkError, io: &mut dyn Io) {
        let Phase::Linked(drive) = std::mem::replace(&mut self.phase, Phase::Disconnected) else {
            return;
        };
        self.health.counters.link_losses += 1;
        self.event(now, EventKind::LinkLoss, err.to_string(), io);
        if let Some(stats) = io.link_stats() {
            self.health.link_stats = Some(stats);
            self.record_link(now, &stats, io);
        }
        let was_armed = !matches!(drive, Drive::Disarmed);
        self.profile_stopped(now, Some(drive), ", link lost", io);
        self.fail_pending(|command| CommandError::LinkLost { command }, io);
        if was_armed {
            self.event(
                now,
                EventKind::Disarm,
                "link lost: the session disarmed (the device's watchdog disables the drive)".into(),
                io,
            );
        }
        if matches!(err, LinkError::Lost { .. }) {
            // The port may still take bytes: ask for the drive off anyway.
            let _ = io.send(HostMsg::Disable);
        }
        self.rig.tared = false;
        self.device.drive_mode_ok = false;
        self.rig.clutch_since = None;
        self.device.latest_at = None;
        if self.config.auto_reconnect && self.link.port_name.is_some() && err.is_transient() {
            self.phase = Phase::Retrying {
                failures: 0,
                next_at: now + self.config.backoff.delay(1),
            };
        }
    }

    pub(super) fn fail_pending(
        &mut self,
        error: impl Fn(&'static str) -> CommandError,
        io: &mut dyn Io,
    ) {
        for p in std::mem::take(&mut self.requests.pending) {
            if let Some(r) = p.reply {
                io.answer(r, Err(error(p.command)));
            }
        }
    }

    /// The operator disconnects: the drive is disabled first.
    pub(super) fn disconnect(&mut self, now: Instant, why: &str, io: &mut dyn Io) {
        if self.is_linked() {
            let _ = io.send(HostMsg::Disable);
            if let Some(stats) = io.link_stats() {
                self.health.link_stats = Some(stats);
                self.record_link(now, &stats, io);
            }
        }
        self.clear_control(now, io);
        self.phase = Phase::Disconnected;
        self.event(now, EventKind::Disconnect, why.to_string(), io);
    }

    /// The link dropped without disabling the drive (fault injection).
    #[cfg(feature = "fault-injection")]
    pub(super) fn abandon(&mut self, now: Instant, io: &mut dyn Io) {
        if self.is_linked() {
            self.clear_control(now, io);
            self.phase = Phase::Disconnected;
            self.event(
                now,
                EventKind::Disconnect,
                "link abandoned without disabling the drive (test hook): the device's watchdog must disable it".into(),
                io,
            );
        }
    }

    /// Disarmed, no target, nothing pending.
    pub(super) fn clear_control(&mut self, now: Instant, io: &mut dyn Io) {
        let drive = self.take_drive();
        self.profile_stopped(now, drive, "", io);
        self.fail_pending(|command| CommandError::LinkLost { command }, io);
        self.device.latest_at = None;
    }

    /// The drive disarmed, if linked; the drive as it was (None unlinked).
    pub(super) fn take_drive(&mut self) -> Option<Drive> {
        match &mut self.phase {
            Phase::Linked(drive) => Some(std::mem::replace(drive, Drive::Disarmed)),
            _ => None,
        }
    }

    /// A drive taken out of control: if it ran a profile, the profile is
    /// stopped and an event says `"{name}: stopped{how}"`.
    pub(super) fn profile_stopped(
        &mut self,
        now: Instant,
        drive: Option<Drive>,
        how: &str,
        io: &mut dyn Io,
    ) {
        if matches!(drive, Some(Drive::Identifying(_))) {
            self.ident_ended(now, io);
        }
        if let Some(Drive::Armed(mut target)) = drive
            && let Some(name) = target.stop_profile()
        {
            self.event(
                now,
                EventKind::ProfileStop,
                format!("{name}: stopped{how}"),
                io,
            );
        }
    }

    /// Arming's pending entries (for disarm and e-stop).
    pub(super) fn take_pending(&mut self, f: impl Fn(&Pending) -> bool) -> Vec<Pending> {
        let (taken, rest) = std::mem::take(&mut self.requests.pending)
            .into_iter()
            .partition(f);
        self.requests.pending = rest;
        taken
    }
}
