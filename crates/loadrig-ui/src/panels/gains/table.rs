//! The table of editable gains: one row of data per gain (its controller,
//! name, unit, range and scale), and the rules for how a drag steps it and
//! what counts as a large change.

use loadrig_control::{ChainConfig, LowerConfig};
use loadrig_session::gains::ServoGainsToml;

/// The gains being edited: the chain of the mode, and the device servo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// The mode's controller chain (outer loop and lower loop).
    pub chain: ChainConfig,
    /// The device's own position servo (used when the lower loop is the device's).
    pub servo: ServoGainsToml,
}

/// Which number of [`Gains`] a row edits.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[allow(missing_docs)] // each variant is the field of the same name
pub enum GainKey {
    PdKp,
    PdKd,
    PdCutoff,
    PdTorqueLimit,
    VsOuterKp,
    VsOuterKd,
    VsInnerKp,
    VsInnerKi,
    VsInnerKd,
    VsInertiaFf,
    VsCutoff,
    VsTorqueLimit,
    VsTracking,
    FcKp,
    FcApproach,
    FcKv,
    FcKi,
    FcCoulomb,
    FcStiction,
    FcCompensation,
    FcBreakawayVelocity,
    FcTorqueLimit,
    ArcK1,
    ArcEpsilon1,
    ArcDelta,
    ArcGamma1,
    ArcGamma2,
    ArcTheta1Min,
    ArcTheta1Max,
    ArcTheta2Min,
    ArcTheta2Max,
    ArcTheta1Init,
    ArcTheta2Init,
    ObserverBandwidth,
    ServoPosKp,
    ServoVelKp,
    ServoVelKi,
    ServoInertiaFf,
    ServoDither,
}

impl GainKey {
    /// The number in `g`, or `None` when `g`'s chain has no such controller.
    fn slot(self, g: &mut Gains) -> Option<&mut f64> {
        use GainKey as K;
        let chain = &mut g.chain;
        let device_lower = matches!(chain.lower, LowerConfig::Device(_));
        match (self, &mut chain.lower, &mut chain.upper) {
            (K::PdKp, LowerConfig::Pd(c), _) => Some(&mut c.kp_nm_per_rad),
            (K::PdKd, LowerConfig::Pd(c), _) => Some(&mut c.kd_nm_s_per_rad),
            (K::PdCutoff, LowerConfig::Pd(c), _) => Some(&mut c.derivative_cutoff_hz),
            (K::PdTorqueLimit, LowerConfig::Pd(c), _) => Some(&mut c.torque_limit_nm),
            (K::VsOuterKp, LowerConfig::VsPid(c), _) => Some(&mut c.outer_kp_per_s),
            (K::VsOuterKd, LowerConfig::VsPid(c), _) => Some(&mut c.outer_kd),
            (K::VsInnerKp, LowerConfig::VsPid(c), _) => Some(&mut c.inner_kp_nm_s_per_rad),
            (K::VsInnerKi, LowerConfig::VsPid(c), _) => Some(&mut c.inner_ki_nm_per_rad),
            (K::VsInnerKd, LowerConfig::VsPid(c), _) => Some(&mut c.inner_kd_nm_s2_per_rad),
            (K::VsInertiaFf, LowerConfig::VsPid(c), _) => Some(&mut c.inertia_ff_kg_m2),
            (K::VsCutoff, LowerConfig::VsPid(c), _) => Some(&mut c.derivative_cutoff_hz),
            (K::VsTorqueLimit, LowerConfig::VsPid(c), _) => Some(&mut c.torque_limit_nm),
            (K::VsTracking, LowerConfig::VsPid(c), _) => Some(&mut c.tracking_gain_per_s),
            (K::FcKp, LowerConfig::FrictionComp(c), _) => Some(&mut c.kp_per_s),
            (K::FcApproach, LowerConfig::FrictionComp(c), _) => {
                Some(&mut c.approach_velocity_rad_s)
            }
            (K::FcKv, LowerConfig::FrictionComp(c), _) => Some(&mut c.kv_nm_s_per_rad),
            (K::FcKi, LowerConfig::FrictionComp(c), _) => Some(&mut c.ki_nm_per_rad),
            (K::FcCoulomb, LowerConfig::FrictionComp(c), _) => Some(&mut c.coulomb_nm),
            (K::FcStiction, LowerConfig::FrictionComp(c), _) => Some(&mut c.stiction_nm),
            (K::FcCompensation, LowerConfig::FrictionComp(c), _) => Some(&mut c.compensation),
            (K::FcBreakawayVelocity, LowerConfig::FrictionComp(c), _) => {
                Some(&mut c.breakaway_velocity_rad_s)
            }
            (K::FcTorqueLimit, LowerConfig::FrictionComp(c), _) => Some(&mut c.torque_limit_nm),
            (K::ArcK1, _, Some(u)) => Some(&mut u.k1_per_s),
            (K::ArcEpsilon1, _, Some(u)) => Some(&mut u.epsilon1_nm2_s),
            (K::ArcDelta, _, Some(u)) => Some(&mut u.delta_nm),
            (K::ArcGamma1, _, Some(u)) => Some(&mut u.gamma1_per_rad2_s2),
            (K::ArcGamma2, _, Some(u)) => Some(&mut u.gamma2_per_s2),
            (K::ArcTheta1Min, _, Some(u)) => Some(&mut u.theta1_min_nm_per_rad),
            (K::ArcTheta1Max, _, Some(u)) => Some(&mut u.theta1_max_nm_per_rad),
            (K::ArcTheta2Min, _, Some(u)) => Some(&mut u.theta2_min_nm),
            (K::ArcTheta2Max, _, Some(u)) => Some(&mut u.theta2_max_nm),
            (K::ArcTheta1Init, _, Some(u)) => Some(&mut u.theta1_init_nm_per_rad),
            (K::ArcTheta2Init, _, Some(u)) => Some(&mut u.theta2_init_nm),
            // The observer runs with the ARC only.
            (K::ObserverBandwidth, _, Some(_)) => Some(&mut chain.observer.bandwidth_rad_s),
            (K::ServoPosKp, _, _) if device_lower => Some(&mut g.servo.pos_kp_per_s),
            (K::ServoVelKp, _, _) if device_lower => Some(&mut g.servo.vel_kp_nm_s_per_rad),
            (K::ServoVelKi, _, _) if device_lower => Some(&mut g.servo.vel_ki_nm_per_rad),
            (K::ServoInertiaFf, _, _) if device_lower => Some(&mut g.servo.inertia_ff_kg_m2),
            (K::ServoDither, _, _) if device_lower => Some(&mut g.servo.dither_nm),
            _ => None,
        }
    }
}

/// How a drag steps a gain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scale {
    /// Its useful values span decades: a drag steps it by a fraction of its
    /// value ([`RELATIVE_STEP_PER_POINT`] per point).
    Log,
    /// A limit or a signed bound, whose scale is its range: a fixed step.
    Linear,
}

/// One row of the table: one gain, where it lives, its unit and range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainField {
    /// The controller it belongs to (`PD`, `VS-PID`, …): its group in the panel.
    pub group: &'static str,
    /// Name shown beside its drag field (`Kp1`, `torque limit`, …).
    pub label: &'static str,
    /// Unit shown after the value (`N·m/rad`, `Hz`, …); the values are SI.
    pub unit: &'static str,
    /// Lowest value a drag or typed entry may reach.
    pub min: f64,
    /// Highest value a drag or typed entry may reach.
    pub max: f64,
    /// How a drag steps it.
    pub scale: Scale,
    /// The number it edits.
    pub key: GainKey,
}

const fn row(
    group: &'static str,
    label: &'static str,
    unit: &'static str,
    (min, max): (f64, f64),
    scale: Scale,
    key: GainKey,
) -> GainField {
    GainField {
        group,
        label,
        unit,
        min,
        max,
        scale,
        key,
    }
}

use GainKey as K;
use Scale::{Linear, Log};

/// Every gain the station can edit, in the panel's order; those of the
/// running controllers show.
#[rustfmt::skip]
pub const FIELDS: &[GainField] = &[
    row("PD", "Kp1", "N·m/rad", (0.0, 500.0), Log, K::PdKp),
    row("PD", "Kd1", "N·m·s/rad", (0.0, 10.0), Log, K::PdKd),
    row("PD", "derivative cutoff", "Hz", (1.0, 500.0), Log, K::PdCutoff),
    row("PD", "torque limit", "N·m", (0.0, 18.0), Linear, K::PdTorqueLimit),
    row("VS-PID", "Kp (outer)", "1/s", (0.0, 500.0), Log, K::VsOuterKp),
    row("VS-PID", "Kd (outer)", "", (0.0, 1.0), Log, K::VsOuterKd),
    row("VS-PID", "Kp2 (inner)", "N·m·s/rad", (0.0, 20.0), Log, K::VsInnerKp),
    row("VS-PID", "Ki (inner)", "N·m/rad", (0.0, 100.0), Log, K::VsInnerKi),
    row("VS-PID", "Kd2 (inner)", "N·m·s²/rad", (0.0, 0.1), Log, K::VsInnerKd),
    row("VS-PID", "inertia feed-forward", "kg·m²", (0.0, 0.05), Log, K::VsInertiaFf),
    row("VS-PID", "derivative cutoff", "Hz", (1.0, 500.0), Log, K::VsCutoff),
    row("VS-PID", "torque limit", "N·m", (0.0, 18.0), Linear, K::VsTorqueLimit),
    row("VS-PID", "anti-windup tracking", "1/s", (0.0, 200.0), Log, K::VsTracking),
    row("Friction-compensated", "Kp", "1/s", (0.0, 500.0), Log, K::FcKp),
    row("Friction-compensated", "approach speed", "rad/s", (0.001, 5.0), Log, K::FcApproach),
    row("Friction-compensated", "Kv", "N·m·s/rad", (0.0, 20.0), Log, K::FcKv),
    row("Friction-compensated", "Ki", "N·m/rad", (0.0, 100.0), Log, K::FcKi),
    row("Friction-compensated", "Coulomb friction", "N·m", (0.0, 2.0), Linear, K::FcCoulomb),
    row("Friction-compensated", "breakaway friction", "N·m", (0.0, 2.0), Linear, K::FcStiction),
    row("Friction-compensated", "compensation", "", (0.0, 1.5), Linear, K::FcCompensation),
    row("Friction-compensated", "breakaway speed", "rad/s", (0.001, 1.0), Log, K::FcBreakawayVelocity),
    row("Friction-compensated", "torque limit", "N·m", (0.0, 18.0), Linear, K::FcTorqueLimit),
    row("ARC", "k1", "1/s", (0.01, 200.0), Log, K::ArcK1),
    row("ARC", "ε1", "N²·m²·s", (1.0, 1e7), Log, K::ArcEpsilon1),
    row("ARC", "δ", "N·m", (0.0, 10.0), Linear, K::ArcDelta),
    row("ARC", "Γ1", "1/(rad²·s²)", (1.0, 1e7), Log, K::ArcGamma1),
    row("ARC", "Γ2", "1/s²", (0.01, 1e4), Log, K::ArcGamma2),
    row("ARC", "θ1 min", "N·m/rad", (1.0, 1e4), Log, K::ArcTheta1Min),
    row("ARC", "θ1 max", "N·m/rad", (1.0, 1e4), Log, K::ArcTheta1Max),
    row("ARC", "θ2 min", "N·m", (-20.0, 20.0), Linear, K::ArcTheta2Min),
    row("ARC", "θ2 max", "N·m", (-20.0, 20.0), Linear, K::ArcTheta2Max),
    row("ARC", "θ1 initial", "N·m/rad", (1.0, 1e4), Log, K::ArcTheta1Init),
    row("ARC", "θ2 initial", "N·m", (-20.0, 20.0), Linear, K::ArcTheta2Init),
    row("Observer", "bandwidth ω", "rad/s", (1.0, 2000.0), Log, K::ObserverBandwidth),
    row("Device servo", "position Kp", "1/s", (0.0, 2000.0), Log, K::ServoPosKp),
    row("Device servo", "velocity Kp", "N·m·s/rad", (0.0, 20.0), Log, K::ServoVelKp),
    row("Device servo", "velocity Ki", "N·m/rad", (0.0, 200.0), Log, K::ServoVelKi),
    row("Device servo", "inertia feed-forward", "kg·m²", (0.0, 0.05), Log, K::ServoInertiaFf),
    row("Device servo", "dither", "N·m", (0.0, 2.0), Linear, K::ServoDither),
];

/// A drag of one point changes a gain of decades by this fraction of its
/// value (30 points: about ×1.16); with Shift held, a tenth of it.
pub const RELATIVE_STEP_PER_POINT: f64 = 0.005;

/// A change while armed beyond this factor (either way) of a gain of
/// decades, or beyond this fraction of a linear gain's range, waits for
/// the operator to confirm it with Apply.
pub const LARGE_FACTOR: f64 = 1.5;
/// A change while armed beyond this fraction of a linear gain's range waits for
/// Apply (see [`LARGE_FACTOR`]).
pub const LARGE_FRACTION_OF_RANGE: f64 = 0.1;

/// 1, 2 or 5 × a power of ten, the nearest to `x` from below.
fn nice_step(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(x.log10().floor());
    let m = x / p;
    p * if m >= 5.0 {
        5.0
    } else if m >= 2.0 {
        2.0
    } else {
        1.0
    }
}

impl GainField {
    /// The gain's value in `g`; `None` when `g`'s chain has no such controller.
    pub fn get(&self, g: &Gains) -> Option<f64> {
        let mut copy = *g;
        self.key.slot(&mut copy).map(|v| *v)
    }

    /// Set the gain in `g` to `v` (nothing when `g`'s chain has no such controller).
    pub fn set(&self, g: &mut Gains, v: f64) {
        if let Some(slot) = self.key.slot(g) {
            *slot = v;
        }
    }

    /// How much one point of drag changes the gain at `value` (Shift: a
    /// tenth): a fraction of the value for a gain of decades (never less
    /// than a ten-thousandth of its range, so that a zero can be left), a
    /// fixed step of about a thousandth of the range for the others.
    pub fn step_per_point(&self, value: f64) -> f64 {
        let span = (self.max - self.min).abs();
        match self.scale {
            Log => (value.abs() * RELATIVE_STEP_PER_POINT).max(nice_step(span * 1e-4)),
            Linear => nice_step(span / 1000.0),
        }
    }

    /// Whether going from `from` to `to` is a large change (one that
    /// waits for a confirmation while armed).
    pub fn is_large_change(&self, from: f64, to: f64) -> bool {
        let span = (self.max - self.min).abs();
        match self.scale {
            Log if from > 0.0 && to > 0.0 => (to / from).max(from / to) > LARGE_FACTOR,
            // To or from zero (or a sign change): large unless tiny in the range.
            Log => (to - from).abs() > LARGE_FRACTION_OF_RANGE * span * 0.01,
            Linear => (to - from).abs() > LARGE_FRACTION_OF_RANGE * span,
        }
    }

    /// The label shown beside it (and its accessible name).
    pub fn title(&self) -> String {
        if self.unit.is_empty() {
            self.label.to_string()
        } else {
            format!("{} ({})", self.label, self.unit)
        }
    }
}

/// The gains of `to` that differ from `from` by a large change, as
/// "k1 64.03 to 2 1/s" lines.
pub fn large_changes(from: &Gains, to: &Gains) -> Vec<String> {
    FIELDS
        .iter()
        .filter_map(|f| {
            let (a, b) = (f.get(from)?, f.get(to)?);
            f.is_large_change(a, b).then(|| {
                format!(
                    "{} {} to {} {}",
                    f.label,
                    significant(a),
                    significant(b),
                    f.unit
                )
            })
        })
        .collect()
}

/// Up to 6 significant digits, without trailing zeros.
pub fn significant(v: f64) -> String {
    let s = format!("{v:.6}");
    let g = format!("{}", (v * 1e6).round() / 1e6);
    if g.len() < s.len() { g } else { s }
}

/// What the chain runs, in words (`ARC over PD`, …).
pub fn describe(c: &ChainConfig) -> &'static str {
    match (c.upper.is_some(), &c.lower) {
        (false, LowerConfig::Pd(_)) => "position PD",
        (false, LowerConfig::VsPid(_)) => "position VS-PID",
        (false, LowerConfig::FrictionComp(_)) => "position friction-compensated",
        (false, LowerConfig::Device(_)) => "device servo",
        (true, LowerConfig::Pd(_)) => "ARC over PD",
        (true, LowerConfig::VsPid(_)) => "ARC over VS-PID",
        (true, LowerConfig::FrictionComp(_)) => "ARC over friction-compensated",
        (true, LowerConfig::Device(_)) => "ARC over the device servo",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drag_steps_fit_each_gain() {
        let k1 = FIELDS.iter().find(|f| f.label == "k1").expect("k1");
        // A gain of decades: half a percent of its value per point.
        assert!((k1.step_per_point(64.03) - 0.32015).abs() < 1e-9);
        assert!(k1.step_per_point(0.0) > 0.0, "a zero can be left");
        assert!(k1.is_large_change(64.03, 2.0));
        assert!(!k1.is_large_change(64.03, 80.0));
        // A limit: a fixed step of about a thousandth of its range.
        let limit = FIELDS
            .iter()
            .find(|f| f.group == "PD" && f.label == "torque limit")
            .expect("limit");
        assert_eq!(limit.step_per_point(18.0), 0.01);
        assert!(limit.is_large_change(18.0, 10.0));
        assert!(!limit.is_large_change(18.0, 17.0));
    }

    #[test]
    fn every_row_edits_its_own_number_and_only_it() {
        let sets = loadrig_session::gains::GainSets::shipped().expect("gains");
        for (mode, _) in crate::app::MODES {
            let g0 = Gains {
                chain: mode.chain_config(&sets),
                servo: sets.device,
            };
            for f in FIELDS {
                let Some(v) = f.get(&g0) else { continue };
                let mut g = g0;
                f.set(&mut g, v + 0.125);
                assert_eq!(f.get(&g), Some(v + 0.125), "{mode}: {}", f.title());
                for other in FIELDS.iter().filter(|o| o.key != f.key) {
                    assert_eq!(
                        other.get(&g),
                        other.get(&g0),
                        "{mode}: {} moved {}",
                        f.title(),
                        other.title()
                    );
                }
            }
        }
    }
}
