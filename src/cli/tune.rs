//! `loadrig tune`: the gain sweep behind `configs/gains/` (see
//! `experiments::tune` for the scenarios and the cost).

use std::path::PathBuf;

use anyhow::Context;
use loadrig_sim::SimConfig;

use loadrig_lab::experiments::tune::{self, Tunable};
use loadrig_session::gains::GainSets;

/// The names `tune` takes (clap checks the argument against them before
/// the map runs, so the map's fallback is never used).
fn tunable_names() -> impl clap::builder::TypedValueParser<Value = Tunable> {
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(Tunable::ALL.map(|(_, name)| name))
        .map(|name| Tunable::from_name(&name).unwrap_or(Tunable::Pd))
}

#[derive(Debug, clap::Args)]
pub struct TuneArgs {
    /// Which controller's gains to sweep.
    #[arg(value_parser = tunable_names())]
    pub controller: Tunable,
    /// Start from the gain files in this folder (default: configs/gains).
    #[arg(long, value_name = "DIR")]
    pub gains: Option<PathBuf>,
    /// Rig description; default: configs/rig/ht04.toml.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Coordinate-descent passes.
    #[arg(long, default_value_t = 4)]
    pub passes: usize,
    /// Write the whole gain set (the swept controller's best gains, the
    /// rest as started) as gain files into this folder, for `--gains`.
    #[arg(long, value_name = "DIR")]
    pub write: Option<PathBuf>,
}

pub fn run(args: TuneArgs) -> anyhow::Result<()> {
    let sim = match &args.rig {
        Some(p) => {
            SimConfig::load(p).with_context(|| format!("cannot use rig file {}", p.display()))?
        }
        None => SimConfig::ht04(),
    };
    let start = match &args.gains {
        Some(d) => GainSets::load_dir(d)?,
        None => GainSets::shipped()?,
    };
    let threads = std::thread::available_parallelism().map_or(2, |n| n.get());
    // The sweep tunes `device`: put the gains of the rig's lower-loop
    // strategy there, and back after.
    let strategy = sim.device.lower_loop;
    let start = start.swap_device(loadrig_lab::builtin::device_loop(strategy));
    println!("device lower loop: {}", strategy.as_str());
    let started = std::time::Instant::now();
    // Each step as it is found (a sweep takes seconds to minutes).
    let mut progress = |p: tune::Progress<'_>| match p {
        tune::Progress::Start {
            cost,
            params,
            passes,
        } => println!("start cost {cost:.5}; {passes} pass(es) over {params} parameter(s)"),
        tune::Progress::Step(s) => println!(
            "pass {} {:<30} = {:<12.6} cost {:.5}   ({:.1} s)",
            s.pass + 1,
            s.param,
            s.value,
            s.cost,
            started.elapsed().as_secs_f64()
        ),
    };
    let (best, cost, _log) = tune::tune(
        args.controller,
        &sim,
        &start,
        args.passes,
        threads,
        &mut progress,
    );
    let best = best.swap_device(loadrig_lab::builtin::device_loop(strategy));
    println!("\nbest cost {cost:.5}; gains:");
    let shown = best.swap_device(loadrig_lab::builtin::device_loop(strategy));
    for p in tune::params(args.controller) {
        println!("  {:<30} = {:.6}", p.name, (p.get)(&shown));
    }
    if let Some(dir) = &args.write {
        let name = Tunable::ALL
            .iter()
            .find(|(t, _)| *t == args.controller)
            .map_or_else(|| format!("{:?}", args.controller), |(_, n)| n.to_string());
        let rig = args
            .rig
            .as_ref()
            .map_or("the built-in configs/rig/ht04.toml".into(), |p| {
                p.display().to_string()
            });
        best.write_dir(
            dir,
            &format!(
                "Gain set written by `loadrig tune {name} --passes {}` on {rig}:\n\
                 {name} swept (best cost {cost:.5}), the other files as it started from.",
                args.passes
            ),
        )?;
        println!("gain files written to {}", dir.display());
    }
    Ok(())
}
