//! The sequence's mechanics: one frame at a time through the session core
//! ([`RigIo`]: a set point or none out, telemetry in, every frame logged),
//! the identification's arming and its end, the clutch, closed-loop runs
//! with a multisine (on the target, or as the core's additive offset on
//! the controller's output), the shut-down, and the figures derived from
//! several phases.

use loadrig_control::{Chain, ChainConfig, Controller, DriveCommand, Target};
use loadrig_ident::{
    Estimate, FitError, LoopFigures, Multisine, frequency_response, loop_figures, margins,
};
use loadrig_proto::{DriveMode, DriveState, SetPoint, Telemetry, status};
use loadrig_session::CoreCommand;
use loadrig_session::ident::{IdentArm, IdentStep};

use super::io::{IoError, RigIo};
use super::{
    Characterization, CharacterizeError, Frame, LoopResponse, Options, Phase, Progress, arc_bounds,
};
use loadrig_session::control_io;

/// The sequence running on one rig: what it has found so far and the
/// phase it is in.
pub(super) struct Sequencer<'a> {
    pub(super) io: &'a mut dyn RigIo,
    pub(super) options: &'a Options,
    pub(super) out: Characterization,
    progress: &'a mut dyn FnMut(Progress),
    pub(super) phase: Phase,
}

pub(super) type Step<T> = Result<T, CharacterizeError>;

impl<'a> Sequencer<'a> {
    pub(super) fn new(
        io: &'a mut dyn RigIo,
        options: &'a Options,
        progress: &'a mut dyn FnMut(Progress),
    ) -> Self {
        Self {
            io,
            options,
            out: Characterization::default(),
            progress,
            phase: Phase::ALL[0],
        }
    }
}

impl Sequencer<'_> {
    /// Connect, check the maxima, start clean, then each phase in order.
    pub(super) fn run(&mut self) -> Step<()> {
        let caps = self.io.connect()?;
        self.options.check(&caps)?;
        // A clean start: off, clutch released, untared (the zero is one of
        // the things measured).
        self.command(CoreCommand::Disarm)?;
        self.command(CoreCommand::SetClutch {
            engaged: false,
            torque_nm: 0.0,
        })?;
        for phase in Phase::ALL {
            self.phase = phase;
            // The phase marker in the session's recording.
            self.command(CoreCommand::Note(format!("characterize: {}", phase.name())))?;
            (self.progress)(Progress {
                phase: phase.name(),
                index: phase.index(),
                count: Phase::COUNT,
                rig_time_s: self.out.rig_time_s,
            });
            self.run_phase(phase, &caps)?;
            self.out.completed.push(phase.name());
        }
        self.derived();
        (self.progress)(Progress {
            phase: "done",
            index: Phase::COUNT,
            count: Phase::COUNT,
            rig_time_s: self.out.rig_time_s,
        });
        Ok(())
    }

    /// Disarm and release, whatever happened (best effort: a lost link
    /// leaves it to the device's watchdog).
    pub(super) fn shut_down(&mut self) {
        let _ = self.io.command(CoreCommand::Disarm);
        let _ = self.io.command(CoreCommand::SetClutch {
            engaged: false,
            torque_nm: 0.0,
        });
        // Until the device shows both done (a few frames; at most 0.2 s).
        for _ in 0..200 {
            let Ok(t) = self.io.frame(None) else { break };
            self.log(t, None, None);
            if t.state != DriveState::Enabled && t.status & status::CLUTCH_ENGAGED == 0 {
                break;
            }
        }
        self.derived();
    }

    pub(super) fn fit_failed(&mut self, what: &str, e: FitError) {
        self.out.fit_failures.push(format!("{what}: {e}"));
    }

    /// One of the session core's commands.
    pub(super) fn command(&mut self, command: CoreCommand) -> Step<()> {
        Ok(self.io.command(command)?)
    }

    pub(super) fn log(&mut self, t: Telemetry, setpoint: Option<SetPoint>, target: Option<Target>) {
        let t0_us = self
            .out
            .frames
            .first()
            .map_or(t.time_us, |f| f.telemetry.time_us);
        self.out.rig_time_s = t.time_us.saturating_sub(t0_us) as f64 * 1e-6;
        let truth = self.io.truth();
        self.out.frames.push(Frame {
            phase: self.phase.name(),
            telemetry: t,
            setpoint,
            target,
            truth,
        });
    }

    /// One frame: hand `setpoint` (if any) to the core, then take the
    /// next telemetry.
    pub(super) fn frame(
        &mut self,
        setpoint: Option<SetPoint>,
        target: Option<Target>,
    ) -> Step<Telemetry> {
        self.frame_step(setpoint.map(IdentStep::new), target)
    }

    fn frame_step(&mut self, step: Option<IdentStep>, target: Option<Target>) -> Step<Telemetry> {
        if self.io.aborted() {
            return Err(IoError::Aborted.into());
        }
        let t = self.io.frame(step)?;
        self.log(t, step.map(|s| s.applied()), target);
        Ok(t)
    }

    /// `frame` that also insists the drive is enabled under the core's
    /// identification run.
    pub(super) fn driven(&mut self, setpoint: SetPoint, target: Option<Target>) -> Step<Telemetry> {
        self.driven_step(IdentStep::new(setpoint), target)
    }

    fn driven_step(&mut self, step: IdentStep, target: Option<Target>) -> Step<Telemetry> {
        let t = self.frame_step(Some(step), target)?;
        if t.state != DriveState::Enabled {
            return Err(CharacterizeError::DriveLost {
                phase: self.phase.name(),
                reason: stop_reason(t.state, t.faults),
            });
        }
        if !self.io.identifying() {
            return Err(CharacterizeError::DriveLost {
                phase: self.phase.name(),
                reason: self.io.last_error().unwrap_or_else(|| {
                    "the session ended the identification run without saying why".into()
                }),
            });
        }
        Ok(t)
    }

    pub(super) fn idle(&mut self, seconds: f64) -> Step<Telemetry> {
        let mut t = self.frame(None, None)?;
        for _ in 1..frames(seconds) {
            t = self.frame(None, None)?;
        }
        Ok(t)
    }

    /// Disarmed → an identification run in `mode` within the operator's
    /// maxima, holding zero torque / velocity.
    ///
    /// Telemetry already on its way when the Enable went out still shows
    /// the drive disabled: on a live link that is a frame or more,
    /// depending on the link's latency. So it waits until the core has the
    /// run armed (the device acknowledged the Enable and a frame shows the
    /// drive enabled and the motor in motor mode, `status::MOTOR_MODE`: the
    /// motor's driver answered the enter frame), at most [`ENABLE_WAIT_S`];
    /// a frame that shows a fault or the e-stop ends the wait at once.
    pub(super) fn enable(&mut self, mode: DriveMode) -> Step<Telemetry> {
        self.command(CoreCommand::Disarm)?;
        self.command(CoreCommand::ArmIdentification(IdentArm {
            drive_mode: mode,
            max_torque_nm: self.options.max_torque_nm,
            max_velocity_rad_s: self.options.max_velocity_rad_s,
        }))?;
        let hold = match mode {
            DriveMode::Velocity => Some(SetPoint::Velocity {
                velocity_rad_s: 0.0,
            }),
            DriveMode::Torque => Some(SetPoint::Torque { torque_nm: 0.0 }),
            // The device holds where it is on Enable.
            DriveMode::Position => None,
        };
        let mut last = None;
        for _ in 0..frames(ENABLE_WAIT_S) {
            let t = self.frame(hold, None)?;
            // The motor takes commands once its driver is in motor mode:
            // the device says so a few ticks after the Enable, and the core
            // arms the run on that frame.
            if self.io.identifying() {
                return Ok(t);
            }
            last = Some(t);
            if matches!(t.state, DriveState::Fault | DriveState::EStop) {
                break;
            }
        }
        let (state, faults) = last.map_or((DriveState::Disabled, 0), |t| (t.state, t.faults));
        Err(CharacterizeError::NotEnabled {
            phase: self.phase.name(),
            wait_ms: (ENABLE_WAIT_S * 1e3).round() as u64,
            reason: stop_reason(state, faults),
        })
    }

    pub(super) fn disable(&mut self) -> Step<Telemetry> {
        self.command(CoreCommand::Disarm)?;
        self.frame(None, None)
    }

    pub(super) fn clutch(&mut self, engaged: bool) -> Step<()> {
        self.command(CoreCommand::SetClutch {
            engaged,
            torque_nm: if engaged {
                self.options.clutch_hold_nm
            } else {
                0.0
            },
        })?;
        // Excitation (or decay) lag: powder clutches take 0.1-0.3 s.
        self.idle(1.2)?;
        Ok(())
    }

    pub(super) fn drive_torque_nm(&self, t: &Telemetry) -> f64 {
        f64::from(t.current_a) * self.options.output_torque_constant_nm_per_a
    }

    /// Come to rest at zero torque: the output's reported angle unchanged
    /// for 0.2 s (at most 2 s).
    pub(super) fn come_to_rest(&mut self) -> Step<Telemetry> {
        let zero = SetPoint::Torque { torque_nm: 0.0 };
        let mut t = self.driven(zero, None)?;
        let mut still = 0;
        for _ in 0..frames(2.0) {
            let n = self.driven(zero, None)?;
            still = if n.motor_angle_rad == t.motor_angle_rad {
                still + 1
            } else {
                0
            };
            t = n;
            if still >= 200 {
                break;
            }
        }
        Ok(t)
    }

    /// Run `config` closed on the rig for [`LOOP_PERIODS`] periods of `ms`
    /// (after a quarter period at the base), with the multisine `x` added
    /// to the target (`Excite::Reference`: returns the target and
    /// `measured` per frame) or to the controller's output
    /// (`Excite::Output`: returns `x` and the command applied, for the
    /// sensitivity); then 0.3 s at the base, so that the drive stops
    /// without a jump.
    fn closed_loop(
        &mut self,
        config: &ChainConfig,
        ms: &Multisine,
        excite: Excite,
        target: impl Fn(&Telemetry, f64) -> Target,
        measured: impl Fn(&Telemetry) -> f64,
    ) -> Step<(Vec<f64>, Vec<f64>)> {
        let mut chain = Chain::new(config).map_err(|source| CharacterizeError::Controller {
            phase: self.phase.name(),
            source,
        })?;
        let mode = control_io::drive_mode(chain.drive_kind());
        let first = self.enable(mode)?;
        let mut m = control_io::measurement(&first);
        chain.reset(&m);
        let mut prev_s = m.time_s - TELEMETRY_PERIOD_S;
        let (mut input, mut output) = (Vec::new(), Vec::new());
        let lead = ms.period_samples / 4;
        let excited = lead..lead + LOOP_PERIODS * ms.period_samples;
        for n in 0..excited.end + frames(0.3) {
            let x = if excited.contains(&n) {
                ms.value(n - lead)
            } else {
                0.0
            };
            let tgt = target(&first, if excite == Excite::Reference { x } else { 0.0 });
            let cmd = chain.step(&m, &tgt, (m.time_s - prev_s).max(1e-6));
            prev_s = m.time_s;
            // At the controller's output the multisine is the core's
            // additive offset (0 on the reference's runs).
            let offset = if excite == Excite::Output { x } else { 0.0 };
            let step = IdentStep::with_offset(control_io::setpoint(&cmd), offset);
            let t = self.driven_step(step, Some(tgt))?;
            m = control_io::measurement(&t);
            if excited.contains(&n) {
                let (u, y) = match excite {
                    Excite::Reference => (target_value(&tgt), measured(&t)),
                    Excite::Output => (x, command_value(&cmd) + x),
                };
                input.push(u);
                output.push(y);
            }
        }
        self.disable()?;
        Ok((input, output))
    }

    /// A closed loop's reference response (multisine `reference` on the
    /// target) and its sensitivity (multisine `injection` on the
    /// controller's output), as one [`LoopResponse`].
    pub(super) fn measure_loop(
        &mut self,
        (what, controller): (&'static str, &str),
        config: &ChainConfig,
        (reference, injection): (&Multisine, &Multisine),
        target: impl Fn(&Telemetry, f64) -> Target,
        measured: impl Fn(&Telemetry) -> f64,
    ) -> Step<Option<LoopResponse>> {
        let (r_in, r_out) =
            self.closed_loop(config, reference, Excite::Reference, &target, &measured)?;
        let (i_in, i_out) =
            self.closed_loop(config, injection, Excite::Output, &target, &measured)?;
        Ok(self.loop_response(
            what,
            controller,
            (reference, &r_in, &r_out),
            (injection, &i_in, &i_out),
        ))
    }

    fn loop_response(
        &mut self,
        what: &'static str,
        controller: &str,
        reference: (&Multisine, &[f64], &[f64]),
        injection: (&Multisine, &[f64], &[f64]),
    ) -> Option<LoopResponse> {
        let frf = match frequency_response(reference.0, reference.1, reference.2, 1) {
            Ok(f) => f,
            Err(e) => {
                self.fit_failed(what, e);
                return None;
            }
        };
        let sensitivity = match frequency_response(injection.0, injection.1, injection.2, 1) {
            Ok(f) => f,
            Err(e) => {
                self.fit_failed(what, e);
                Vec::new()
            }
        };
        let lf: Option<LoopFigures> = loop_figures(&frf);
        let m = margins(&sensitivity);
        Some(LoopResponse {
            controller: controller.into(),
            bandwidth_hz: lf.and_then(|l| l.bandwidth_hz),
            low_frequency_gain_db: lf.map(|l| l.low_frequency_gain_db),
            gain_margin_db: m.and_then(|m| m.gain_margin_db),
            phase_margin_deg: m.and_then(|m| m.phase_margin_deg),
            gain_crossover_hz: m.and_then(|m| m.gain_crossover_hz),
            peak_sensitivity_db: m.map(|m| m.peak_sensitivity_db),
            frf,
            sensitivity,
        })
    }

    /// Figures derived from several phases.
    pub(super) fn derived(&mut self) {
        if let (Some(k), Some(b)) = (self.out.stiffness_nm_per_rad, self.out.backlash_rad) {
            self.out.arc_bounds = Some(arc_bounds(&k, &b));
        }
        if let (Some(k), Some(f)) = (self.out.stiffness_nm_per_rad, self.out.torsional_mode_hz) {
            let w = std::f64::consts::TAU * f.value;
            let j = k.value / (w * w);
            let rel = ((k.std / k.value).powi(2) + (2.0 * f.std / f.value).powi(2)).sqrt();
            self.out.motor_side_inertia_kg_m2 = Some(Estimate::new(j, j * rel));
        }
        if let (Some(total), Some(j1)) = (
            self.out.total_inertia_kg_m2,
            self.out.motor_side_inertia_kg_m2,
        ) {
            self.out.shaft_side_inertia_kg_m2 = Some(Estimate::new(
                total.value - j1.value,
                total.std.hypot(j1.std),
            ));
        }
    }
}

/// Which of the device's rules stopped the drive, in words an operator
/// can act on.
fn stop_reason(state: DriveState, faults: u16) -> String {
    match state {
        _ if faults != 0 => format!(
            "the device tripped ({}); clear the fault once its cause is found",
            loadrig_session::fault_names(faults)
        ),
        DriveState::EStop => "the e-stop was pressed".to_string(),
        DriveState::Fault => "the device reports a fault without naming it".to_string(),
        DriveState::Disabled => {
            "the device disabled the drive without a fault: a Disable reached it \
             (from this sequence, or from another program on the port), or it refused the Enable \
             (is the motor answering on CAN?)"
                .to_string()
        }
        DriveState::Enabled => {
            "the drive is enabled but the motor's driver did not confirm motor mode (is it answering on CAN?)".to_string()
        }
    }
}

/// Where a closed loop is excited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Excite {
    Reference,
    Output,
}

/// Whole multisine periods per closed-loop run (the first is left out as
/// transient by the fit).
const LOOP_PERIODS: usize = 5;

/// The value a target sets (angle or torque), the input of a reference
/// response.
fn target_value(t: &Target) -> f64 {
    match *t {
        Target::Angle { angle_rad, .. } => angle_rad,
        Target::Torque { torque_nm } => torque_nm,
    }
}

/// The value a command sets (torque or angle), where a sensitivity is
/// measured.
fn command_value(c: &DriveCommand) -> f64 {
    match *c {
        DriveCommand::Torque { torque_nm } => torque_nm,
        DriveCommand::Position { angle_rad, .. } => angle_rad,
    }
}

/// The telemetry period the sequence is written for, s.
pub(super) const TELEMETRY_PERIOD_S: f64 = 1e-3;
/// Longest wait, after an Enable, for a frame that shows the drive enabled.
const ENABLE_WAIT_S: f64 = 0.25;

/// Frames in `seconds` (at least one).
pub(super) fn frames(seconds: f64) -> usize {
    (seconds / TELEMETRY_PERIOD_S).round().max(1.0) as usize
}
