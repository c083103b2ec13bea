//! The `loadrig` command line: one file per subcommand under `cli/`; the
//! libraries do the work (`loadrig_session`, `loadrig_lab`, `loadrig_analysis`, `loadrig_foxglove`; `loadrig_ui` for `gui`).

use clap::{Parser, Subcommand};

pub use gui::GuiArgs;

mod characterize;
mod compare;
mod cpu;
mod gui;
mod ports;
mod relay;
mod replay;
mod report;
mod reproduce;
mod run;
mod sim;
mod test;
mod tune;

/// loadrig: control station for a position and torque loading test bench.
#[derive(Debug, Parser)]
#[command(name = "loadrig", version, about, long_about = None)]
pub struct Cli {
    /// What to do (none: open the station window, as `gui`).
    #[command(subcommand)]
    pub command: Option<Command>,
    /// More log lines on stderr: -v info, -vv debug (RUST_LOG, if set,
    /// chooses instead; default: warnings and errors).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// Errors only on stderr (the results are still printed).
    #[arg(short, long, global = true, conflicts_with = "verbose")]
    pub quiet: bool,
}

/// The CLI's log subscriber: stderr, level from `RUST_LOG` when set, else
/// from -v / -q (warnings by default). Called once by [`main`].
pub fn init_logging(verbose: u8, quiet: bool) {
    use tracing_subscriber::EnvFilter;
    let level = match (quiet, verbose) {
        (true, _) => "error",
        (false, 0) => "warn",
        (false, 1) => "info",
        (false, _) => "debug",
    };
    let filter = match std::env::var("RUST_LOG") {
        Ok(v) if !v.trim().is_empty() => EnvFilter::try_new(v.trim()).unwrap_or_else(|e| {
            eprintln!("RUST_LOG={v:?} is not a valid filter ({e}); using {level}");
            EnvFilter::new(level)
        }),
        _ => EnvFilter::new(level),
    };
    // A second call (a test harness, an embedding) keeps the first one.
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(filter)
        .with_target(false)
        .try_init();
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Open the station window (what bare `loadrig` does): on the simulated
    /// rig, or --port, or --no-connect to review recordings.
    Gui(GuiArgs),
    /// Run the simulated rig on a pseudo-terminal: prints the pty's path as
    /// the first line of stdout, then serves until killed.
    Sim(sim::SimArgs),
    /// Run the paper's section 5 experiments on the simulated rig (lockstep)
    /// and print them beside the paper's tables.
    Reproduce(reproduce::ReproduceArgs),
    /// Sweep a controller's gains on the simulated rig (the method behind
    /// configs/gains) and print the best set.
    Tune(tune::TuneArgs),
    /// Recompute a recorded run's error table (per constant target: mean,
    /// absolute and RMS error; mean and relative error), step metrics, link
    /// figures and events from its MCAP file alone.
    Report(report::ReportArgs),
    /// List the ports a run can use: the built-in simulated rig and this
    /// machine's serial ports.
    Ports(ports::PortsArgs),
    /// One headless run in real time: connect (--sim or --port), arm,
    /// follow --target-deg/--target-nm or a --profile for --duration s while
    /// recording (to --log-dir, $LOADRIG_LOG_DIR or the platform's data
    /// folder), then print the error figures. Ctrl-C stops it
    /// cleanly.
    Run(run::RunArgs),
    /// Relay between a station and a device through a seeded corruptor (bit
    /// flips, dropped and duplicated bytes, delays, stalls): prints the
    /// station side's pty path as the first line of stdout, then the
    /// counters every second and at Ctrl-C.
    Relay(relay::RelayArgs),
    /// Identify the rig: transducer zero and noise, stiffness and backlash,
    /// friction, the torsional mode and the loops' frequency responses, in
    /// a fixed safe sequence (~90 s of rig time); prints the values with
    /// their uncertainties, records the run, optionally writes a report and
    /// a rig fragment for `--rig`.
    Characterize(characterize::CharacterizeArgs),
    /// Run a recorded session's scenario (its mode, targets, clutch, rig)
    /// again in lockstep on the simulated rig with other gains; prints both
    /// error tables and records the replay for review's overlay.
    Replay(replay::ReplayArgs),
    /// Run a test plan (steps with limits, configs/plans) through the
    /// session on --sim or --port: a line per step, the run recorded with
    /// its /test marks, optionally a report (--report DIR). Exit 0 when
    /// every step passed, 3 when a limit failed or the plan was aborted, 1
    /// on an error, 130 on Ctrl-C.
    Test(test::TestArgs),
    /// Compare two recordings, each figure of both with its difference
    /// (B − A): two test plan runs step by step, any other two by their
    /// constant-target levels aligned in order; --plots DIR draws the
    /// overlays aligned on each step's or level's start.
    Compare(compare::CompareArgs),
}

/// A run stopped by the operator (Ctrl-C) after it shut down cleanly: the
/// binary exits with 130 (128 + SIGINT, the shell's convention) instead of
/// 1, so that scripts can tell an interruption from a failure.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct Interrupted(pub String);

/// The exit code for the outcome of [`main`]: 0, 130 for [`Interrupted`],
/// 3 for a test plan that failed ([`test::PlanFailed`]), 1 for any other
/// error (clap exits with 2 on bad arguments by itself).
pub fn exit_code(result: &anyhow::Result<()>) -> u8 {
    match result {
        Ok(()) => 0,
        Err(e) if e.downcast_ref::<Interrupted>().is_some() => 130,
        Err(e) if e.downcast_ref::<test::PlanFailed>().is_some() => 3,
        Err(_) => 1,
    }
}

/// Parse the command line and run the subcommand; no subcommand is `gui`.
pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    // The window installs its own log subscriber (a file and its messages
    // panel).
    if !matches!(cli.command, None | Some(Command::Gui(_))) {
        init_logging(cli.verbose, cli.quiet);
    }
    match cli.command {
        None => gui::run(GuiArgs::default()),
        Some(Command::Gui(args)) => gui::run(args),
        Some(Command::Sim(args)) => sim::run(args),
        Some(Command::Reproduce(args)) => reproduce::run(args),
        Some(Command::Tune(args)) => tune::run(args),
        Some(Command::Report(args)) => report::run(args),
        Some(Command::Ports(args)) => ports::run(args),
        Some(Command::Run(args)) => run::run(args),
        Some(Command::Relay(args)) => relay::run(args),
        Some(Command::Characterize(args)) => characterize::run(args),
        Some(Command::Replay(args)) => replay::run(args),
        Some(Command::Test(args)) => test::run(args),
        Some(Command::Compare(args)) => compare::run(args),
    }
}
