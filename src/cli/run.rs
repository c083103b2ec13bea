//! `loadrig run`: one headless run in real time on the session runtime
//! (`loadrig_session`): connect, prepare (clutch and tare for torque
//! loading), arm, follow a target or a profile for `--duration` seconds,
//! disarm, and print the paper-style error figures of the recording.

use std::io::{IsTerminal, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use loadrig_control::profile_file::{parse_profile_csv, parse_profile_toml};
use loadrig_control::{ProfileDefinition, Quantity, Target};
use loadrig_sim::{RigParams, SimConfig};

use super::cpu;
use loadrig_analysis::report::Report;
use loadrig_lab::experiments::paper::{CLUTCH_HOLD_NM, CLUTCH_SETTLE_S};
use loadrig_session::gains::GainSets;
use loadrig_session::{
    Command, CommandError, ControlMode, CoreCommand, EventKind, Port, Session, SessionConfig,
    SessionEvent, Snapshot,
};

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("device").required(true).args(["sim", "port"])))]
#[command(group(clap::ArgGroup::new("goal").required(true).args(["target_deg", "target_nm", "profile"])))]
pub struct RunArgs {
    /// Run on the built-in simulated rig: started on a pseudo-terminal and
    /// opened through its path like any serial port.
    #[arg(long)]
    pub sim: bool,
    /// The device's serial port (see `loadrig ports`).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Baud rate of --port.
    #[arg(long, default_value_t = loadrig_session::DEFAULT_BAUD)]
    pub baud: u32,
    /// The controller.
    #[arg(long, value_parser = ["position-pd", "position-vspid", "position-fc", "torque-arc"])]
    pub mode: String,
    /// The ARC's lower loop (torque-arc only; default device).
    #[arg(long, value_parser = ["pd", "vspid", "device"])]
    pub lower: Option<String>,
    /// Angle target of the loaded shaft, degrees (position modes).
    #[arg(long, value_name = "DEG", allow_negative_numbers = true)]
    pub target_deg: Option<f64>,
    /// Torque target, N·m (torque-arc).
    #[arg(long, value_name = "NM", allow_negative_numbers = true)]
    pub target_nm: Option<f64>,
    /// A torque or angle profile (*.toml or *.csv, see configs/profiles).
    #[arg(long, value_name = "FILE")]
    pub profile: Option<PathBuf>,
    /// Folder with the gain files (pd.toml, vs_pid.toml, arc.toml,
    /// device.toml, arc_pd.toml, arc_vs_pid.toml); default: the shipped
    /// configs/gains.
    #[arg(long, value_name = "DIR")]
    pub gains: Option<PathBuf>,
    /// Rig description (the simulated rig's parameters; recorded either
    /// way); default: configs/rig/ht04.toml.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Armed time, s (from arming to disarming).
    #[arg(long, value_name = "S")]
    pub duration: f64,
    /// The recording's file (default: `<log-dir>/<timestamp>-<mode>.mcap`).
    #[arg(long, value_name = "FILE")]
    pub record: Option<PathBuf>,
    /// Folder of the recordings (default: $LOADRIG_LOG_DIR, else the
    /// platform's data folder, ~/.local/share/loadrig/recordings on Linux).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Noise seed of the simulated rig.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Serve the session's channels live over the Foxglove WebSocket
    /// protocol at this address (e.g. 127.0.0.1:8765; open
    /// ws://127.0.0.1:8765 in Foxglove or PlotJuggler's Foxglove bridge).
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// Clutch set torque, N·m: engaged before arming (default: 15 N·m for
    /// torque-arc, released for position modes).
    #[arg(long, value_name = "NM")]
    pub clutch_nm: Option<f64>,
    /// The link counts as lost after this long without a valid frame, ms
    /// (default 50, the device's watchdog period; the simulated rig too).
    #[arg(long, value_name = "MS")]
    pub loss_timeout_ms: Option<u64>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

/// Ctrl-C presses since the run started.
static INTERRUPTS: AtomicUsize = AtomicUsize::new(0);

fn interrupted() -> bool {
    INTERRUPTS.load(Ordering::SeqCst) > 0
}

const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
const REQUEST_TIMEOUT: Duration = Duration::from_secs(3);

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let mode = ControlMode::parse(&args.mode, args.lower.as_deref()).map_err(anyhow::Error::msg)?;
    if !(args.duration.is_finite() && args.duration > 0.0) {
        bail!(
            "--duration {} is not a positive number of seconds",
            args.duration
        );
    }
    match (mode.is_torque(), args.target_deg, args.target_nm) {
        (true, Some(_), _) => bail!(
            "--target-deg is for position modes: torque-arc takes --target-nm or a torque --profile"
        ),
        (false, _, Some(_)) => bail!(
            "--target-nm is for torque-arc: {} takes --target-deg or an angle --profile",
            mode.name()
        ),
        _ => {}
    }
    let profile = match &args.profile {
        Some(path) => Some(read_profile(path, mode.quantity())?),
        None => None,
    };
    let gains = match &args.gains {
        Some(dir) => GainSets::load_dir(dir)
            .with_context(|| format!("cannot use the gains in {}", dir.display()))?,
        None => GainSets::shipped()?,
    };
    let rig_text = match &args.rig {
        Some(path) => Some(
            std::fs::read_to_string(path)
                .with_context(|| format!("cannot read rig file {}", path.display()))?,
        ),
        None => None,
    };
    // The rig file in play (the simulated rig's, or one given for the
    // record): its clutch rotor and stiffness against the gains' range.
    let rig_params = match &rig_text {
        Some(text) => Some(
            SimConfig::from_toml_str(text)
                .with_context(|| {
                    format!(
                        "cannot use rig file {}",
                        args.rig
                            .as_deref()
                            .unwrap_or_else(|| "?".as_ref())
                            .display()
                    )
                })?
                .rig,
        ),
        None if args.sim => Some(SimConfig::ht04().rig),
        None => None,
    };
    let rig_warnings: Vec<String> = rig_params.as_ref().map_or_else(Vec::new, |r| {
        gains.rig_warnings(r.clutch.rotor_inertia_kg_m2, r.stiffness_nm_per_rad())
    });
    for w in &rig_warnings {
        eprintln!("warning: {w}");
    }
    let port = if args.sim {
        let config = match &rig_text {
            Some(text) => SimConfig::from_toml_str(text).with_context(|| {
                format!(
                    "cannot use rig file {}",
                    args.rig
                        .as_deref()
                        .unwrap_or_else(|| "?".as_ref())
                        .display()
                )
            })?,
            None => SimConfig::ht04(),
        };
        loadrig_lab::builtin::simulated_port(config, args.seed)
    } else {
        Port::Serial {
            path: args.port.clone().unwrap_or_default(),
            baud: args.baud,
        }
    };
    let port_shown = port.describe();

    if let Err(e) = ctrlc::set_handler(|| {
        if INTERRUPTS.fetch_add(1, Ordering::SeqCst) > 0 {
            eprintln!(
                "\nsecond Ctrl-C: exiting at once (the device's watchdog disables the drive)"
            );
            std::process::exit(130);
        }
    }) {
        eprintln!("warning: Ctrl-C will not stop the run cleanly ({e})");
    }

    let mut config = SessionConfig::new(mode, gains);
    config.rig_config_toml = rig_text.unwrap_or_else(|| {
        if args.sim {
            RigParams::ht04_toml().to_string()
        } else {
            String::new()
        }
    });
    config.recording.log_dir = loadrig_session::dirs::recordings_dir(args.log_dir.as_deref());
    config.recording.path = args.record.clone();
    config.live_capacity = 0;
    let bridge = match &args.foxglove {
        Some(addr) => {
            let (mirror, bridge) = loadrig_foxglove::start_with_mirror(addr)?;
            config.recording.options.mirror = Some(mirror);
            eprintln!("Foxglove bridge on ws://{}", bridge.local_addr());
            Some(bridge)
        }
        None => None,
    };
    if let Some(ms) = args.loss_timeout_ms {
        config.connect.min_loss_timeout = Duration::from_millis(ms);
    }
    let mut session = Session::start(config).context("cannot start the session")?;
    let events = session
        .take_events()
        .context("the session's events are gone")?;
    let mut out = Progress::new(events, mode);
    eprintln!(
        "recording to {}; connecting to {port_shown} ...",
        session.recording_path().display()
    );
    session
        .request(Command::Connect(port), CONNECT_TIMEOUT)
        .map_err(anyhow::Error::new)
        .context("the run cannot start")?;
    out.pump(&session, Instant::now());

    let result = drive(&session, &mut out, &args, mode, profile);
    // Whatever happened: drive off, recording finished.
    let _ = session.request(CoreCommand::Disarm, REQUEST_TIMEOUT);
    let recording_path = session.recording_path().to_path_buf();
    let report = session
        .shutdown()
        .context("the session did not end cleanly")?;
    out.pump_remaining();
    let run = result?;

    let summary = match report.recording {
        Some(Ok(s)) => s,
        Some(Err(e)) => bail!("the recording {} failed: {e}", recording_path.display()),
        None => bail!("no recording was made"),
    };
    let recording = Report::read(&summary.path)
        .with_context(|| format!("cannot read back {}", summary.path.display()))?;
    let figures = Report::from_recording(&recording)
        .with_context(|| format!("cannot report on {}", summary.path.display()))?;
    let cpu = match (&run.cpu_before, &run.cpu_after) {
        (Some(a), Some(b)) => Some(cpu::usage(a, b)),
        _ => None,
    };
    if args.json {
        let value = serde_json::json!({
            "mode": mode.describe(),
            "port": port_shown,
            "rig_warnings": rig_warnings,
            "armed_s": run.armed_s,
            "interrupted": run.interrupted,
            "foxglove": bridge.as_ref().map(|b| serde_json::json!({
                "address": b.local_addr().to_string(),
                "messages_sent": b.stats().messages_sent.load(std::sync::atomic::Ordering::Relaxed),
                "messages_lagged": b.stats().messages_lagged.load(std::sync::atomic::Ordering::Relaxed),
            })),
            "recording": {
                "path": summary.path.display().to_string(),
                "size_bytes": summary.file_size_bytes,
                "messages": summary.messages_written,
                "messages_per_topic": summary.messages_per_topic,
                "dropped_records": summary.dropped_records,
            },
            "report": figures,
            "counters": {
                "telemetry_frames": report.counters.telemetry_frames,
                "control_steps": report.counters.control_steps,
                "stale_frames_skipped": report.counters.stale_frames_skipped,
                "setpoints_clamped": report.counters.setpoints_clamped,
                "link_losses": report.counters.link_losses,
                "reconnects": report.counters.reconnects,
            },
            "cpu": cpu.as_ref().map(|c| serde_json::json!({
                "wall_s": c.wall_s,
                "process_pct": c.process_pct,
                "control_thread_pct": c.thread_pct("loadrig-control"),
                "recorder_thread_pct": c.thread_pct("loadrig-record"),
                "simulator_thread_pct": c.thread_pct("loadrig-sim"),
            })),
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        let mut s = String::new();
        s.push_str(&format!(
            "Run: {} on {port_shown}, armed {:.3} s{}\n",
            mode.describe(),
            run.armed_s,
            if run.interrupted {
                " (stopped by Ctrl-C)"
            } else {
                ""
            }
        ));
        s.push_str(&format!(
            "Recording: {} ({} bytes, {} messages, {} dropped)\n",
            summary.path.display(),
            summary.file_size_bytes,
            summary.messages_written,
            summary.dropped_records
        ));
        s.push_str(&super::report::summary(&figures));
        s.push_str(&format!(
            "Steps: {} control steps, {} stale frames skipped, {} set points clamped, {} reconnects\n",
            report.counters.control_steps,
            report.counters.stale_frames_skipped,
            report.counters.setpoints_clamped,
            report.counters.reconnects
        ));
        if let Some(c) = &cpu {
            let sim = c.thread_pct("loadrig-sim");
            s.push_str(&format!(
                "CPU over the armed {:.1} s: process {:.1} % of one core (control thread {:.1} %, recorder {:.1} %{}); station without the simulator {:.1} %\n",
                c.wall_s,
                c.process_pct,
                c.thread_pct("loadrig-control"),
                c.thread_pct("loadrig-record"),
                if args.sim {
                    format!(", simulated rig {sim:.1} %")
                } else {
                    String::new()
                },
                c.process_pct - sim
            ));
        }
        print!("{s}");
    }
    if run.interrupted {
        return Err(super::Interrupted(format!(
            "stopped by Ctrl-C after {:.3} s of the {:.3} s run: the drive is disabled and the recording is finished ({})",
            run.armed_s,
            args.duration,
            summary.path.display()
        ))
        .into());
    }
    if let Some(first) = out.faults.first() {
        bail!(
            "the device faulted during the run ({first}): the drive was disarmed, the figures cover what was recorded; the recording is complete ({})",
            summary.path.display()
        );
    }
    if report.counters.link_losses > 0 {
        bail!(
            "the link was lost {} time(s) during the run (see the events above): the figures cover what was recorded; the recording is complete ({})",
            report.counters.link_losses,
            summary.path.display()
        );
    }
    Ok(())
}

/// What the run part reports.
struct RunOutcome {
    armed_s: f64,
    interrupted: bool,
    cpu_before: Option<cpu::CpuSample>,
    cpu_after: Option<cpu::CpuSample>,
}

/// Prepare, arm, set the target, wait out the duration.
fn drive(
    session: &Session,
    out: &mut Progress,
    args: &RunArgs,
    mode: ControlMode,
    profile: Option<(String, ProfileDefinition, String)>,
) -> anyhow::Result<RunOutcome> {
    let not_ready = |what: &str, e: CommandError| anyhow::Error::new(e).context(what.to_string());
    let clutch = args
        .clutch_nm
        .or(mode.is_torque().then_some(CLUTCH_HOLD_NM));
    if let Some(torque_nm) = clutch {
        session
            .request(
                CoreCommand::SetClutch {
                    engaged: true,
                    torque_nm,
                },
                REQUEST_TIMEOUT,
            )
            .map_err(|e| not_ready("cannot engage the clutch", e))?;
        eprintln!("clutch engaged at {torque_nm} N·m; letting it excite for {CLUTCH_SETTLE_S} s");
        if !out.pump(
            session,
            Instant::now() + Duration::from_secs_f64(CLUTCH_SETTLE_S),
        ) {
            return Ok(RunOutcome::stopped());
        }
    }
    if mode.is_torque() {
        session
            .request(CoreCommand::Tare, REQUEST_TIMEOUT)
            .map_err(|e| not_ready("cannot tare the transducer", e))?;
        if !out.pump(session, Instant::now() + Duration::from_millis(50)) {
            return Ok(RunOutcome::stopped());
        }
    }
    // The device may still be acknowledging the drive mode: retry briefly.
    let arm_deadline = Instant::now() + Duration::from_secs(2);
    loop {
        match session.request(CoreCommand::Arm, REQUEST_TIMEOUT) {
            Ok(()) => break,
            Err(CommandError::NotReady { .. }) if Instant::now() < arm_deadline => {
                if !out.pump(session, Instant::now() + Duration::from_millis(50)) {
                    return Ok(RunOutcome::stopped());
                }
            }
            Err(e) => return Err(not_ready("cannot arm", e)),
        }
    }
    let armed_at = Instant::now();
    let cpu_before = cpu::sample();
    out.armed_at = Some(armed_at);
    let target = if let Some(deg) = args.target_deg {
        CoreCommand::SetTargetDeg(deg)
    } else if let Some(nm) = args.target_nm {
        CoreCommand::SetTargetTorqueNm(nm)
    } else if let Some((name, definition, text)) = profile {
        CoreCommand::StartProfile {
            name,
            definition,
            text,
        }
    } else {
        bail!("no target: give --target-deg, --target-nm or --profile")
    };
    session
        .request(target, REQUEST_TIMEOUT)
        .map_err(|e| not_ready("the target cannot start", e))?;
    let end = armed_at + Duration::from_secs_f64(args.duration);
    let completed = out.pump(session, end);
    let cpu_after = cpu::sample();
    Ok(RunOutcome {
        armed_s: armed_at.elapsed().as_secs_f64().min(args.duration),
        interrupted: !completed,
        cpu_before,
        cpu_after,
    })
}

impl RunOutcome {
    fn stopped() -> RunOutcome {
        RunOutcome {
            armed_s: 0.0,
            interrupted: true,
            cpu_before: None,
            cpu_after: None,
        }
    }
}

/// Read and parse a profile file; its quantity must suit the mode.
fn read_profile(
    path: &std::path::Path,
    quantity: Quantity,
) -> anyhow::Result<(String, ProfileDefinition, String)> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read profile file {}", path.display()))?;
    let extension = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let definition = match extension.as_deref() {
        Some("toml") => parse_profile_toml(&text),
        Some("csv") => parse_profile_csv(&text),
        _ => bail!(
            "{}: unknown profile file type: name it *.toml or *.csv",
            path.display()
        ),
    }
    .with_context(|| format!("profile file {}", path.display()))?;
    if let Some(q) = definition.quantity
        && q != quantity
    {
        bail!(
            "profile file {} is a {} profile but the mode needs a {} profile: pick the other mode or another file",
            path.display(),
            q.name(),
            quantity.name()
        );
    }
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    Ok((name, definition, text))
}

/// Events and the progress line on stderr.
struct Progress {
    events: Receiver<SessionEvent>,
    mode: ControlMode,
    tty: bool,
    armed_at: Option<Instant>,
    last_line: Option<Instant>,
    line_open: bool,
    /// Faults and e-stops reported by the device or the session.
    faults: Vec<String>,
}

impl Progress {
    fn new(events: Receiver<SessionEvent>, mode: ControlMode) -> Progress {
        Progress {
            events,
            mode,
            tty: std::io::stderr().is_terminal(),
            armed_at: None,
            last_line: None,
            line_open: false,
            faults: Vec::new(),
        }
    }

    /// Print events and progress until `until`; false when Ctrl-C came.
    fn pump(&mut self, session: &Session, until: Instant) -> bool {
        loop {
            let now = Instant::now();
            let wait = until
                .saturating_duration_since(now)
                .min(Duration::from_millis(10));
            if let Ok(e) = self.events.recv_timeout(wait) {
                self.print_event(&e);
                while let Ok(e) = self.events.try_recv() {
                    self.print_event(&e);
                }
            }
            if interrupted() {
                self.end_line();
                eprintln!("Ctrl-C: stopping the run (disarming, finishing the recording)");
                return false;
            }
            let now = Instant::now();
            let period = if self.tty {
                Duration::from_millis(100)
            } else {
                Duration::from_millis(500)
            };
            if self.last_line.is_none_or(|t| now - t >= period) {
                self.last_line = Some(now);
                self.print_progress(&session.snapshot());
            }
            if now >= until {
                return true;
            }
        }
    }

    fn pump_remaining(&mut self) {
        while let Ok(e) = self.events.try_recv() {
            self.print_event(&e);
        }
        self.end_line();
    }

    fn end_line(&mut self) {
        if self.line_open {
            eprintln!();
            self.line_open = false;
        }
    }

    fn print_event(&mut self, e: &SessionEvent) {
        if matches!(e.kind, EventKind::Fault | EventKind::EStop) {
            self.faults.push(e.detail.clone());
        }
        self.end_line();
        eprintln!("[{:>8.3} s] {}: {}", e.t_s, e.kind.as_str(), e.detail);
    }

    fn print_progress(&mut self, s: &Snapshot) {
        let t = self.armed_at.map_or(s.t_s, |a| a.elapsed().as_secs_f64());
        let torque = self.mode.is_torque();
        let (unit, scale) = if torque {
            ("N·m", 1.0)
        } else {
            ("°", 180.0 / std::f64::consts::PI)
        };
        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{:9.4}", v * scale));
        let (target, measured, error) = match &s.latest {
            Some(l) => {
                let measured = if torque {
                    f64::from(l.telemetry.torque_nm)
                } else {
                    f64::from(l.telemetry.shaft_angle_rad)
                };
                let target = l.target.map(|t| match t {
                    Target::Angle { angle_rad, .. } => angle_rad,
                    Target::Torque { torque_nm } => torque_nm,
                });
                (target, Some(measured), l.error)
            }
            None => (None, None, None),
        };
        let rate = s.link.map_or(0.0, |l| l.telemetry_per_s);
        let line = format!(
            "t {t:7.2} s  {:<12} target {} {unit}  measured {} {unit}  error {} {unit}  link {rate:6.0} Hz",
            s.state.label(),
            fmt(target),
            fmt(measured),
            fmt(error),
        );
        let mut err = std::io::stderr().lock();
        if self.tty {
            let _ = write!(err, "\r{line}\x1b[K");
            let _ = err.flush();
            self.line_open = true;
        } else {
            let _ = writeln!(err, "{line}");
        }
    }
}
