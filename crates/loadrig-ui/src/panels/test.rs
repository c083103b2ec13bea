//! Test: open a test plan (`loadrig_plan`), see its steps and limits, run
//! it on the selected port (the simulated rig in virtual time or over its
//! pty, or a bench), pause between steps, abort; each step's verdict shows
//! as it finishes. The window's E-STOP aborts the plan: the e-stop goes to
//! the plan's session core, the drive is off, the clutch released.
//!
//! The plan needs the drive to itself: running it ends the live session
//! (as characterization does) and the station reconnects when it is over.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::mpsc::{Receiver, Sender};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use egui::{Color32, RichText, Ui};
use loadrig_plan::judge::{Sample, TruthSample};
use loadrig_plan::model::{self, Action, Plan, RigContext, Step};
use loadrig_plan::report::{self, PlanRun};
use loadrig_plan::run::{Bench, StepResult, Verdict};
use loadrig_record::TestMark;
use loadrig_session::gains::GainSets;
use loadrig_session::{Command, CommandError, ControlMode, CoreCommand, Session, SessionConfig};

use crate::panels::connection::PortChoice;
use crate::panels::{PanelContext, PanelView};

/// What the window and the plan's thread share.
#[derive(Debug, Default)]
pub struct Flags {
    /// The operator aborted.
    pub abort: AtomicBool,
    /// The window's E-STOP was pressed while the plan ran.
    pub estop: AtomicBool,
    /// Hold before each next step.
    pub pause: AtomicBool,
    /// The prompt waiting for the operator (None: none).
    pub prompt: Mutex<Option<String>>,
    /// The operator's answer: 0 none yet, 1 go on, 2 stop.
    pub answer: AtomicU8,
}

/// What the plan's thread reports.
enum Update {
    Step(StepResult),
    Done(Result<PlanRun, String>),
}

/// A plan running on its own thread.
pub struct PlanJob {
    rx: Receiver<Update>,
    /// Shared with the thread.
    pub flags: Arc<Flags>,
}

/// The test view's state.
pub struct TestPanel {
    /// The plan file, as typed.
    pub plan_path: String,
    /// The plan loaded and checked.
    pub plan: Option<Plan>,
    /// On the simulated rig: in real time over its pty (else virtual time).
    pub real_time: bool,
    /// Hold between steps.
    pub pause: bool,
    /// The plan running.
    pub job: Option<PlanJob>,
    /// The steps finished so far (this run's).
    pub results: Vec<StepResult>,
    /// The last run as read back from its recording, or why it failed.
    pub outcome: Option<Result<PlanRun, String>>,
    /// The latest status line: Ok for news, Err for a refusal.
    pub message: Option<Result<String, String>>,
    reconnect: bool,
}

impl TestPanel {
    /// At rest, the shipped smoke plan typed in (if it is found).
    pub fn new(profiles_dir: &Path) -> Self {
        let smoke = profiles_dir
            .parent()
            .map(|c| c.join("plans").join("smoke.toml"))
            .unwrap_or_default();
        TestPanel {
            plan_path: smoke.display().to_string(),
            plan: None,
            real_time: false,
            pause: false,
            job: None,
            results: Vec::new(),
            outcome: None,
            message: None,
            reconnect: false,
        }
    }

    /// Whether a plan runs.
    pub fn running(&self) -> bool {
        self.job.is_some()
    }

    /// The flag the window's E-STOP sets while a plan runs.
    pub fn estop_flags(&self) -> Option<Arc<Flags>> {
        self.job.as_ref().map(|j| j.flags.clone())
    }

    /// Read and check the plan file against the selected port's limits.
    pub fn load(&mut self, ctx: &PanelContext<'_>) {
        let rig = match ctx.selected_port() {
            Ok(PortChoice::Simulated { config, .. }) => RigContext::simulated(&config),
            Ok(PortChoice::Serial { .. }) => match ctx.snapshot.and_then(|s| s.limits) {
                Some(limits) => RigContext {
                    limits,
                    has_truth: false,
                },
                None => {
                    self.message = Some(Err(
                        "connect to the bench first: the plan is checked against its limits".into(),
                    ));
                    return;
                }
            },
            Err(e) => {
                self.message = Some(Err(e));
                return;
            }
        };
        match model::load(Path::new(self.plan_path.trim()), &rig) {
            Ok(p) => {
                self.message = Some(Ok(format!(
                    "plan {} loaded: {} steps",
                    p.name,
                    p.steps.len()
                )));
                self.plan = Some(p);
            }
            Err(e) => {
                self.message = Some(Err(e.to_string()));
                self.plan = None;
            }
        }
    }

    /// Run the loaded plan on the selected port.
    pub fn start(&mut self, ctx: &mut PanelContext<'_>) {
        let Some(plan) = self.plan.clone() else {
            self.message = Some(Err("load a plan first".into()));
            return;
        };
        let port = match ctx.selected_port() {
            Ok(p) => p,
            Err(e) => {
                self.message = Some(Err(e));
                return;
            }
        };
        let was_connected = ctx
            .snapshot
            .is_some_and(|s| !matches!(s.state, loadrig_session::SessionState::Disconnected));
        if let Some(path) = ctx.end_session() {
            ctx.info(format!(
                "live session ended for the test plan (recorded to {})",
                path.display()
            ));
        }
        self.reconnect = was_connected;
        let flags = Arc::new(Flags::default());
        flags.pause.store(self.pause, Ordering::SeqCst);
        let (tx, rx) = std::sync::mpsc::channel();
        let job = JobInput {
            plan,
            port,
            real_time: self.real_time,
            gains: *ctx.gain_sets,
            logs_dir: ctx.options.logs_dir.clone(),
            flags: flags.clone(),
        };
        let spawned = std::thread::Builder::new()
            .name("loadrig-plan".into())
            .spawn(move || run_job(job, tx));
        match spawned {
            Ok(_) => {
                self.results.clear();
                self.outcome = None;
                self.message = Some(Ok("the plan runs".into()));
                self.job = Some(PlanJob { rx, flags });
            }
            Err(e) => self.message = Some(Err(format!("the plan's thread could not start: {e}"))),
        }
    }
}

struct JobInput {
    plan: Plan,
    port: PortChoice,
    real_time: bool,
    gains: GainSets,
    logs_dir: PathBuf,
    flags: Arc<Flags>,
}

/// The window's hold on a bench: E-STOP, abort and pause between steps.
struct Window<'a> {
    inner: &'a mut dyn Bench,
    flags: Arc<Flags>,
    estop_sent: bool,
}

impl Window<'_> {
    /// Send the e-stop to the plan's session core once the window's E-STOP
    /// was pressed; whether it was.
    fn estop_if_pressed(&mut self) -> bool {
        if self.flags.estop.load(Ordering::SeqCst) && !self.estop_sent {
            self.estop_sent = true;
            let _ = self.inner.command(CoreCommand::EStop);
        }
        self.estop_sent
    }
}

impl Bench for Window<'_> {
    fn command(&mut self, command: CoreCommand) -> Result<(), CommandError> {
        self.inner.command(command)
    }

    fn advance(
        &mut self,
        seconds: f64,
        samples: &mut Vec<Sample>,
        truth: &mut Vec<TruthSample>,
    ) -> Result<(), String> {
        self.estop_if_pressed();
        self.inner.advance(seconds, samples, truth)
    }

    fn now_s(&self) -> f64 {
        self.inner.now_s()
    }

    fn catch_up(&mut self, truth: &mut Vec<TruthSample>) {
        self.inner.catch_up(truth);
    }

    fn mark(&mut self, mark: TestMark) {
        self.inner.mark(mark);
    }

    fn attach(&mut self, name: &str, text: &str) {
        self.inner.attach(name, text);
    }

    fn stop_requested(&mut self) -> Option<String> {
        if self.estop_if_pressed() {
            return Some("E-STOP pressed in the window".into());
        }
        if self.flags.abort.load(Ordering::SeqCst) {
            return Some("aborted from the window".into());
        }
        self.inner.stop_requested()
    }

    fn problem(&mut self) -> Option<String> {
        self.inner.problem()
    }

    fn prompt(&mut self, message: &str) -> bool {
        let yes = ask(&self.flags, message);
        self.estop_if_pressed();
        yes
    }

    fn mode(&self) -> ControlMode {
        self.inner.mode()
    }
}

/// Show `message` in the window and wait for the operator's answer (or an
/// abort).
fn ask(flags: &Flags, message: &str) -> bool {
    flags.answer.store(0, Ordering::SeqCst);
    *flags.prompt.lock().unwrap_or_else(PoisonError::into_inner) = Some(message.to_string());
    let yes = loop {
        if flags.abort.load(Ordering::SeqCst) || flags.estop.load(Ordering::SeqCst) {
            break false;
        }
        match flags.answer.load(Ordering::SeqCst) {
            1 => break true,
            2 => break false,
            _ => std::thread::sleep(Duration::from_millis(20)),
        }
    };
    *flags.prompt.lock().unwrap_or_else(PoisonError::into_inner) = None;
    yes
}

fn first_mode(steps: &[Step]) -> Option<ControlMode> {
    steps.iter().find_map(|s| match &s.action {
        Action::Target { mode, .. } | Action::Profile { mode, .. } => Some(*mode),
        Action::Repeat { steps, .. } => first_mode(steps),
        _ => None,
    })
}

fn run_job(job: JobInput, tx: Sender<Update>) {
    let result = run_plan(&job, &tx);
    let _ = tx.send(Update::Done(result));
}

fn run_plan(job: &JobInput, tx: &Sender<Update>) -> Result<PlanRun, String> {
    let mode = first_mode(&job.plan.steps).unwrap_or(ControlMode::PositionPd);
    let path = loadrig_plan::run::new_recording_path(&job.logs_dir);
    let flags = job.flags.clone();
    let mut on_step = |s: &StepResult| {
        let _ = tx.send(Update::Step(s.clone()));
        // Pause between steps: the drive holds the present target.
        while flags.pause.load(Ordering::SeqCst)
            && !flags.abort.load(Ordering::SeqCst)
            && !flags.estop.load(Ordering::SeqCst)
        {
            std::thread::sleep(Duration::from_millis(20));
        }
    };
    match &job.port {
        PortChoice::Simulated { config, seed } if !job.real_time => {
            let rig_toml = config.rig.to_toml_string();
            let mut bench = loadrig_plan::lockstep::LockstepBench::start(
                config,
                &rig_toml,
                *seed,
                mode,
                job.gains,
                &path,
                Box::new(|_| false),
                Box::new(|| false),
            )
            .map_err(|e| e.to_string())?;
            {
                let mut window = Window {
                    inner: &mut bench,
                    flags: job.flags.clone(),
                    estop_sent: false,
                };
                loadrig_plan::run::run(&job.plan, &mut window, &mut on_step);
            }
            bench.finish().map_err(|e| e.to_string())?;
        }
        port => {
            let simulated = matches!(port, PortChoice::Simulated { .. });
            let mut config = SessionConfig::new(mode, job.gains);
            if let PortChoice::Simulated { config: sim, .. } = port {
                config.rig_config_toml = sim.rig.to_toml_string();
            }
            config.recording.path = Some(path.clone());
            config.live_capacity = 1 << 16;
            let mirror = simulated.then(|| {
                let (mirror, rx) = loadrig_record::Mirror::new(1 << 16);
                config.recording.options.mirror = Some(mirror.clone());
                (mirror, rx)
            });
            let mut session = Session::start(config).map_err(|e| e.to_string())?;
            let events = session
                .take_events()
                .ok_or("the session's events are gone")?;
            let live = session
                .take_live()
                .ok_or("the session's live samples are gone")?;
            let port = match port {
                PortChoice::Simulated { config, seed } => {
                    loadrig_lab::builtin::simulated_port((**config).clone(), *seed)
                }
                PortChoice::Serial { path, baud } => loadrig_session::Port::Serial {
                    path: path.clone(),
                    baud: *baud,
                },
            };
            session
                .request(Command::Connect(port), Duration::from_secs(10))
                .map_err(|e| e.to_string())?;
            {
                let mut bench = loadrig_plan::live::LiveBench::new(
                    &session,
                    live,
                    events,
                    mirror,
                    Arc::new(AtomicBool::new(false)),
                    Box::new(|_| false),
                    Box::new(|_| {}),
                );
                let mut window = Window {
                    inner: &mut bench,
                    flags: job.flags.clone(),
                    estop_sent: false,
                };
                loadrig_plan::run::run(&job.plan, &mut window, &mut on_step);
            }
            session.shutdown().map_err(|e| e.to_string())?;
        }
    }
    report::read(&path).map_err(|e| e.to_string())
}

fn verdict_colour(v: Verdict) -> Color32 {
    match v {
        Verdict::Pass => Color32::from_rgb(0, 140, 0),
        Verdict::Fail => Color32::from_rgb(200, 0, 0),
        Verdict::Aborted => Color32::from_rgb(200, 110, 0),
    }
}

impl PanelView for TestPanel {
    fn poll(&mut self, ctx: &mut PanelContext<'_>) {
        let Some(job) = self.job.as_ref() else {
            return;
        };
        let mut done = None;
        while let Ok(u) = job.rx.try_recv() {
            match u {
                Update::Step(s) => self.results.push(s),
                Update::Done(r) => done = Some(r),
            }
        }
        if let Some(r) = done {
            self.job = None;
            match &r {
                Ok(run) => {
                    let text = format!(
                        "plan {}: {} ({})",
                        run.result.plan,
                        run.result.verdict.name(),
                        run.recording
                    );
                    if run.result.verdict == Verdict::Pass {
                        ctx.info(text.clone());
                        self.message = Some(Ok(text));
                    } else {
                        ctx.error(text.clone());
                        self.message = Some(Err(text));
                    }
                }
                Err(e) => {
                    ctx.error(format!("the plan could not run: {e}"));
                    self.message = Some(Err(e.clone()));
                }
            }
            self.outcome = Some(r);
            ctx.restart_session(self.reconnect);
        }
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        egui::CentralPanel::default().show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| self.body(ui, ctx));
        });
    }
}

impl TestPanel {
    fn body(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.heading("Test plan");
        let running = self.running();
        ui.add_enabled_ui(!running, |ui| {
            ui.horizontal(|ui| {
                let l = ui.label("plan file");
                ui.add(egui::TextEdit::singleline(&mut self.plan_path).desired_width(420.0))
                    .labelled_by(l.id);
                if ui.button("Open plan").clicked() {
                    self.load(ctx);
                }
            });
            ui.checkbox(
                &mut self.real_time,
                "simulated rig: in real time over its pty (else in virtual time)",
            );
        });
        if ui
            .checkbox(&mut self.pause, "pause between steps")
            .changed()
            && let Some(job) = &self.job
        {
            job.flags.pause.store(self.pause, Ordering::SeqCst);
        }
        ui.horizontal(|ui| {
            if ui
                .add_enabled(
                    !running && self.plan.is_some(),
                    egui::Button::new("Run plan"),
                )
                .clicked()
            {
                self.start(ctx);
            }
            if ui
                .add_enabled(running, egui::Button::new("Abort plan"))
                .clicked()
                && let Some(job) = &self.job
            {
                job.flags.abort.store(true, Ordering::SeqCst);
            }
        });
        if let Some(job) = &self.job {
            let prompt = job
                .flags
                .prompt
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .clone();
            if let Some(p) = prompt {
                ui.group(|ui| {
                    ui.label(RichText::new(format!("PROMPT: {p}")).strong());
                    ui.horizontal(|ui| {
                        if ui.button("Go on").clicked() {
                            job.flags.answer.store(1, Ordering::SeqCst);
                        }
                        if ui.button("Stop the plan").clicked() {
                            job.flags.answer.store(2, Ordering::SeqCst);
                        }
                    });
                });
            }
        }
        match &self.message {
            Some(Ok(m)) => {
                ui.label(m);
            }
            Some(Err(m)) => {
                ui.label(RichText::new(m).color(Color32::RED));
            }
            None => {}
        }
        ui.separator();
        let Some(plan) = &self.plan else {
            ui.label("No plan loaded");
            return;
        };
        ui.label(format!("{}: {}", plan.name, plan.description));
        egui::Grid::new("plan_steps")
            .striped(true)
            .num_columns(3)
            .show(ui, |ui| {
                ui.strong("step");
                ui.strong("kind");
                ui.strong("limits");
                ui.end_row();
                list_steps(ui, &plan.steps, "");
            });
        ui.separator();
        ui.strong("Results");
        egui::Grid::new("plan_results")
            .striped(true)
            .num_columns(4)
            .show(ui, |ui| {
                for s in &self.results {
                    ui.label(format!("{}. {}", s.index + 1, s.name));
                    ui.label(
                        RichText::new(s.verdict.name().to_uppercase())
                            .color(verdict_colour(s.verdict))
                            .strong(),
                    );
                    ui.label(
                        s.limits
                            .iter()
                            .map(|l| {
                                format!(
                                    "{} {}",
                                    l.figure,
                                    l.value.map_or("-".into(), |v| format!("{v:.4}"))
                                )
                            })
                            .collect::<Vec<_>>()
                            .join(", "),
                    );
                    ui.label(s.reason.clone().unwrap_or_default());
                    ui.end_row();
                }
            });
        if let Some(Ok(run)) = &self.outcome {
            ui.label(
                RichText::new(format!(
                    "verdict: {}",
                    run.result.verdict.name().to_uppercase()
                ))
                .color(verdict_colour(run.result.verdict))
                .strong(),
            );
            if let Some(r) = &run.result.reason {
                ui.label(r);
            }
        }
    }
}

fn list_steps(ui: &mut Ui, steps: &[Step], indent: &str) {
    for s in steps {
        ui.label(format!("{indent}{}", s.name));
        ui.label(s.action.kind());
        ui.label(
            s.limits
                .iter()
                .map(|l| format!("{} {}", l.key(), l.describe()))
                .collect::<Vec<_>>()
                .join(", "),
        );
        ui.end_row();
        if let Action::Repeat { steps, count, .. } = &s.action {
            list_steps(ui, steps, &format!("{indent}  ×{count} "));
        }
    }
}
