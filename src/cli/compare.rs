//! `loadrig compare A.mcap B.mcap`: two runs side by side, aligned on their
//! steps (test plan runs) or their constant-target levels (any runs); each
//! figure of both with its difference; `--plots DIR` draws the overlays
//! aligned on each step's start.

use std::path::PathBuf;

use anyhow::Context;

#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// Run A (the reference).
    #[arg(value_name = "A.mcap")]
    pub a: PathBuf,
    /// Run B.
    #[arg(value_name = "B.mcap")]
    pub b: PathBuf,
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write one SVG overlay per step (or level) into this folder.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
}

pub fn run(args: CompareArgs) -> anyhow::Result<()> {
    let c = loadrig_plan::compare::compare_files(&args.a, &args.b).with_context(|| {
        format!(
            "cannot compare {} with {}",
            args.a.display(),
            args.b.display()
        )
    })?;
    if let Some(dir) = &args.plots {
        let files = loadrig_plan::compare::write_plots(dir, &c)?;
        eprintln!("{} overlays in {}", files.len(), dir.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&c)?);
    } else {
        print!("{}", loadrig_plan::compare::text(&c));
    }
    Ok(())
}
