//! `loadrig test PLAN.toml`: run a test plan through the session core on
//! the built-in simulated rig (`--sim`, in real time over a pty;
//! `--lockstep`, in virtual time) or a bench (`--port`), print a line
//! per step, record the run (one file, with `/test` and the plan attached)
//! and optionally write its report. Exit codes: 0 every step passed, 3 a
//! limit failed or the plan was aborted (envelope, fault), 1 an error, 130
//! Ctrl-C.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use anyhow::{Context, bail};
use loadrig_plan::model::{self, Action, Plan, RigContext};
use loadrig_plan::report::{self, PlanRun};
use loadrig_plan::run::{RunResult, StepResult, Verdict};
use loadrig_session::gains::GainSets;
use loadrig_session::{Command, ControlMode, Port, Session, SessionConfig};
use loadrig_sim::{RigParams, SimConfig};

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("device").required(true).args(["sim", "port", "lockstep"])))]
pub struct TestArgs {
    /// The plan file (see configs/plans and docs/user-guide.md).
    #[arg(value_name = "PLAN.toml")]
    pub plan: PathBuf,
    /// Run on the simulated rig in virtual time: the station's session core
    /// against the rig through the real framing, as fast as it computes.
    #[arg(long)]
    pub lockstep: bool,
    /// Run on the built-in simulated rig, on a pseudo-terminal in real time.
    #[arg(long)]
    pub sim: bool,
    /// The device's serial port.
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Baud rate of --port.
    #[arg(long, default_value_t = loadrig_session::DEFAULT_BAUD)]
    pub baud: u32,
    /// Print the results as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
    /// Answer every operator prompt with yes (unattended runs).
    #[arg(long)]
    pub yes: bool,
    /// Write index.html, summary.json and junit.xml into this folder.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// A earlier run of the same plan: its figures go beside this run's in
    /// the report.
    #[arg(long, value_name = "FILE.mcap")]
    pub golden: Option<PathBuf>,
    /// Rig description (the simulated rig's parameters and limits); default
    /// configs/rig/ht04.toml.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Folder with the gain files; default: the shipped configs/gains.
    #[arg(long, value_name = "DIR")]
    pub gains: Option<PathBuf>,
    /// The recording's file (default: `<log-dir>/<timestamp>-test.mcap`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Folder of the recordings (default: $LOADRIG_LOG_DIR, else the
    /// platform's data folder).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Noise seed of the simulated rig.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// A plan that ran to its end with a failed limit, or was aborted by its
/// envelope or a fault: the binary exits with 3.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct PlanFailed(pub String);

static INTERRUPTS: AtomicUsize = AtomicUsize::new(0);

const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);

/// The first mode a plan arms in (the session starts in it).
fn first_mode(steps: &[model::Step]) -> Option<ControlMode> {
    steps.iter().find_map(|s| match &s.action {
        Action::Target { mode, .. } | Action::Profile { mode, .. } => Some(*mode),
        Action::Repeat { steps, .. } => first_mode(steps),
        _ => None,
    })
}

pub fn run(args: TestArgs) -> anyhow::Result<()> {
    let gains = match &args.gains {
        Some(dir) => GainSets::load_dir(dir)
            .with_context(|| format!("cannot use the gains in {}", dir.display()))?,
        None => GainSets::shipped()?,
    };
    let rig_text = match &args.rig {
        Some(path) => std::fs::read_to_string(path)
            .with_context(|| format!("cannot read rig file {}", path.display()))?,
        None => RigParams::ht04_toml().to_string(),
    };
    let sim_config = SimConfig::from_toml_str(&rig_text).context("cannot use the rig file")?;
    // On the simulated rig the plan is checked against the rig file's limits
    // before anything starts; on a bench against the handshake's, after the
    // connect and before anything moves.
    let simulated = args.sim || args.lockstep;
    let plan = if simulated {
        Some(model::load(
            &args.plan,
            &RigContext::simulated(&sim_config),
        )?)
    } else {
        None
    };
    let golden = match &args.golden {
        Some(path) => Some(
            report::read(path)
                .with_context(|| format!("cannot use the golden run {}", path.display()))?,
        ),
        None => None,
    };
    let port = if args.sim {
        loadrig_lab::builtin::simulated_port(sim_config.clone(), args.seed)
    } else {
        Port::Serial {
            path: args.port.clone().unwrap_or_default(),
            baud: args.baud,
        }
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        if let Err(e) = ctrlc::set_handler(move || {
            stop.store(true, Ordering::SeqCst);
            if INTERRUPTS.fetch_add(1, Ordering::SeqCst) > 0 {
                eprintln!(
                    "\nsecond Ctrl-C: exiting at once (the device's watchdog disables the drive)"
                );
                std::process::exit(130);
            }
        }) {
            eprintln!("warning: Ctrl-C will not stop the plan cleanly ({e})");
        }
    }

    let start_mode = plan
        .as_ref()
        .and_then(|p| first_mode(&p.steps))
        .unwrap_or(ControlMode::PositionPd);
    let log_dir = loadrig_session::dirs::recordings_dir(args.log_dir.as_deref());
    let path = match &args.record {
        Some(p) => p.clone(),
        None => loadrig_plan::run::new_recording_path(&log_dir),
    };
    if args.lockstep {
        let plan = plan.context("the plan was not loaded")?;
        let total = count_steps(&plan);
        let yes = args.yes;
        let flag = stop.clone();
        let asked = stop.clone();
        let mut bench = loadrig_plan::lockstep::LockstepBench::start(
            &sim_config,
            &rig_text,
            args.seed,
            start_mode,
            gains,
            &path,
            Box::new(move |message: &str| ask(message, yes, &asked)),
            Box::new(move || flag.load(Ordering::SeqCst)),
        )?;
        eprintln!(
            "plan {} ({} steps) from {} in lockstep; recording to {}",
            plan.name,
            total,
            plan.file_name(),
            path.display()
        );
        let result = loadrig_plan::run::run(&plan, &mut bench, &mut |s| print_step(s, total));
        bench
            .finish()
            .with_context(|| format!("the recording {} failed", path.display()))?;
        let run =
            report::read(&path).with_context(|| format!("cannot read back {}", path.display()))?;
        return finish(
            &run,
            &result,
            golden.as_ref(),
            args.json,
            args.report.as_deref(),
        );
    }
    let mut config = SessionConfig::new(start_mode, gains);
    config.rig_config_toml = if args.sim { rig_text } else { String::new() };
    config.recording.log_dir = log_dir;
    // One file for the whole plan, whatever modes it changes between.
    config.recording.path = Some(path.clone());
    config.live_capacity = 1 << 16;
    let mirror = if args.sim {
        let (mirror, rx) = loadrig_record::Mirror::new(1 << 16);
        config.recording.options.mirror = Some(mirror.clone());
        Some((mirror, rx))
    } else {
        None
    };
    let mut session = Session::start(config).context("cannot start the session")?;
    let events = session
        .take_events()
        .context("the session's events are gone")?;
    let live = session
        .take_live()
        .context("the session's live samples are gone")?;
    eprintln!("recording to {}; connecting ...", path.display());
    session
        .request(Command::Connect(port), CONNECT_TIMEOUT)
        .map_err(anyhow::Error::new)
        .context("the plan cannot start")?;
    let plan = match plan {
        Some(p) => p,
        None => {
            let limits = session
                .snapshot()
                .limits
                .context("the device's handshake gave no limits")?;
            let plan = model::load(
                &args.plan,
                &RigContext {
                    limits,
                    has_truth: false,
                },
            )?;
            if let Some(mode) = first_mode(&plan.steps)
                && mode != session.snapshot().mode
            {
                session
                    .request(
                        loadrig_session::CoreCommand::SetMode(mode),
                        Duration::from_secs(3),
                    )
                    .map_err(anyhow::Error::new)
                    .context("cannot set the plan's first mode")?;
            }
            plan
        }
    };
    let yes = args.yes;
    let total = count_steps(&plan);
    let asked = stop.clone();
    let result = {
        let mut bench = loadrig_plan::live::LiveBench::new(
            &session,
            live,
            events,
            mirror,
            stop.clone(),
            Box::new(move |message: &str| ask(message, yes, &asked)),
            Box::new(|e| eprintln!("[{:>8.3} s] {}: {}", e.t_s, e.kind.as_str(), e.detail)),
        );
        eprintln!(
            "plan {} ({} steps) from {}",
            plan.name,
            total,
            plan.file_name()
        );
        loadrig_plan::run::run(&plan, &mut bench, &mut |s| print_step(s, total))
    };
    let report = session
        .shutdown()
        .context("the session did not end cleanly")?;
    match report.recording {
        Some(Ok(_)) => {}
        Some(Err(e)) => bail!("the recording {} failed: {e}", path.display()),
        None => bail!("no recording was made"),
    }
    let run =
        report::read(&path).with_context(|| format!("cannot read back {}", path.display()))?;
    finish(
        &run,
        &result,
        golden.as_ref(),
        args.json,
        args.report.as_deref(),
    )
}

/// Print, write the report, and turn the verdict into the exit code.
fn finish(
    run: &PlanRun,
    live: &RunResult,
    golden: Option<&PlanRun>,
    json: bool,
    report_dir: Option<&Path>,
) -> anyhow::Result<()> {
    if run.result.steps.len() != live.steps.len() {
        bail!(
            "the recording {} holds {} step results, the run had {}: the recording lost some",
            run.recording,
            run.result.steps.len(),
            live.steps.len()
        );
    }
    if let Some(dir) = report_dir {
        let files = report::write(dir, run, golden)?;
        eprintln!(
            "report: {}",
            files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report::summary_json(run, golden))?
        );
    } else {
        println!(
            "Plan {}: {}{} ({} steps, recording {})",
            run.result.plan,
            run.result.verdict.name().to_uppercase(),
            run.result
                .reason
                .as_ref()
                .map(|r| format!(": {r}"))
                .unwrap_or_default(),
            run.result.steps.len(),
            run.recording
        );
    }
    let r = &run.result;
    if r.interrupted {
        return Err(super::Interrupted(format!(
            "the plan was stopped ({}): the drive is disabled, the clutch released, the recording finished ({})",
            r.reason.as_deref().unwrap_or("by the operator"),
            run.recording
        ))
        .into());
    }
    match r.verdict {
        Verdict::Pass => Ok(()),
        Verdict::Fail => {
            let failed: Vec<&str> = r
                .steps
                .iter()
                .filter(|s| s.verdict != Verdict::Pass)
                .map(|s| s.name.as_str())
                .collect();
            Err(PlanFailed(format!("the plan failed at: {}", failed.join(", "))).into())
        }
        Verdict::Aborted => Err(PlanFailed(format!(
            "the plan was aborted: {}; the drive is disabled, the clutch released, the recording kept ({})",
            r.reason.as_deref().unwrap_or("?"),
            run.recording
        ))
        .into()),
    }
}

fn count_steps(plan: &Plan) -> usize {
    fn n(steps: &[model::Step]) -> usize {
        steps
            .iter()
            .map(|s| match &s.action {
                Action::Repeat {
                    count,
                    steps,
                    drift,
                } => *count as usize * n(steps) + usize::from(drift.is_some()),
                _ => 1,
            })
            .sum()
    }
    n(&plan.steps)
}

fn print_step(s: &StepResult, total: usize) {
    let figures: Vec<String> = s
        .limits
        .iter()
        .map(|l| {
            format!(
                "{} {}",
                l.figure,
                l.value.map_or("-".to_string(), |v| format!("{v:.4}"))
            )
        })
        .collect();
    eprintln!(
        "[{}/{total}] {:<40} {:<8} {:>7.2}-{:<7.2} s  {}{}",
        s.index + 1,
        s.name,
        s.verdict.name().to_uppercase(),
        s.t_start_s,
        s.t_end_s,
        figures.join(", "),
        s.reason
            .as_ref()
            .map(|r| format!("  ({r})"))
            .unwrap_or_default()
    );
}

/// An operator prompt: yes with `--yes`, else Enter on stdin (end of input
/// declines); Ctrl-C while it waits stops the plan.
fn ask(message: &str, yes: bool, stop: &AtomicBool) -> bool {
    eprintln!("PROMPT: {message}");
    if yes {
        eprintln!("  (--yes: going on)");
        return true;
    }
    eprintln!("  press Enter to go on (Ctrl-C to stop)");
    // The read blocks: on a thread of its own, so that Ctrl-C is seen.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let mut line = String::new();
        let _ = tx.send(matches!(std::io::stdin().lock().read_line(&mut line), Ok(n) if n > 0));
    });
    loop {
        match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(answer) => return answer && !stop.load(Ordering::SeqCst),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) if !stop.load(Ordering::SeqCst) => {}
            Err(_) => return false,
        }
    }
}
