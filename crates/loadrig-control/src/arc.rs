//! The adaptive robust (ARC) upper torque controller (paper eqs. 26-29), in
//! the convention of `equations.md`:
//!
//! ```text
//! T  = k·(q − q_e) + d                      q: reducer output angle (motor side)
//! e1 = ∫(T − T_d) dt,   ẋ1 = θ1·q + θ2 + Δ,  θ1 = k > 0, θ2 = const part of −k·(q_e − q_origin) + d
//! q_c   = q_ca + q_cs
//! q_ca  = (T_d − θ̂2)/θ̂1                                 model compensation
//! q_cs  = −(k1/θ1min)·e1 + q_csn                          robust feedback
//! q_csn = −(h²/(4·ε1·θ1min))·e1,  h = ‖φ‖·‖θmax − θmin‖ + δ   (computed each step)
//! φ     = [q_ca, 1]ᵀ
//! θ̂̇     = Proj(Γ·φ·e1)
//! ```
//!
//! # Angle origin
//!
//! The model is affine in `q`, so its origin is free; it only shifts θ2. The
//! controller measures `q` from the reducer-output angle at its last
//! [`reset`](ArcController::reset), `q_origin`: then θ2 is the constant part of
//! `−k·(q_e − q_origin) + d`, which is the torque the transducer read at the
//! reset (shaft held) plus slow drift, a torque of the rig's own range
//! whatever the shaft's absolute angle. The terms `q_ca`, `q_cs`, `q_csn`
//! are relative to `q_origin`; the returned `q_c` and [`ArcInternals::q_c_rad`]
//! are absolute: `q_c = q_origin + q_ca + q_cs`.
//!
//! # Sign of the adaptation law
//!
//! With `q = q_c + e2` and `θ̃ = θ̂ − θ`, `θ1·q_ca = θ̂1·q_ca − θ̃1·q_ca =
//! T_d − θ̂2 − θ̃1·q_ca`, so
//!
//! ```text
//! ė1 = θ1·q + θ2 + Δ − T_d = −φᵀθ̃ + Δ + θ1·e2 − (θ1/θ1min)·k1·e1 + θ1·q_csn      (eq. 29)
//! ```
//!
//! Take `V = e1²/2 + θ̃ᵀΓ⁻¹θ̃/2`. Then
//! `V̇ = e1·ė1 + θ̃ᵀΓ⁻¹·θ̂̇ = −(θ1/θ1min)·k1·e1² + θ1·e1·q_csn + θ1·e1·e2 + e1·Δ
//! − e1·φᵀθ̃ + θ̃ᵀΓ⁻¹·θ̂̇`. The cross term `−e1·φᵀθ̃` cancels exactly when
//! `θ̂̇ = +Γ·φ·e1`, hence the **plus** sign here (the paper's printed
//! `φ = [−q_ca, 1]` belongs to its opposite measuring direction of q). The
//! projection only ever removes a component that points out of the box, which
//! keeps `θ̃ᵀΓ⁻¹(Proj(Γφe1) − Γφe1) ≤ 0`, so `V̇ ≤ −(θ1/θ1min)·k1·e1²` when
//! `Δ = 0, e2 = 0` (eq. 35), and `θ1·e1·q_csn ≤ 0` (eq. 28). Physically:
//! torque too high for long (`e1 > 0`) raises θ̂2 and, for `q_ca > 0`, θ̂1;
//! both lower `q_ca`, hence the torque.
//!
//! Robust term (eq. 27): `|φᵀθ̃| ≤ ‖φ‖·‖θmax − θmin‖` inside the box, so
//! `e1·(−φᵀθ̃ + Δ) ≤ h·|e1|`, and `θ1·e1·q_csn ≤ −h²·e1²/(4ε1)` because
//! `θ1 ≥ θ1min`; their sum is at most `max_x (h·x − h²x²/(4ε1)) = ε1`.
//!
//! # Discrete implementation, per step of `dt`
//!
//! 1. `e1 += (T − T_d)·dt` (skipped while `q_c` is clamped by `q_c_min_rad` /
//!    `q_c_max_rad` and the error pushes further into the clamp: anti-windup);
//! 2. `q_ca, h, q_csn, q_cs, q_c` from the present θ̂ and e1; `q_c` clamped;
//! 3. `θ̂ += Proj(Γ·φ·e1)·dt`, then θ̂ clamped to `[θmin, θmax]` so the
//!    discrete step can never leave the box (adaptation frozen while `q_c` is
//!    clamped: the plant then does not follow `q_c`).
//!
//! Discrete stability needs roughly `θ1max·K·dt ≪ 1` with the total feedback
//! gain `K = k1/θ1min + h²/(4·ε1·θ1min)` (reported as
//! [`ArcInternals::feedback_gain_rad_per_nm_s`]), and `θ1·K` well below the
//! lower loop's bandwidth: a wide parameter box makes `h` and thus `K` large,
//! raise `ε1` to compensate.

use serde::{Deserialize, Serialize};

use crate::error::{self, ConfigError};

fn yes() -> bool {
    true
}

/// Gains and bounds of the ARC (TOML table `[upper]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArcConfig {
    /// k1 > 0: linear feedback gain.
    pub k1_per_s: f64,
    /// ε1 > 0: the robust term's bound; larger = gentler, larger final e1.
    pub epsilon1_nm2_s: f64,
    /// δ ≥ 0: bound on the time-varying rest |Δ| (a torque rate of `x1`).
    pub delta_nm: f64,
    /// Γ1 > 0: adaptation gain of θ̂1 (θ̂̇1 = Γ1·q_ca·e1).
    pub gamma1_per_rad2_s2: f64,
    /// Γ2 > 0: adaptation gain of θ̂2 (θ̂̇2 = Γ2·e1).
    pub gamma2_per_s2: f64,
    /// θ1min > 0: lowest possible stiffness (times the ratio uncertainty).
    pub theta1_min_nm_per_rad: f64,
    /// θ1max.
    pub theta1_max_nm_per_rad: f64,
    /// θ2min: lowest constant torque offset, the constant part of
    /// −k·(q_e − q_origin) + d (≈ the torque read at reset; see the module docs).
    pub theta2_min_nm: f64,
    /// θ2max.
    pub theta2_max_nm: f64,
    /// Initial θ̂1 (inside its bounds).
    pub theta1_init_nm_per_rad: f64,
    /// Initial θ̂2 (inside its bounds; replaced at reset when `bumpless_start`).
    pub theta2_init_nm: f64,
    /// At reset, set θ̂2 = the present torque (clamped to its bounds) so that
    /// `q_c` starts at the present angle when the target equals the present
    /// torque. Default true.
    #[serde(default = "yes")]
    pub bumpless_start: bool,
    /// Optional lower clamp of `q_c` (absolute reducer output angle).
    #[serde(default)]
    pub q_c_min_rad: Option<f64>,
    /// Optional upper clamp of `q_c`.
    #[serde(default)]
    pub q_c_max_rad: Option<f64>,
}

impl ArcConfig {
    /// Check every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), ConfigError> {
        error::positive("k1_per_s", self.k1_per_s)?;
        error::positive("epsilon1_nm2_s", self.epsilon1_nm2_s)?;
        error::non_negative("delta_nm", self.delta_nm)?;
        error::positive("gamma1_per_rad2_s2", self.gamma1_per_rad2_s2)?;
        error::positive("gamma2_per_s2", self.gamma2_per_s2)?;
        error::positive("theta1_min_nm_per_rad", self.theta1_min_nm_per_rad)?;
        error::range(
            "theta1_min_nm_per_rad",
            self.theta1_min_nm_per_rad,
            "theta1_max_nm_per_rad",
            self.theta1_max_nm_per_rad,
        )?;
        error::range(
            "theta2_min_nm",
            self.theta2_min_nm,
            "theta2_max_nm",
            self.theta2_max_nm,
        )?;
        inside(
            "theta1_init_nm_per_rad",
            self.theta1_init_nm_per_rad,
            self.theta1_min_nm_per_rad,
            self.theta1_max_nm_per_rad,
        )?;
        inside(
            "theta2_init_nm",
            self.theta2_init_nm,
            self.theta2_min_nm,
            self.theta2_max_nm,
        )?;
        match (self.q_c_min_rad, self.q_c_max_rad) {
            (Some(lo), Some(hi)) => error::range("q_c_min_rad", lo, "q_c_max_rad", hi)?,
            (Some(lo), None) => {
                error::finite("q_c_min_rad", lo)?;
            }
            (None, Some(hi)) => {
                error::finite("q_c_max_rad", hi)?;
            }
            (None, None) => {}
        }
        Ok(())
    }

    /// `θmin = [θ1min, θ2min]`.
    pub fn theta_min(&self) -> [f64; 2] {
        [self.theta1_min_nm_per_rad, self.theta2_min_nm]
    }

    /// `θmax = [θ1max, θ2max]`.
    pub fn theta_max(&self) -> [f64; 2] {
        [self.theta1_max_nm_per_rad, self.theta2_max_nm]
    }
}

fn inside(field: &'static str, value: f64, min: f64, max: f64) -> Result<(), ConfigError> {
    error::finite(field, value)?;
    if (min..=max).contains(&value) {
        Ok(())
    } else {
        Err(ConfigError::InitOutsideBounds {
            field,
            value,
            min,
            max,
        })
    }
}

/// The projection operator of eq. 26, applied component-wise: a rate that
/// would push `theta_hat[i]` further out of `[min[i], max[i]]` once it is on
/// (or beyond) the bound becomes zero; any other rate passes unchanged.
pub fn project(theta_hat: [f64; 2], rate: [f64; 2], min: [f64; 2], max: [f64; 2]) -> [f64; 2] {
    let mut out = rate;
    for i in 0..2 {
        if (theta_hat[i] >= max[i] && rate[i] > 0.0) || (theta_hat[i] <= min[i] && rate[i] < 0.0) {
            out[i] = 0.0;
        }
    }
    out
}

/// Everything the ARC computed in its last step, for plotting and recording.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ArcInternals {
    /// θ̂1 after the step.
    pub theta1_hat_nm_per_rad: f64,
    /// θ̂2 after the step.
    pub theta2_hat_nm: f64,
    /// e1 = ∫(T − T_d) dt.
    pub e1_nm_s: f64,
    /// Measured torque T used in the step.
    pub torque_nm: f64,
    /// Target torque T_d.
    pub torque_target_nm: f64,
    /// T − T_d.
    pub torque_error_nm: f64,
    /// Model compensation q_ca.
    pub q_ca_rad: f64,
    /// Robust feedback q_cs (includes q_csn).
    pub q_cs_rad: f64,
    /// Nonlinear robust part q_csn.
    pub q_csn_rad: f64,
    /// The angle `q_ca`, `q_cs`, `q_csn` are measured from (the reducer-output
    /// angle at the last reset).
    pub angle_origin_rad: f64,
    /// h = ‖φ‖·‖θmax − θmin‖ + δ.
    pub h_nm: f64,
    /// Total feedback gain `k1/θ1min + h²/(4·ε1·θ1min)` (q_cs = −K·e1).
    pub feedback_gain_rad_per_nm_s: f64,
    /// The absolute reference angle `q_origin + q_ca + q_cs` (after the
    /// optional clamp).
    pub q_c_rad: f64,
    /// q_c was clamped by `q_c_min_rad` / `q_c_max_rad`.
    pub saturated: bool,
}

/// The ARC upper controller: torque in, reducer-output angle reference out.
#[derive(Debug, Clone)]
pub struct ArcController {
    config: ArcConfig,
    theta_hat: [f64; 2],
    e1_nm_s: f64,
    theta_range_norm: f64,
    origin_rad: f64,
    /// +1 clamped high, −1 clamped low, 0 free (previous step).
    clamp_side: i8,
    last: ArcInternals,
}

impl ArcController {
    /// The load torque its model gives at the absolute reducer-output angle
    /// `angle_rad`: `θ̂1·(angle − q_origin) + θ̂2`, N·m. At `q_ca` this is
    /// the target; the chain sends it at the observer's angle as the torque
    /// feed-forward of the device's position loop.
    pub fn model_torque_nm(&self, angle_rad: f64) -> f64 {
        self.theta_hat[0] * (angle_rad - self.origin_rad) + self.theta_hat[1]
    }

    /// An ARC with these gains, θ̂ at its initial values, e1 = 0.
    pub fn new(config: ArcConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        let mut arc = ArcController {
            config,
            theta_hat: [config.theta1_init_nm_per_rad, config.theta2_init_nm],
            e1_nm_s: 0.0,
            theta_range_norm: 0.0,
            origin_rad: 0.0,
            clamp_side: 0,
            last: ArcInternals::default(),
        };
        arc.update_range_norm();
        arc.last.theta1_hat_nm_per_rad = arc.theta_hat[0];
        arc.last.theta2_hat_nm = arc.theta_hat[1];
        Ok(arc)
    }

    fn update_range_norm(&mut self) {
        let lo = self.config.theta_min();
        let hi = self.config.theta_max();
        self.theta_range_norm = libm::hypot(hi[0] - lo[0], hi[1] - lo[1]);
    }

    fn clamp_theta(&mut self) {
        let lo = self.config.theta_min();
        let hi = self.config.theta_max();
        for i in 0..2 {
            // `max` then `min` also maps a NaN to the lower bound.
            self.theta_hat[i] = self.theta_hat[i].max(lo[i]).min(hi[i]);
        }
    }

    /// The gains and bounds in use.
    pub fn config(&self) -> &ArcConfig {
        &self.config
    }

    /// Change gains and bounds, keeping e1 and θ̂ (θ̂ is clamped into the new
    /// bounds).
    pub fn set_config(&mut self, config: ArcConfig) -> Result<(), ConfigError> {
        config.validate()?;
        self.config = config;
        self.update_range_norm();
        self.clamp_theta();
        Ok(())
    }

    /// Start over: e1 = 0, θ̂ = initial values, the angle origin at
    /// `motor_angle_rad`; with `bumpless_start`, θ̂2 = `torque_nm` (clamped to
    /// its bounds) so that `q_c` starts at `motor_angle_rad` when `T_d` equals
    /// `torque_nm`.
    pub fn reset(&mut self, torque_nm: f64, motor_angle_rad: f64) {
        let c = self.config;
        self.origin_rad = if motor_angle_rad.is_finite() {
            motor_angle_rad
        } else {
            0.0
        };
        self.theta_hat = [c.theta1_init_nm_per_rad, c.theta2_init_nm];
        if c.bumpless_start && torque_nm.is_finite() {
            self.theta_hat[1] = torque_nm;
        }
        self.clamp_theta();
        self.e1_nm_s = 0.0;
        self.clamp_side = 0;
        let q_ca = (torque_nm - self.theta_hat[1]) / self.theta_hat[0];
        let q_ca = if q_ca.is_finite() { q_ca } else { 0.0 };
        self.last = ArcInternals {
            theta1_hat_nm_per_rad: self.theta_hat[0],
            theta2_hat_nm: self.theta_hat[1],
            torque_nm,
            torque_target_nm: torque_nm,
            q_ca_rad: q_ca,
            angle_origin_rad: self.origin_rad,
            q_c_rad: self.origin_rad + q_ca,
            ..ArcInternals::default()
        };
    }

    /// The angle origin (reducer-output angle at the last reset).
    pub fn angle_origin_rad(&self) -> f64 {
        self.origin_rad
    }

    /// θ̂ = [θ̂1, θ̂2].
    pub fn theta_hat(&self) -> [f64; 2] {
        self.theta_hat
    }

    /// e1 = ∫(T − T_d) dt.
    pub fn e1_nm_s(&self) -> f64 {
        self.e1_nm_s
    }

    /// One step: measured torque `torque_nm`, target `torque_target_nm`, step
    /// `dt_s`; returns `q_c` (rad). Non-finite inputs or a `dt_s` that is not a
    /// positive finite number leave the state unchanged and return the last `q_c`.
    pub fn step(&mut self, torque_nm: f64, torque_target_nm: f64, dt_s: f64) -> f64 {
        if !torque_nm.is_finite()
            || !torque_target_nm.is_finite()
            || !dt_s.is_finite()
            || dt_s <= 0.0
        {
            return self.last.q_c_rad;
        }
        let c = self.config;
        let torque_error_nm = torque_nm - torque_target_nm;
        // 1. Torque-error integral, with conditional integration while clamped:
        //    q_cs = −K·e1, so a falling e1 raises q_c.
        let pushes_further = (self.clamp_side > 0 && torque_error_nm < 0.0)
            || (self.clamp_side < 0 && torque_error_nm > 0.0);
        if !pushes_further {
            let e1 = self.e1_nm_s + torque_error_nm * dt_s;
            if e1.is_finite() {
                self.e1_nm_s = e1;
            }
        }
        let e1 = self.e1_nm_s;
        // 2. Control law.
        let [theta1, theta2] = self.theta_hat;
        let q_ca = (torque_target_nm - theta2) / theta1;
        let phi = [q_ca, 1.0];
        let h = libm::hypot(phi[0], phi[1]) * self.theta_range_norm + c.delta_nm;
        let theta1_min = c.theta1_min_nm_per_rad;
        let nonlinear_gain = h * h / (4.0 * c.epsilon1_nm2_s * theta1_min);
        let q_csn = -nonlinear_gain * e1;
        let q_cs = -(c.k1_per_s / theta1_min) * e1 + q_csn;
        let mut q_c = self.origin_rad + q_ca + q_cs;
        let mut side = 0;
        if let Some(hi) = c.q_c_max_rad
            && q_c > hi
        {
            q_c = hi;
            side = 1;
        }
        if let Some(lo) = c.q_c_min_rad
            && q_c < lo
        {
            q_c = lo;
            side = -1;
        }
        self.clamp_side = side;
        // 3. Adaptation θ̂̇ = Proj(Γ·φ·e1), then clamp after the discrete step.
        if side == 0 {
            let rate = [
                c.gamma1_per_rad2_s2 * phi[0] * e1,
                c.gamma2_per_s2 * phi[1] * e1,
            ];
            let rate = project(self.theta_hat, rate, c.theta_min(), c.theta_max());
            self.theta_hat[0] += rate[0] * dt_s;
            self.theta_hat[1] += rate[1] * dt_s;
            self.clamp_theta();
        }
        self.last = ArcInternals {
            theta1_hat_nm_per_rad: self.theta_hat[0],
            theta2_hat_nm: self.theta_hat[1],
            e1_nm_s: e1,
            torque_nm,
            torque_target_nm,
            torque_error_nm,
            q_ca_rad: q_ca,
            q_cs_rad: q_cs,
            q_csn_rad: q_csn,
            angle_origin_rad: self.origin_rad,
            h_nm: h,
            feedback_gain_rad_per_nm_s: c.k1_per_s / theta1_min + nonlinear_gain,
            q_c_rad: q_c,
            saturated: side != 0,
        };
        q_c
    }

    /// Internals of the last step.
    pub fn internals(&self) -> ArcInternals {
        self.last
    }
}
