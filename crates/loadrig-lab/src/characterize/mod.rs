//! `loadrig characterize`: a fixed, safe sequence of identification
//! experiments on the rig ([`Phase`], in order), and the parameters fitted
//! from it ([`Characterization`]). Everything it commands stays within the
//! device's limits and the operator's maxima in [`Options`]; an abort or an
//! error at any point disables the drive and releases the clutch, and the
//! phases finished by then keep their results. What each phase does:
//! [`Phase`]; how an operator runs it: `docs/user-guide.md`.

pub mod fragment;
pub mod io;
pub mod job;
pub mod live;
mod phase;
pub mod record;
pub mod report;
mod sequencer;

use loadrig_control::Target;
use loadrig_ident::{Estimate, FrfPoint, FrictionPoint, RampSample};
use loadrig_proto::{Capabilities, SetPoint, Telemetry};
use loadrig_sim::Truth;
use serde::Serialize;

use io::{IoError, RigIo};
use loadrig_session::gains::GainSets;
pub use phase::Phase;
use sequencer::Sequencer;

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
    /// The rig could not be reached, or the operator aborted.
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(
        "the drive left the enabled state during {phase}: {reason}; the results so far are kept"
    )]
    /// The drive stopped during a phase.
    DriveLost {
        /// The phase that was running.
        phase: &'static str,
        /// Which of the device's rules stopped the drive, in words.
        reason: String,
    },
    #[error(
        "the drive did not enable for {phase} within {wait_ms} ms: {reason}; the results so far are kept"
    )]
    /// The drive did not enable at the start of a phase.
    NotEnabled {
        /// The phase that was starting.
        phase: &'static str,
        /// How long it waited for a frame showing the drive enabled.
        wait_ms: u64,
        /// What the device's last frame showed, in words.
        reason: String,
    },
    /// The operator's maxima do not fit the device's limits (the message says which and what to do).
    #[error("{0}")]
    Options(String),
    /// A controller of the shipped gains cannot be built.
    #[error("the controller for {phase} is invalid: {source}")]
    Controller {
        /// The phase that needed it.
        phase: &'static str,
        /// Why it cannot be built.
        source: loadrig_control::ConfigError,
    },
}

/// The identified transducer zero and noise.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Transducer {
    /// The reading at rest with no load, N·m.
    pub offset_nm: Estimate,
    /// The reading's standard deviation about it, N·m.
    pub noise_std_nm: Estimate,
    /// The reading's step found in the data, N·m.
    pub resolution_nm: f64,
}

/// Friction at the reducer output, clutch released: motor, reducer and the
/// loaded shaft's bearings together.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MotorFriction {
    /// Breakaway torque from the stiction ramps (None: no ramp moved the output), N·m.
    pub stiction_nm: Option<Estimate>,
    /// Coulomb friction, N·m.
    pub coulomb_nm: Estimate,
    /// Viscous friction, N·m·s/rad.
    pub viscous_nm_s_per_rad: Estimate,
    /// Direction-independent part of the drive torque (a current offset).
    pub offset_nm: Estimate,
}

/// A closed loop's measured response.
#[derive(Debug, Clone, Serialize)]
pub struct LoopResponse {
    /// The controller closed on the rig ("pd", "arc").
    pub controller: String,
    /// Where the reference response falls 3 dB below its low-frequency gain, Hz.
    pub bandwidth_hz: Option<Estimate>,
    /// The reference response's gain at its lowest frequencies, dB.
    pub low_frequency_gain_db: Option<f64>,
    /// Margins of the loop broken at the controller's output (from the
    /// sensitivity measured by injecting there), where its crossovers fall
    /// inside the measured band.
    pub gain_margin_db: Option<f64>,
    /// Phase margin, degrees.
    pub phase_margin_deg: Option<f64>,
    /// Where the open loop's gain crosses 0 dB, Hz.
    pub gain_crossover_hz: Option<f64>,
    /// Largest gain of the sensitivity, dB.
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
    /// Lower bound of θ1 (stiffness), N·m/rad.
    pub theta1_min_nm_per_rad: f64,
    /// Upper bound of θ1, N·m/rad.
    pub theta1_max_nm_per_rad: f64,
    /// Lower bound of θ2 (torque offset), N·m.
    pub theta2_min_nm: f64,
    /// Upper bound of θ2, N·m.
    pub theta2_max_nm: f64,
}

/// The raw data behind the fits (for the report's plots; not in the JSON).
#[derive(Debug, Clone, Default)]
pub struct RawData {
    /// The transducer at rest (the transducer phase), N·m.
    pub rest_torque_nm: Vec<f64>,
    /// The stiffness phase's ramp.
    pub ramp: Vec<RampSample>,
    /// Drive torque against velocity (the friction phase).
    pub friction_points: Vec<FrictionPoint>,
    /// Torque command to transducer (the torsional-mode phase).
    pub torsional_frf: Vec<FrfPoint>,
    /// The stiffness and backlash fit.
    pub spring: Option<loadrig_ident::SpringFit>,
    /// The friction fit.
    pub friction: Option<loadrig_ident::FrictionFit>,
    /// The inertia fit.
    pub inertia: Option<loadrig_ident::InertiaFit>,
    /// The torsional resonance found.
    pub torsional: Option<loadrig_ident::Resonance>,
}

/// Everything the sequence found; a phase that did not finish is `None`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Characterization {
    /// The transducer's zero and noise.
    pub transducer: Option<Transducer>,
    /// Series stiffness of the clutch-held shaft, N·m/rad.
    pub stiffness_nm_per_rad: Option<Estimate>,
    /// Backlash at the reducer output, rad.
    pub backlash_rad: Option<Estimate>,
    /// Commanded-torque gap between loading and unloading (clutch held).
    pub hysteresis_nm: Option<Estimate>,
    /// Friction at the reducer output, clutch released.
    pub motor_friction: Option<MotorFriction>,
    /// The clutch-held torsional mode (reducer side on the shaft's spring).
    pub torsional_mode_hz: Option<Estimate>,
    /// The ARC's torque loop.
    pub torque_loop: Option<LoopResponse>,
    /// The PD's position loop.
    pub position_loop: Option<LoopResponse>,
    /// The ARC's parameter box from the stiffness and backlash.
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
    /// The data behind the fits.
    #[serde(skip)]
    pub raw: RawData,
    /// Every frame, for the recording.
    #[serde(skip)]
    pub frames: Vec<Frame>,
}

/// One telemetry frame of the run with what was sent after it.
#[derive(Debug, Clone, Copy)]
pub struct Frame {
    /// The phase's name ([`Phase::name`]).
    pub phase: &'static str,
    /// The frame.
    pub telemetry: Telemetry,
    /// The set point sent after it (None: none, or a heartbeat).
    pub setpoint: Option<SetPoint>,
    /// The controller's target, in the closed-loop phases.
    pub target: Option<Target>,
    /// The simulator's ground truth (None on a bench).
    pub truth: Option<Truth>,
}

/// Progress of the sequence, for a bar or a log line.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// The phase starting ([`Phase::name`]), or "done".
    pub phase: &'static str,
    /// Index of the phase (0-based; [`Phase::COUNT`] when done).
    pub index: usize,
    /// How many phases there are.
    pub count: usize,
    /// Rig time so far, s.
    pub rig_time_s: f64,
}
/// The phases' names, in order ([`Phase::name`] of each of [`Phase::ALL`]).
pub const PHASES: [&str; Phase::COUNT] = {
    let mut names = [""; Phase::COUNT];
    let mut i = 0;
    while i < Phase::COUNT {
        names[i] = Phase::ALL[i].name();
        i += 1;
    }
    names
};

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
    let mut seq = Sequencer::new(io, options, progress);
    let result = seq.run();
    seq.shut_down();
    let mut out = seq.out;
    if let Err(e) = result {
        out.stopped = Some(e.to_string());
    }
    let _ = io.command(loadrig_session::CoreCommand::Note(match &out.stopped {
        None => "characterize: finished".into(),
        Some(why) => format!("characterize: stopped: {why}"),
    }));
    // One more frame takes the note to the core (a live client's commands
    // go with its answer to a frame).
    let _ = io.frame(None);
    out
}
