//! `loadrig replay`: a recorded session's scenario again, in lockstep on
//! the simulated rig, with other gains; both error tables side by side and
//! the replay recorded for review's overlay (see `experiments::replay`).

use std::path::PathBuf;

use anyhow::Context;
use loadrig_record::Recording;

use loadrig_analysis::report::Report;
use loadrig_lab::experiments::replay::replay_recording;

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// The recording (*.mcap) whose scenario to run again.
    pub file: PathBuf,
    /// Folder with the gain files to try (pd.toml, vs_pid.toml, arc.toml,
    /// device.toml, arc_pd.toml, arc_vs_pid.toml).
    #[arg(long, value_name = "DIR")]
    pub gains: PathBuf,
    /// Rig to replay on (a rig file or the fragment `characterize` wrote);
    /// default: the rig file recorded with a simulated session. Required
    /// for a recording of a real bench.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Noise seed of the simulated rig.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Where to write the replay's recording (default: beside the original,
    /// `<name>-replay.mcap`).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Print both reports as one JSON object.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ReplayArgs) -> anyhow::Result<()> {
    let rec = Recording::open(&args.file)
        .with_context(|| format!("cannot read the recording {}", args.file.display()))?;
    let done = replay_recording(
        &rec,
        &args.gains,
        args.rig.as_deref(),
        args.seed,
        args.out.as_deref(),
    )
    .map_err(anyhow::Error::msg)?;
    let sc = &done.scenario;
    let out = &done.path;
    let original = Report::from_recording(&rec)?;
    let replayed = Report::open(out, &Default::default())?;
    if args.json {
        let j = serde_json::json!({
            "scenario": {
                "mode": sc.mode.describe(),
                "rig": sc.rig_source,
                "clutch_nm": sc.clutch_nm,
                "duration_s": sc.duration_s,
                "notes": sc.notes,
            },
            "replay_file": out.display().to_string(),
            "original": original,
            "replay": replayed,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        println!(
            "Replay of {} ({}, {:.1} s armed) with the gains in {}:",
            args.file.display(),
            sc.mode.describe(),
            sc.duration_s,
            args.gains.display()
        );
        for n in &sc.notes {
            println!("  note: {n}");
        }
        println!("\n== recorded\n{}", super::report::summary(&original));
        println!(
            "== replayed ({})\n{}",
            out.display(),
            super::report::summary(&replayed)
        );
    }
    Ok(())
}
