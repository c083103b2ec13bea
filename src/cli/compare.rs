//! `loadrig compare A.mcap B.mcap`: two recorded runs side by side, every
//! figure of both with its difference: two test plan runs step by step
//! (`loadrig_plan::compare`), any other two by their constant-target levels
//! aligned in order (`loadrig_analysis::compare`); `--plots DIR` overlays
//! each step or level on its start.

use std::fmt::Write as _;
use std::path::PathBuf;

use anyhow::Context;
use loadrig_analysis::compare::{Comparison, FIGURES, Pair, plot_levels};
use loadrig_analysis::report::Report;

use crate::cli::report::SegmentArgs;

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Run A (.mcap): the reference.
    #[arg(value_name = "A.mcap")]
    pub a: PathBuf,
    /// Run B (.mcap): every difference is B − A.
    #[arg(value_name = "B.mcap")]
    pub b: PathBuf,
    /// Print one JSON object instead of tables.
    #[arg(long)]
    pub json: bool,
    /// Write one overlay plot per step or level both runs have into this
    /// folder (SVG for plan runs, PNG for levels).
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// How both runs are cut into levels (as `loadrig report`).
    #[command(flatten)]
    pub segments: SegmentArgs,
}

pub fn run(args: CompareArgs) -> anyhow::Result<()> {
    let options = args.segments.options();
    // Every channel: a plan run's `/test` marks too.
    let open = |path: &PathBuf| {
        loadrig_record::Recording::open(path)
            .with_context(|| format!("cannot compare {}", path.display()))
    };
    let (rec_a, rec_b) = (open(&args.a)?, open(&args.b)?);
    if let Some(c) = loadrig_plan::compare::by_plan_steps(&rec_a, &rec_b) {
        return plan_steps(&args, &c);
    }
    let report = |rec: &loadrig_record::Recording, path: &PathBuf| {
        Report::from_recording_with(rec, &options)
            .with_context(|| format!("cannot compare {}", path.display()))
    };
    let (a, b) = (report(&rec_a, &args.a)?, report(&rec_b, &args.b)?);
    let cmp = Comparison::of(&a, &b)?;
    let plots = match &args.plots {
        Some(dir) => {
            let name = |p: &PathBuf| {
                p.file_name()
                    .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
            };
            plot_levels(
                &cmp,
                (&rec_a, &name(&args.a)),
                (&rec_b, &name(&args.b)),
                dir,
            )
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("cannot write the plots into {}", dir.display()))?
        }
        None => Vec::new(),
    };
    if args.json {
        let mut v = serde_json::to_value(&cmp)?;
        if let Some(o) = v.as_object_mut() {
            o.insert("aligned_on".into(), "levels".into());
            o.insert("figures".into(), serde_json::to_value(FIGURES)?);
            o.insert("plots".into(), serde_json::to_value(&plots)?);
        }
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        print!("{}", text(&cmp));
        for p in &plots {
            println!("plot: {}", p.display());
        }
    }
    Ok(())
}

/// Two plan runs, step by step.
fn plan_steps(args: &CompareArgs, c: &loadrig_plan::compare::Comparison) -> anyhow::Result<()> {
    if let Some(dir) = &args.plots {
        let files = loadrig_plan::compare::write_plots(dir, c)?;
        eprintln!("{} overlays in {}", files.len(), dir.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(c)?);
    } else {
        print!("{}", loadrig_plan::compare::text(c));
    }
    Ok(())
}

fn num(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |v| format!("{v:.4}"))
}

fn signed(v: Option<f64>) -> String {
    v.map_or_else(|| "—".into(), |v| format!("{v:+.4}"))
}

fn pair(p: &Pair) -> String {
    format!("{:>10} {:>10} {:>10}", num(p.a), num(p.b), signed(p.diff))
}

/// The comparison as tables for people.
fn text(c: &Comparison) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "A: {}\nB: {}", c.a_file, c.b_file);
    let _ = writeln!(
        s,
        "{} levels, {} of them in one run only; values in {}, differences B − A\n",
        c.levels.len(),
        c.unmatched,
        c.unit
    );
    let _ = writeln!(s, "{:<24} {:>10} {:>10} {:>10}", "", "A", "B", "B − A");
    let _ = writeln!(s, "{:<24} {}", "mean error", pair(&c.mean_abs_error));
    let _ = writeln!(s, "{:<24} {}", "max level error", pair(&c.max_abs_error));
    if c.mean_abs_error_true.a.is_some() || c.mean_abs_error_true.b.is_some() {
        let _ = writeln!(
            s,
            "{:<24} {}",
            "mean error (true)",
            pair(&c.mean_abs_error_true)
        );
    }
    for (n, l) in c.levels.iter().enumerate() {
        let seg = |i: Option<usize>| i.map_or_else(|| "none".into(), |i| format!("#{i}"));
        let _ = writeln!(
            s,
            "\nlevel {}: target {:.4} {} (A {}, B {})",
            n + 1,
            l.target,
            c.unit,
            seg(l.a_index),
            seg(l.b_index)
        );
        for (name, p) in FIGURES.iter().zip(&l.figures) {
            if p.a.is_some() || p.b.is_some() {
                let _ = writeln!(s, "  {name:<22} {}", pair(p));
            }
        }
    }
    s
}
