//! Two runs side by side: aligned on their steps when both are plan runs
//! (by step name), else on their constant-target levels (in order, from
//! `loadrig_analysis::report`); each figure of both with its difference,
//! and the overlays of the two signals aligned on each step's start.

use std::path::Path;

use loadrig_analysis::report::Report;
use loadrig_control::Quantity;
use loadrig_record::Recording;
use serde::Serialize;

use crate::report::{self, ReportError};

/// One figure of both runs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// The step (or level) it belongs to.
    pub step: String,
    /// The figure's key.
    pub figure: String,
    /// In run A.
    pub a: Option<f64>,
    /// In run B.
    pub b: Option<f64>,
    /// B − A.
    pub diff: Option<f64>,
}

/// Both signals of one step, time from its start in each run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Overlay {
    /// The step or level.
    pub step: String,
    /// The signal's unit, e.g. "deg".
    pub unit: String,
    /// Run A's `(t − t_start, value)`.
    pub a: Vec<(f64, f64)>,
    /// Run B's.
    pub b: Vec<(f64, f64)>,
}

/// Two runs compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Comparison {
    /// Run A's file.
    pub a: String,
    /// Run B's file.
    pub b: String,
    /// "steps" (plan runs) or "levels" (any runs).
    pub aligned_on: String,
    /// Every figure of both.
    pub rows: Vec<Row>,
    /// The overlays, one per step or level found in both.
    #[serde(skip)]
    pub overlays: Vec<Overlay>,
}

fn row(step: &str, figure: &str, a: Option<f64>, b: Option<f64>) -> Row {
    Row {
        step: step.into(),
        figure: figure.into(),
        a,
        b,
        diff: a.zip(b).map(|(a, b)| b - a),
    }
}

fn open(path: &Path) -> Result<Recording, ReportError> {
    Recording::open(path).map_err(|e| ReportError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// Compare the runs in files `a` and `b`.
pub fn compare_files(a: &Path, b: &Path) -> Result<Comparison, ReportError> {
    compare(&open(a)?, &open(b)?)
}

/// Compare two recordings.
pub fn compare(a: &Recording, b: &Recording) -> Result<Comparison, ReportError> {
    match (report::from_recording(a), report::from_recording(b)) {
        (Ok(ra), Ok(rb)) => Ok(by_steps(&ra, &rb)),
        _ => by_levels(a, b),
    }
}

fn by_steps(a: &report::PlanRun, b: &report::PlanRun) -> Comparison {
    let mut rows = Vec::new();
    let mut overlays = Vec::new();
    for (i, sa) in a.result.steps.iter().enumerate() {
        let Some((j, sb)) = b
            .result
            .steps
            .iter()
            .enumerate()
            .find(|(_, s)| s.name == sa.name)
        else {
            rows.push(row(&sa.name, "(not in B)", None, None));
            continue;
        };
        let mut keys: Vec<&String> = sa.figures.keys().chain(sb.figures.keys()).collect();
        keys.sort();
        keys.dedup();
        for k in keys {
            rows.push(row(
                &sa.name,
                k,
                sa.figures.get(k).copied(),
                sb.figures.get(k).copied(),
            ));
        }
        if let (Some(Some(ta)), Some(Some(tb)), Some(p)) =
            (a.traces.get(i), b.traces.get(j), &sa.plot)
        {
            overlays.push(Overlay {
                step: sa.name.clone(),
                unit: if p.signal == "encoder" { "deg" } else { "nm" }.into(),
                a: ta.measured.clone(),
                b: tb.measured.clone(),
            });
        }
    }
    for sb in &b.result.steps {
        if !a.result.steps.iter().any(|s| s.name == sb.name) {
            rows.push(row(&sb.name, "(not in A)", None, None));
        }
    }
    Comparison {
        a: a.recording.clone(),
        b: b.recording.clone(),
        aligned_on: "steps".into(),
        rows,
        overlays,
    }
}

fn by_levels(a: &Recording, b: &Recording) -> Result<Comparison, ReportError> {
    let report_of = |r: &Recording| {
        Report::from_recording(r).map_err(|e| ReportError::Read {
            path: r.path.display().to_string(),
            message: e.to_string(),
        })
    };
    let (ra, rb) = (report_of(a)?, report_of(b)?);
    let mut rows = Vec::new();
    let mut overlays = Vec::new();
    let n = ra.segments.len().max(rb.segments.len());
    for i in 0..n {
        let (sa, sb) = (ra.segments.get(i), rb.segments.get(i));
        let name = match (sa, sb) {
            (Some(s), _) | (None, Some(s)) => format!("level {} ({} {})", i + 1, s.target, s.unit),
            (None, None) => continue,
        };
        let fig = |f: fn(&loadrig_analysis::report::Segment) -> Option<f64>, key: &str| {
            row(&name, key, sa.and_then(f), sb.and_then(f))
        };
        rows.push(fig(|s| Some(s.target), "target"));
        rows.push(fig(|s| Some(s.mean_measured), "mean"));
        rows.push(fig(|s| Some(s.abs_error), "mean_error"));
        rows.push(fig(|s| Some(s.rms_error), "rms_error"));
        rows.push(fig(|s| s.settling_time_s, "settling_time_s"));
        rows.push(fig(|s| s.overshoot_pct, "overshoot_pct"));
        rows.push(fig(|s| s.abs_error_true, "true.mean_error"));
        if let (Some(sa), Some(sb)) = (sa, sb) {
            let start = |s: &loadrig_analysis::report::Segment| s.step_start_s.unwrap_or(s.start_s);
            overlays.push(Overlay {
                step: name.clone(),
                unit: sa.unit.into(),
                a: signal(a, ra.mode, start(sa), sa.end_s),
                b: signal(b, rb.mode, start(sb), sb.end_s),
            });
        }
    }
    Ok(Comparison {
        a: a.path.display().to_string(),
        b: b.path.display().to_string(),
        aligned_on: "levels".into(),
        rows,
        overlays,
    })
}

fn signal(r: &Recording, q: Quantity, t0: f64, t1: f64) -> Vec<(f64, f64)> {
    let v: Vec<(f64, f64)> = r
        .telemetry
        .iter()
        .filter(|s| s.value.t_s >= t0 && s.value.t_s <= t1)
        .map(|s| {
            let v = match q {
                Quantity::Angle => s.value.shaft_angle_rad.to_degrees(),
                Quantity::Torque => s.value.torque_nm,
            };
            (s.value.t_s - t0, v)
        })
        .collect();
    let every = v.len().div_ceil(800).max(1);
    v.into_iter().step_by(every).collect()
}

/// The comparison as a table for people.
pub fn text(c: &Comparison) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "A: {}\nB: {}\naligned on {}", c.a, c.b, c.aligned_on);
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    let _ = writeln!(
        s,
        "{:<44} {:<34} {:>10} {:>10} {:>10}",
        "step", "figure", "A", "B", "B - A"
    );
    for r in &c.rows {
        let _ = writeln!(
            s,
            "{:<44} {:<34} {:>10} {:>10} {:>10}",
            r.step,
            r.figure,
            fmt(r.a),
            fmt(r.b),
            fmt(r.diff)
        );
    }
    s
}

/// Write one SVG overlay per step into `dir`; the files.
pub fn write_plots(dir: &Path, c: &Comparison) -> Result<Vec<std::path::PathBuf>, ReportError> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Write {
        path: dir.display().to_string(),
        source,
    })?;
    let mut files = Vec::new();
    for (i, o) in c.overlays.iter().enumerate() {
        let svg = report::svg_plot(
            &[(&o.a, "#1f5fbf", false), (&o.b, "#d62728", false)],
            None,
            &format!(
                "{}: A (blue) and B (red), {} against time from the step's start (s)",
                o.step, o.unit
            ),
        );
        let body = svg
            .trim_start_matches("<figure>")
            .split("<figcaption>")
            .next()
            .unwrap_or_default()
            .to_string();
        let path = dir.join(format!("{:02}.svg", i + 1));
        std::fs::write(&path, body).map_err(|source| ReportError::Write {
            path: path.display().to_string(),
            source,
        })?;
        files.push(path);
    }
    Ok(files)
}
