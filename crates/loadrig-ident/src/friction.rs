//! Coulomb and viscous friction from constant-velocity runs; stiction from
//! breakaways.

use serde::Serialize;

use crate::stats::{Estimate, FitError, linear_fit, mean_std};

/// The mean drive torque held at one constant velocity.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrictionPoint {
    /// The velocity held, rad/s, signed (0 or non-finite: left out of the fit).
    pub velocity_rad_s: f64,
    /// Mean drive torque at it, N·m, with its standard error.
    pub torque_nm: Estimate,
}

/// `τ = τ_c·sign(v) + b·v + τ_0`, and the breakaway.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FrictionFit {
    /// Coulomb friction `τ_c`, N·m.
    pub coulomb_nm: Estimate,
    /// Viscous coefficient `b`, N·m·s/rad.
    pub viscous_nm_s_per_rad: Estimate,
    /// A direction-independent torque (an offset of the torque reading), N·m.
    pub offset_nm: Estimate,
    /// Breakaway torque from rest (mean of |breakaway| over the trials).
    pub stiction_nm: Option<Estimate>,
    /// The points fitted (finite, nonzero velocity and finite torque).
    pub points: Vec<FrictionPoint>,
    /// The breakaways used, |N·m| (the finite ones, as magnitudes).
    pub breakaways_nm: Vec<f64>,
}

/// Fit the constant-velocity points (both directions needed) and combine
/// the breakaways (`breakaway_std_nm`: the uncertainty of one detection,
/// e.g. the torque added by the ramp while the motion was being detected).
pub fn friction_fit(
    points: &[FrictionPoint],
    breakaways_nm: &[f64],
    breakaway_std_nm: f64,
) -> Result<FrictionFit, FitError> {
    let points: Vec<FrictionPoint> = points
        .iter()
        .copied()
        .filter(|p| p.velocity_rad_s.is_finite() && p.velocity_rad_s != 0.0)
        .filter(|p| p.torque_nm.value.is_finite() && p.torque_nm.std.is_finite())
        .collect();
    let (pos, neg) = (
        points.iter().filter(|p| p.velocity_rad_s > 0.0).count(),
        points.iter().filter(|p| p.velocity_rad_s < 0.0).count(),
    );
    if pos < 2 || neg < 2 {
        return Err(FitError::TooFew {
            what: "friction (speeds per direction)",
            needed: 2,
            got: pos.min(neg),
        });
    }
    let rows: Vec<Vec<f64>> = points
        .iter()
        .map(|p| vec![p.velocity_rad_s.signum(), p.velocity_rad_s, 1.0])
        .collect();
    let y: Vec<f64> = points.iter().map(|p| p.torque_nm.value).collect();
    // A floor on the points' errors: a block mean can come out with an
    // implausibly small spread on a quantized reading.
    let sigma: Vec<f64> = points.iter().map(|p| p.torque_nm.std.max(1e-4)).collect();
    let fit = linear_fit("friction", &rows, &y, Some(&sigma))?;
    let b: Vec<f64> = breakaways_nm
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .map(f64::abs)
        .collect();
    let stiction = (!b.is_empty()).then(|| {
        let n = b.len() as f64;
        let (m, spread) = mean_std(&b);
        // The trials' spread (both directions pooled: an asymmetric drive
        // shows up here) and the detection's own uncertainty.
        Estimate::new(m, (spread.powi(2) / n + breakaway_std_nm.powi(2)).sqrt())
    });
    Ok(FrictionFit {
        coulomb_nm: fit.estimate(0),
        viscous_nm_s_per_rad: fit.estimate(1),
        offset_nm: fit.estimate(2),
        stiction_nm: stiction,
        points,
        breakaways_nm: b,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_coulomb_and_viscous() {
        let pts: Vec<FrictionPoint> = [-8.0, -4.0, -2.0, -1.0, 1.0, 2.0, 4.0, 8.0]
            .iter()
            .enumerate()
            .map(|(i, &v): (usize, &f64)| FrictionPoint {
                velocity_rad_s: v,
                torque_nm: Estimate::new(
                    0.22 * v.signum() + 0.0105 * v + if i % 2 == 0 { 0.002 } else { -0.002 },
                    0.002,
                ),
            })
            .collect();
        let f = friction_fit(&pts, &[0.31, -0.29, 0.30], 0.005).unwrap();
        assert!(f.coulomb_nm.covers(0.22, 3.0), "{f:?}");
        assert!(f.viscous_nm_s_per_rad.covers(0.0105, 3.0), "{f:?}");
        assert!(f.offset_nm.covers(0.0, 3.0), "{f:?}");
        let s = f.stiction_nm.unwrap();
        assert!((s.value - 0.30).abs() < 1e-12 && s.std >= 0.005, "{s:?}");
    }

    #[test]
    fn one_direction_is_not_enough() {
        let pts: Vec<FrictionPoint> = [1.0, 2.0, 4.0]
            .iter()
            .map(|&v| FrictionPoint {
                velocity_rad_s: v,
                torque_nm: Estimate::new(0.2, 0.01),
            })
            .collect();
        assert!(friction_fit(&pts, &[], 0.0).is_err());
    }
}
