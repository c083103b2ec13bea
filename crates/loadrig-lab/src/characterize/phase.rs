//! The phases of the sequence, in order, each with its step function.

use loadrig_control::Target;
use loadrig_ident::{
    FrictionPoint, Multisine, Push, RampSample, frequency_response, friction_fit, inertia_fit,
    noise_fit, resonance, spring_fit, stats::mean_with_error,
};
use loadrig_proto::{Capabilities, DriveMode, SetPoint};
use loadrig_session::{CoreCommand, GainUpdate};

use super::sequencer::{Sequencer, Step, TELEMETRY_PERIOD_S, frames};
use super::{MotorFriction, Transducer};

/// One phase of the sequence. They run in the order of [`Phase::ALL`]; a
/// later phase may use an earlier one's figures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Phase {
    /// Transducer zero and noise: drive off, clutch released, 2 s at rest.
    Transducer,
    /// Friction: clutch released, velocity mode, constant-velocity runs in
    /// both directions at five speeds (each run returns to where the
    /// previous one started); the drive's torque (the motor's reported
    /// current × the output torque constant) against velocity.
    Friction,
    /// Stiction: torque mode from rest, a 0.5 N·m/s ramp in each direction
    /// (twice) until the reducer output moves.
    Stiction,
    /// Inertia: clutch released, pushes at two constant torques above the
    /// drive side's breakaway, both ways.
    Inertia,
    /// Position loop: clutch released, the shipped PD closed on the shaft,
    /// a multisine target about the present angle, and a multisine on its
    /// output for the sensitivity.
    PositionLoop,
    /// Stiffness and backlash: clutch holding, a slow torque ramp
    /// 0 → +T → −T → 0.
    Stiffness,
    /// Torsional mode: clutch holding, torque mode, a bias of T/2 (the
    /// backlash taken up) plus a dense multisine.
    TorsionalMode,
    /// Torque loop: clutch holding, the shipped ARC, a multisine torque
    /// target about a bias; then the clutch is released.
    TorqueLoop,
}

impl Phase {
    /// How many phases there are.
    pub const COUNT: usize = 8;

    /// Every phase, in the order the sequence runs them.
    pub const ALL: [Phase; Phase::COUNT] = [
        Phase::Transducer,
        Phase::Friction,
        Phase::Stiction,
        Phase::Inertia,
        Phase::PositionLoop,
        Phase::Stiffness,
        Phase::TorsionalMode,
        Phase::TorqueLoop,
    ];

    /// The phase's name, as the progress, the recording and the results'
    /// `completed` list give it.
    pub const fn name(self) -> &'static str {
        match self {
            Phase::Transducer => "transducer",
            Phase::Friction => "friction",
            Phase::Stiction => "stiction",
            Phase::Inertia => "inertia",
            Phase::PositionLoop => "position loop",
            Phase::Stiffness => "stiffness",
            Phase::TorsionalMode => "torsional mode",
            Phase::TorqueLoop => "torque loop",
        }
    }

    /// Where the phase comes in the sequence (0-based).
    pub const fn index(self) -> usize {
        self as usize
    }
}

impl Sequencer<'_> {
    /// Run `phase`'s step function.
    pub(super) fn run_phase(&mut self, phase: Phase, caps: &Capabilities) -> Step<()> {
        match phase {
            Phase::Transducer => self.transducer(),
            Phase::Friction => self.friction(caps),
            Phase::Stiction => self.stiction(),
            Phase::Inertia => self.inertia(),
            Phase::PositionLoop => self.position_loop(),
            Phase::Stiffness => self.stiffness(),
            Phase::TorsionalMode => self.torsional_mode(),
            Phase::TorqueLoop => self.torque_loop(),
        }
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
        self.command(CoreCommand::SetGains(Box::new(GainUpdate {
            chain: None,
            device_servo: Some(self.options.gains.device),
        })))?;
        // The ARC's reset takes the present torque as θ2: tare first, at
        // rest with the clutch holding, as an operator does.
        self.command(CoreCommand::Tare)?;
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
