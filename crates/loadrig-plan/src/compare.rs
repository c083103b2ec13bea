//! Two plan runs side by side, aligned on their steps (by step name): each
//! figure of both with its difference, and the overlays of the two signals
//! aligned on each step's start. Runs that are not both plan runs are
//! compared level by level by `loadrig_analysis::compare`.

use std::path::Path;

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

/// Two plan runs compared step by step (by step name); `None` when either
/// recording is not a plan run (then `loadrig_analysis::compare` aligns
/// their constant-target levels).
pub fn by_plan_steps(a: &Recording, b: &Recording) -> Option<Comparison> {
    match (report::from_recording(a), report::from_recording(b)) {
        (Ok(ra), Ok(rb)) => Some(by_steps(&ra, &rb)),
        _ => None,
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
