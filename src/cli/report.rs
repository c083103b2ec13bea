//! `loadrig report FILE.mcap`: the paper-style error table, step metrics,
//! link figures and events of one recorded run, from the file alone.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;

use loadrig_analysis::report::{
    DEFAULT_HOLD_S, DEFAULT_MIN_SEGMENT_S, LinkFigures, Quantity, Report, ReportOptions,
};

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// The recording (.mcap), finished or cut short by a crash.
    #[arg(value_name = "FILE.mcap")]
    pub file: PathBuf,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// How the run is cut into segments.
    #[command(flatten)]
    pub segments: SegmentArgs,
    /// A test plan's run (`loadrig test`): write its report (index.html,
    /// summary.json, junit.xml) into this folder, rebuilt from the
    /// recording alone, instead of the error table.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
}

/// How a recording is cut into constant-target segments (`report`,
/// `compare`).
#[derive(Debug, clap::Args)]
pub struct SegmentArgs {
    /// Hold window at the end of each segment, s (its last third when the
    /// segment lasts less than twice this).
    #[arg(long, value_name = "S", default_value_t = DEFAULT_HOLD_S)]
    pub hold_s: f64,
    /// Shortest constant-target segment reported, s.
    #[arg(long, value_name = "S", default_value_t = DEFAULT_MIN_SEGMENT_S)]
    pub min_segment_s: f64,
    /// Report on this quantity instead of the one the recording suggests.
    #[arg(long, value_enum)]
    pub mode: Option<ModeArg>,
}

impl SegmentArgs {
    /// The report's options for these flags.
    pub fn options(&self) -> ReportOptions {
        ReportOptions {
            hold_s: self.hold_s,
            min_segment_s: self.min_segment_s,
            quantity: self.mode.map(ModeArg::quantity),
            ..ReportOptions::default()
        }
    }
}

/// `--mode`: what the segments are about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// The loaded shaft's angle (position loading).
    Angle,
    /// The transducer's torque (torque loading).
    Torque,
}

impl ModeArg {
    /// The report's quantity for this choice.
    pub fn quantity(self) -> Quantity {
        match self {
            ModeArg::Angle => Quantity::Angle,
            ModeArg::Torque => Quantity::Torque,
        }
    }
}

pub fn run(args: ReportArgs) -> anyhow::Result<()> {
    if let Some(dir) = &args.report {
        let run = loadrig_plan::report::read(&args.file)?;
        let files = loadrig_plan::report::write(dir, &run, None)?;
        if args.json {
            println!(
                "{}",
                serde_json::to_string_pretty(&loadrig_plan::report::summary_json(&run, None))?
            );
        }
        eprintln!(
            "plan {}: {}; report: {}",
            run.result.plan,
            run.result.verdict.name(),
            files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
        return Ok(());
    }
    let options = args.segments.options();
    let report = Report::open(&args.file, &options)
        .with_context(|| format!("cannot report on {}", args.file.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", text(&report));
    }
    Ok(())
}

/// One row of the link table: its name and how to show a figure.
type LinkRow = (&'static str, fn(&LinkFigures) -> String);

fn opt(v: Option<f64>, prec: usize) -> String {
    v.map_or("—".to_string(), |v| format!("{v:.prec$}"))
}

fn settle(v: Option<f64>, has_step: bool) -> String {
    match (v, has_step) {
        (Some(v), _) => format!("{v:.3}"),
        (None, true) => "never".into(),
        (None, false) => "—".into(),
    }
}

/// The report as tables, laid out like `loadrig reproduce`'s.
pub fn text(r: &Report) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "Recording {}", r.file);
    let _ = writeln!(
        s,
        "session mode {}; {} loading (from {}); {}",
        r.session_mode.as_deref().unwrap_or("(none)"),
        match r.mode {
            Quantity::Angle => "position",
            Quantity::Torque => "torque",
        },
        r.mode_source,
        if r.recorder.complete {
            "finished cleanly"
        } else if r.recorder.stopped_early.is_some() {
            "TRUNCATED"
        } else {
            "not finished cleanly"
        }
    );
    warnings_and_segments(&mut s, r);
    link_and_the_rest(&mut s, r);
    s
}

/// The error tables and a line of link figures: what `loadrig run` prints
/// at the end of a run (the same figures as `loadrig report`, computed the
/// same way from the recording).
pub fn summary(r: &Report) -> String {
    let mut s = String::new();
    warnings_and_segments(&mut s, r);
    if let Some(w) = &r.link.worst {
        let _ = writeln!(
            s,
            "\nLink (worst over {} /link records): RTT p99 {} ms, control step p99 {} µs, period jitter {} µs, {} CRC / {} COBS errors, {} sequence gaps; telemetry {} samples at {:.1} Hz, {} missing by sequence number",
            r.link.records,
            opt(w.rtt_ms_p99, 3),
            opt(w.control_step_us_p99, 1),
            opt(w.period_jitter_us, 1),
            w.crc_errors,
            w.cobs_errors,
            w.seq_gaps,
            r.telemetry.count,
            r.telemetry.rate_hz,
            r.telemetry.seq_gaps
        );
    }
    s
}

/// The report's warnings, then its error tables (or why there are none).
fn warnings_and_segments(s: &mut String, r: &Report) {
    // The unit after a number ("0.020°", "0.0031 N·m") and in headings.
    let (u, su, prec) = match r.mode {
        Quantity::Angle => ("°", "°", 3),
        Quantity::Torque => ("N·m", " N·m", 4),
    };
    for w in &r.warnings {
        let _ = writeln!(s, "warning: {w}");
    }
    if r.segments.is_empty() {
        let _ = writeln!(
            s,
            "\nNo constant-target segment of at least {:.2} s: no error table, no step metrics",
            r.min_segment_s
        );
    } else {
        segment_tables(s, r, u, su, prec);
    }
}

fn segment_tables(s: &mut String, r: &Report, u: &str, su: &str, prec: usize) {
    let _ = writeln!(
        s,
        "\nConstant-target segments: absolute error per target ({u}); hold window: last {:.2} s of each segment (last third when it lasts under {:.2} s)\n",
        r.hold_s,
        2.0 * r.hold_s
    );
    let truth = r.has_truth;
    let _ = write!(
        s,
        "{:>3} | {:>9} | {:>9} {:>9} {:>11} | {:>10} {:>9} {:>9}",
        "#", "target", "start (s)", "end (s)", "hold", "real", "abs err", "RMS"
    );
    if truth {
        let _ = write!(s, " | {:>10} {:>9} {:>9}", "true", "abs true", "RMS true");
    }
    let _ = writeln!(s);
    for g in &r.segments {
        let hold = if g.hold.rule == "last third" {
            format!("{:.3} s ⅓", g.hold.length_s)
        } else {
            format!("{:.3} s", g.hold.length_s)
        };
        let _ = write!(
            s,
            "{:>3} | {:>9.prec$} | {:>9.3} {:>9.3} {:>11} | {:>10.prec$} {:>9.prec$} {:>9.prec$}",
            g.index, g.target, g.start_s, g.end_s, hold, g.mean_measured, g.abs_error, g.rms_error
        );
        if truth {
            let _ = write!(
                s,
                " | {:>10} {:>9} {:>9}",
                opt(g.mean_true, prec),
                opt(g.abs_error_true, prec),
                opt(g.rms_error_true, prec)
            );
        }
        let _ = writeln!(s);
    }
    let range = match r.mode {
        Quantity::Angle => "360°".to_string(),
        Quantity::Torque => format!("{:.0} N·m", r.range),
    };
    match r.mean_abs_error {
        Some(mean) => {
            let _ = write!(
                s,
                "mean error {mean:.prec$}{su} over {} target{} (the paper's \"mean error\" of the absolute errors), relative {} of {range} (the paper's \"relative error\"), max abs error {}{su}",
                r.segments.len(),
                if r.segments.len() == 1 { "" } else { "s" },
                r.relative_error_pct
                    .map_or("—".to_string(), |p| format!("{p:.4}%")),
                opt(r.max_abs_error, prec)
            );
            if let Some(t) = r.mean_abs_error_true {
                let _ = write!(
                    s,
                    "; true {t:.prec$}{su}, relative {}",
                    r.relative_error_true_pct
                        .map_or("—".to_string(), |p| format!("{p:.4}%"))
                );
            }
            let _ = writeln!(s);
        }
        None => {
            let _ = writeln!(s, "no segments: no mean or relative error");
        }
    }

    let _ = writeln!(
        s,
        "\nStep metrics (from the previous level; settling to ±{:.0} % of the step from its start; rise 10-90 %)\n",
        r.settling_band_pct
    );
    let _ = write!(
        s,
        "{:>3} | {:>19} | {:>9} | {:>10} {:>10} {:>11}",
        "#", "step", "start (s)", "rise (s)", "settle (s)", "overshoot"
    );
    if truth {
        let _ = write!(
            s,
            " | {:>10} {:>11} {:>11}",
            "rise true", "settle true", "ovs true"
        );
    }
    let _ = writeln!(s);
    let ovs = |abs: Option<f64>, pct: Option<f64>| match (abs, pct, r.mode) {
        (Some(_), Some(p), Quantity::Angle) => format!("{p:.2}%"),
        (Some(a), _, Quantity::Torque) => format!("{a:.4}"),
        _ => "—".into(),
    };
    for g in &r.segments {
        let Some(from) = g.step_from else {
            let _ = writeln!(
                s,
                "{:>3} | {:>19} | (no step: the first level, or after set points without a target)",
                g.index,
                format!("→ {:.prec$}", g.target)
            );
            continue;
        };
        let _ = write!(
            s,
            "{:>3} | {:>19} | {:>9.3} | {:>10} {:>10} {:>11}",
            g.index,
            format!("{from:.prec$} → {:.prec$}", g.target),
            g.step_start_s.unwrap_or(f64::NAN),
            opt(g.rise_time_s, 3),
            settle(g.settling_time_s, true),
            ovs(g.overshoot, g.overshoot_pct)
        );
        if truth {
            let _ = write!(
                s,
                " | {:>10} {:>11} {:>11}",
                opt(g.rise_time_true_s, 3),
                settle(g.settling_time_true_s, g.overshoot_true.is_some()),
                ovs(g.overshoot_true, g.overshoot_true_pct)
            );
        }
        let _ = writeln!(s);
    }
    let _ = writeln!(
        s,
        "(overshoot in {} of the step's direction beyond the target)",
        match r.mode {
            Quantity::Angle => "% of the step height,",
            Quantity::Torque => "N·m,",
        }
    );
}

fn link_and_the_rest(s: &mut String, r: &Report) {
    let l = &r.link;
    let _ = writeln!(s, "\nLink (/link, {} records)\n", l.records);
    if let (Some(last), Some(worst)) = (&l.last, &l.worst) {
        let _ = writeln!(s, "{:>22} | {:>12} {:>12}", "", "last", "worst");
        let rows: [LinkRow; 14] = [
            ("frames rx (1/s)", |f| opt(f.frames_rx_per_s, 1)),
            ("frames tx (1/s)", |f| opt(f.frames_tx_per_s, 1)),
            ("bytes rx", |f| f.bytes_rx.to_string()),
            ("bytes tx", |f| f.bytes_tx.to_string()),
            ("CRC errors", |f| f.crc_errors.to_string()),
            ("COBS errors", |f| f.cobs_errors.to_string()),
            ("other errors", |f| f.other_errors.to_string()),
            ("seq gaps", |f| f.seq_gaps.to_string()),
            ("RTT p50 (ms)", |f| opt(f.rtt_ms_p50, 3)),
            ("RTT p99 (ms)", |f| opt(f.rtt_ms_p99, 3)),
            ("control step p50 (µs)", |f| opt(f.control_step_us_p50, 1)),
            ("control step p99 (µs)", |f| opt(f.control_step_us_p99, 1)),
            ("period jitter (µs)", |f| opt(f.period_jitter_us, 1)),
            ("dropped records", |f| f.dropped_records.to_string()),
        ];
        for (name, f) in rows {
            let _ = writeln!(s, "{name:>22} | {:>12} {:>12}", f(last), f(worst));
        }
        let _ = writeln!(
            s,
            "(last: the record at {} s; worst: lowest rates, highest times and counts over all records)",
            opt(last.t_s, 3)
        );
    } else {
        let _ = writeln!(s, "no /link records");
    }

    let rc = &r.recorder;
    let _ = writeln!(
        s,
        "\nRecorder: {} stats records, {} messages written, {} dropped, queue {} records, {} bytes at the last flush; final stats {}; {} undecodable, {} unknown messages",
        rc.stats_records,
        rc.messages_written.map_or("?".into(), |n| n.to_string()),
        rc.dropped_records.map_or("?".into(), |n| n.to_string()),
        rc.queue_capacity.map_or("?".into(), |n| n.to_string()),
        rc.file_bytes.map_or("?".into(), |n| n.to_string()),
        if rc.final_stats { "yes" } else { "no" },
        rc.undecodable_messages,
        rc.unknown_messages
    );
    let counts: Vec<String> = rc
        .message_counts
        .iter()
        .map(|(t, n)| format!("{t} {n}"))
        .collect();
    let _ = writeln!(s, "messages read: {}", counts.join(", "));

    let t = &r.telemetry;
    let _ = writeln!(
        s,
        "\nTelemetry: {} samples over {:.3} s{} = {:.2} Hz; nominal {} (from {}): expected {}, missing {}; {} missing by sequence number, {} sequence resets, {} samples with fault bits; the device held the drive on its own {} times ({:.3} s)",
        t.count,
        t.duration_s,
        t.device_duration_s.map_or(String::new(), |d| format!(
            " ({d:.3} s on the device's clock)"
        )),
        t.rate_hz,
        t.nominal_rate_hz
            .map_or("?".into(), |r| format!("{r:.1} Hz")),
        t.nominal_rate_source.as_deref().unwrap_or("nothing"),
        t.expected_count.map_or("?".into(), |n| n.to_string()),
        t.missing_count.map_or("?".into(), |n| n.to_string()),
        t.seq_gaps,
        t.seq_resets,
        t.fault_samples,
        t.device_holding_episodes,
        t.device_holding_s
    );

    let _ = writeln!(s, "\nEvents ({})\n", r.events.len());
    if !r.events.is_empty() {
        let _ = writeln!(s, "{:>10}  {:<14} detail", "t (s)", "kind");
    }
    for e in &r.events {
        let _ = writeln!(s, "{:>10.3}  {:<14} {}", e.t_s, e.kind, e.detail);
    }
}
