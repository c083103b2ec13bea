//! `loadrig characterize`: identify the rig (see `loadrig_lab::characterize` for
//! the sequence), print or write the results, record the run.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use anyhow::{Context, bail};
use loadrig_sim::SimConfig;

use loadrig_lab::characterize::job::{self, JobRig};
use loadrig_lab::characterize::report::{KnownRig, rows, write_report};
use loadrig_lab::characterize::{Characterization, Options, fragment};
use loadrig_session::gains::GainSets;

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("device").required(true).args(["lockstep", "sim", "port"])))]
pub struct CharacterizeArgs {
    /// The simulated rig in virtual time: the same sequence, frames and
    /// device code as live, done in about a second.
    #[arg(long)]
    pub lockstep: bool,
    /// The simulated rig on a pseudo-terminal, in real time (as `run --sim`).
    #[arg(long)]
    pub sim: bool,
    /// The device's serial port (see `loadrig ports`).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Baud rate of --port.
    #[arg(long, default_value_t = loadrig_session::DEFAULT_BAUD)]
    pub baud: u32,
    /// Rig file (or fragment): the simulated rig, and for every rig the
    /// motor's torque constant and encoder resolution the fits need.
    /// Default: the built-in configs/rig/ht04.toml.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Noise seed of the simulated rig.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Largest torque the sequence commands, N·m.
    #[arg(long, default_value_t = 15.0)]
    pub max_torque_nm: f64,
    /// Largest velocity of the friction runs, rad/s.
    #[arg(long, default_value_t = 6.0)]
    pub max_velocity_rad_s: f64,
    /// Clutch torque while it holds the shaft, N·m.
    #[arg(long, default_value_t = 25.0)]
    pub clutch_nm: f64,
    /// Gain folder for the closed-loop responses (default: the shipped gains).
    #[arg(long, value_name = "DIR")]
    pub gains: Option<PathBuf>,
    /// Print the results as JSON on stdout (progress stays on stderr).
    #[arg(long)]
    pub json: bool,
    /// Write the report (report.md, PNG plots, characterization.json,
    /// identified-rig.toml) into this folder.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Write the identified rig fragment to this file.
    #[arg(long, value_name = "FILE")]
    pub fragment: Option<PathBuf>,
    /// Folder for the recording (`<timestamp>-characterize.mcap`; default:
    /// $LOADRIG_LOG_DIR, else ~/.local/share/loadrig/recordings on Linux).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
}

pub fn run(args: CharacterizeArgs) -> anyhow::Result<()> {
    let (sim, rig_toml) = match &args.rig {
        Some(p) => (
            SimConfig::load(p).with_context(|| format!("cannot use rig file {}", p.display()))?,
            std::fs::read_to_string(p).unwrap_or_default(),
        ),
        None => (
            SimConfig::ht04(),
            loadrig_sim::RigParams::ht04_toml().to_string(),
        ),
    };
    let gains = match &args.gains {
        Some(d) => GainSets::load_dir(d)?,
        None => GainSets::shipped()?,
    };
    let rig = &sim.rig;
    let options = Options {
        max_torque_nm: args.max_torque_nm,
        max_velocity_rad_s: args.max_velocity_rad_s,
        clutch_hold_nm: args.clutch_nm,
        ..Options::for_rig(rig, gains)
    };
    let abort = Arc::new(AtomicBool::new(false));
    {
        let abort = abort.clone();
        if let Err(e) = ctrlc::set_handler(move || {
            if abort.swap(true, Ordering::SeqCst) {
                eprintln!(
                    "\nsecond Ctrl-C: exiting at once (the device's watchdog disables the drive)"
                );
                std::process::exit(130);
            }
            eprintln!(
                "\nCtrl-C: stopping (drive off, clutch released), keeping the results so far"
            );
        }) {
            eprintln!("warning: Ctrl-C will not stop the sequence cleanly: {e}");
        }
    }
    let mut progress = |p: loadrig_lab::characterize::Progress| {
        if p.index < p.count {
            eprintln!(
                "[{}/{}] {} (rig time {:.1} s)",
                p.index + 1,
                p.count,
                p.phase,
                p.rig_time_s
            );
        } else {
            eprintln!("done (rig time {:.1} s)", p.rig_time_s);
        }
    };
    let wall = std::time::Instant::now();
    let job_rig = if args.lockstep {
        JobRig::Lockstep {
            sim: Box::new(sim.clone()),
            seed: args.seed,
        }
    } else if args.sim {
        JobRig::SimulatedPty {
            sim: Box::new(sim.clone()),
            seed: args.seed,
        }
    } else {
        JobRig::Serial {
            path: args.port.clone().unwrap_or_default(),
            baud: args.baud,
        }
    };
    let (source, known) = (job_rig.describe(), job_rig.known());
    let log_dir = loadrig_session::dirs::recordings_dir(args.log_dir.as_deref());
    // Live, the session records the run as it goes (one file).
    let (c, recorded) = job_rig.run(&options, &abort, &mut progress, &log_dir, &rig_toml);
    eprintln!(
        "{:.1} s of rig time in {:.1} s",
        c.rig_time_s,
        wall.elapsed().as_secs_f64()
    );
    let extends = match &args.rig {
        Some(p) => p.display().to_string(),
        None => "ht04".into(),
    };
    let fragment_text = fragment::rig_fragment(&c, rig, &extends);
    let mut json = serde_json::to_value(&c).context("cannot serialize the results")?;
    if let Some(o) = json.as_object_mut() {
        o.insert("source".into(), source.clone().into());
        o.insert("rig_fragment".into(), fragment_text.clone().into());
    }
    let json_text = serde_json::to_string_pretty(&json)?;

    match recorded.unwrap_or_else(|| job::record(&c, &log_dir, &rig_toml, &json_text)) {
        Ok(path) => eprintln!("recorded to {}", path.display()),
        Err(e) => eprintln!("error: {e}"),
    }
    if let Some(p) = &args.fragment {
        write(p, &fragment_text)?;
    }
    if let Some(dir) = &args.report {
        let page = write_report(dir, &c, known.as_ref(), &source, &json_text, &fragment_text)?;
        eprintln!("report written to {}", page.display());
    }
    if args.json {
        println!("{json_text}");
    } else {
        print_summary(&c, known.as_ref());
    }
    if let Some(why) = &c.stopped {
        let msg = format!("characterization stopped early: {why} (the results above are partial)");
        if abort.load(Ordering::SeqCst) {
            return Err(super::Interrupted(msg).into());
        }
        bail!(msg);
    }
    Ok(())
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn print_summary(c: &Characterization, known: Option<&KnownRig>) {
    for r in rows(c, known) {
        match r.estimate {
            Some(e) => {
                let t = r.truth.map_or(String::new(), |t| {
                    format!(
                        "   (rig file {:.5}, {:+.1} %)",
                        t * r.scale,
                        100.0 * (e.value - t) / t
                    )
                });
                println!(
                    "{:<30} {:>12.5} ± {:<10.5} {}{t}",
                    r.name,
                    e.value * r.scale,
                    e.std * r.scale,
                    r.unit
                );
            }
            None => println!("{:<30} {:>12} {}", r.name, "—", r.unit),
        }
    }
    if let Some(b) = c.arc_bounds {
        println!(
            "ARC bounds: theta1 {:.0}..{:.0} N·m/rad, theta2 {:.2}..{:.2} N·m",
            b.theta1_min_nm_per_rad, b.theta1_max_nm_per_rad, b.theta2_min_nm, b.theta2_max_nm
        );
    }
    for f in &c.fit_failures {
        println!("fit failed: {f}");
    }
}
