//! `loadrig sim`: the simulated rig on a pseudo-terminal, in real time.

use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::Context;
use loadrig_sim::{Pty, SimConfig, SimRig, serve};

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    /// Rig description (physics and firmware settings); default: the HT04
    /// bench, configs/rig/ht04.toml.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Seed of the sensor noise: the same seed gives the same run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Protocol version the simulated device claims (tests of the
    /// station's version check).
    #[arg(long, hide = true)]
    pub protocol_version: Option<u16>,
}

pub fn run(args: SimArgs) -> anyhow::Result<()> {
    let config = match &args.rig {
        Some(path) => SimConfig::load(path)
            .with_context(|| format!("cannot use rig file {}", path.display()))?,
        None => SimConfig::ht04(),
    };
    let mut config = config;
    if let Some(v) = args.protocol_version {
        config.protocol_version = v;
    }
    let mut rig = SimRig::new(&config, args.seed).context("the rig file is inconsistent")?;
    let mut pty = Pty::open().context(
        "cannot create a pseudo-terminal (is /dev/ptmx available and /dev/pts mounted?)",
    )?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{}", pty.path().display())?;
    out.flush()?;
    drop(out);
    let priority = loadrig_link::priority::raise_this_thread();
    eprintln!(
        "simulated rig serving on {} (seed {}, scheduling {priority}); open it as a serial port; Ctrl-C to stop",
        pty.path().display(),
        args.seed
    );
    let stop = Arc::new(AtomicBool::new(false));
    let stats = serve(&mut pty, &mut rig, &stop).context("the simulated rig stopped")?;
    eprintln!("{stats:?}");
    Ok(())
}
