//! The characterization report: PNG plots (torque against twist with the
//! fitted flanks, friction against velocity, Bode plots with coherence)
//! and a markdown page with the identified values, the rig fragment and
//! the JSON beside them.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use loadrig_ident::{Estimate, FrfPoint};
use loadrig_sim::RigParams;
use plotters::prelude::*;

use super::Characterization;
use loadrig_analysis::png_canvas::{Series, Style, xy_chart};

/// Why the report could not be written.
#[derive(Debug, thiserror::Error)]
#[error("cannot write the report's {path}: {message}")]
pub struct ReportError {
    /// The file.
    pub path: String,
    /// What went wrong.
    pub message: String,
}

/// What a simulated rig's file says the identified values are (for the
/// report's truth column; None on a real bench).
#[derive(Debug, Clone, Copy)]
pub struct KnownRig {
    /// Series stiffness of the clutch-held shaft, N·m/rad.
    pub stiffness_nm_per_rad: f64,
    /// Backlash at the reducer output, rad.
    pub backlash_rad: f64,
    /// Stiction at the reducer output, N·m.
    pub stiction_nm: f64,
    /// Coulomb friction at the reducer output, N·m.
    pub coulomb_nm: f64,
    /// Viscous friction at the reducer output, N·m·s/rad.
    pub viscous_nm_s_per_rad: f64,
    /// The clutch-held torsional mode, Hz.
    pub torsional_mode_hz: f64,
    /// The transducer's zero offset, N·m.
    pub offset_nm: f64,
    /// The transducer's noise, N·m.
    pub noise_std_nm: f64,
    /// Motor-side inertia at the reducer output, kg·m².
    pub motor_side_inertia_kg_m2: f64,
    /// Everything that turns with the reducer output, clutch released, kg·m².
    pub total_inertia_kg_m2: f64,
    /// The shaft side, kg·m².
    pub shaft_side_inertia_kg_m2: f64,
}

impl KnownRig {
    /// From a rig file. Friction as the sequence measures it at the reducer
    /// output with the clutch released: Coulomb and viscous of the drive and
    /// the shaft's bearings together; the breakaway of the drive side alone
    /// (at rest the backlash decouples the shaft, whose bearings break away
    /// only once the drive is already moving).
    pub fn from_rig(rig: &RigParams) -> Self {
        let m = rig.effective_motor_friction();
        let s = &rig.friction.shaft;
        Self {
            stiffness_nm_per_rad: rig.stiffness_nm_per_rad(),
            backlash_rad: rig.reducer.backlash_rad,
            stiction_nm: m.stiction_nm,
            coulomb_nm: m.coulomb_nm + s.coulomb_nm,
            viscous_nm_s_per_rad: m.viscous_nm_s_per_rad + s.viscous_nm_s_per_rad,
            torsional_mode_hz: rig.torsional_modes().shaft_held_hz,
            offset_nm: rig.torque_sensor.offset_nm,
            noise_std_nm: rig.torque_sensor.noise_std_nm,
            motor_side_inertia_kg_m2: rig.motor_side_inertia_kg_m2(),
            total_inertia_kg_m2: rig.motor_side_inertia_kg_m2() + rig.shaft_side_inertia_kg_m2(),
            shaft_side_inertia_kg_m2: rig.shaft_side_inertia_kg_m2(),
        }
    }
}

fn err(path: &Path, e: impl std::fmt::Display) -> ReportError {
    ReportError {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

const GREY: RGBColor = RGBColor(170, 170, 170);
const RED: RGBColor = RGBColor(214, 39, 40);
const BLUE: RGBColor = RGBColor(31, 119, 180);
const GREEN: RGBColor = RGBColor(44, 160, 44);

fn xy(
    path: &Path,
    title: &str,
    x_desc: &str,
    y_desc: &str,
    series: &[Series],
) -> Result<PathBuf, ReportError> {
    xy_chart(
        path,
        (900, 560),
        (title, x_desc, y_desc),
        series,
        SeriesLabelPosition::UpperLeft,
    )
    .map_err(|e| err(path, e))
}

/// Gain (dB), phase (°) and coherence against frequency on a log axis.
fn bode(
    path: &Path,
    title: &str,
    sets: &[(&str, &[FrfPoint], RGBColor)],
) -> Result<PathBuf, ReportError> {
    let pts: Vec<&FrfPoint> = sets.iter().flat_map(|s| s.1.iter()).collect();
    if pts.len() < 2 {
        return Err(err(path, "no frequency response to plot"));
    }
    let f0 = pts.iter().map(|p| p.frequency_hz).fold(f64::MAX, f64::min);
    let f1 = pts.iter().map(|p| p.frequency_hz).fold(f64::MIN, f64::max);
    let g0 = pts
        .iter()
        .map(|p| p.gain_db)
        .fold(f64::MAX, f64::min)
        .max(-80.0)
        - 3.0;
    let g1 = pts
        .iter()
        .map(|p| p.gain_db)
        .fold(f64::MIN, f64::max)
        .min(80.0)
        + 3.0;
    let p0 = pts
        .iter()
        .map(|p| p.phase_deg)
        .fold(f64::MAX, f64::min)
        .max(-720.0)
        - 10.0;
    let p1 = pts
        .iter()
        .map(|p| p.phase_deg)
        .fold(f64::MIN, f64::max)
        .min(720.0)
        + 10.0;
    let mut canvas = loadrig_analysis::png_canvas::PngCanvas::new(path, (900, 800));
    {
        let root = canvas.root();
        root.fill(&WHITE).map_err(|e| err(path, e))?;
        let root = root
            .titled(title, ("sans-serif", 22))
            .map_err(|e| err(path, e))?;
        let areas = root.split_evenly((3, 1));
        let panels: [(&str, f64, f64); 3] = [
            ("gain (dB)", g0, g1),
            ("phase (°)", p0, p1),
            ("coherence", 0.0, 1.05),
        ];
        for (k, (area, (desc, lo, hi))) in areas.iter().zip(panels).enumerate() {
            let mut c = ChartBuilder::on(area)
                .margin(8)
                // Room for half of the last frequency's label.
                .margin_right(24)
                .x_label_area_size(if k == 2 { 40 } else { 20 })
                .y_label_area_size(72)
                .build_cartesian_2d((f0..f1).log_scale(), lo..hi)
                .map_err(|e| err(path, e))?;
            let mut mesh = c.configure_mesh();
            mesh.y_desc(desc)
                .label_style(("sans-serif", 14))
                .x_label_formatter(&|f| format!("{f}"));
            if k == 2 {
                mesh.x_desc("frequency (Hz)");
            }
            mesh.draw().map_err(|e| err(path, e))?;
            for (label, frf, color) in sets {
                let color = *color;
                let value = |p: &FrfPoint| match k {
                    0 => p.gain_db,
                    1 => p.phase_deg,
                    _ => p.coherence,
                };
                let anno = c
                    .draw_series(LineSeries::new(
                        frf.iter().map(|p| (p.frequency_hz, value(p))),
                        color.stroke_width(2),
                    ))
                    .map_err(|e| err(path, e))?;
                if k == 0 {
                    anno.label(*label).legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 22, y)], color.stroke_width(3))
                    });
                }
            }
            if k == 0 {
                c.configure_series_labels()
                    .position(SeriesLabelPosition::LowerLeft)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .label_font(("sans-serif", 14))
                    .draw()
                    .map_err(|e| err(path, e))?;
            }
        }
        root.present().map_err(|e| err(path, e))?;
    }
    canvas.save().map_err(|e| err(path, e))?;
    Ok(path.to_path_buf())
}

/// Write the plots into `dir`; returns the files written (figures whose
/// phase did not run are left out).
pub fn write_plots(dir: &Path, c: &Characterization) -> Result<Vec<PathBuf>, ReportError> {
    let mut out = Vec::new();
    let raw = &c.raw;
    if !raw.rest_torque_nm.is_empty() {
        out.push(xy(
            &dir.join("transducer_at_rest.png"),
            "Transducer at rest (drive off, clutch released)",
            "time (s)",
            "torque (N·m)",
            &[Series {
                label: "reading".into(),
                points: raw
                    .rest_torque_nm
                    .iter()
                    .enumerate()
                    .map(|(i, &v)| (i as f64 * 1e-3, v))
                    .collect(),
                color: BLUE,
                style: Style::Line,
            }],
        )?);
    }
    if let Some(f) = &raw.spring {
        let twist = |s: &loadrig_ident::RampSample| (s.motor_angle_rad - s.shaft_angle_rad) * 1e3;
        let mut series = vec![
            Series {
                label: "reported twist (quantized)".into(),
                points: raw.ramp.iter().map(|s| (twist(s), s.torque_nm)).collect(),
                color: GREY,
                style: Style::Dots(1),
            },
            Series {
                label: "level crossings".into(),
                points: f
                    .crossings
                    .iter()
                    .map(|x| (x.twist_rad * 1e3, x.torque_nm))
                    .collect(),
                color: RED,
                style: Style::Dots(4),
            },
        ];
        let k = f.stiffness_nm_per_rad.value;
        let tmax = raw
            .ramp
            .iter()
            .map(|s| s.torque_nm.abs())
            .fold(0.0, f64::max);
        for (contact, sign) in [
            (f.contact_positive_rad.value, 1.0),
            (f.contact_negative_rad.value, -1.0),
        ] {
            series.push(Series {
                label: format!(
                    "fit, {} flank",
                    if sign > 0.0 { "positive" } else { "negative" }
                ),
                points: vec![
                    (contact * 1e3, 0.0),
                    ((contact + sign * tmax / k) * 1e3, sign * tmax),
                ],
                color: if sign > 0.0 { BLUE } else { GREEN },
                style: Style::Line,
            });
        }
        out.push(xy(
            &dir.join("stiffness_backlash.png"),
            &format!(
                "Torque against twist, shaft held: k = {:.0} N·m/rad, backlash = {:.2} mrad",
                k,
                f.backlash_rad.value * 1e3
            ),
            "twist = reducer output − shaft (mrad)",
            "transducer torque (N·m)",
            &series,
        )?);
    }
    if let Some(f) = &raw.friction {
        let model = |v: f64| {
            f.coulomb_nm.value * v.signum() + f.viscous_nm_s_per_rad.value * v + f.offset_nm.value
        };
        let vmax = f
            .points
            .iter()
            .map(|p| p.velocity_rad_s.abs())
            .fold(0.0, f64::max);
        let n = 50;
        let fit = |sign: f64| {
            (1..=n)
                .map(|i| {
                    let v = sign * vmax * i as f64 / n as f64;
                    (v, model(v))
                })
                .collect()
        };
        out.push(xy(
            &dir.join("friction.png"),
            &format!(
                "Friction at the reducer output (clutch released): Coulomb {:.3} N·m, viscous {:.4} N·m·s/rad",
                f.coulomb_nm.value, f.viscous_nm_s_per_rad.value
            ),
            "velocity (rad/s)",
            "drive torque (N·m)",
            &[
                Series {
                    label: "measured (mean of each run)".into(),
                    points: f
                        .points
                        .iter()
                        .map(|p| (p.velocity_rad_s, p.torque_nm.value))
                        .collect(),
                    color: RED,
                    style: Style::Dots(5),
                },
                Series {
                    label: "fit".into(),
                    points: fit(1.0),
                    color: BLUE,
                    style: Style::Line,
                },
                Series {
                    label: String::new(),
                    points: fit(-1.0),
                    color: BLUE,
                    style: Style::Line,
                },
            ],
        )?);
    }
    if !raw.torsional_frf.is_empty() {
        out.push(bode(
            &dir.join("bode_torsional.png"),
            "Torque command to transducer, clutch holding (the torsional mode)",
            &[("open loop, device torque mode", &raw.torsional_frf, RED)],
        )?);
    }
    for (name, file, title) in [
        (
            &c.torque_loop,
            "bode_torque_loop.png",
            "Torque loop (clutch holding): T = target to torque, S = injection at the angle command",
        ),
        (
            &c.position_loop,
            "bode_position_loop.png",
            "Position loop (clutch released): T = target to shaft, S = injection at the torque command",
        ),
    ] {
        if let Some(l) = name {
            out.push(bode(
                &dir.join(file),
                title,
                &[
                    (&format!("T ({})", l.controller), &l.frf, BLUE),
                    ("S", &l.sensitivity, RED),
                ],
            )?);
        }
    }
    Ok(out)
}

/// One identified value with what the rig file says (for tables).
#[derive(Debug, Clone, Copy)]
pub struct Row {
    /// The value's name.
    pub name: &'static str,
    /// Unit as shown (after `scale`).
    pub unit: &'static str,
    /// Factor from SI to the unit shown.
    pub scale: f64,
    /// The identified value, SI (None: not identified).
    pub estimate: Option<Estimate>,
    /// What the rig file says, SI (None on a bench).
    pub truth: Option<f64>,
}

/// The identified values in the order every table shows them.
pub fn rows(c: &Characterization, known: Option<&KnownRig>) -> Vec<Row> {
    let t = |f: fn(&KnownRig) -> f64| known.map(f);
    let f = c.motor_friction;
    let tr = c.transducer;
    let bw = |l: &Option<super::LoopResponse>| l.as_ref().and_then(|l| l.bandwidth_hz);
    let r = |name, unit, scale, estimate, truth| Row {
        name,
        unit,
        scale,
        estimate,
        truth,
    };
    vec![
        r(
            "stiffness",
            "N·m/rad",
            1.0,
            c.stiffness_nm_per_rad,
            t(|k| k.stiffness_nm_per_rad),
        ),
        r(
            "backlash",
            "mrad",
            1e3,
            c.backlash_rad,
            t(|k| k.backlash_rad),
        ),
        r(
            "stiction (drive breakaway)",
            "N·m",
            1.0,
            f.and_then(|f| f.stiction_nm),
            t(|k| k.stiction_nm),
        ),
        r(
            "Coulomb friction",
            "N·m",
            1.0,
            f.map(|f| f.coulomb_nm),
            t(|k| k.coulomb_nm),
        ),
        r(
            "viscous friction",
            "N·m·s/rad",
            1.0,
            f.map(|f| f.viscous_nm_s_per_rad),
            t(|k| k.viscous_nm_s_per_rad),
        ),
        r(
            "torsional mode (clutch held)",
            "Hz",
            1.0,
            c.torsional_mode_hz,
            t(|k| k.torsional_mode_hz),
        ),
        r(
            "motor-side inertia",
            "kg·m²",
            1.0,
            c.motor_side_inertia_kg_m2,
            t(|k| k.motor_side_inertia_kg_m2),
        ),
        r(
            "total inertia (clutch released)",
            "kg·m²",
            1.0,
            c.total_inertia_kg_m2,
            t(|k| k.total_inertia_kg_m2),
        ),
        r(
            "shaft-side inertia",
            "kg·m²",
            1.0,
            c.shaft_side_inertia_kg_m2,
            t(|k| k.shaft_side_inertia_kg_m2),
        ),
        r(
            "transducer offset",
            "N·m",
            1.0,
            tr.map(|t| t.offset_nm),
            t(|k| k.offset_nm),
        ),
        r(
            "transducer noise",
            "N·m",
            1.0,
            tr.map(|t| t.noise_std_nm),
            t(|k| k.noise_std_nm),
        ),
        r(
            "hysteresis (commanded torque)",
            "N·m",
            1.0,
            c.hysteresis_nm,
            None,
        ),
        r("torque loop bandwidth", "Hz", 1.0, bw(&c.torque_loop), None),
        r(
            "position loop bandwidth",
            "Hz",
            1.0,
            bw(&c.position_loop),
            None,
        ),
    ]
}

/// `v` with `digits` significant digits (plain, or in e-notation when it is
/// very small or large).
pub fn significant(v: f64, digits: usize) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if v == 0.0 {
        return "0".into();
    }
    let magnitude = v.abs().log10().floor() as i32;
    if !(-3..6).contains(&magnitude) {
        return format!("{:.*e}", digits.saturating_sub(1), v);
    }
    let decimals = (digits as i32 - 1 - magnitude).max(0) as usize;
    format!("{v:.decimals$}")
}

fn markdown_row(out: &mut String, r: &Row) {
    let v = r.estimate.map_or("—".into(), |e| {
        format!(
            "{} ± {}",
            significant(e.value * r.scale, 4),
            significant(e.std * r.scale, 2)
        )
    });
    let t = match (r.estimate, r.truth) {
        (Some(e), Some(t)) => format!(
            "{} | {:+.1} % | {}",
            significant(t * r.scale, 4),
            100.0 * (e.value - t) / t,
            if e.covers(t, 3.0) { "yes" } else { "no" }
        ),
        (None, Some(t)) => format!("{} | | ", significant(t * r.scale, 4)),
        _ => " | | ".into(),
    };
    let _ = writeln!(out, "| {} | {} | {v} | {t} |", r.name, r.unit);
}

/// The markdown page (values, loops, plots, failures).
pub fn page(
    c: &Characterization,
    truth: Option<&KnownRig>,
    plots: &[PathBuf],
    source: &str,
) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Characterization of {source}\n\n{:.1} s of rig time; phases finished: {}.{}\n",
        c.rig_time_s,
        c.completed.join(", "),
        c.stopped
            .as_ref()
            .map_or(String::new(), |w| format!("\n\n**Stopped early:** {w}"))
    );
    let _ = writeln!(
        s,
        "Uncertainties are one standard deviation; \"covered\" means the rig file's value lies within 3 of them.\n"
    );
    let _ = writeln!(
        s,
        "| quantity | unit | identified | rig file | error | covered |\n| --- | --- | --- | --- | --- | --- |"
    );
    for r in rows(c, truth) {
        markdown_row(&mut s, &r);
    }
    let _ = writeln!(
        s,
        "\n## Loops\n\n| loop | controller | bandwidth (Hz) | gain margin (dB) | phase margin (°) | gain crossover (Hz) | peak |S| (dB) |\n| --- | --- | --- | --- | --- | --- | --- |"
    );
    let opt = |v: Option<f64>| v.map_or("—".into(), |v| format!("{v:.1}"));
    for (name, l) in [
        ("torque (clutch holding)", &c.torque_loop),
        ("position (clutch released)", &c.position_loop),
    ] {
        if let Some(l) = l {
            let _ = writeln!(
                s,
                "| {name} | {} | {} | {} | {} | {} | {} |",
                l.controller,
                l.bandwidth_hz
                    .map_or("—".into(), |b| format!("{:.2} ± {:.2}", b.value, b.std)),
                opt(l.gain_margin_db),
                opt(l.phase_margin_deg),
                opt(l.gain_crossover_hz),
                opt(l.peak_sensitivity_db)
            );
        }
    }
    if let Some(b) = c.arc_bounds {
        let _ = writeln!(
            s,
            "\n## ARC parameter bounds\n\nθ1 ∈ [{:.0}, {:.0}] N·m/rad, θ2 ∈ [{:.2}, {:.2}] N·m (rule: `characterize::arc_bounds`).",
            b.theta1_min_nm_per_rad, b.theta1_max_nm_per_rad, b.theta2_min_nm, b.theta2_max_nm
        );
    }
    if !c.fit_failures.is_empty() {
        let _ = writeln!(s, "\n## Fits that could not be made\n");
        for f in &c.fit_failures {
            let _ = writeln!(s, "- {f}");
        }
    }
    let _ = writeln!(s, "\n## Plots\n");
    for p in plots {
        if let Some(name) = p.file_name().map(|n| n.to_string_lossy()) {
            let _ = writeln!(s, "![{name}]({name})\n");
        }
    }
    let _ = writeln!(
        s,
        "Files beside this page: `characterization.json` (every value above), `identified-rig.toml` (the rig fragment for `--rig`)."
    );
    s
}

/// Write the whole report into `dir`: `report.md`, the plots,
/// `characterization.json` (`json`, the results as the CLI prints them) and
/// `identified-rig.toml` (the fragment over `base`, named `extends`).
/// Returns the page's path.
pub fn write_report(
    dir: &Path,
    c: &Characterization,
    known: Option<&KnownRig>,
    source: &str,
    json: &str,
    fragment: &str,
) -> Result<PathBuf, ReportError> {
    std::fs::create_dir_all(dir)
        .map_err(|e| err(dir, format!("{e}: choose a folder you can write to")))?;
    let plots = write_plots(dir, c)?;
    let md = page(c, known, &plots, source);
    for (name, text) in [
        ("report.md", md.as_str()),
        ("characterization.json", json),
        ("identified-rig.toml", fragment),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|e| err(&path, e))?;
    }
    Ok(dir.join("report.md"))
}
