//! Inertia from pushes at constant torque.
//!
//! Each push holds a constant drive torque `τ` on a body that is already
//! moving (or has just broken away) in the push's direction, and samples
//! the angle it moves through. A quadratic fit of each push's angle gives
//! its acceleration `a` and its mean velocity `ω`; across pushes at two or
//! more torque levels and both directions
//!
//! ```text
//! d·τ − b·|ω| = J·|a| + τ_c + d·τ_0          (d = ±1, the push's direction)
//! ```
//!
//! is a linear least-squares problem in the inertia `J`, the Coulomb
//! friction `τ_c` and an offset of the torque reading `τ_0`, with the viscous
//! coefficient `b` given (from the constant-velocity runs). Coulomb friction
//! cancels between torque levels, so `J` does not rest on it.

use serde::Serialize;

use crate::stats::{Estimate, FitError, linear_fit};

/// One push: the drive torque held (signed, N·m, e.g. the mean of the
/// reported torque over the window) and the angle `(t_s, angle_rad)`
/// sampled while it was held.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Push {
    /// Drive torque held, N·m; its sign is the push's direction.
    pub torque_nm: f64,
    /// `(t_s, angle_rad)` while it was held, s and rad; at least
    /// [`MIN_PUSH_SAMPLES`] finite ones for the push to be used.
    pub samples: Vec<(f64, f64)>,
}

/// The fit of one push's angle: `θ ≈ θ̄ + ω·(t − t̄) + a·(t − t̄)²/2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct PushMotion {
    /// The push's drive torque, N·m, signed.
    pub torque_nm: f64,
    /// Fitted angular acceleration `a`, rad/s².
    pub acceleration_rad_s2: f64,
    /// Velocity at the middle of the window.
    pub velocity_rad_s: f64,
    /// Finite samples the fit used.
    pub samples: usize,
}

/// `J` with the friction that came with it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InertiaFit {
    /// Inertia `J`, kg·m².
    pub inertia_kg_m2: Estimate,
    /// Coulomb friction `τ_c` during the pushes, N·m.
    pub coulomb_nm: Estimate,
    /// Offset `τ_0` of the torque reading, N·m.
    pub offset_nm: Estimate,
    /// The pushes used (long enough, finite, accelerating with the torque).
    pub pushes: Vec<PushMotion>,
}

/// Fewest samples of a push's window (at 1 kHz, 20 ms).
pub const MIN_PUSH_SAMPLES: usize = 20;

/// Fit each push, then the inertia (see the module doc). Pushes whose
/// window is too short, whose samples are not finite, or which did not
/// accelerate in the torque's direction are left out; fewer than four left,
/// or torques within a tenth of each other, is an error.
pub fn inertia_fit(pushes: &[Push], viscous_nm_s_per_rad: f64) -> Result<InertiaFit, FitError> {
    const WHAT: &str = "inertia";
    if !viscous_nm_s_per_rad.is_finite() {
        return Err(FitError::Degenerate {
            what: WHAT,
            why: "the viscous coefficient is not finite",
        });
    }
    let motions: Vec<PushMotion> = pushes
        .iter()
        .filter_map(push_motion)
        .filter(|m| m.acceleration_rad_s2 * m.torque_nm > 0.0)
        .collect();
    if motions.len() < 4 {
        return Err(FitError::TooFew {
            what: WHAT,
            needed: 4,
            got: motions.len(),
        });
    }
    // Coulomb friction and the inertia separate only between torque
    // levels: the smallest and largest |τ| must differ by a tenth.
    let (lo, hi) = motions.iter().fold((f64::INFINITY, 0.0f64), |(lo, hi), m| {
        (lo.min(m.torque_nm.abs()), hi.max(m.torque_nm.abs()))
    });
    if hi - lo < 0.1 * hi {
        return Err(FitError::Degenerate {
            what: WHAT,
            why: "the pushes that could be used share one torque level; two are needed",
        });
    }
    let mut rows = Vec::with_capacity(motions.len());
    let mut y = Vec::with_capacity(motions.len());
    for m in &motions {
        let d = m.torque_nm.signum();
        rows.push(vec![m.acceleration_rad_s2.abs(), 1.0, d]);
        y.push(d * m.torque_nm - viscous_nm_s_per_rad * m.velocity_rad_s.abs());
    }
    let fit = linear_fit(WHAT, &rows, &y, None)?;
    let inertia = fit.estimate(0);
    if !(inertia.value > 0.0 && inertia.std.is_finite()) {
        return Err(FitError::Degenerate {
            what: WHAT,
            why: "no positive inertia fits the pushes",
        });
    }
    Ok(InertiaFit {
        inertia_kg_m2: inertia,
        coulomb_nm: fit.estimate(1),
        offset_nm: fit.estimate(2),
        pushes: motions,
    })
}

/// One push's quadratic fit; None when it cannot be made.
fn push_motion(p: &Push) -> Option<PushMotion> {
    let s: Vec<(f64, f64)> = p
        .samples
        .iter()
        .copied()
        .filter(|(t, a)| t.is_finite() && a.is_finite())
        .collect();
    if s.len() < MIN_PUSH_SAMPLES || !p.torque_nm.is_finite() {
        return None;
    }
    let t_mid = s.iter().map(|x| x.0).sum::<f64>() / s.len() as f64;
    let rows: Vec<Vec<f64>> = s
        .iter()
        .map(|&(t, _)| {
            let dt = t - t_mid;
            vec![1.0, dt, 0.5 * dt * dt]
        })
        .collect();
    let y: Vec<f64> = s.iter().map(|x| x.1).collect();
    let f = linear_fit("push", &rows, &y, None).ok()?;
    Some(PushMotion {
        torque_nm: p.torque_nm,
        acceleration_rad_s2: f.params[2],
        velocity_rad_s: f.params[1],
        samples: s.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A push of a body of inertia `j` against Coulomb `c` and viscous `b`
    /// friction from velocity `v0`, the angle quantized to `step` rad.
    fn push(torque: f64, j: f64, c: f64, b: f64, v0: f64, step: f64) -> Push {
        let d = torque.signum();
        let (mut x, mut v) = (0.0f64, v0 * d);
        let dt = 1e-4;
        let mut samples = Vec::new();
        for k in 0..1500 {
            if k % 10 == 0 {
                samples.push((k as f64 * dt, (x / step).floor() * step));
            }
            let a = (torque - c * d - b * v) / j;
            v += a * dt;
            x += v * dt;
        }
        Push {
            torque_nm: torque,
            samples,
        }
    }

    #[test]
    fn recovers_the_inertia_of_a_simulated_body_with_friction_and_a_coarse_encoder() {
        let (j, c, b, step) = (4.6e-3, 0.22, 0.0105, 2.0 * std::f64::consts::PI / 4096.0);
        let pushes: Vec<Push> = [0.37, 0.52, -0.37, -0.52, 0.37, 0.52, -0.37, -0.52]
            .iter()
            .enumerate()
            .map(|(i, &t)| push(t, j, c, b, 0.05 * (1 + i % 3) as f64, step))
            .collect();
        let f = inertia_fit(&pushes, b).unwrap();
        assert!(
            f.inertia_kg_m2.relative_error(j) < 0.02,
            "{:?}",
            f.inertia_kg_m2
        );
        assert!(f.inertia_kg_m2.covers(j, 3.0), "{:?}", f.inertia_kg_m2);
        assert!(
            f.coulomb_nm.covers(c, 3.0) || (f.coulomb_nm.value - c).abs() < 0.01,
            "{:?}",
            f.coulomb_nm
        );
        assert_eq!(f.pushes.len(), 8);
        // Twice the inertia is found as such.
        let heavy: Vec<Push> = [0.37, 0.52, -0.37, -0.52]
            .iter()
            .map(|&t| push(t, 2.0 * j, c, b, 0.05, step))
            .collect();
        let h = inertia_fit(&heavy, b).unwrap();
        assert!(
            h.inertia_kg_m2.relative_error(2.0 * j) < 0.02,
            "{:?}",
            h.inertia_kg_m2
        );
    }

    #[test]
    fn one_torque_level_or_too_few_pushes_is_an_error_not_a_panic() {
        let step = 1e-3;
        let same: Vec<Push> = [0.4, -0.4, 0.4, -0.4, 0.4]
            .iter()
            .map(|&t| push(t, 4e-3, 0.2, 0.01, 0.05, step))
            .collect();
        assert!(matches!(
            inertia_fit(&same, 0.01),
            Err(FitError::Degenerate { .. })
        ));
        assert!(matches!(
            inertia_fit(&same[..3], 0.01),
            Err(FitError::TooFew { .. })
        ));
        let short = Push {
            torque_nm: 0.5,
            samples: vec![(0.0, 0.0); 5],
        };
        let nan = Push {
            torque_nm: f64::NAN,
            samples: vec![(0.0, 0.0); 50],
        };
        assert!(inertia_fit(&[short, nan], 0.01).is_err());
        assert!(inertia_fit(&[], f64::NAN).is_err());
    }
}
