//! `loadrig characterize`: a fixed, safe sequence of identification
//! experiments on the rig, and the parameters fitted from it.
//!
//! The sequence (about 70 s of rig time, all of it within the device's
//! limits and the operator's maxima in [`Options`]):
//!
//! 1. **transducer zero and noise**: drive off, clutch released, 2 s at rest;
//! 2. **friction**: clutch released, velocity mode, constant-velocity runs
//!    in both directions at five speeds (each run returns to where the
//!    previous one started); the drive's torque (the motor's reported
//!    current × the output torque constant) against velocity;
//! 3. **stiction**: torque mode from rest, a 0.5 N·m/s ramp in each
//!    direction (twice) until the reducer output moves;
//! 4. **position loop**: clutch released, the shipped PD closed on the
//!    shaft, a multisine target about the present angle;
//! 5. **stiffness and backlash**: clutch holding, a slow torque ramp
//!    0 → +T → −T → 0;
//! 6. **torsional mode**: clutch holding, torque mode, a bias of T/2 (the
//!    backlash taken up) plus a dense multisine;
//! 7. **torque loop**: clutch holding, the shipped ARC, a multisine torque
//!    target about a bias.
//!
//! Then the drive is disabled and the clutch released, which is also what
//! an abort or an error does at any point; the phases finished by then keep
//! their results.

pub mod fragment;
pub mod io;
pub mod job;
pub mod record;
pub mod report;

use loadrig_control::{Chain, ChainConfig, Controller, DriveCommand, Target};
use loadrig_ident::{
    Estimate, FitError, FrfPoint, FrictionPoint, LoopFigures, Multisine, Push, RampSample,
    frequency_response, friction_fit, inertia_fit, loop_figures, margins, noise_fit, resonance,
    spring_fit, stats::mean_with_error,
};
use loadrig_proto::{Capabilities, DriveMode, DriveState, HostMsg, SetPoint, Telemetry, status};
use loadrig_sim::Truth;
use serde::Serialize;

use io::{IoError, RigIo};
use loadrig_session::control_io;
use loadrig_session::gains::GainSets;

/// The operator's maxima and what the sequence needs to know of the rig.
#[derive(Debug, Clone)]
pub struct Options {
    /// Largest torque the sequence commands (ramps, excitation), N·m.
    pub max_torque_nm: f64,
    /// Largest velocity of the friction runs, rad/s.
    pub max_velocity_rad_s: f64,
    /// Clutch torque while it holds the shaft, N·m.
    pub clutch_hold_nm: f64,
    /// The motor's output torque per ampere of reported current (rig file:
    /// `Kt · ratio`), to turn the reported current into drive torque.
    pub output_torque_constant_nm_per_a: f64,
    /// The step of the encoder behind the reported output angle (the
    /// HT04's rotor encoder seen at the output), rad.
    pub motor_encoder_step_rad: f64,
    /// The gains of the closed-loop responses (the shipped ones by default).
    pub gains: GainSets,
}

/// Why characterization could not run or stopped.
#[derive(Debug, thiserror::Error)]
pub enum CharacterizeError {
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(
        "the drive left the enabled state during {phase}: {reason}; the results so far are kept"
    )]
    DriveLost {
        /// The phase that was running.
        phase: &'static str,
        /// Which of the device's rules stopped the drive, in words.
        reason: String,
    },
    #[error(
        "the drive did not enable for {phase} within {wait_ms} ms: {reason}; the results so far are kept"
    )]
    NotEnabled {
        /// The phase that was starting.
        phase: &'static str,
        /// How long it waited for a frame showing the drive enabled.
        wait_ms: u64,
        /// What the device's last frame showed, in words.
        reason: String,
    },
    #[error("{0}")]
    Options(String),
    #[error("the controller for {phase} is invalid: {source}")]
    Controller {
        phase: &'static str,
        source: loadrig_control::ConfigError,
    },
}

/// The identified transducer zero and noise.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Transducer {
    pub offset_nm: Estimate,
    pub noise_std_nm: Estimate,
    /// The reading's step found in the data, N·m.
    pub resolution_nm: f64,
}

/// Friction at the reducer output, clutch released: motor, reducer and the
/// loaded shaft's bearings together.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MotorFriction {
    pub stiction_nm: Option<Estimate>,
    pub coulomb_nm: Estimate,
    pub viscous_nm_s_per_rad: Estimate,
    /// Direction-independent part of the drive torque (a current offset).
    pub offset_nm: Estimate,
}

/// A closed loop's measured response.
#[derive(Debug, Clone, Serialize)]
pub struct LoopResponse {
    pub controller: String,
    pub bandwidth_hz: Option<Estimate>,
    pub low_frequency_gain_db: Option<f64>,
    /// Margins of the loop broken at the controller's output (from the
    /// sensitivity measured by injecting there), where its crossovers fall
    /// inside the measured band.
    pub gain_margin_db: Option<f64>,
    pub phase_margin_deg: Option<f64>,
    pub gain_crossover_hz: Option<f64>,
    pub peak_sensitivity_db: Option<f64>,
    /// Reference to output.
    pub frf: Vec<FrfPoint>,
    /// Injection at the controller's output to the command applied.
    pub sensitivity: Vec<FrfPoint>,
}

/// Bounds for the ARC's parameters from the identified rig (the rule in
/// [`arc_bounds`]).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct ArcBounds {
    pub theta1_min_nm_per_rad: f64,
    pub theta1_max_nm_per_rad: f64,
    pub theta2_min_nm: f64,
    pub theta2_max_nm: f64,
}

/// The raw data behind the fits (for the report's plots; not in the JSON).
#[derive(Debug, Clone, Default)]
pub struct RawData {
    pub rest_torque_nm: Vec<f64>,
    pub ramp: Vec<RampSample>,
    pub friction_points: Vec<FrictionPoint>,
    pub torsional_frf: Vec<FrfPoint>,
    pub spring: Option<loadrig_ident::SpringFit>,
    pub friction: Option<loadrig_ident::FrictionFit>,
    pub inertia: Option<loadrig_ident::InertiaFit>,
    pub torsional: Option<loadrig_ident::Resonance>,
}

/// Everything the sequence found; a phase that did not finish is `None`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Characterization {
    pub transducer: Option<Transducer>,
    pub stiffness_nm_per_rad: Option<Estimate>,
    pub backlash_rad: Option<Estimate>,
    /// Commanded-torque gap between loading and unloading (clutch held).
    pub hysteresis_nm: Option<Estimate>,
    pub motor_friction: Option<MotorFriction>,
    /// The clutch-held torsional mode (reducer side on the shaft's spring).
    pub torsional_mode_hz: Option<Estimate>,
    pub torque_loop: Option<LoopResponse>,
    pub position_loop: Option<LoopResponse>,
    pub arc_bounds: Option<ArcBounds>,
    /// Identified motor-side inertia at the reducer output, from the mode
    /// and the stiffness: `k / (2π f)²`, kg·m².
    pub motor_side_inertia_kg_m2: Option<Estimate>,
    /// Everything that turns with the reducer output, clutch released
    /// (drive side and shaft side in contact), from pushes at constant
    /// torque, kg·m².
    pub total_inertia_kg_m2: Option<Estimate>,
    /// The shaft side (shaft, and the clutch rotor when mounted): the total
    /// less the motor side, kg·m².
    pub shaft_side_inertia_kg_m2: Option<Estimate>,
    /// Phases finished, in order.
    pub completed: Vec<&'static str>,
    /// Fits that could not be made (phase: why).
    pub fit_failures: Vec<String>,
    /// Why the sequence stopped early (None: it ran to the end).
    pub stopped: Option<String>,
    /// Rig time the sequence took, s.
    pub rig_time_s: f64,
    #[serde(skip)]
    pub raw: RawData,
    /// Every frame, for the recording.
    #[serde(skip)]
    pub frames: Vec<Frame>,
}

/// One telemetry frame of the run with what was sent after it.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    pub phase: &'static str,
    pub telemetry: Telemetry,
    pub setpoint: Option<SetPoint>,
    pub target: Option<Target>,
    pub truth: Option<Truth>,
}

/// Progress of the sequence, for a bar or a log line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub phase: &'static str,
    /// Index of the phase (0-based) and how many there are.
    pub index: usize,
    pub count: usize,
    /// Rig time so far, s.
    pub rig_time_s: f64,
}

/// The phases, in order.
pub const PHASES: [&str; 8] = [
    "transducer",
    "friction",
    "stiction",
    "inertia",
    "position loop",
    "stiffness",
    "torsional mode",
    "torque loop",
];

const TELEMETRY_PERIOD_S: f64 = 1e-3;
/// Longest wait, after an Enable, for a frame that shows the drive enabled.
const ENABLE_WAIT_S: f64 = 0.25;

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

/// The ARC's parameter box from the identified stiffness and backlash.
///
/// θ1 is the torque per reducer-output radian with the shaft held, i.e.
/// the stiffness: bounded to the identified value ± max(3 standard
/// uncertainties, 25 %) (the spring is not perfectly linear on a real
/// shaft, and the bound must hold over the whole range). θ2 is the torque
/// at the moment of reset plus the offset the backlash puts into the angle
/// (k·b/2, either flank): bounded to ±(k_max·(b + 3σ_b)/2 + 1 N·m), the
/// 1 N·m for the tare that the device allows.
pub fn arc_bounds(k: &Estimate, b: &Estimate) -> ArcBounds {
    let spread = (3.0 * k.std).max(0.25 * k.value);
    let k_max = k.value + spread;
    let t2 = k_max * (b.value + 3.0 * b.std) / 2.0 + 1.0;
    ArcBounds {
        theta1_min_nm_per_rad: (k.value - spread).max(k.value * 0.1),
        theta1_max_nm_per_rad: k_max,
        theta2_min_nm: -t2,
        theta2_max_nm: t2,
    }
}

impl Options {
    /// The default maxima (15 N·m, 6 rad/s, the clutch at 25 N·m) and what
    /// the fits need from `rig`: its output torque constant and the step of
    /// the motor encoder behind the reported angle.
    pub fn for_rig(rig: &loadrig_sim::RigParams, gains: GainSets) -> Self {
        Self {
            max_torque_nm: 15.0,
            max_velocity_rad_s: 6.0,
            clutch_hold_nm: 25.0,
            output_torque_constant_nm_per_a: rig.output_torque_constant_nm_per_a(),
            motor_encoder_step_rad: std::f64::consts::TAU
                / (f64::from(rig.motor.encoder_counts_per_rev) * rig.reducer.ratio),
            gains,
        }
    }

    /// Check the operator's maxima against the device's limits.
    fn check(&self, caps: &Capabilities) -> Result<(), CharacterizeError> {
        let bad = |m: String| Err(CharacterizeError::Options(m));
        if !(self.max_torque_nm.is_finite() && self.max_torque_nm >= 2.0) {
            return bad(format!(
                "the maximum torque must be at least 2 N·m (got {}); the stiffness ramp needs it",
                self.max_torque_nm
            ));
        }
        if self.max_torque_nm > f64::from(caps.torque_limit_nm) {
            return bad(format!(
                "the maximum torque {} N·m exceeds the device's torque limit {} N·m",
                self.max_torque_nm, caps.torque_limit_nm
            ));
        }
        if self.max_torque_nm * 1.25 > f64::from(caps.torque_trip_nm) {
            return bad(format!(
                "the maximum torque {} N·m leaves less than 25 % to the device's trip at {} N·m; lower it",
                self.max_torque_nm, caps.torque_trip_nm
            ));
        }
        if !(self.max_velocity_rad_s.is_finite()
            && self.max_velocity_rad_s > 0.0
            && self.max_velocity_rad_s <= 0.8 * f64::from(caps.velocity_limit_rad_s))
        {
            return bad(format!(
                "the maximum velocity must be positive and within 80 % of the device's limit {} rad/s (got {})",
                caps.velocity_limit_rad_s, self.max_velocity_rad_s
            ));
        }
        if !(self.clutch_hold_nm.is_finite()
            && self.clutch_hold_nm > self.max_torque_nm * 1.2
            && self.clutch_hold_nm <= f64::from(caps.clutch_max_nm))
        {
            return bad(format!(
                "the clutch must hold more than 1.2 × the maximum torque ({:.1} N·m) and at most its rating {} N·m (got {})",
                self.max_torque_nm * 1.2,
                caps.clutch_max_nm,
                self.clutch_hold_nm
            ));
        }
        if !(self.output_torque_constant_nm_per_a.is_finite()
            && self.output_torque_constant_nm_per_a > 0.0)
        {
            return bad("the output torque constant must be positive".into());
        }
        Ok(())
    }
}

/// Run the whole sequence on `io`. Never leaves the drive enabled or the
/// clutch engaged: on an abort or an error the results so far are kept and
/// [`Characterization::stopped`] says why.
pub fn characterize(
    io: &mut dyn RigIo,
    options: &Options,
    progress: &mut dyn FnMut(Progress),
) -> Characterization {
    let mut seq = Sequencer {
        io,
        options,
        out: Characterization::default(),
        progress,
        phase: PHASES[0],
    };
    let result = seq.run();
    seq.shut_down();
    let mut out = seq.out;
    if let Err(e) = result {
        out.stopped = Some(e.to_string());
    }
    out
}

struct Sequencer<'a> {
    io: &'a mut dyn RigIo,
    options: &'a Options,
    out: Characterization,
    progress: &'a mut dyn FnMut(Progress),
    phase: &'static str,
}

type Step<T> = Result<T, CharacterizeError>;

impl Sequencer<'_> {
    fn run(&mut self) -> Step<()> {
        let caps = self.io.connect()?;
        self.options.check(&caps)?;
        // A clean start: off, clutch released, untared (the zero is one of
        // the things measured).
        self.send(HostMsg::Disable)?;
        self.send(HostMsg::SetClutch {
            engaged: false,
            torque_nm: 0.0,
        })?;
        for (i, &phase) in PHASES.iter().enumerate() {
            self.phase = phase;
            (self.progress)(Progress {
                phase,
                index: i,
                count: PHASES.len(),
                rig_time_s: self.out.rig_time_s,
            });
            match i {
                0 => self.transducer()?,
                1 => self.friction(&caps)?,
                2 => self.stiction()?,
                3 => self.inertia()?,
                4 => self.position_loop()?,
                5 => self.stiffness()?,
                6 => self.torsional_mode()?,
                _ => self.torque_loop()?,
            }
            self.out.completed.push(phase);
        }
        self.derived();
        (self.progress)(Progress {
            phase: "done",
            index: PHASES.len(),
            count: PHASES.len(),
            rig_time_s: self.out.rig_time_s,
        });
        Ok(())
    }

    /// Disable and release, whatever happened (best effort: a lost link
    /// leaves it to the device's watchdog).
    fn shut_down(&mut self) {
        let _ = self
            .io
            .send(HostMsg::SetPoint(SetPoint::Torque { torque_nm: 0.0 }));
        let _ = self.io.send(HostMsg::Disable);
        let _ = self.io.send(HostMsg::SetClutch {
            engaged: false,
            torque_nm: 0.0,
        });
        // Until the device shows both done (a few frames; at most 0.2 s).
        for _ in 0..200 {
            let Ok(t) = self.io.next() else { break };
            self.log(t, None, None);
            if t.state != DriveState::Enabled && t.status & status::CLUTCH_ENGAGED == 0 {
                break;
            }
        }
        self.derived();
    }

    fn fit_failed(&mut self, what: &str, e: FitError) {
        self.out.fit_failures.push(format!("{what}: {e}"));
    }

    fn send(&mut self, msg: HostMsg) -> Step<()> {
        Ok(self.io.send(msg)?)
    }

    fn log(&mut self, t: Telemetry, setpoint: Option<SetPoint>, target: Option<Target>) {
        let t0_us = self
            .out
            .frames
            .first()
            .map_or(t.time_us, |f| f.telemetry.time_us);
        self.out.rig_time_s = t.time_us.saturating_sub(t0_us) as f64 * 1e-6;
        let truth = self.io.truth();
        self.out.frames.push(Frame {
            phase: self.phase,
            telemetry: t,
            setpoint,
            target,
            truth,
        });
    }

    /// One frame: send `setpoint` (or a heartbeat every 10 frames when
    /// there is none), then wait for the next telemetry.
    fn frame(&mut self, setpoint: Option<SetPoint>, target: Option<Target>) -> Step<Telemetry> {
        match setpoint {
            Some(sp) => self.send(HostMsg::SetPoint(sp))?,
            None if self.out.frames.len().is_multiple_of(10) => self.send(HostMsg::Heartbeat {
                host_time_us: self.out.frames.last().map_or(0, |f| f.telemetry.time_us),
            })?,
            None => {}
        }
        if self.io.aborted() {
            return Err(IoError::Aborted.into());
        }
        let t = self.io.next()?;
        self.log(t, setpoint, target);
        Ok(t)
    }

    /// `frame` that also insists the drive is enabled.
    fn driven(&mut self, setpoint: SetPoint, target: Option<Target>) -> Step<Telemetry> {
        let t = self.frame(Some(setpoint), target)?;
        if t.state != DriveState::Enabled {
            return Err(CharacterizeError::DriveLost {
                phase: self.phase,
                reason: stop_reason(t.state, t.faults),
            });
        }
        Ok(t)
    }

    fn idle(&mut self, seconds: f64) -> Step<Telemetry> {
        let mut t = self.frame(None, None)?;
        for _ in 1..frames(seconds) {
            t = self.frame(None, None)?;
        }
        Ok(t)
    }

    /// Disabled → `mode` → enabled, holding zero torque / velocity.
    ///
    /// Telemetry already on its way when the Enable went out still shows
    /// the drive disabled: on a live link that is a frame or more,
    /// depending on the link's latency. So it waits until a frame shows
    /// the drive enabled and the motor in motor mode (`status::MOTOR_MODE`:
    /// the motor's driver answered the enter frame), at most
    /// [`ENABLE_WAIT_S`]; a frame that shows a fault or the e-stop ends the
    /// wait at once.
    fn enable(&mut self, mode: DriveMode) -> Step<Telemetry> {
        self.send(HostMsg::Disable)?;
        self.send(HostMsg::SetDriveMode(mode))?;
        self.send(HostMsg::Enable)?;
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
            // the device says so a few ticks after the Enable.
            if t.state == DriveState::Enabled && t.status & status::MOTOR_MODE != 0 {
                return Ok(t);
            }
            last = Some(t);
            if matches!(t.state, DriveState::Fault | DriveState::EStop) {
                break;
            }
        }
        let (state, faults) = last.map_or((DriveState::Disabled, 0), |t| (t.state, t.faults));
        Err(CharacterizeError::NotEnabled {
            phase: self.phase,
            wait_ms: (ENABLE_WAIT_S * 1e3).round() as u64,
            reason: stop_reason(state, faults),
        })
    }

    fn disable(&mut self) -> Step<Telemetry> {
        self.send(HostMsg::Disable)?;
        self.frame(None, None)
    }

    fn clutch(&mut self, engaged: bool) -> Step<()> {
        self.send(HostMsg::SetClutch {
            engaged,
            torque_nm: if engaged {
                self.options.clutch_hold_nm as f32
            } else {
                0.0
            },
        })?;
        // Excitation (or decay) lag: powder clutches take 0.1-0.3 s.
        self.idle(1.2)?;
        Ok(())
    }

    fn drive_torque_nm(&self, t: &Telemetry) -> f64 {
        f64::from(t.current_a) * self.options.output_torque_constant_nm_per_a
    }

    fn transducer(&mut self) -> Step<()> {
        self.idle(0.5)?;
        let mut x = Vec::with_capacity(2000);
        for _ in 0..2000 {
            let t = self.frame(None, None)?;
            x.push(f64::from(t.torque_nm));
        }
        match noise_fit(&x) {
            Ok(f) => {
                self.out.transducer = Some(Transducer {
                    offset_nm: f.offset,
                    noise_std_nm: f.noise_std,
                    resolution_nm: f.quantization_step,
                })
            }
            Err(e) => self.fit_failed("transducer", e),
        }
        self.out.raw.rest_torque_nm = x;
        Ok(())
    }

    fn friction(&mut self, caps: &Capabilities) -> Step<()> {
        const SETTLE_S: f64 = 0.3;
        const AVERAGE_S: f64 = 0.8;
        // Each run and its reverse return to the start; the longest run
        // must stay well inside the angle range.
        let half_range = 0.5 * f64::from(caps.angle_max_rad - caps.angle_min_rad);
        let v_max = self
            .options
            .max_velocity_rad_s
            .min(0.5 * half_range / (SETTLE_S + AVERAGE_S));
        self.enable(DriveMode::Velocity)?;
        let mut points = Vec::new();
        for frac in [1.0 / 12.0, 1.0 / 6.0, 1.0 / 3.0, 2.0 / 3.0, 1.0] {
            for dir in [1.0, -1.0] {
                let v = dir * frac * v_max;
                let sp = SetPoint::Velocity {
                    velocity_rad_s: v as f32,
                };
                for _ in 0..frames(SETTLE_S) {
                    self.driven(sp, None)?;
                }
                let (mut tq, mut vel) = (Vec::new(), Vec::new());
                for _ in 0..frames(AVERAGE_S) {
                    let t = self.driven(sp, None)?;
                    tq.push(self.drive_torque_nm(&t));
                    vel.push(f64::from(t.motor_velocity_rad_s));
                }
                match mean_with_error(&tq) {
                    Ok(torque) => points.push(FrictionPoint {
                        velocity_rad_s: vel.iter().sum::<f64>() / vel.len() as f64,
                        torque_nm: torque,
                    }),
                    Err(e) => self.fit_failed("friction", e),
                }
            }
        }
        let stop = SetPoint::Velocity {
            velocity_rad_s: 0.0,
        };
        for _ in 0..frames(0.3) {
            self.driven(stop, None)?;
        }
        self.disable()?;
        self.out.raw.friction_points = points;
        self.fit_friction(&[]);
        Ok(())
    }

    fn fit_friction(&mut self, breakaways: &[f64]) {
        // One detection's uncertainty: the ramp's rise while the output
        // moves by one reported level (≈ 20 ms at 0.5 N·m/s) and one step
        // of the reported torque.
        let detection_std = STICTION_RAMP_NM_S * 0.02;
        match friction_fit(&self.out.raw.friction_points, breakaways, detection_std) {
            Ok(f) => {
                self.out.motor_friction = Some(MotorFriction {
                    stiction_nm: f.stiction_nm,
                    coulomb_nm: f.coulomb_nm,
                    viscous_nm_s_per_rad: f.viscous_nm_s_per_rad,
                    offset_nm: f.offset_nm,
                });
                self.out.raw.friction = Some(f);
            }
            Err(e) => self.fit_failed("friction", e),
        }
    }

    fn stiction(&mut self) -> Step<()> {
        let zero = SetPoint::Torque { torque_nm: 0.0 };
        self.enable(DriveMode::Torque)?;
        let limit = 2.0f64.min(self.options.max_torque_nm);
        let mut breakaways = Vec::new();
        for dir in [1.0, -1.0, 1.0, -1.0] {
            let start = self.come_to_rest()?.motor_angle_rad;
            let mut tau = 0.0;
            let mut moved = None;
            while tau < limit {
                tau += STICTION_RAMP_NM_S * TELEMETRY_PERIOD_S;
                let sp = SetPoint::Torque {
                    torque_nm: (dir * tau) as f32,
                };
                let n = self.driven(sp, None)?;
                if n.motor_angle_rad != start {
                    moved = Some(dir * tau);
                    break;
                }
            }
            match moved {
                Some(b) => breakaways.push(b),
                None => self.out.fit_failures.push(format!(
                    "stiction: no motion up to {limit} N·m in direction {dir:+}"
                )),
            }
        }
        for _ in 0..frames(0.3) {
            self.driven(zero, None)?;
        }
        self.disable()?;
        self.fit_friction(&breakaways);
        Ok(())
    }

    /// Come to rest at zero torque: the output's reported angle unchanged
    /// for 0.2 s (at most 2 s).
    fn come_to_rest(&mut self) -> Step<Telemetry> {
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

    /// Pushes at two constant torques above the drive side's breakaway,
    /// both ways, clutch released: the inertia of everything that turns
    /// with the reducer output. Each push's window starts once the shaft
    /// has moved [`PUSH_CONTACT_RAD`] (the backlash closed) and
    /// [`PUSH_SETTLE_S`] more, and ends at 95 % of the velocity maximum
    /// (or after [`PUSH_MAX_S`]).
    fn inertia(&mut self) -> Step<()> {
        let Some(friction) = self.out.motor_friction else {
            self.out
                .fit_failures
                .push("inertia: needs the friction phase's figures".into());
            return Ok(());
        };
        let breakaway = friction
            .stiction_nm
            .map_or(friction.coulomb_nm.value, |s| s.value)
            .max(friction.coulomb_nm.value);
        let v_stop = 0.95 * self.options.max_velocity_rad_s;
        let zero = SetPoint::Torque { torque_nm: 0.0 };
        self.enable(DriveMode::Torque)?;
        let mut pushes = Vec::new();
        for extra_nm in PUSH_ABOVE_BREAKAWAY_NM {
            let level = (breakaway + extra_nm).min(self.options.max_torque_nm);
            for dir in [1.0, -1.0, 1.0, -1.0] {
                self.come_to_rest()?;
                let sp = SetPoint::Torque {
                    torque_nm: (dir * level) as f32,
                };
                let start = self.driven(sp, None)?.shaft_angle_rad;
                let (mut samples, mut torques) = (Vec::new(), Vec::new());
                let mut in_contact = None;
                for _ in 0..frames(PUSH_MAX_S) {
                    let t = self.driven(sp, None)?;
                    let moved = dir * f64::from(t.shaft_angle_rad - start);
                    if in_contact.is_none() && moved > PUSH_CONTACT_RAD {
                        in_contact = Some(t.time_us);
                    }
                    if let Some(t0_us) = in_contact
                        && t.time_us.saturating_sub(t0_us) as f64 * 1e-6 >= PUSH_SETTLE_S
                    {
                        samples.push((t.time_us as f64 * 1e-6, f64::from(t.shaft_angle_rad)));
                        torques.push(self.drive_torque_nm(&t));
                    }
                    if dir * f64::from(t.motor_velocity_rad_s) >= v_stop {
                        break;
                    }
                }
                for _ in 0..frames(0.5) {
                    self.driven(zero, None)?;
                }
                if !torques.is_empty() {
                    pushes.push(Push {
                        torque_nm: torques.iter().sum::<f64>() / torques.len() as f64,
                        samples,
                    });
                }
            }
        }
        self.disable()?;
        match inertia_fit(&pushes, friction.viscous_nm_s_per_rad.value) {
            Ok(f) => {
                self.out.total_inertia_kg_m2 = Some(f.inertia_kg_m2);
                self.out.raw.inertia = Some(f);
            }
            Err(e) => self.fit_failed("inertia", e),
        }
        Ok(())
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
            phase: self.phase,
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
            let mut cmd = chain.step(&m, &tgt, (m.time_s - prev_s).max(1e-6));
            prev_s = m.time_s;
            if excite == Excite::Output {
                match &mut cmd {
                    DriveCommand::Torque { torque_nm } => *torque_nm += x,
                    DriveCommand::Position { angle_rad, .. } => *angle_rad += x,
                }
            }
            let t = self.driven(control_io::setpoint(&cmd), Some(tgt))?;
            m = control_io::measurement(&t);
            if excited.contains(&n) {
                let (u, y) = match excite {
                    Excite::Reference => (target_value(&tgt), measured(&t)),
                    Excite::Output => (x, command_value(&cmd)),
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
    fn measure_loop(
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

    fn position_loop(&mut self) -> Step<()> {
        let config = self.options.gains.pd;
        // The reference's amplitude, scaled down for a rig heavier than the
        // one it was chosen on (see EXCITATION_DESIGN_INERTIA_KG_M2).
        let scale = self.out.total_inertia_kg_m2.map_or(1.0, |j| {
            (EXCITATION_DESIGN_INERTIA_KG_M2 / j.value).clamp(0.1, 1.0)
        });
        let ms = Multisine::log_spaced(2000, TELEMETRY_PERIOD_S, 0.5, 100.0, 30, 0.1 * scale);
        // The loop broken at the PD's torque output.
        let inj = Multisine::log_spaced(2000, TELEMETRY_PERIOD_S, 0.5, 100.0, 30, 3.0);
        self.out.position_loop = self.measure_loop(
            ("position loop", "pd"),
            &config,
            (&ms, &inj),
            |first, x| Target::angle(f64::from(first.shaft_angle_rad) + x),
            |t| f64::from(t.shaft_angle_rad),
        )?;
        Ok(())
    }

    fn stiffness(&mut self) -> Step<()> {
        self.clutch(true)?;
        self.enable(DriveMode::Torque)?;
        let peak = self.options.max_torque_nm;
        let legs = [(0.0, peak), (peak, -peak), (-peak, 0.0)];
        let mut ramp = Vec::new();
        for (a, b) in legs {
            let n = frames((b - a).abs() / SPRING_RAMP_NM_S);
            for i in 1..=n {
                let tau = a + (b - a) * i as f64 / n as f64;
                let sp = SetPoint::Torque {
                    torque_nm: tau as f32,
                };
                let t = self.driven(sp, None)?;
                ramp.push(RampSample {
                    time_s: t.time_us as f64 * 1e-6,
                    motor_angle_rad: f64::from(t.motor_angle_rad),
                    shaft_angle_rad: f64::from(t.shaft_angle_rad),
                    torque_nm: f64::from(t.torque_nm),
                    command_nm: tau,
                });
            }
        }
        // Stay enabled at zero torque for the next phase.
        match spring_fit(&ramp, 0.1 * peak, self.options.motor_encoder_step_rad) {
            Ok(f) => {
                self.out.stiffness_nm_per_rad = Some(f.stiffness_nm_per_rad);
                self.out.backlash_rad = Some(f.backlash_rad);
                self.out.hysteresis_nm = f.hysteresis_nm;
                self.out.raw.spring = Some(f);
            }
            Err(e) => self.fit_failed("stiffness", e),
        }
        self.out.raw.ramp = ramp;
        Ok(())
    }

    fn torsional_mode(&mut self) -> Step<()> {
        let bias = 0.5 * self.options.max_torque_nm;
        let amp = 0.1 * bias;
        let ms = Multisine::dense(1000, TELEMETRY_PERIOD_S, 20.0, 350.0, amp);
        // Up to the bias slowly (the backlash taken up on one flank).
        let n_up = frames(bias / SPRING_RAMP_NM_S);
        for i in 1..=n_up {
            let tau = bias * i as f64 / n_up as f64;
            self.driven(
                SetPoint::Torque {
                    torque_nm: tau as f32,
                },
                None,
            )?;
        }
        let periods = 5;
        let (mut input, mut output) = (Vec::new(), Vec::new());
        for n in 0..periods * ms.period_samples {
            let u = bias + ms.value(n);
            let t = self.driven(
                SetPoint::Torque {
                    torque_nm: u as f32,
                },
                None,
            )?;
            input.push(u);
            output.push(f64::from(t.torque_nm));
        }
        for i in (0..n_up).rev() {
            let tau = bias * i as f64 / n_up as f64;
            self.driven(
                SetPoint::Torque {
                    torque_nm: tau as f32,
                },
                None,
            )?;
        }
        self.disable()?;
        match frequency_response(&ms, &input, &output, 1) {
            Ok(frf) => {
                match resonance(&frf, 0.8) {
                    Some(r) => {
                        self.out.torsional_mode_hz = Some(r.frequency_hz);
                        self.out.raw.torsional = Some(r);
                    }
                    None => self
                        .out
                        .fit_failures
                        .push("torsional mode: no resonance inside 20-350 Hz".into()),
                }
                self.out.raw.torsional_frf = frf;
            }
            Err(e) => self.fit_failed("torsional mode", e),
        }
        Ok(())
    }

    fn torque_loop(&mut self) -> Step<()> {
        let config = self.options.gains.arc;
        let servo = self.options.gains.device.to_wire();
        self.send(HostMsg::SetServoGains(servo))?;
        // The ARC's reset takes the present torque as θ2: tare first, at
        // rest with the clutch holding, as an operator does.
        self.send(HostMsg::TareTorque)?;
        self.idle(0.05)?;
        let bias = 0.35 * self.options.max_torque_nm;
        // Up to 200 Hz: with the ARC's model of the load as the position
        // set point's torque feed-forward (protocol 4) the loop tracks the
        // whole of 0.5-50 Hz, so its −3 dB point lies above that.
        let ms = Multisine::log_spaced(2000, TELEMETRY_PERIOD_S, 0.5, 200.0, 30, 0.5 * bias);
        // The loop broken at the ARC's angle command: a disturbance worth
        // half the bias in torque, through the nominal stiffness.
        let theta1 = config.upper.map_or(1500.0, |u| u.theta1_init_nm_per_rad);
        let inj = Multisine::log_spaced(
            2000,
            TELEMETRY_PERIOD_S,
            0.5,
            200.0,
            30,
            0.5 * bias / theta1.max(1.0),
        );
        self.out.torque_loop = self.measure_loop(
            ("torque loop", "arc"),
            &config,
            (&ms, &inj),
            |_, x| Target::Torque {
                torque_nm: bias + x,
            },
            |t| f64::from(t.torque_nm),
        )?;
        self.clutch(false)?;
        Ok(())
    }

    /// Figures derived from several phases.
    fn derived(&mut self) {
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

const STICTION_RAMP_NM_S: f64 = 0.5;
/// The inertia (reducer output, clutch released) the position loop's
/// 0.1 rad reference multisine was chosen on: the rig file's HT04 rig, J1 +
/// J2 ≈ 4.6e-3 kg·m². On a heavier rig the same amplitude demands more
/// torque and the teeth strike harder across the backlash (with a 1.3e-2
/// kg·m² clutch rotor the transducer over-ranged and the drive tripped), so
/// the amplitude is scaled by this over the identified total inertia, never
/// up, and not below a tenth.
const EXCITATION_DESIGN_INERTIA_KG_M2: f64 = 4.6e-3;
/// The inertia phase's torques above the drive side's breakaway, N·m.
const PUSH_ABOVE_BREAKAWAY_NM: [f64; 2] = [0.05, 0.15];
/// Longest push, s.
const PUSH_MAX_S: f64 = 0.6;
/// The shaft's travel that shows the backlash closed, rad.
const PUSH_CONTACT_RAD: f64 = 0.01;
/// Time after contact before a push's window starts (the impact rings
/// down), s.
const PUSH_SETTLE_S: f64 = 0.03;
const SPRING_RAMP_NM_S: f64 = 4.0;

fn frames(seconds: f64) -> usize {
    (seconds / TELEMETRY_PERIOD_S).round().max(1.0) as usize
}
