//! A recording's overview: the minimum and maximum of every plotted signal
//! per time bucket, which the recorder attaches to the file when it
//! finishes ([`OVERVIEW_ATTACHMENT`]).
//!
//! A one-hour session at 1 kHz is millions of JSON messages; decoding them
//! all takes far longer than a reviewer should wait. The overview is at
//! most [`MAX_OVERVIEW_BUCKETS`] buckets per signal (an hour: 0.2 s
//! buckets), enough for a plot a few thousand pixels wide, and the summary's
//! attachment index finds it without reading the data. Review opens on it
//! and reads the messages of a zoomed-in range only
//! ([`IndexedRecording::read_range`](crate::IndexedRecording::read_range)).
//!
//! Buckets start at 0.2 s; whenever a session outgrows the bucket count,
//! neighbouring buckets are merged in pairs and the width doubles, so the
//! recorder's memory for it stays bounded (about 3 MB) however long it
//! runs. Values are SI, as in the records; min and max are `f32`.
//!
//! Why 0.2 s: review opens a file on its overview only when the file is
//! too long to read whole (over ten minutes at 1 kHz), and a ten-minute
//! file then has 3,000 buckets, more than a plot is pixels wide. Finer
//! buckets would only make the recorder's memory grow faster: 13 signals ×
//! min and max × 4 B is 104 B a bucket, 0.5 KB a second at 0.2 s (at 50 ms
//! a 10-minute soak's resident memory grew 13 %, 2 MiB, until the cap).

use serde::{Deserialize, Serialize};

use crate::records::Record;

/// The attachment's name.
pub const OVERVIEW_ATTACHMENT: &str = "loadrig-overview.json";
/// The attachment's media type.
pub const OVERVIEW_MEDIA_TYPE: &str = "application/json";
/// The most buckets an overview holds per signal.
pub const MAX_OVERVIEW_BUCKETS: usize = 32_768;
/// The width of a bucket before any merging, s.
pub const FIRST_BUCKET_S: f64 = 0.2;
/// The overview format's version.
const VERSION: u32 = 1;

/// The signals an overview holds: what review plots.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OverviewSignal {
    /// `/setpoint` `target_angle_rad`.
    TargetAngle,
    /// `/telemetry` `shaft_angle_rad`.
    ShaftAngle,
    /// `/setpoint` `target_torque_nm`.
    TargetTorque,
    /// `/telemetry` `torque_nm`.
    Torque,
    /// `/arc` `theta1_hat_nm_per_rad`.
    Theta1Hat,
    /// `/arc` `theta2_hat_nm`.
    Theta2Hat,
    /// `/arc` `e1_nm_s`.
    E1,
    /// `/observer` `input_rad` (the ARC's q_c).
    ObserverInput,
    /// `/observer` `zeta1_rad`.
    Zeta1,
    /// `/telemetry` `motor_angle_rad`.
    MotorAngle,
    /// `/telemetry` `shaft_velocity_rad_s`.
    ShaftVelocity,
    /// The latest `/setpoint` `target_angle_rad` (at most [`STALE_S`]
    /// old) minus `/telemetry` `shaft_angle_rad`.
    AngleError,
    /// The latest `target_torque_nm` minus `/telemetry` `torque_nm`.
    TorqueError,
}

/// A set point older than this (s) is not paired with a telemetry frame
/// for the tracking errors (review's plots use the same rule).
pub const STALE_S: f64 = 0.02;

impl OverviewSignal {
    /// Every signal, in the file's order.
    pub const ALL: [OverviewSignal; 13] = [
        OverviewSignal::TargetAngle,
        OverviewSignal::ShaftAngle,
        OverviewSignal::TargetTorque,
        OverviewSignal::Torque,
        OverviewSignal::Theta1Hat,
        OverviewSignal::Theta2Hat,
        OverviewSignal::E1,
        OverviewSignal::ObserverInput,
        OverviewSignal::Zeta1,
        OverviewSignal::MotorAngle,
        OverviewSignal::ShaftVelocity,
        OverviewSignal::AngleError,
        OverviewSignal::TorqueError,
    ];

    /// `<channel>.<field>`, as in the attachment.
    pub fn name(self) -> &'static str {
        match self {
            OverviewSignal::TargetAngle => "setpoint.target_angle_rad",
            OverviewSignal::ShaftAngle => "telemetry.shaft_angle_rad",
            OverviewSignal::TargetTorque => "setpoint.target_torque_nm",
            OverviewSignal::Torque => "telemetry.torque_nm",
            OverviewSignal::Theta1Hat => "arc.theta1_hat_nm_per_rad",
            OverviewSignal::Theta2Hat => "arc.theta2_hat_nm",
            OverviewSignal::E1 => "arc.e1_nm_s",
            OverviewSignal::ObserverInput => "observer.input_rad",
            OverviewSignal::Zeta1 => "observer.zeta1_rad",
            OverviewSignal::MotorAngle => "telemetry.motor_angle_rad",
            OverviewSignal::ShaftVelocity => "telemetry.shaft_velocity_rad_s",
            OverviewSignal::AngleError => "derived.angle_error_rad",
            OverviewSignal::TorqueError => "derived.torque_error_nm",
        }
    }

    fn index(self) -> usize {
        self as usize
    }
}

/// The minimum and maximum of each signal per bucket of session time:
/// bucket `i` covers `[i, i + 1) × bucket_s` seconds of `t_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct Overview {
    /// The width of a bucket, s.
    pub bucket_s: f64,
    /// Per signal of [`OverviewSignal::ALL`], per bucket: the smallest
    /// value, `+∞` where the bucket holds none.
    pub min: Vec<Vec<f32>>,
    /// The largest value per bucket, `−∞` where it holds none.
    pub max: Vec<Vec<f32>>,
    /// The latest set point's targets with their times, for the errors.
    target_angle: Option<(f64, f64)>,
    target_torque: Option<(f64, f64)>,
}

impl Default for Overview {
    fn default() -> Self {
        Overview {
            bucket_s: FIRST_BUCKET_S,
            min: vec![Vec::new(); OverviewSignal::ALL.len()],
            max: vec![Vec::new(); OverviewSignal::ALL.len()],
            target_angle: None,
            target_torque: None,
        }
    }
}

/// The attachment's JSON: empty buckets are `null`.
#[derive(Serialize, Deserialize)]
struct OverviewFile {
    version: u32,
    bucket_s: f64,
    signals: Vec<String>,
    min: Vec<Vec<Option<f32>>>,
    max: Vec<Vec<Option<f32>>>,
}

/// Why an overview attachment could not be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("the overview attachment is unusable: {0}")]
pub struct BadOverview(String);

impl Overview {
    /// Buckets held (the same for every signal).
    pub fn buckets(&self) -> usize {
        self.min.first().map_or(0, Vec::len)
    }

    /// The min and max of `signal` in bucket `i`, None where it holds none.
    pub fn get(&self, signal: OverviewSignal, i: usize) -> Option<(f32, f32)> {
        let s = signal.index();
        let (lo, hi) = (*self.min.get(s)?.get(i)?, *self.max.get(s)?.get(i)?);
        (lo <= hi).then_some((lo, hi))
    }

    /// Adds every plotted value of `record`.
    pub fn add(&mut self, record: &Record) {
        use OverviewSignal as S;
        let t = record.t_s();
        match record {
            Record::Telemetry(m) => {
                self.add_value(S::ShaftAngle, t, m.shaft_angle_rad);
                self.add_value(S::Torque, t, m.torque_nm);
                self.add_value(S::MotorAngle, t, m.motor_angle_rad);
                self.add_value(S::ShaftVelocity, t, m.shaft_velocity_rad_s);
                let fresh = |target: Option<(f64, f64)>| {
                    target.filter(|&(at, _)| t - at <= STALE_S).map(|(_, v)| v)
                };
                if let Some(target) = fresh(self.target_angle) {
                    self.add_value(S::AngleError, t, target - m.shaft_angle_rad);
                }
                if let Some(target) = fresh(self.target_torque) {
                    self.add_value(S::TorqueError, t, target - m.torque_nm);
                }
            }
            Record::SetPoint(sp) => {
                self.target_angle = sp.target_angle_rad.map(|v| (t, v));
                self.target_torque = sp.target_torque_nm.map(|v| (t, v));
                if let Some(v) = sp.target_angle_rad {
                    self.add_value(S::TargetAngle, t, v);
                }
                if let Some(v) = sp.target_torque_nm {
                    self.add_value(S::TargetTorque, t, v);
                }
            }
            Record::Arc(a) => {
                self.add_value(S::Theta1Hat, t, a.theta1_hat_nm_per_rad);
                self.add_value(S::Theta2Hat, t, a.theta2_hat_nm);
                self.add_value(S::E1, t, a.e1_nm_s);
            }
            Record::Observer(o) => {
                self.add_value(S::ObserverInput, t, o.input_rad);
                self.add_value(S::Zeta1, t, o.zeta1_rad);
            }
            _ => {}
        }
    }

    /// Adds one value at session time `t_s`; non-finite values and times,
    /// and times before the session's start, are skipped.
    pub fn add_value(&mut self, signal: OverviewSignal, t_s: f64, value: f64) {
        if !t_s.is_finite() || t_s < 0.0 || !value.is_finite() {
            return;
        }
        let mut i = (t_s / self.bucket_s) as usize;
        while i >= MAX_OVERVIEW_BUCKETS {
            self.coarsen();
            i = (t_s / self.bucket_s) as usize;
        }
        if i >= self.buckets() {
            for (lo, hi) in self.min.iter_mut().zip(&mut self.max) {
                lo.resize(i + 1, f32::INFINITY);
                hi.resize(i + 1, f32::NEG_INFINITY);
            }
        }
        let v = value as f32;
        let s = signal.index();
        let lo = &mut self.min[s][i];
        *lo = lo.min(v);
        let hi = &mut self.max[s][i];
        *hi = hi.max(v);
    }

    /// Merges buckets in pairs: the width doubles, the count halves.
    fn coarsen(&mut self) {
        fn merge(v: &mut Vec<f32>, pick: fn(f32, f32) -> f32) {
            let merged: Vec<f32> = v
                .chunks(2)
                .map(|p| p.iter().copied().reduce(pick).unwrap_or(f32::NAN))
                .collect();
            *v = merged;
        }
        for lo in &mut self.min {
            merge(lo, f32::min);
        }
        for hi in &mut self.max {
            merge(hi, f32::max);
        }
        self.bucket_s *= 2.0;
    }

    /// The attachment's bytes.
    pub fn to_json(&self) -> Vec<u8> {
        let finite = |v: &[f32]| -> Vec<Option<f32>> {
            v.iter().map(|x| x.is_finite().then_some(*x)).collect()
        };
        let file = OverviewFile {
            version: VERSION,
            bucket_s: self.bucket_s,
            signals: OverviewSignal::ALL
                .iter()
                .map(|s| s.name().to_string())
                .collect(),
            min: self.min.iter().map(|v| finite(v)).collect(),
            max: self.max.iter().map(|v| finite(v)).collect(),
        };
        // A struct of numbers and strings always serializes.
        serde_json::to_vec(&file).unwrap_or_default()
    }

    /// Reads an attachment back. Signals it does not name are empty;
    /// names this version does not know are skipped.
    pub fn from_json(bytes: &[u8]) -> Result<Overview, BadOverview> {
        let file: OverviewFile =
            serde_json::from_slice(bytes).map_err(|e| BadOverview(e.to_string()))?;
        if file.version != VERSION {
            return Err(BadOverview(format!(
                "version {} (this build reads version {VERSION})",
                file.version
            )));
        }
        if !(file.bucket_s.is_finite() && file.bucket_s > 0.0) {
            return Err(BadOverview(format!(
                "bucket width {} s is not positive",
                file.bucket_s
            )));
        }
        if file.min.len() != file.signals.len() || file.max.len() != file.signals.len() {
            return Err(BadOverview(format!(
                "{} signals named but {} minimum and {} maximum lists",
                file.signals.len(),
                file.min.len(),
                file.max.len()
            )));
        }
        let buckets = file.min.first().map_or(0, Vec::len);
        if buckets > MAX_OVERVIEW_BUCKETS
            || file.min.iter().chain(&file.max).any(|v| v.len() != buckets)
        {
            return Err(BadOverview(format!(
                "the lists do not all hold the same number of buckets (at most {MAX_OVERVIEW_BUCKETS})"
            )));
        }
        let mut out = Overview {
            bucket_s: file.bucket_s,
            min: vec![vec![f32::INFINITY; buckets]; OverviewSignal::ALL.len()],
            max: vec![vec![f32::NEG_INFINITY; buckets]; OverviewSignal::ALL.len()],
            ..Overview::default()
        };
        for (k, name) in file.signals.iter().enumerate() {
            let Some(signal) = OverviewSignal::ALL.iter().find(|s| s.name() == name) else {
                continue;
            };
            let s = signal.index();
            out.min[s] = file.min[k]
                .iter()
                .map(|v| v.unwrap_or(f32::INFINITY))
                .collect();
            out.max[s] = file.max[k]
                .iter()
                .map(|v| v.unwrap_or(f32::NEG_INFINITY))
                .collect();
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::TelemetrySample;

    fn telemetry(t_s: f64, torque_nm: f64) -> Record {
        Record::Telemetry(TelemetrySample {
            t_s,
            torque_nm,
            ..TelemetrySample::default()
        })
    }

    #[test]
    fn buckets_hold_the_extremes_and_empty_buckets_stay_empty() {
        let mut o = Overview::default();
        // Buckets of 0.2 s: [0, 0.2) twice, none in [0.2, 0.4), [0.6, 0.8).
        o.add(&telemetry(0.004, 1.0));
        o.add(&telemetry(0.196, -2.0));
        o.add(&telemetry(0.700, 5.0));
        o.add(&telemetry(0.704, f64::NAN));
        assert_eq!(o.buckets(), 4);
        assert_eq!(o.get(OverviewSignal::Torque, 0), Some((-2.0, 1.0)));
        assert_eq!(o.get(OverviewSignal::Torque, 1), None);
        assert_eq!(o.get(OverviewSignal::Torque, 3), Some((5.0, 5.0)));
        assert_eq!(o.get(OverviewSignal::TargetTorque, 0), None);
    }

    #[test]
    fn a_long_session_merges_buckets_and_keeps_every_extreme() {
        let mut o = Overview::default();
        // Two hours at 100 Hz, a spike of 9 N·m once at 4321.5 s.
        for k in 0..720_000u32 {
            let t_s = f64::from(k) * 0.01;
            let v = if k == 432_150 { 9.0 } else { (t_s * 0.1).sin() };
            o.add(&telemetry(t_s, v));
        }
        assert!(o.buckets() <= MAX_OVERVIEW_BUCKETS);
        assert!(o.buckets() > MAX_OVERVIEW_BUCKETS / 2);
        // 7200 s in 0.2 s buckets is 36,000: merged once, to 0.4 s.
        assert_eq!(o.bucket_s, FIRST_BUCKET_S * 2.0);
        let spike = (4321.5 / o.bucket_s) as usize;
        assert_eq!(o.get(OverviewSignal::Torque, spike).map(|m| m.1), Some(9.0));
        let top = (0..o.buckets())
            .filter_map(|i| o.get(OverviewSignal::Torque, i))
            .filter(|m| m.1 > 1.5)
            .count();
        assert_eq!(top, 1, "the spike is in one bucket only");
    }

    #[test]
    fn the_attachment_reads_back_as_written() {
        let mut o = Overview::default();
        for k in 0..500 {
            o.add(&telemetry(f64::from(k) * 0.003, f64::from(k).cos()));
        }
        let back = Overview::from_json(&o.to_json()).expect("reads back");
        assert_eq!(
            (back.bucket_s, &back.min, &back.max),
            (o.bucket_s, &o.min, &o.max)
        );
    }

    #[test]
    fn a_malformed_attachment_is_refused() {
        let mut o = Overview::default();
        o.add(&telemetry(0.5, 1.0));
        let good = String::from_utf8(o.to_json()).expect("utf-8");
        for bad in [
            good.replace("\"version\":1", "\"version\":7"),
            good.replace(&format!("\"bucket_s\":{FIRST_BUCKET_S}"), "\"bucket_s\":-1"),
            good.replacen("[null,", "[", 1),
            "{}".to_string(),
            "not json".to_string(),
        ] {
            assert!(Overview::from_json(bad.as_bytes()).is_err(), "{bad:.80}");
        }
    }
}
