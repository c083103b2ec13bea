//! The device's lower servo loops and its velocity estimator.

use loadrig_proto::ServoGains;

/// Second-order tracking observer (a type-2 PLL) estimating angle and
/// velocity from a quantized encoder angle.
///
/// ```text
/// e = θ_meas − θ̂;   θ̂ += dt·(ω̂ + 2ζω_n·e);   ω̂ += dt·ω_n²·e
/// ```
/// With ζ = 1 both poles sit at −ω_n; stable for ω_n·dt < 1 (checked by
/// [`TrackingObserver::new`]).
#[derive(Debug, Clone, Copy)]
pub struct TrackingObserver {
    angle_rad: f32,
    velocity_rad_s: f32,
    k1_per_s: f32,
    k2_per_s2: f32,
    initialised: bool,
}

impl TrackingObserver {
    /// Observer with bandwidth `bandwidth_hz`, run every `dt_s`.
    /// The bandwidth is clamped so that ω_n·dt ≤ 0.5.
    pub fn new(bandwidth_hz: f32, dt_s: f32) -> Self {
        let omega = (2.0 * core::f32::consts::PI * bandwidth_hz).min(0.5 / dt_s);
        Self {
            angle_rad: 0.0,
            velocity_rad_s: 0.0,
            k1_per_s: 2.0 * omega,
            k2_per_s2: omega * omega,
            initialised: false,
        }
    }

    /// Feed one measurement; returns the velocity estimate.
    pub fn update(&mut self, measured_rad: f32, dt_s: f32) -> f32 {
        if !self.initialised {
            self.angle_rad = measured_rad;
            self.velocity_rad_s = 0.0;
            self.initialised = true;
            return 0.0;
        }
        let e = measured_rad - self.angle_rad;
        self.angle_rad += dt_s * (self.velocity_rad_s + self.k1_per_s * e);
        self.velocity_rad_s += dt_s * self.k2_per_s2 * e;
        self.velocity_rad_s
    }

    /// The latest velocity estimate, rad/s (0 before the first measurement).
    pub fn velocity_rad_s(&self) -> f32 {
        self.velocity_rad_s
    }
}

/// Position -> velocity -> torque cascade of the device.
///
/// ```text
/// v_ref = v_ff + Kp·(θ_ref − θ)              (position mode)
/// τ     = J_ff·a_ff + Kv·(v_ref − ω) + Ki·∫(v_ref − ω) dt
/// ```
/// The integrator stops integrating while the output is saturated in the
/// direction of the error (conditional integration anti-windup).
#[derive(Debug, Clone, Copy)]
pub struct ServoLoops {
    /// Gains in use (the host may replace them with `SetServoGains`).
    pub gains: ServoGains,
    integral_nm: f32,
}

impl ServoLoops {
    /// The loops with `gains`, the integrator at 0.
    pub fn new(gains: ServoGains) -> Self {
        Self {
            gains,
            integral_nm: 0.0,
        }
    }

    /// Forget the integrator (on enable and on mode change).
    pub fn reset(&mut self) {
        self.integral_nm = 0.0;
    }

    /// Start the integrator at `torque_nm`, so that the velocity loop takes
    /// over from a torque command without a jump.
    pub fn preload(&mut self, torque_nm: f32, limit_nm: f32) {
        self.integral_nm = torque_nm.clamp(-limit_nm, limit_nm);
    }

    /// The velocity loop's integrator, N·m.
    pub fn integral_nm(&self) -> f32 {
        self.integral_nm
    }

    /// Velocity reference of the position loop.
    pub fn position(&self, angle_ref_rad: f32, velocity_ff_rad_s: f32, angle_rad: f32) -> f32 {
        velocity_ff_rad_s + self.gains.pos_kp_per_s * (angle_ref_rad - angle_rad)
    }

    /// Torque command of the velocity loop, limited to ±`limit_nm`.
    pub fn velocity(
        &mut self,
        velocity_ref_rad_s: f32,
        accel_ff_rad_s2: f32,
        velocity_rad_s: f32,
        limit_nm: f32,
        dt_s: f32,
    ) -> f32 {
        let e = velocity_ref_rad_s - velocity_rad_s;
        let unsat = self.gains.inertia_ff_kg_m2 * accel_ff_rad_s2
            + self.gains.vel_kp_nm_s_per_rad * e
            + self.integral_nm;
        let out = unsat.clamp(-limit_nm, limit_nm);
        let saturated_same_way = (unsat > limit_nm && e > 0.0) || (unsat < -limit_nm && e < 0.0);
        if !saturated_same_way {
            self.integral_nm += self.gains.vel_ki_nm_per_rad * e * dt_s;
            self.integral_nm = self.integral_nm.clamp(-limit_nm, limit_nm);
        }
        out
    }
}
