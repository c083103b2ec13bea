//! A plan run's report, from its recording alone: the results from the
//! `/test` marks, the plan from its attachment, a plot per step from
//! `/telemetry` and `/setpoint`. Written as a self-contained `index.html`
//! (inline SVG), `summary.json` and `junit.xml`; the same files whether
//! written at the end of the run or rebuilt later from the file.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use loadrig_record::Recording;
use serde::Serialize;

use crate::run::{RunResult, StepResult, Verdict};

/// Why a report could not be made.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The recording could not be read.
    #[error("cannot read the recording {path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
    /// It holds no plan run.
    #[error("{path} holds no test plan run (no plan_start on /test): run one with `loadrig test`")]
    NotAPlanRun {
        /// The file.
        path: String,
    },
    /// A file of the report could not be written.
    #[error("cannot write {path}: {source}")]
    Write {
        /// The file.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
}

/// One step's signal for its plot, in the units of files, time from the
/// step's start.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trace {
    /// `(t − t_start, value)`.
    pub measured: Vec<(f64, f64)>,
    /// `(t − t_start, target)`.
    pub target: Vec<(f64, f64)>,
}

/// A plan run read back from its recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlanRun {
    /// The recording.
    pub recording: String,
    /// The plan's results.
    #[serde(flatten)]
    pub result: RunResult,
    /// The plan's description.
    pub description: String,
    /// The plan file as run (its attachment).
    #[serde(skip)]
    pub plan_text: Option<String>,
    /// Per step (same order as `result.steps`), its plot's data.
    #[serde(skip)]
    pub traces: Vec<Option<Trace>>,
}

/// Points per plot at most (the rest decimated).
const PLOT_POINTS: usize = 800;

/// Read the plan run in `path`.
pub fn read(path: &Path) -> Result<PlanRun, ReportError> {
    let recording = Recording::open(path).map_err(|e| ReportError::Read {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    from_recording(&recording)
}

/// The plan run in `recording`.
pub fn from_recording(recording: &Recording) -> Result<PlanRun, ReportError> {
    let path = recording.path.display().to_string();
    let start = recording
        .test
        .iter()
        .find(|m| m.value.kind == "plan_start")
        .ok_or_else(|| ReportError::NotAPlanRun { path: path.clone() })?;
    let steps: Vec<StepResult> = recording
        .test
        .iter()
        .filter(|m| m.value.kind == "step_end")
        .filter_map(|m| serde_json::from_value(m.value.detail.clone()).ok())
        .collect();
    let end = recording.test.iter().find(|m| m.value.kind == "plan_end");
    let (verdict, reason, interrupted) = match end {
        Some(e) => (
            match e.value.verdict.as_str() {
                "pass" => Verdict::Pass,
                "fail" => Verdict::Fail,
                _ => Verdict::Aborted,
            },
            e.value.detail["reason"].as_str().map(str::to_string),
            e.value.detail["interrupted"].as_bool().unwrap_or(false),
        ),
        None => (
            Verdict::Aborted,
            Some("the recording ends before the plan did".into()),
            false,
        ),
    };
    let plan_text = recording
        .attachments
        .iter()
        .find(|a| a.name.starts_with("plan "))
        .map(|a| String::from_utf8_lossy(&a.data).into_owned());
    let traces = steps.iter().map(|s| trace_of(recording, s)).collect();
    Ok(PlanRun {
        recording: path,
        result: RunResult {
            plan: start.value.name.clone(),
            verdict,
            steps,
            reason,
            interrupted,
        },
        description: start.value.detail["description"]
            .as_str()
            .unwrap_or_default()
            .to_string(),
        plan_text,
        traces,
    })
}

fn trace_of(recording: &Recording, step: &StepResult) -> Option<Trace> {
    let plot = step.plot.as_ref()?;
    let (t0, t1) = (step.t_start_s, step.t_end_s);
    let angle = plot.signal == "encoder";
    let inside = |t: f64| t >= t0 && t <= t1;
    let measured: Vec<(f64, f64)> = recording
        .telemetry
        .iter()
        .filter(|s| inside(s.value.t_s))
        .map(|s| {
            let v = if angle {
                s.value.shaft_angle_rad.to_degrees()
            } else {
                s.value.torque_nm
            };
            (s.value.t_s - t0, v)
        })
        .collect();
    let target: Vec<(f64, f64)> = recording
        .setpoints
        .iter()
        .filter(|s| inside(s.value.t_s))
        .filter_map(|s| {
            let v = if angle {
                s.value.target_angle_rad.map(f64::to_degrees)
            } else {
                s.value.target_torque_nm
            };
            v.map(|v| (s.value.t_s - t0, v))
        })
        .collect();
    Some(Trace {
        measured: decimate(measured),
        target: decimate(target),
    })
}

fn decimate(v: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    if v.len() <= PLOT_POINTS {
        return v;
    }
    let every = v.len().div_ceil(PLOT_POINTS);
    v.into_iter().step_by(every).collect()
}

/// The JSON summary (`--json`, `summary.json`), with the golden run's
/// results beside when given.
pub fn summary_json(run: &PlanRun, golden: Option<&PlanRun>) -> serde_json::Value {
    let mut v = serde_json::to_value(run).unwrap_or_default();
    if let (Some(g), Some(obj)) = (golden, v.as_object_mut()) {
        obj.insert(
            "golden".into(),
            serde_json::json!({
                "recording": g.recording,
                "verdict": g.result.verdict,
                "steps": g.result.steps,
            }),
        );
    }
    v
}

/// Write `index.html`, `summary.json` and `junit.xml` into `dir`; the
/// files written.
pub fn write(
    dir: &Path,
    run: &PlanRun,
    golden: Option<&PlanRun>,
) -> Result<Vec<PathBuf>, ReportError> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Write {
        path: dir.display().to_string(),
        source,
    })?;
    let files = [
        ("index.html", html(run, golden)),
        (
            "summary.json",
            serde_json::to_string_pretty(&summary_json(run, golden)).unwrap_or_default() + "\n",
        ),
        ("junit.xml", junit(run)),
    ];
    let mut out = Vec::new();
    for (name, text) in files {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|source| ReportError::Write {
            path: path.display().to_string(),
            source,
        })?;
        out.push(path);
    }
    Ok(out)
}

/// Escape for HTML and XML text and attributes.
pub fn escape(s: &str) -> String {
    let mut o = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => o.push_str("&amp;"),
            '<' => o.push_str("&lt;"),
            '>' => o.push_str("&gt;"),
            '"' => o.push_str("&quot;"),
            '\'' => o.push_str("&apos;"),
            c => o.push(c),
        }
    }
    o
}

/// The JUnit XML of a run: one test case per step, failures with their
/// reason, aborted steps as errors.
pub fn junit(run: &PlanRun) -> String {
    let r = &run.result;
    let failures = r
        .steps
        .iter()
        .filter(|s| s.verdict == Verdict::Fail)
        .count();
    let errors = r
        .steps
        .iter()
        .filter(|s| s.verdict == Verdict::Aborted)
        .count();
    let time: f64 = r.steps.iter().map(|s| s.t_end_s - s.t_start_s).sum();
    let mut x = String::from("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    let _ = writeln!(
        x,
        "<testsuites name=\"loadrig\" tests=\"{}\" failures=\"{failures}\" errors=\"{errors}\">",
        r.steps.len()
    );
    let _ = writeln!(
        x,
        "  <testsuite name=\"{}\" tests=\"{}\" failures=\"{failures}\" errors=\"{errors}\" time=\"{time:.3}\">",
        escape(&r.plan),
        r.steps.len()
    );
    for s in &r.steps {
        let _ = write!(
            x,
            "    <testcase name=\"{}\" classname=\"{}\" time=\"{:.3}\"",
            escape(&s.name),
            escape(&r.plan),
            s.t_end_s - s.t_start_s
        );
        let reason = escape(s.reason.as_deref().unwrap_or(""));
        match s.verdict {
            Verdict::Pass => x.push_str("/>\n"),
            Verdict::Fail => {
                let _ = writeln!(
                    x,
                    ">\n      <failure message=\"{reason}\" type=\"limit\"/>\n    </testcase>"
                );
            }
            Verdict::Aborted => {
                let _ = writeln!(
                    x,
                    ">\n      <error message=\"{reason}\" type=\"aborted\"/>\n    </testcase>"
                );
            }
        }
    }
    x.push_str("  </testsuite>\n</testsuites>\n");
    x
}

fn verdict_class(v: Verdict) -> &'static str {
    v.name()
}

fn fmt(v: f64) -> String {
    // No "-0.0000" for a value that rounds to zero.
    let v = if v.abs() < 5e-5 { 0.0 } else { v };
    if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.4}")
    }
}

/// The self-contained HTML report.
pub fn html(run: &PlanRun, golden: Option<&PlanRun>) -> String {
    let r = &run.result;
    let mut h = String::new();
    h.push_str("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">\n");
    let _ = writeln!(h, "<title>loadrig test: {}</title>", escape(&r.plan));
    h.push_str(
        "<style>body{font-family:sans-serif;margin:2em;max-width:70em}table{border-collapse:collapse;margin:1em 0}\
td,th{border:1px solid #bbb;padding:.25em .5em;text-align:left;vertical-align:top}\
.pass{color:#0a6b0a;font-weight:bold}.fail{color:#b00;font-weight:bold}.aborted{color:#b06000;font-weight:bold}\
pre{background:#f4f4f4;padding:1em;overflow:auto}table.fig{margin:0;font-size:90%}table.fig td,table.fig th{padding:.1em .4em}svg{background:#fff;border:1px solid #ccc}</style>\n</head><body>\n",
    );
    let _ = writeln!(
        h,
        "<h1>Test plan {}: <span class=\"{}\">{}</span></h1>",
        escape(&r.plan),
        verdict_class(r.verdict),
        r.verdict.name().to_uppercase()
    );
    if !run.description.is_empty() {
        let _ = writeln!(h, "<p>{}</p>", escape(&run.description));
    }
    let _ = writeln!(
        h,
        "<p>Recording: <code>{}</code></p>",
        escape(&run.recording)
    );
    if let Some(reason) = &r.reason {
        let _ = writeln!(h, "<p class=\"aborted\">Aborted: {}</p>", escape(reason));
    }
    if let Some(g) = golden {
        let _ = writeln!(
            h,
            "<p>Golden run: <code>{}</code> ({})</p>",
            escape(&g.recording),
            g.result.verdict.name()
        );
    }
    h.push_str("<h2>Steps</h2>\n<table><tr><th>#</th><th>step</th><th>verdict</th><th>t, s</th><th>limits</th><th>figures</th></tr>\n");
    for s in &r.steps {
        let golden_step = golden.and_then(|g| g.result.steps.iter().find(|x| x.name == s.name));
        let limits: Vec<String> = s
            .limits
            .iter()
            .map(|l| {
                format!(
                    "<span class=\"{}\">{}</span> {} = {} ({})",
                    if l.pass { "pass" } else { "fail" },
                    if l.pass { "✓" } else { "✗" },
                    escape(&l.figure),
                    l.value.map_or("—".into(), fmt),
                    escape(&bounds(l.min, l.max))
                )
            })
            .collect();
        let figures = figure_table(s, golden_step);
        let _ = writeln!(
            h,
            "<tr><td>{}</td><td>{}{}</td><td class=\"{}\">{}</td><td>{:.3}–{:.3}</td><td>{}</td><td>{}</td></tr>",
            s.index + 1,
            escape(&s.name),
            s.reason
                .as_ref()
                .map(|r| format!("<br><small>{}</small>", escape(r)))
                .unwrap_or_default(),
            verdict_class(s.verdict),
            s.verdict.name(),
            s.t_start_s,
            s.t_end_s,
            limits.join("<br>"),
            figures
        );
    }
    h.push_str("</table>\n<h2>Plots</h2>\n");
    for (s, t) in r.steps.iter().zip(&run.traces) {
        let (Some(t), Some(p)) = (t, &s.plot) else {
            continue;
        };
        let unit = if p.signal == "encoder" { "°" } else { "N·m" };
        let _ = writeln!(
            h,
            "<h3>{}. {} <span class=\"{}\">{}</span></h3>",
            s.index + 1,
            escape(&s.name),
            verdict_class(s.verdict),
            s.verdict.name()
        );
        let band = p
            .band
            .map(|[a, b, lo, hi]| [a - s.t_start_s, b - s.t_start_s, lo, hi]);
        h.push_str(&svg_plot(
            &[(&t.measured, "#1f5fbf", false), (&t.target, "#444", true)],
            band,
            &format!(
                "{} ({unit}) against time from the step's start (s)",
                p.signal
            ),
        ));
    }
    if let Some(text) = &run.plan_text {
        let _ = writeln!(h, "<h2>The plan as run</h2>\n<pre>{}</pre>", escape(text));
    }
    h.push_str("</body></html>\n");
    h
}

/// A step's figures as a small table: measured, true (simulated rig) and,
/// with a golden run, its measured value and the difference.
fn figure_table(s: &StepResult, golden: Option<&StepResult>) -> String {
    if s.figures.is_empty() {
        return String::new();
    }
    let mut names: Vec<&str> = s
        .figures
        .keys()
        .map(|k| k.strip_prefix("true.").unwrap_or(k))
        .collect();
    names.dedup();
    names.sort_unstable();
    names.dedup();
    let cell = |v: Option<f64>| v.map_or("—".to_string(), fmt);
    let mut t =
        String::from("<table class=\"fig\"><tr><th>figure</th><th>measured</th><th>true</th>");
    if golden.is_some() {
        t.push_str("<th>golden</th><th>Δ</th>");
    }
    t.push_str("</tr>");
    for name in names {
        let measured = s.figures.get(name).copied();
        let truth = s.figures.get(&format!("true.{name}")).copied();
        let _ = write!(
            t,
            "<tr><td>{}</td><td>{}</td><td>{}</td>",
            escape(name),
            cell(measured),
            cell(truth)
        );
        if let Some(g) = golden {
            let gv = g.figures.get(name).copied();
            let _ = write!(
                t,
                "<td>{}</td><td>{}</td>",
                cell(gv),
                cell(measured.zip(gv).map(|(a, b)| a - b))
            );
        }
        t.push_str("</tr>");
    }
    t.push_str("</table>");
    t
}

fn bounds(min: Option<f64>, max: Option<f64>) -> String {
    match (min, max) {
        (Some(a), Some(b)) => format!("in [{a}, {b}]"),
        (Some(a), None) => format!("≥ {a}"),
        (None, Some(b)) => format!("≤ {b}"),
        (None, None) => "any".into(),
    }
}

/// One line of a plot: its `(x, y)` points, its colour, dashed or not.
pub type Line<'a> = (&'a [(f64, f64)], &'a str, bool);

/// An SVG line plot of `lines`, with the limit band `[t0, t1, lo, hi]`
/// shaded.
pub fn svg_plot(lines: &[Line<'_>], band: Option<[f64; 4]>, caption: &str) -> String {
    let (w, hgt, m) = (640.0, 220.0, 48.0);
    let mut xs = lines
        .iter()
        .flat_map(|l| l.0.iter().map(|p| p.0))
        .collect::<Vec<_>>();
    let mut ys = lines
        .iter()
        .flat_map(|l| l.0.iter().map(|p| p.1))
        .collect::<Vec<_>>();
    if let Some([a, b, lo, hi]) = band {
        xs.extend([a, b]);
        ys.extend([lo, hi]);
    }
    let range = |v: &[f64]| {
        let lo = v
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .fold(f64::INFINITY, f64::min);
        let hi = v
            .iter()
            .copied()
            .filter(|x| x.is_finite())
            .fold(f64::NEG_INFINITY, f64::max);
        if !lo.is_finite() {
            (0.0, 1.0)
        } else if hi - lo < 1e-9 {
            (lo - 0.5, hi + 0.5)
        } else {
            let pad = (hi - lo) * 0.05;
            (lo - pad, hi + pad)
        }
    };
    let (x0, x1) = {
        let (lo, hi) = range(&xs);
        // No padding in time: the plot starts at the step's start.
        let pad = (hi - lo) / 1.1 * 0.05;
        (lo + pad, hi - pad)
    };
    let (y0, y1) = range(&ys);
    let px = |x: f64| m + (x - x0) / (x1 - x0) * (w - 2.0 * m);
    let py = |y: f64| hgt - m + (y - y0) / (y1 - y0) * -(hgt - 2.0 * m);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "<figure><svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w}\" height=\"{hgt}\" viewBox=\"0 0 {w} {hgt}\">"
    );
    if let Some([a, b, lo, hi]) = band {
        let _ = writeln!(
            s,
            "<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#2ca02c\" fill-opacity=\"0.18\" stroke=\"#2ca02c\" stroke-dasharray=\"3,2\"/>",
            px(a),
            py(hi),
            (px(b) - px(a)).max(1.0),
            (py(lo) - py(hi)).max(1.0)
        );
    }
    let _ = writeln!(
        s,
        "<line x1=\"{m}\" y1=\"{b}\" x2=\"{r}\" y2=\"{b}\" stroke=\"#000\"/><line x1=\"{m}\" y1=\"{m}\" x2=\"{m}\" y2=\"{b}\" stroke=\"#000\"/>",
        b = hgt - m,
        r = w - m
    );
    for (v, x, y, anchor) in [
        (y1, m - 4.0, m + 4.0, "end"),
        (y0, m - 4.0, hgt - m, "end"),
        (x0, m, hgt - m + 14.0, "middle"),
        (x1, w - m, hgt - m + 14.0, "middle"),
    ] {
        let v = if v.abs() < 5e-3 { 0.0 } else { v };
        let _ = writeln!(
            s,
            "<text x=\"{x:.1}\" y=\"{y:.1}\" font-size=\"10\" text-anchor=\"{anchor}\">{v:.2}</text>"
        );
    }
    for (points, colour, dashed) in lines {
        if points.is_empty() {
            continue;
        }
        let pts: Vec<String> = points
            .iter()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
            .collect();
        let _ = writeln!(
            s,
            "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.2\"{} points=\"{}\"/>",
            if *dashed {
                " stroke-dasharray=\"5,3\""
            } else {
                ""
            },
            pts.join(" ")
        );
    }
    let _ = writeln!(
        s,
        "</svg><figcaption>{}</figcaption></figure>",
        escape(caption)
    );
    s
}
