//! Stiffness, backlash and hysteresis from a slow torque ramp with the
//! loaded shaft held.
//!
//! The twist is the reducer output's angle minus the shaft's. On the HT04
//! the output angle comes back in 16 bits over ±95.5 rad: one level is
//! 2.9 mrad, about 4 N·m of twist on a 1.5 kN·m/rad shaft, so a ramp to
//! ±15 N·m crosses only three or four levels per direction. Regressing the
//! torque on the quantized twist would be badly biased (errors in the
//! regressor). Instead, the instants at which the reported level changes
//! are used: there the true angle equals a known level boundary exactly,
//! and the torque read at that instant is a clean point of the
//! torque-twist line. The MIT protocol truncates (`float_to_uint` casts),
//! so a reported level `L` means `L ≤ angle < L + step`: a change between
//! two levels happens when the angle is at the higher one.

use serde::Serialize;

use crate::stats::{Estimate, FitError, linear_fit, mean_std};

/// One sample of the ramp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RampSample {
    /// Sample time, s.
    pub time_s: f64,
    /// Reducer-output angle as reported (quantized), rad.
    pub motor_angle_rad: f64,
    /// Loaded shaft angle, rad (held: constant up to its own quantization).
    pub shaft_angle_rad: f64,
    /// Transducer reading, N·m.
    pub torque_nm: f64,
    /// The torque commanded to the motor, N·m.
    pub command_nm: f64,
}

/// One level change of the reported twist.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Crossing {
    /// When the level changed: midway between the two samples, s.
    pub time_s: f64,
    /// The level boundary: the true twist at this instant, rad.
    pub twist_rad: f64,
    /// Transducer torque at the instant (local line fit in time), N·m.
    pub torque_nm: f64,
    /// Commanded torque at the instant, N·m.
    pub command_nm: f64,
    /// Whether |twist| was growing (loading) or shrinking (unloading).
    pub loading: bool,
}

/// The fitted torque-twist characteristic.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SpringFit {
    /// Stiffness `k` of the flanks (torque over twist), N·m/rad.
    pub stiffness_nm_per_rad: Estimate,
    /// Full play between the two contact points (the dead band's width), rad.
    pub backlash_rad: Estimate,
    /// Twist at which the positive and negative flanks meet the shaft, rad.
    pub contact_positive_rad: Estimate,
    /// The same for the negative flank, rad.
    pub contact_negative_rad: Estimate,
    /// Mean gap between the commanded torque on loading and on unloading at
    /// the same twist (friction and damping of the drive side), N·m.
    pub hysteresis_nm: Option<Estimate>,
    /// RMS of the torque residuals about the fitted flanks, N·m.
    pub residual_rms_nm: f64,
    /// Every level change found, those near the dead band (left out of
    /// the fit) included.
    pub crossings: Vec<Crossing>,
}

/// A value at `i` from a straight line through the samples within `half`
/// samples of the level change between `i − 1` and `i`, evaluated at the
/// midpoint of the two.
fn local_value(samples: &[RampSample], i: usize, half: usize, f: fn(&RampSample) -> f64) -> f64 {
    let lo = i.saturating_sub(half);
    let hi = (i + half).min(samples.len());
    let t0 = 0.5 * (samples[i - 1].time_s + samples[i].time_s);
    let pts = &samples[lo..hi];
    let n = pts.len() as f64;
    let mt = pts.iter().map(|s| s.time_s - t0).sum::<f64>() / n;
    let my = pts.iter().map(f).sum::<f64>() / n;
    let sxx = pts
        .iter()
        .map(|s| (s.time_s - t0 - mt).powi(2))
        .sum::<f64>();
    let sxy = pts
        .iter()
        .map(|s| (s.time_s - t0 - mt) * (f(s) - my))
        .sum::<f64>();
    let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
    my - slope * mt
}

/// Fit the ramp. `min_torque_nm`: crossings with a smaller |torque| are in
/// or near the dead band and left out of the flanks' fit.
/// `angle_resolution_rad`: the step of the encoder behind the reported
/// angle (the HT04's rotor encoder at the output: 2π / (16384 · 6)), 0 if
/// the reported levels are the encoder's own.
pub fn spring_fit(
    samples: &[RampSample],
    min_torque_nm: f64,
    angle_resolution_rad: f64,
) -> Result<SpringFit, FitError> {
    // The drive side sticks and slips under a slow ramp (dry friction), so
    // the torque moves in small jumps and the level changes happen during
    // the slips: only the samples right at the change say what the torque
    // was then.
    const HALF: usize = 2;
    let samples: Vec<RampSample> = samples
        .iter()
        .copied()
        .filter(|s| {
            s.time_s.is_finite()
                && s.motor_angle_rad.is_finite()
                && s.shaft_angle_rad.is_finite()
                && s.torque_nm.is_finite()
                && s.command_nm.is_finite()
        })
        .collect();
    let mut crossings = Vec::new();
    for i in 1..samples.len() {
        let (a, b) = (samples[i - 1], samples[i]);
        // A change of the shaft's own level would move the twist by an
        // unknown amount within the step: not a clean boundary.
        if a.shaft_angle_rad != b.shaft_angle_rad || a.motor_angle_rad == b.motor_angle_rad {
            continue;
        }
        let twist = a.motor_angle_rad.max(b.motor_angle_rad) - b.shaft_angle_rad;
        let growing = b.motor_angle_rad > a.motor_angle_rad;
        let torque = local_value(&samples, i, HALF, |s| s.torque_nm);
        crossings.push(Crossing {
            time_s: 0.5 * (a.time_s + b.time_s),
            twist_rad: twist,
            torque_nm: torque,
            command_nm: local_value(&samples, i, HALF, |s| s.command_nm),
            loading: growing == (torque > 0.0),
        });
    }
    // One point per level boundary and flank: every crossing of a boundary
    // shares its error (below), so they are averaged first.
    let mut groups: Vec<(f64, bool, Vec<f64>)> = Vec::new();
    for c in &crossings {
        let positive = if c.torque_nm >= min_torque_nm {
            true
        } else if c.torque_nm <= -min_torque_nm {
            false
        } else {
            continue;
        };
        match groups
            .iter_mut()
            .find(|g| g.1 == positive && (g.0 - c.twist_rad).abs() < 1e-9)
        {
            Some(g) => g.2.push(c.torque_nm),
            None => groups.push((c.twist_rad, positive, vec![c.torque_nm])),
        }
    }
    let pos = groups.iter().filter(|g| g.1).count();
    let neg = groups.len() - pos;
    if pos < 2 || neg < 2 {
        return Err(FitError::TooFew {
            what: "stiffness (level boundaries crossed on each flank)",
            needed: 2,
            got: pos.min(neg),
        });
    }
    let rows: Vec<Vec<f64>> = groups
        .iter()
        .map(|g| {
            vec![
                g.0,
                if g.1 { 1.0 } else { 0.0 },
                if g.1 { 0.0 } else { 1.0 },
            ]
        })
        .collect();
    let y: Vec<f64> = groups
        .iter()
        .map(|g| g.2.iter().sum::<f64>() / g.2.len() as f64)
        .collect();
    // A first pass for the slope, to turn the angle's hidden resolution
    // into torque.
    let first = linear_fit("stiffness", &rows, &y, None)?;
    // The reported level is itself derived from a finer encoder: a level
    // changes at the first encoder count past the boundary, up to one count
    // late, the same for every crossing of that boundary. Uniform within a
    // count: σ = step/√12 of twist per point, plus the torque's own noise
    // (the reading's spread between crossings, at least 0.005 N·m).
    let sigma: Vec<f64> = groups
        .iter()
        .map(|g| {
            let (_, sd) = mean_std(&g.2);
            let spread = sd / (g.2.len() as f64).sqrt();
            let enc = first.params[0].abs() * angle_resolution_rad / 12f64.sqrt();
            (spread.max(0.005).powi(2) + enc.powi(2)).sqrt()
        })
        .collect();
    let fit = linear_fit("stiffness", &rows, &y, Some(&sigma))?;
    let (k, cp, cn) = (fit.params[0], fit.params[1], fit.params[2]);
    if k <= 0.0 {
        return Err(FitError::Degenerate {
            what: "stiffness",
            why: "the torque does not rise with the twist: check the transducer's sign",
        });
    }
    // Contacts x± = −c±/k, backlash = (c− − c+)/k, by linear propagation of
    // the parameters' covariance.
    let cov = &fit.covariance;
    let var = |g: [f64; 3]| {
        let mut v = 0.0;
        for i in 0..3 {
            for j in 0..3 {
                v += g[i] * cov[(i, j)] * g[j];
            }
        }
        v.max(0.0).sqrt()
    };
    let xp = -cp / k;
    let xn = -cn / k;
    let backlash = (cn - cp) / k;
    let hysteresis = hysteresis(&crossings, min_torque_nm);
    Ok(SpringFit {
        stiffness_nm_per_rad: fit.estimate(0),
        backlash_rad: Estimate::new(backlash, var([-(cn - cp) / (k * k), -1.0 / k, 1.0 / k])),
        contact_positive_rad: Estimate::new(xp, var([cp / (k * k), -1.0 / k, 0.0])),
        contact_negative_rad: Estimate::new(xn, var([cn / (k * k), 0.0, -1.0 / k])),
        hysteresis_nm: hysteresis,
        residual_rms_nm: fit.residual_rms,
        crossings,
    })
}

/// Gap of the commanded torque between loading and unloading, per level
/// boundary crossed both ways.
fn hysteresis(crossings: &[Crossing], min_torque_nm: f64) -> Option<Estimate> {
    let mut gaps = Vec::new();
    for c in crossings
        .iter()
        .filter(|c| c.loading && c.torque_nm.abs() >= min_torque_nm)
    {
        let back = crossings.iter().find(|d| {
            !d.loading && d.time_s > c.time_s && (d.twist_rad - c.twist_rad).abs() < 1e-9
        });
        if let Some(d) = back {
            gaps.push((c.command_nm - d.command_nm).abs());
        }
    }
    if gaps.len() < 2 {
        return None;
    }
    let (m, s) = mean_std(&gaps);
    Some(Estimate::new(m, s / (gaps.len() as f64).sqrt()))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A synthetic ramp through a spring with a dead band, the output angle
    /// truncated to the MIT protocol's 16-bit levels.
    fn ramp(k: f64, backlash: f64, friction: f64) -> Vec<RampSample> {
        let step = 191.0 / 65535.0;
        let quant = |x: f64| ((x + 95.5) / step).floor() * step - 95.5;
        let shaft = 0.3;
        let mut out = Vec::new();
        let legs: [(f64, f64); 3] = [(0.0, 15.0), (15.0, -15.0), (-15.0, 0.0)];
        let mut t = 0.0;
        for (a, b) in legs {
            let n = (b - a).abs() as usize * 500;
            for i in 0..n {
                let torque: f64 = a + (b - a) * i as f64 / n as f64;
                let dir = (b - a).signum();
                let twist = if torque > 0.0 {
                    backlash / 2.0 + torque / k
                } else if torque < 0.0 {
                    -backlash / 2.0 + torque / k
                } else {
                    0.0
                };
                out.push(RampSample {
                    time_s: t,
                    motor_angle_rad: quant(shaft + twist),
                    shaft_angle_rad: shaft,
                    torque_nm: torque + 0.003 * ((i * 7919) % 13) as f64 / 13.0,
                    command_nm: torque + friction * dir,
                });
                t += 1e-3;
            }
        }
        out
    }

    #[test]
    fn recovers_stiffness_backlash_and_hysteresis() {
        let s = ramp(1500.0, 0.0058, 0.2);
        let f = spring_fit(&s, 1.0, 0.0).unwrap();
        assert!(
            f.stiffness_nm_per_rad.relative_error(1500.0) < 0.01,
            "{f:?}"
        );
        assert!(f.backlash_rad.relative_error(0.0058) < 0.05, "{f:?}");
        let h = f.hysteresis_nm.unwrap();
        assert!((h.value - 0.4).abs() < 0.02, "{h:?}");
    }

    #[test]
    fn no_crossings_is_an_error() {
        let flat: Vec<RampSample> = (0..100)
            .map(|i| RampSample {
                time_s: i as f64 * 1e-3,
                motor_angle_rad: 0.0,
                shaft_angle_rad: 0.0,
                torque_nm: 1.0,
                command_nm: 1.0,
            })
            .collect();
        assert!(spring_fit(&flat, 0.5, 0.0).is_err());
        assert!(spring_fit(&[], 0.5, 0.0).is_err());
    }
}
