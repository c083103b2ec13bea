//! The rig's physics: a two-inertia model at the reducer output.
//!
//! ```text
//!   body 1: rotor·N² + reducer            body 2: shaft + transducer half
//!   (motor torque Kt·N·i, friction)       + coupling + clutch rotor
//!        q1 ──┤ backlash ±b/2 ├── k, c (transducer + coupling) ── q2 ──▶ clutch, bearings
//! ```
//!
//! * Motor: the current follows the (clamped) command through a first-order
//!   lag (the driver's current loop); output torque `Kt·N·i`. At speed the
//!   back-EMF leaves less voltage, so the current the loop can reach falls:
//!   `(V_bus/√3 ∓ Ke·ω)/R` (evaluated at the start of each step).
//! * Connection: twist `δ = q1 - q2`; inside the dead band `|δ| ≤ b/2` no
//!   torque, beyond it `T = k·(δ ∓ b/2) + c·(v1 - v2)` (Kelvin-Voigt while
//!   the teeth are in contact; in the last instant before they part the
//!   damper can pull by up to `c·|v1 - v2|`, a few hundredths of a N·m).
//! * Friction on each body: stiction (breakaway), Coulomb and viscous, with a
//!   Karnopp-style stuck state: a body whose velocity reaches or crosses zero
//!   within a step, or crawls below 1e-7 rad/s, while the torque on it is at
//!   most its breakaway torque, is stuck: velocity exactly 0, position held,
//!   until that torque exceeds breakaway. No chatter: a stuck body's velocity
//!   is not integrated at all.
//! * Clutch (on body 2, against ground): its available torque follows the set
//!   torque through the excitation lag; engaged, it adds the available torque
//!   to the shaft's breakaway and kinetic friction, so it holds the shaft while
//!   the torque needed to hold is at most that, and otherwise slips at it.
//!
//! Integration, at the fixed step `h` (10 kHz by default): between events
//! the model is linear (given which bodies are stuck, which side of the
//! backlash the teeth are on and which way each moving body slides), so a
//! step is propagated exactly with the matrix exponential of that linear
//! system, precomputed for each configuration: positions, velocities, the
//! motor current (its first-order lag) and the torque transducer's lag. The
//! torsional modes are therefore integrated without phase or amplitude error
//! at any step. A step in which the configuration changes (teeth meet or
//! part, a body stops, sticks or breaks loose) is redone in 8 substeps of
//! velocity Verlet (second order, symplectic for the conservative part),
//! each split again at the instant the teeth meet or part; stops and late
//! breakaways inside a substep are placed by interpolation. The clutch's
//! excitation lag is discretized exactly for a held set torque. No random
//! number is drawn in [`Physics::step`]; noise is drawn only when sensors are
//! read.

use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_pcg::Pcg64Mcg;

use crate::params::{ParamError, RigParams};

/// Below this speed a body with no more than its breakaway torque on it is
/// stuck (Karnopp's velocity window), rad/s.
pub const STICK_VELOCITY_RAD_S: f64 = 1.0e-7;

/// What the STM32 reads: quantized, noisy, lagged, as on the bench.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sensors {
    /// Motor encoder angle referred to the output (motor angle / ratio), rad;
    /// a multiple of one motor encoder count / ratio.
    pub motor_angle_rad: f64,
    /// Shaft encoder angle (multi-turn, unwrapped), rad; a multiple of one
    /// shaft encoder count (2π/4096 on the HT04 bench).
    pub shaft_angle_rad: f64,
    /// Transducer torque as the ADC converts it: lagged, offset, noisy,
    /// quantized to the ADC's code width (not tared), N·m.
    pub torque_nm: f64,
    /// Measured motor current, noisy and quantized, A.
    pub current_a: f64,
    /// The transducer's ADC code, signed about the zero code (the ADC's
    /// mid-code): `torque_nm = torque_code · lsb`.
    pub torque_code: i32,
    /// The shaft encoder's count, multi-turn (a 16-bit timer sees it modulo
    /// 2^16).
    pub shaft_counts: i64,
    /// The motor's rotor encoder count referred to its zero at start, multi-turn.
    pub motor_counts: i64,
}

/// The true state, for tests and ground-truth reporting.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Truth {
    /// Simulated time, s.
    pub time_s: f64,
    /// Body 1 angle at the reducer output, rad.
    pub motor_angle_rad: f64,
    /// Body 1 velocity at the reducer output, rad/s.
    pub motor_velocity_rad_s: f64,
    /// Loaded shaft angle, rad.
    pub shaft_angle_rad: f64,
    /// Loaded shaft velocity, rad/s.
    pub shaft_velocity_rad_s: f64,
    /// True torque through the transducer (positive when the motor pushes the
    /// shaft positive), N·m.
    pub transducer_torque_nm: f64,
    /// Actual motor current, A.
    pub current_a: f64,
    /// Motor torque at the reducer output, `Kt·N·i`, N·m.
    pub motor_torque_nm: f64,
    /// Torque the clutch applies to the shaft, N·m (opposes slip; while the
    /// shaft is held, the clutch's share of the holding reaction, the clutch
    /// taking it before the bearings).
    pub clutch_torque_nm: f64,
    /// Torque the clutch can transmit now (after the excitation lag; zero
    /// when released or not mounted), N·m.
    pub clutch_available_nm: f64,
    /// The shaft is at rest (velocity exactly zero).
    pub shaft_stuck: bool,
    /// Body 1 (motor + reducer) is at rest (velocity exactly zero).
    pub motor_stuck: bool,
}

/// Positions and velocities of both bodies, to start a run from a given state.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct MechanicalState {
    /// Body 1 angle at the reducer output, rad.
    pub motor_angle_rad: f64,
    /// Body 1 velocity at the reducer output, rad/s.
    pub motor_velocity_rad_s: f64,
    /// Shaft angle, rad.
    pub shaft_angle_rad: f64,
    /// Shaft velocity, rad/s.
    pub shaft_velocity_rad_s: f64,
}

/// The simulated rig. Cloning gives an independent rig in the same state
/// (same noise generator state too), cheaper than [`Physics::new`].
#[derive(Clone, Debug)]
pub struct Physics {
    params: RigParams,

    // Constants derived from the parameters.
    step_s: f64,
    full_step: Coeffs,
    j1_kg_m2: f64,
    j2_kg_m2: f64,
    stiffness_nm_per_rad: f64,
    damping_nm_s_per_rad: f64,
    half_backlash_rad: f64,
    torque_per_amp_nm: f64,
    current_limit_a: f64,
    current_loop_time_constant_s: f64,
    back_emf_v_s_per_rad: f64,
    phase_voltage_max_v: f64,
    phase_resistance_ohm: f64,
    clutch_time_constant_s: f64,
    torque_sensor_time_constant_s: f64,
    stiction1_nm: f64,
    coulomb1_nm: f64,
    viscous1: f64,
    stiction2_nm: f64,
    coulomb2_nm: f64,
    viscous2: f64,
    clutch_mounted: bool,
    clutch_max_nm: f64,
    ratio: f64,
    motor_count_rad: f64,
    motor_count_out_rad: f64,
    shaft_count_rad: f64,
    torque_lsb_nm: f64,
    torque_code_min: f64,
    torque_code_max: f64,
    torque_noise_nm: f64,
    torque_offset_nm: f64,
    current_lsb_a: f64,
    current_code_min: f64,
    current_code_max: f64,
    current_noise_a: f64,

    /// Exact propagators over one step, by [`config_index`].
    propagators: [Columns; 8],
    /// Coeffs of one Verlet substep of an event step.
    event_substep: Coeffs,

    // Commands.
    current_command_a: f64,
    clutch_engaged: bool,
    clutch_set_nm: f64,

    // State.
    steps: u64,
    event_steps: u64,
    state: State,
    rng: Pcg64Mcg,
}

/// The continuous state.
#[derive(Clone, Copy, Debug)]
struct State {
    q1_rad: f64,
    v1_rad_s: f64,
    q2_rad: f64,
    v2_rad_s: f64,
    /// Transducer torque at this state (cached; a function of q and v).
    transducer_nm: f64,
    current_a: f64,
    clutch_available_nm: f64,
    torque_sensor_nm: f64,
}

/// Per-(sub)step constants.
#[derive(Clone, Copy, Debug)]
struct Coeffs {
    dt_s: f64,
    /// (dt/2) / J for each body.
    half_kick1: f64,
    half_kick2: f64,
    alpha_current: f64,
    /// Weights of the current's deviation from its target in the opening
    /// and closing half-kicks: the exact integrals of the exponential
    /// current over the substep (see [`current_weights`]).
    current_weight_open: f64,
    current_weight_close: f64,
    alpha_clutch: f64,
    alpha_torque_sensor: f64,
}

/// How many times one step may be split at backlash contact changes.
const MAX_SPLITS: u32 = 3;

/// Values this small are zero for every quantity of the rig; flushing them
/// keeps decaying lags (a released clutch, a zero current, the transducer
/// lag at zero torque) out of subnormal numbers, where round-to-nearest
/// would hold them for ever and every operation on them is ~30x slower.
const FLUSH_BELOW: f64 = 1.0e-200;

#[inline(always)]
fn flush(x: f64) -> f64 {
    if x.abs() < FLUSH_BELOW { 0.0 } else { x }
}

impl State {
    #[inline(always)]
    fn flushed(self) -> State {
        State {
            q1_rad: flush(self.q1_rad),
            v1_rad_s: flush(self.v1_rad_s),
            q2_rad: flush(self.q2_rad),
            v2_rad_s: flush(self.v2_rad_s),
            transducer_nm: flush(self.transducer_nm),
            current_a: flush(self.current_a),
            clutch_available_nm: flush(self.clutch_available_nm),
            torque_sensor_nm: flush(self.torque_sensor_nm),
        }
    }
}

/// Exact discretization of a first-order lag for an input held over `dt`.
fn lag_alpha(dt_s: f64, time_constant_s: f64) -> f64 {
    if time_constant_s > 0.0 {
        -(-dt_s / time_constant_s).exp_m1()
    } else {
        1.0
    }
}

/// Weights that make the motor torque's share of the Verlet update exact for
/// the current loop's exponential response `i(t) = T + (i0 - T)·e^(-t/τ)`
/// over a substep of length `h`: the opening half-kick (which sets the
/// drift) applies `T + (i0 - T)·w_open`, with `(h²/2)·w_open = ∫(h - t)·e^(-t/τ) dt`,
/// and both half-kicks together apply `∫ i dt`, so
/// `w_close = 2·(1 - e^(-h/τ))·τ/h - w_open`.
fn current_weights(dt_s: f64, time_constant_s: f64) -> (f64, f64) {
    if time_constant_s <= 0.0 {
        return (0.0, 0.0);
    }
    let x = dt_s / time_constant_s;
    let (mean, open) = if x < 1.0e-3 {
        // Series, to avoid cancellation.
        (1.0 - x / 2.0 + x * x / 6.0, 1.0 - x / 3.0 + x * x / 12.0)
    } else {
        let one_minus_e = -(-x).exp_m1();
        let mean = one_minus_e / x;
        (mean, 2.0 / x - 2.0 * one_minus_e / (x * x))
    };
    (open, 2.0 * mean - open)
}

/// Smallest root of `a·t² + b·t + c = 0` in `(0, t_max]`, if any.
fn first_root(a: f64, b: f64, c: f64, t_max: f64) -> Option<f64> {
    let in_range = |t: f64| t.is_finite() && t > 0.0 && t <= t_max;
    let scale = b.abs() * t_max + c.abs();
    if a.abs() * t_max * t_max <= 1e-12 * scale {
        let t = -c / b;
        return in_range(t).then_some(t);
    }
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 {
        return None;
    }
    let q = -0.5 * (b + disc.sqrt().copysign(b));
    let r1 = q / a;
    let r2 = if q != 0.0 { c / q } else { f64::NAN };
    match (in_range(r1), in_range(r2)) {
        (true, true) => Some(r1.min(r2)),
        (true, false) => Some(r1),
        (false, true) => Some(r2),
        (false, false) => None,
    }
}

/// One half-kick of a body with dry friction.
///
/// `v`: velocity before; `f_hold`: every torque on the body except dry
/// friction at the kick's instant (decides stick and breakaway); `f_drive`:
/// the same torque averaged as the integrator applies it (moves the body);
/// `kick`: (duration)/J; `stiction`, `coulomb`: breakaway and kinetic dry
/// friction. Returns the velocity after (exactly 0.0 means stuck) and, when
/// a moving body stopped in this half-kick, the fraction of the half-kick it
/// took to stop (for the stop position); otherwise 1.
#[inline(always)]
fn kick(v: f64, f_hold: f64, f_drive: f64, kick: f64, stiction: f64, coulomb: f64) -> (f64, f64) {
    if v == 0.0 {
        // At rest: stays unless the torque exceeds breakaway.
        if f_hold.abs() <= stiction {
            return (0.0, 1.0);
        }
        let v_new = kick * (f_drive - coulomb.copysign(f_hold));
        return (if v_new * f_hold > 0.0 { v_new } else { 0.0 }, 1.0);
    }
    let net = f_drive - coulomb.copysign(v);
    let v_new = v + kick * net;
    let same_direction = v_new * v > 0.0;
    if same_direction && v_new.abs() >= STICK_VELOCITY_RAD_S {
        return (v_new, 1.0);
    }
    // Velocity reached or crossed zero in this half-kick (or crawls below
    // the window): stick if the torque cannot break the body loose.
    if same_direction {
        if f_hold.abs() <= stiction {
            return (0.0, 1.0);
        }
        // Crawling but driven beyond breakaway: keep sliding.
        return (v_new, 1.0);
    }
    // Fraction of the half-kick taken to reach zero.
    let elapsed = (-v / (kick * net)).clamp(0.0, 1.0);
    if f_hold.abs() <= stiction {
        return (0.0, elapsed);
    }
    // Crossed zero with more than breakaway on it: slide the rest of the
    // half-kick the other way, friction reversed at the crossing.
    let v_rev = (1.0 - elapsed) * kick * (f_drive - coulomb.copysign(f_drive));
    (if v_rev * v < 0.0 { v_rev } else { 0.0 }, 1.0)
}

/// The torque on a held body during a substep of length `h`, as the
/// integrator models it: `p + a·e^(-t/τ) + g0 + (g1 - g0)·t/h` (the motor's
/// exponential current response plus a linearly interpolated rest).
#[derive(Clone, Copy, Debug)]
struct TorqueProfile {
    constant_nm: f64,
    exponential_nm: f64,
    time_constant_s: f64,
    start_nm: f64,
    end_nm: f64,
    h_s: f64,
}

impl TorqueProfile {
    #[inline]
    fn at(&self, t: f64) -> f64 {
        let e = if self.time_constant_s > 0.0 {
            self.exponential_nm * (-t / self.time_constant_s).exp()
        } else {
            0.0
        };
        self.constant_nm + e + self.start_nm + (self.end_nm - self.start_nm) * t / self.h_s
    }

    /// `(∫ f dt, ∫ (h - t)·f dt)` over `[a, h]`.
    fn integrals(&self, a: f64) -> (f64, f64) {
        let h = self.h_s;
        let l = h - a;
        let beta = (self.end_nm - self.start_nm) / h;
        let c = self.constant_nm + self.start_nm;
        let mut first = c * l + beta * (h * h - a * a) / 2.0;
        let mut moment =
            c * l * l / 2.0 + beta * (h * h * h / 6.0 - h * a * a / 2.0 + a * a * a / 3.0);
        let tau = self.time_constant_s;
        if tau > 0.0 && self.exponential_nm != 0.0 {
            let ea = (-a / tau).exp();
            let eh = (-h / tau).exp();
            first += self.exponential_nm * tau * (ea - eh);
            moment += self.exponential_nm * (tau * l * ea - tau * tau * ea + tau * tau * eh);
        }
        (first, moment)
    }
}

/// Velocity and displacement at the end of a substep of a body held at its
/// start that breaks loose within it, where `|f|` first exceeds `stiction`
/// (found by bisection on the torque profile), then slides against Coulomb
/// friction for the rest of the substep.
#[inline(never)]
fn release_late(f: &TorqueProfile, inv_j: f64, stiction: f64, coulomb: f64) -> (f64, f64) {
    let sign = f.at(f.h_s).signum();
    let excess = |t: f64| sign * f.at(t) - stiction;
    let (mut lo, mut hi) = (0.0, f.h_s);
    if excess(lo) < 0.0 {
        for _ in 0..40 {
            let mid = 0.5 * (lo + hi);
            if excess(mid) > 0.0 {
                hi = mid;
            } else {
                lo = mid;
            }
        }
    } else {
        hi = 0.0;
    }
    let (first, moment) = f.integrals(hi);
    let l = f.h_s - hi;
    let friction = coulomb * sign;
    let v = (first - friction * l) * inv_j;
    let dq = (moment - friction * l * l / 2.0) * inv_j;
    if v * sign > 0.0 { (v, dq) } else { (0.0, 0.0) }
}

/// Number of Verlet substeps for a step in which the configuration changes.
const EVENT_SUBSTEPS: u32 = 8;

/// Linear state for exact propagation: q1, v1, q2, v2, current, sensor lag.
const DIM: usize = 6;
const Q1: usize = 0;
const V1: usize = 1;
const Q2: usize = 2;
const V2: usize = 3;
const CUR: usize = 4;
const LAG: usize = 5;

type Mat = [[f64; DIM]; DIM];

/// Exact one-step propagator of a linear configuration: `x(h) = Φ·x(0) + Ψ·g`
/// for `x' = A·x + g` with constant `g`.
#[derive(Clone, Copy, Debug)]
struct Propagator {
    phi: Mat,
    psi: Mat,
}

/// Entries of `g` that can be non-zero (velocities, current, sensor lag).
const FORCED: [usize; 4] = [V1, V2, CUR, LAG];

/// A [`Propagator`] laid out for speed: the columns of `Φ`, then the
/// columns of `Ψ` for the entries of `g` that can be non-zero, so that
/// `x(h) = Σ columns[c]·w[c]` with `w = (x(0), g[V1], g[V2], g[CUR], g[LAG])`.
#[derive(Clone, Copy, Debug)]
struct Columns {
    columns: [[f64; DIM]; DIM + 4],
}

impl Columns {
    fn new(p: &Propagator) -> Self {
        let mut columns = [[0.0; DIM]; DIM + 4];
        for (c, column) in columns.iter_mut().enumerate() {
            for (r, entry) in column.iter_mut().enumerate() {
                *entry = if c < DIM {
                    p.phi[r][c]
                } else {
                    p.psi[r][FORCED[c - DIM]]
                };
            }
        }
        Columns { columns }
    }

    #[inline(always)]
    fn apply(&self, w: &[f64; DIM + 4]) -> [f64; DIM] {
        let mut x = [0.0; DIM];
        for (column, &weight) in self.columns.iter().zip(w) {
            for (out, &entry) in x.iter_mut().zip(column) {
                *out += entry * weight;
            }
        }
        x
    }
}

/// `Φ = e^(A·h)` and `Ψ = ∫₀ʰ e^(A·s) ds`, from the exponential of the
/// augmented matrix `h·[[A, I], [0, 0]]`.
/// nalgebra's matrix exponential (Padé with scaling and squaring).
fn propagator(a: &Mat, h: f64) -> Propagator {
    const D2: usize = 2 * DIM;
    let mut m = nalgebra::SMatrix::<f64, D2, D2>::zeros();
    for r in 0..DIM {
        for c in 0..DIM {
            m[(r, c)] = a[r][c] * h;
        }
        m[(r, DIM + r)] = h;
    }
    let e = m.exp();
    let mut phi = [[0.0; DIM]; DIM];
    let mut psi = [[0.0; DIM]; DIM];
    for r in 0..DIM {
        for c in 0..DIM {
            phi[r][c] = e[(r, c)];
            psi[r][c] = e[(r, DIM + c)];
        }
    }
    Propagator { phi, psi }
}

/// Below this magnitude every f64 has a fractional part and fits an i64.
const EXACT_INT_F64: f64 = 4_503_599_627_370_496.0; // 2^52

/// `x.floor()`, exactly, without the library call that `f64::floor` is on a
/// baseline x86-64 target (no SSE4.1): the sensors' quantization runs once
/// per physics step.
#[inline(always)]
fn floor(x: f64) -> f64 {
    if x.abs() < EXACT_INT_F64 {
        let t = x as i64 as f64;
        if t > x { t - 1.0 } else { t }
    } else {
        x.floor()
    }
}

/// `x.round()` (half away from zero), exactly, as [`floor`].
#[inline(always)]
fn round(x: f64) -> f64 {
    if x.abs() < EXACT_INT_F64 {
        let t = x as i64 as f64;
        // `x - t` is exact here (both within one binade of each other).
        let frac = x - t;
        if frac >= 0.5 {
            t + 1.0
        } else if frac <= -0.5 {
            t - 1.0
        } else {
            t
        }
    } else {
        x.round()
    }
}

/// Index of a configuration: teeth in contact, body 1 stuck, body 2 stuck.
#[inline(always)]
fn config_index(contact: bool, stuck1: bool, stuck2: bool) -> usize {
    usize::from(contact) | (usize::from(stuck1) << 1) | (usize::from(stuck2) << 2)
}

impl Physics {
    /// A rig at rest at t = 0 (both bodies stuck, twist zero, clutch
    /// released, no current), with sensor noise from `seed`.
    ///
    /// `params` should be validated (as [`RigParams::from_toml_str`],
    /// [`RigParams::load`] and [`RigParams::ht04`] do); use
    /// [`Physics::try_new`] for hand-built parameters. Invalid parameters do
    /// not panic here but give meaningless results.
    pub fn new(params: &RigParams, seed: u64) -> Self {
        let p = params;
        let step_s = p.simulation.step_s;
        let j1 = p.motor_side_inertia_kg_m2();
        let j2 = p.shaft_side_inertia_kg_m2();
        let f1 = p.effective_motor_friction();
        let f2 = &p.friction.shaft;
        let tau = std::f64::consts::TAU;
        let motor_count_rad = tau / f64::from(p.motor.encoder_counts_per_rev);
        let torque_codes = 2f64.powi(p.torque_sensor.adc_bits.min(63) as i32);
        let current_codes = 2f64.powi(p.current_sensor.adc_bits.min(63) as i32);
        let zero = Columns {
            columns: [[0.0; DIM]; DIM + 4],
        };
        let mut physics = Physics {
            propagators: [zero; 8],
            event_substep: Coeffs {
                dt_s: step_s,
                half_kick1: 0.0,
                half_kick2: 0.0,
                alpha_current: 0.0,
                current_weight_open: 0.0,
                current_weight_close: 0.0,
                alpha_clutch: 0.0,
                alpha_torque_sensor: 0.0,
            },
            params: p.clone(),
            step_s,
            full_step: Coeffs {
                dt_s: step_s,
                half_kick1: 0.0,
                half_kick2: 0.0,
                alpha_current: 0.0,
                current_weight_open: 0.0,
                current_weight_close: 0.0,
                alpha_clutch: 0.0,
                alpha_torque_sensor: 0.0,
            },
            j1_kg_m2: j1,
            j2_kg_m2: j2,
            stiffness_nm_per_rad: p.stiffness_nm_per_rad(),
            damping_nm_s_per_rad: p.coupling.damping_nm_s_per_rad,
            half_backlash_rad: 0.5 * p.reducer.backlash_rad,
            torque_per_amp_nm: p.output_torque_constant_nm_per_a(),
            current_limit_a: p.motor.current_limit_a,
            current_loop_time_constant_s: p.motor.current_loop_time_constant_s,
            back_emf_v_s_per_rad: p.back_emf_constant_v_s_per_rad(),
            phase_voltage_max_v: p.phase_voltage_max_v(),
            phase_resistance_ohm: p.motor.phase_resistance_ohm,
            clutch_time_constant_s: p.clutch.excitation_time_constant_s,
            torque_sensor_time_constant_s: p.torque_sensor.time_constant_s,
            stiction1_nm: f1.stiction_nm,
            coulomb1_nm: f1.coulomb_nm,
            viscous1: f1.viscous_nm_s_per_rad,
            stiction2_nm: f2.stiction_nm,
            coulomb2_nm: f2.coulomb_nm,
            viscous2: f2.viscous_nm_s_per_rad,
            clutch_mounted: p.clutch.mounted,
            clutch_max_nm: p.clutch.max_torque_nm,
            ratio: p.reducer.ratio,
            motor_count_rad,
            motor_count_out_rad: motor_count_rad / p.reducer.ratio,
            shaft_count_rad: tau / f64::from(p.shaft.encoder_counts_per_rev),
            torque_lsb_nm: 2.0 * p.torque_sensor.range_nm / torque_codes,
            torque_code_min: -torque_codes / 2.0,
            torque_code_max: torque_codes / 2.0 - 1.0,
            torque_noise_nm: p.torque_sensor.noise_std_nm,
            torque_offset_nm: p.torque_sensor.offset_nm,
            current_lsb_a: 2.0 * p.current_sensor.range_a / current_codes,
            current_code_min: -current_codes / 2.0,
            current_code_max: current_codes / 2.0 - 1.0,
            current_noise_a: p.current_sensor.noise_std_a,
            current_command_a: 0.0,
            clutch_engaged: false,
            clutch_set_nm: 0.0,
            steps: 0,
            event_steps: 0,
            state: State {
                q1_rad: 0.0,
                v1_rad_s: 0.0,
                q2_rad: 0.0,
                v2_rad_s: 0.0,
                transducer_nm: 0.0,
                current_a: 0.0,
                clutch_available_nm: 0.0,
                torque_sensor_nm: 0.0,
            },
            rng: Pcg64Mcg::seed_from_u64(seed),
        };
        physics.full_step = physics.coeffs(step_s);
        physics.event_substep = physics.coeffs(step_s / f64::from(EVENT_SUBSTEPS));
        for contact in [false, true] {
            for stuck1 in [false, true] {
                for stuck2 in [false, true] {
                    let a = physics.system_matrix(contact, stuck1, stuck2);
                    physics.propagators[config_index(contact, stuck1, stuck2)] =
                        Columns::new(&propagator(&a, step_s));
                }
            }
        }
        physics
    }

    /// `A` of the linear system `x' = A·x + g` in one configuration.
    fn system_matrix(&self, contact: bool, stuck1: bool, stuck2: bool) -> Mat {
        let mut a = [[0.0; DIM]; DIM];
        let (k, c) = if contact {
            (self.stiffness_nm_per_rad, self.damping_nm_s_per_rad)
        } else {
            (0.0, 0.0)
        };
        let (j1, j2) = (self.j1_kg_m2, self.j2_kg_m2);
        if !stuck1 {
            a[Q1][V1] = 1.0;
            a[V1][Q1] = -k / j1;
            a[V1][Q2] = k / j1;
            a[V1][V1] = -(c + self.viscous1) / j1;
            a[V1][V2] = c / j1;
            a[V1][CUR] = self.torque_per_amp_nm / j1;
        }
        if !stuck2 {
            a[Q2][V2] = 1.0;
            a[V2][Q1] = k / j2;
            a[V2][Q2] = -k / j2;
            a[V2][V1] = c / j2;
            a[V2][V2] = -(c + self.viscous2) / j2;
        }
        if self.current_loop_time_constant_s > 0.0 {
            a[CUR][CUR] = -1.0 / self.current_loop_time_constant_s;
        }
        let tt = self.torque_sensor_time_constant_s;
        if tt > 0.0 {
            a[LAG][Q1] = k / tt;
            a[LAG][Q2] = -k / tt;
            a[LAG][V1] = c / tt;
            a[LAG][V2] = -c / tt;
            a[LAG][LAG] = -1.0 / tt;
        }
        a
    }

    /// Validate `params`, then build as [`Physics::new`].
    pub fn try_new(params: &RigParams, seed: u64) -> Result<Self, ParamError> {
        params.validate()?;
        Ok(Self::new(params, seed))
    }

    fn coeffs(&self, dt_s: f64) -> Coeffs {
        let (current_weight_open, current_weight_close) =
            current_weights(dt_s, self.current_loop_time_constant_s);
        Coeffs {
            current_weight_open,
            current_weight_close,
            dt_s,
            half_kick1: 0.5 * dt_s / self.j1_kg_m2,
            half_kick2: 0.5 * dt_s / self.j2_kg_m2,
            alpha_current: lag_alpha(dt_s, self.current_loop_time_constant_s),
            alpha_clutch: lag_alpha(dt_s, self.clutch_time_constant_s),
            alpha_torque_sensor: lag_alpha(dt_s, self.torque_sensor_time_constant_s),
        }
    }

    /// The parameters this rig was built from.
    pub fn params(&self) -> &RigParams {
        &self.params
    }

    /// The fixed physics step, s.
    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// Simulated time: steps taken × step, s.
    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.step_s
    }

    /// Number of physics steps taken since construction.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Number of steps in which the configuration changed (teeth met or
    /// parted, a body stopped, stuck or broke loose), integrated in Verlet
    /// substeps instead of exactly: a diagnostic of cost and accuracy.
    pub fn event_steps(&self) -> u64 {
        self.event_steps
    }

    /// Output-side torque per ampere, `Kt·N`, N·m/A.
    pub fn torque_constant_nm_per_a(&self) -> f64 {
        self.torque_per_amp_nm
    }

    /// The motor's rotor encoder as its driver reads it: the reducer-output
    /// angle quantized to one rotor count (floor), rad. Draws no noise.
    #[inline]
    pub fn motor_encoder_angle_rad(&self) -> f64 {
        floor(self.state.q1_rad * self.ratio / self.motor_count_rad) * self.motor_count_out_rad
    }

    /// The actual motor current now, A.
    #[inline]
    pub fn current_a(&self) -> f64 {
        self.state.current_a
    }

    /// Command the driver's current, A. Clamped to ±the driver's limit (a
    /// NaN command is taken as 0); the actual current follows through the
    /// current-loop lag, and at speed the back-EMF leaves less voltage to
    /// drive it (see [`RigParams::phase_voltage_max_v`]).
    pub fn set_current_command(&mut self, current_a: f64) {
        let i = if current_a.is_nan() { 0.0 } else { current_a };
        self.current_command_a = i.max(-self.current_limit_a).min(self.current_limit_a);
    }

    /// The current command in force after clamping, A.
    pub fn current_command_a(&self) -> f64 {
        self.current_command_a
    }

    /// Engage (couple and excite) or release the clutch and set its torque,
    /// N·m, clamped to 0..max (NaN taken as 0). The available torque follows
    /// the set torque through the excitation lag; released, the clutch
    /// applies no torque at once and its excitation decays with the same lag.
    /// Ignored (no torque ever) when the clutch is not mounted.
    pub fn set_clutch(&mut self, engaged: bool, torque_nm: f64) {
        let t = if torque_nm.is_nan() { 0.0 } else { torque_nm };
        self.clutch_engaged = engaged && self.clutch_mounted;
        self.clutch_set_nm = t.max(0.0).min(self.clutch_max_nm);
    }

    /// Put both bodies in a given state (e.g. an initial twist). A velocity
    /// of exactly zero starts that body at rest (stuck if friction holds it).
    /// Non-finite values are taken as 0. The torque transducer's lag is set
    /// to the new torque.
    pub fn set_mechanical_state(&mut self, state: MechanicalState) {
        let clean = |x: f64| if x.is_finite() { x } else { 0.0 };
        let s = &mut self.state;
        s.q1_rad = clean(state.motor_angle_rad);
        s.v1_rad_s = clean(state.motor_velocity_rad_s);
        s.q2_rad = clean(state.shaft_angle_rad);
        s.v2_rad_s = clean(state.shaft_velocity_rad_s);
        let (q1, q2, v1, v2) = (s.q1_rad, s.q2_rad, s.v1_rad_s, s.v2_rad_s);
        let t = self.connection_torque(q1, q2, v1, v2);
        self.state.transducer_nm = t;
        self.state.torque_sensor_nm = t;
    }

    /// Torque through the backlash, spring and damper.
    #[inline(always)]
    fn connection_torque(&self, q1: f64, q2: f64, v1: f64, v2: f64) -> f64 {
        let twist = q1 - q2;
        let hb = self.half_backlash_rad;
        if twist > hb {
            self.stiffness_nm_per_rad * (twist - hb) + self.damping_nm_s_per_rad * (v1 - v2)
        } else if twist < -hb {
            self.stiffness_nm_per_rad * (twist + hb) + self.damping_nm_s_per_rad * (v1 - v2)
        } else {
            0.0
        }
    }

    /// Which side of the backlash the twist is on: -1, 0 (inside), +1.
    #[inline(always)]
    fn contact_side(&self, twist: f64) -> i8 {
        if twist > self.half_backlash_rad {
            1
        } else if twist < -self.half_backlash_rad {
            -1
        } else {
            0
        }
    }

    /// Torque the clutch can apply now (zero when released).
    #[inline(always)]
    fn clutch_capacity_nm(&self) -> f64 {
        if self.clutch_engaged {
            self.state.clutch_available_nm
        } else {
            0.0
        }
    }

    /// The current the loop drives towards: the command, limited by the
    /// voltage left after the back-EMF at body 1's speed.
    #[inline(always)]
    fn current_target_a(&self, v1_rad_s: f64) -> f64 {
        let emf_v = self.back_emf_v_s_per_rad * v1_rad_s * self.ratio;
        let hi = (self.phase_voltage_max_v - emf_v) / self.phase_resistance_ohm;
        let lo = (-self.phase_voltage_max_v - emf_v) / self.phase_resistance_ohm;
        self.current_command_a.max(lo).min(hi)
    }

    /// Advance one physics step, holding the commands.
    pub fn step(&mut self) {
        if !self.step_exact() {
            self.event_steps += 1;
            let sub = self.event_substep;
            for _ in 0..EVENT_SUBSTEPS {
                self.step_split(&sub, 0);
            }
        }
        self.steps += 1;
    }

    /// Propagate one step exactly in the current configuration; false (and
    /// nothing changed) if the configuration changes within the step.
    #[inline(always)]
    fn step_exact(&mut self) -> bool {
        let s = self.state;
        let hb = self.half_backlash_rad;
        let side = self.contact_side(s.q1_rad - s.q2_rad);
        let contact = side != 0;
        let stuck1 = s.v1_rad_s == 0.0;
        let stuck2 = s.v2_rad_s == 0.0;

        // Clutch excitation over the step (exact lag; its mean acts).
        let clutch_target = if self.clutch_engaged {
            self.clutch_set_nm
        } else {
            0.0
        };
        let available = s.clutch_available_nm
            + self.full_step.alpha_clutch * (clutch_target - s.clutch_available_nm);
        let (cap0, cap1) = if self.clutch_engaged {
            (s.clutch_available_nm, available)
        } else {
            (0.0, 0.0)
        };
        let cap_mean = 0.5 * (cap0 + cap1);

        // Bodies at rest must be held at the start.
        let kt = self.torque_per_amp_nm;
        let target_a = self.current_target_a(s.v1_rad_s);
        let current0 = if self.current_loop_time_constant_s > 0.0 {
            s.current_a
        } else {
            target_a
        };
        if stuck1 && (kt * current0 - s.transducer_nm).abs() > self.stiction1_nm {
            return false;
        }
        if stuck2 && s.transducer_nm.abs() > self.stiction2_nm + cap0 {
            return false;
        }

        let spring_offset = if contact {
            self.stiffness_nm_per_rad * f64::from(side) * hb
        } else {
            0.0
        };
        let g_v1 = if stuck1 {
            0.0
        } else {
            (spring_offset - self.coulomb1_nm.copysign(s.v1_rad_s)) / self.j1_kg_m2
        };
        let g_v2 = if stuck2 {
            0.0
        } else {
            (-spring_offset - (self.coulomb2_nm + cap_mean).copysign(s.v2_rad_s)) / self.j2_kg_m2
        };
        let g_cur = if self.current_loop_time_constant_s > 0.0 {
            target_a / self.current_loop_time_constant_s
        } else {
            0.0
        };
        let g_lag = if self.torque_sensor_time_constant_s > 0.0 {
            -spring_offset / self.torque_sensor_time_constant_s
        } else {
            0.0
        };
        let w = [
            s.q1_rad,
            s.v1_rad_s,
            s.q2_rad,
            s.v2_rad_s,
            current0,
            s.torque_sensor_nm,
            g_v1,
            g_v2,
            g_cur,
            g_lag,
        ];
        let mut x = self.propagators[config_index(contact, stuck1, stuck2)].apply(&w);
        if stuck1 {
            x[Q1] = s.q1_rad;
            x[V1] = 0.0;
        }
        if stuck2 {
            x[Q2] = s.q2_rad;
            x[V2] = 0.0;
        }

        // Same configuration at the end?
        if self.contact_side(x[Q1] - x[Q2]) != side {
            return false;
        }
        let moving_on = |v0: f64, v1: f64| v0 * v1 > 0.0 && v1.abs() >= STICK_VELOCITY_RAD_S;
        if !stuck1 && !moving_on(s.v1_rad_s, x[V1]) {
            return false;
        }
        if !stuck2 && !moving_on(s.v2_rad_s, x[V2]) {
            return false;
        }
        let transducer_nm = self.connection_torque(x[Q1], x[Q2], x[V1], x[V2]);
        let current_a = if self.current_loop_time_constant_s > 0.0 {
            x[CUR]
        } else {
            target_a
        };
        if stuck1 && (kt * current_a - transducer_nm).abs() > self.stiction1_nm {
            return false;
        }
        if stuck2 && transducer_nm.abs() > self.stiction2_nm + cap1 {
            return false;
        }
        self.state = State {
            q1_rad: x[Q1],
            v1_rad_s: x[V1],
            q2_rad: x[Q2],
            v2_rad_s: x[V2],
            transducer_nm,
            current_a,
            clutch_available_nm: available,
            torque_sensor_nm: if self.torque_sensor_time_constant_s > 0.0 {
                x[LAG]
            } else {
                transducer_nm
            },
        }
        .flushed();
        true
    }

    /// One (sub)step; if the twist entered or left the backlash within it,
    /// redo it as two substeps split at the contact instant, so that the kink
    /// in the spring force costs no accuracy.
    fn step_split(&mut self, c: &Coeffs, depth: u32) {
        let before = self.state;
        let (a1, a2) = self.substep(c);
        if depth >= MAX_SPLITS {
            return;
        }
        let side0 = self.contact_side(before.q1_rad - before.q2_rad);
        let side1 = self.contact_side(self.state.q1_rad - self.state.q2_rad);
        if side0 == side1 {
            return;
        }
        // The boundary crossed first: the one being left, else the one entered.
        let side = if side0 != 0 { side0 } else { side1 };
        let boundary = f64::from(side) * self.half_backlash_rad;
        // Within a substep of length t the twist moves as
        // d0 + dv·t + (da/2)·t², with the opening kick's accelerations.
        let d0 = before.q1_rad - before.q2_rad - boundary;
        let dv = before.v1_rad_s - before.v2_rad_s;
        let Some(t) = first_root(0.5 * (a1 - a2), dv, d0, c.dt_s) else {
            return;
        };
        if t <= 1e-6 * c.dt_s || t >= (1.0 - 1e-6) * c.dt_s {
            return;
        }
        self.state = before;
        let first = self.coeffs(t);
        self.substep(&first);
        let rest = self.coeffs(c.dt_s - t);
        self.step_split(&rest, depth + 1);
    }

    /// Velocity Verlet over `c.dt_s`; returns the opening half-kick's
    /// accelerations of both bodies (friction included).
    #[inline(always)]
    fn substep(&mut self, c: &Coeffs) -> (f64, f64) {
        let h = c.dt_s;
        let s = self.state;
        let (q1, v1, q2, v2) = (s.q1_rad, s.v1_rad_s, s.q2_rad, s.v2_rad_s);

        // The current loop drives towards its target (command limited by the
        // back-EMF at the start of the substep); its exponential response is
        // integrated exactly into the motor torque the kicks apply.
        let target_a = self.current_target_a(v1);
        let deviation_a = s.current_a - target_a;
        let current_end_a = target_a + (1.0 - c.alpha_current) * deviation_a;
        let kt = self.torque_per_amp_nm;
        let tm_open = kt * (target_a + c.current_weight_open * deviation_a);
        let tm_close = kt * (target_a + c.current_weight_close * deviation_a);

        // Opening half-kick with the torques at the start of the substep.
        let cap0 = self.clutch_capacity_nm();
        let ts0 = s.transducer_nm;
        let f1_start = kt * s.current_a - ts0 - self.viscous1 * v1;
        let f2_start = ts0 - self.viscous2 * v2;
        let f1_open = tm_open - ts0 - self.viscous1 * v1;
        let (s1, c1) = (self.stiction1_nm, self.coulomb1_nm);
        let (s2_start, c2_start) = (self.stiction2_nm + cap0, self.coulomb2_nm + cap0);
        let (v1h, stop1a) = kick(v1, f1_start, f1_open, c.half_kick1, s1, c1);
        let (v2h, stop2a) = kick(v2, f2_start, f2_start, c.half_kick2, s2_start, c2_start);

        // Drift; a body that stopped in the opening half-kick moved only
        // until it stopped.
        let half = 0.5 * h;
        let dq1 = if v1h == 0.0 {
            0.5 * v1 * stop1a * half
        } else {
            h * v1h
        };
        let dq2 = if v2h == 0.0 {
            0.5 * v2 * stop2a * half
        } else {
            h * v2h
        };
        let mut q1n = q1 + dq1;
        let mut q2n = q2 + dq2;

        // Clutch excitation lag to the end of the substep (exact for a held
        // set torque; slow enough that its end value serves the closing kick).
        let clutch_target = if self.clutch_engaged {
            self.clutch_set_nm
        } else {
            0.0
        };
        let available =
            s.clutch_available_nm + c.alpha_clutch * (clutch_target - s.clutch_available_nm);
        let cap1 = if self.clutch_engaged { available } else { 0.0 };
        let (s2_end, c2_end) = (self.stiction2_nm + cap1, self.coulomb2_nm + cap1);

        // Closing half-kick with the torques at the end of the substep; the
        // velocity-dependent parts use the extrapolated end velocity.
        let v1p = if v1h == 0.0 { 0.0 } else { 2.0 * v1h - v1 };
        let v2p = if v2h == 0.0 { 0.0 } else { 2.0 * v2h - v2 };
        let ts1 = self.connection_torque(q1n, q2n, v1p, v2p);
        let f1_end = kt * current_end_a - ts1 - self.viscous1 * v1p;
        let f1_close = tm_close - ts1 - self.viscous1 * v1p;
        let f2_end = ts1 - self.viscous2 * v2p;
        let (mut v1n, stop1b) = kick(v1h, f1_end, f1_close, c.half_kick1, s1, c1);
        let (mut v2n, stop2b) = kick(v2h, f2_end, f2_end, c.half_kick2, s2_end, c2_end);

        // Dry-friction events inside the closing half: place the stop where
        // the piecewise-linear velocity reached zero, and start a late
        // breakaway when the (linearly ramping) torque exceeded stiction.
        if v1h != 0.0 && v1n == 0.0 {
            q1n = q1 + half * 0.5 * (v1 + v1h) + 0.5 * v1h * stop1b * half;
        } else if v1 == 0.0 && v1h == 0.0 && v1n != 0.0 {
            let profile = TorqueProfile {
                constant_nm: kt * target_a,
                exponential_nm: kt * deviation_a,
                time_constant_s: self.current_loop_time_constant_s,
                start_nm: -ts0,
                end_nm: -ts1,
                h_s: h,
            };
            let (v, dq) = release_late(&profile, 1.0 / self.j1_kg_m2, s1, c1);
            v1n = v;
            q1n = q1 + dq;
        }
        if v2h != 0.0 && v2n == 0.0 {
            q2n = q2 + half * 0.5 * (v2 + v2h) + 0.5 * v2h * stop2b * half;
        } else if v2 == 0.0 && v2h == 0.0 && v2n != 0.0 {
            let profile = TorqueProfile {
                constant_nm: 0.0,
                exponential_nm: 0.0,
                time_constant_s: 0.0,
                start_nm: f2_start,
                end_nm: f2_end,
                h_s: h,
            };
            let (v, dq) = release_late(&profile, 1.0 / self.j2_kg_m2, s2_end, c2_end);
            v2n = v;
            q2n = q2 + dq;
        }

        let transducer_nm = self.connection_torque(q1n, q2n, v1n, v2n);
        self.state = State {
            q1_rad: q1n,
            v1_rad_s: v1n,
            q2_rad: q2n,
            v2_rad_s: v2n,
            transducer_nm,
            current_a: current_end_a,
            clutch_available_nm: available,
            torque_sensor_nm: s.torque_sensor_nm
                + c.alpha_torque_sensor * (transducer_nm - s.torque_sensor_nm),
        }
        .flushed();
        let inv_half = 2.0 / h;
        ((v1h - v1) * inv_half, (v2h - v2) * inv_half)
    }

    /// Advance by `duration_s` in whole steps (round(duration / step); none
    /// for a negative or NaN duration), holding the commands.
    pub fn advance(&mut self, duration_s: f64) {
        let n = (duration_s / self.step_s).round();
        if n.is_nan() || n < 1.0 {
            return;
        }
        // `as` saturates; a duration that large would never finish anyway.
        for _ in 0..(n as u64) {
            self.step();
        }
    }

    /// Read the sensors as the STM32 sees them: encoders quantized (floor to
    /// the count), torque lagged + offset + Gaussian noise then quantized by
    /// the ADC over ±range (saturating at the end codes), current noisy and
    /// quantized. Draws two normal variates from the seeded generator.
    pub fn read_sensors(&mut self) -> Sensors {
        let torque_noise: f64 = self.rng.sample(StandardNormal);
        let current_noise: f64 = self.rng.sample(StandardNormal);
        let s = &self.state;

        let motor_counts = floor(s.q1_rad * self.ratio / self.motor_count_rad);
        let shaft_counts = floor(s.q2_rad / self.shaft_count_rad);

        let torque_raw =
            s.torque_sensor_nm + self.torque_offset_nm + self.torque_noise_nm * torque_noise;
        let torque_code = round(torque_raw / self.torque_lsb_nm)
            .max(self.torque_code_min)
            .min(self.torque_code_max);

        let current_raw = s.current_a + self.current_noise_a * current_noise;
        let current_code = round(current_raw / self.current_lsb_a)
            .max(self.current_code_min)
            .min(self.current_code_max);

        Sensors {
            motor_angle_rad: motor_counts * self.motor_count_out_rad,
            shaft_angle_rad: shaft_counts * self.shaft_count_rad,
            torque_nm: torque_code * self.torque_lsb_nm,
            current_a: current_code * self.current_lsb_a,
            torque_code: torque_code as i32,
            shaft_counts: shaft_counts as i64,
            motor_counts: motor_counts as i64,
        }
    }

    /// One count of each sensor as read.
    pub fn sensor_resolutions(&self) -> SensorResolutions {
        SensorResolutions {
            motor_angle_rad: self.motor_count_out_rad,
            shaft_angle_rad: self.shaft_count_rad,
            torque_nm: self.torque_lsb_nm,
            current_a: self.current_lsb_a,
        }
    }

    /// The true state now.
    pub fn truth(&self) -> Truth {
        let s = &self.state;
        let cap = self.clutch_capacity_nm();
        let clutch_torque_nm = if cap == 0.0 {
            0.0
        } else if s.v2_rad_s != 0.0 {
            -cap.copysign(s.v2_rad_s)
        } else {
            // Held: the clutch takes the holding reaction first (the split
            // with the bearings is statically indeterminate).
            (-s.transducer_nm).max(-cap).min(cap)
        };
        Truth {
            time_s: self.time_s(),
            motor_angle_rad: s.q1_rad,
            motor_velocity_rad_s: s.v1_rad_s,
            shaft_angle_rad: s.q2_rad,
            shaft_velocity_rad_s: s.v2_rad_s,
            transducer_torque_nm: s.transducer_nm,
            current_a: s.current_a,
            motor_torque_nm: self.torque_per_amp_nm * s.current_a,
            clutch_torque_nm,
            clutch_available_nm: cap,
            shaft_stuck: s.v2_rad_s == 0.0,
            motor_stuck: s.v1_rad_s == 0.0,
        }
    }

    /// Mechanical energy: kinetic energy of both bodies plus the spring's
    /// potential energy (zero inside the backlash), J.
    pub fn mechanical_energy_j(&self) -> f64 {
        let s = &self.state;
        let twist = s.q1_rad - s.q2_rad;
        let hb = self.half_backlash_rad;
        let stretch = if twist > hb {
            twist - hb
        } else if twist < -hb {
            twist + hb
        } else {
            0.0
        };
        0.5 * self.j1_kg_m2 * s.v1_rad_s * s.v1_rad_s
            + 0.5 * self.j2_kg_m2 * s.v2_rad_s * s.v2_rad_s
            + 0.5 * self.stiffness_nm_per_rad * stretch * stretch
    }
}

/// One count of each sensor as read by [`Physics::read_sensors`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SensorResolutions {
    /// Motor encoder count referred to the output (2π / counts / ratio), rad.
    pub motor_angle_rad: f64,
    /// Shaft encoder count (2π / counts), rad.
    pub shaft_angle_rad: f64,
    /// Torque ADC code width (2·range / 2^bits), N·m.
    pub torque_nm: f64,
    /// Current code width (2·range / 2^bits), A.
    pub current_a: f64,
}

#[cfg(test)]
mod tests {
    use super::{floor, round};

    #[test]
    fn the_fast_floor_and_round_equal_the_librarys() {
        let mut x: u64 = 0x2545_F491_4F6C_DD1D;
        let mut cases = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.499_999_999_999_999_94,
            -0.499_999_999_999_999_94,
            4_503_599_627_370_495.5,
            -4_503_599_627_370_495.5,
            4_503_599_627_370_496.0,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MIN_POSITIVE,
            -f64::MIN_POSITIVE,
        ];
        for _ in 0..200_000 {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            // Values over many binades, and half-integers.
            let scale = 2f64.powi((x % 60) as i32 - 10);
            let v = ((x >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * scale;
            cases.push(v);
            cases.push((v * 2.0).trunc() / 2.0);
        }
        for v in cases {
            assert_eq!(floor(v), v.floor(), "floor({v:e})");
            assert_eq!(round(v), v.round(), "round({v:e})");
        }
        assert!(floor(f64::NAN).is_nan() && round(f64::NAN).is_nan());
    }
}
