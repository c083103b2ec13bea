//! The station's state: one [`StationApp`] owns the session handle, the
//! live history, the messages and the other state the panels share, and
//! the panels ([`Panels`], each with its own state). `StationApp::ui`
//! polls the session, builds the panels' [`PanelContext`] and draws one
//! frame; the panels live in `panels/`, one file each.

use std::path::PathBuf;
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant, SystemTime};

use egui::{Key, Ui};
use loadrig_session::gains::GainSets;
use loadrig_session::{
    ArcLower, Command, ControlMode, EventKind, LiveSample, Session, SessionConfig, SessionEvent,
    SessionState, Snapshot,
};
use loadrig_sim::SimConfig;

use crate::history::History;
use crate::panels::connection::ConnectionState;
use crate::panels::{AppRequest, PanelContext, PanelView, Panels};
use crate::signals::{self, Row};

/// How the station starts.
#[derive(Debug, Clone)]
pub struct AppOptions {
    /// Where sessions are recorded and review looks (default:
    /// [`loadrig_session::dirs::recordings_dir`]).
    pub logs_dir: PathBuf,
    /// The gain set at the start: a folder of the six gain files, or None
    /// for the shipped set compiled in (the default: the same gains as
    /// `loadrig run`).
    pub gains_dir: Option<PathBuf>,
    /// Where the Gains panel saves and lists presets (default: the
    /// platform's config directory, `~/.config/loadrig/presets` on Linux).
    pub presets_dir: PathBuf,
    /// Profiles (default `configs/profiles`).
    pub profiles_dir: PathBuf,
    /// CSV and PNG exports (default `<logs_dir>/exports`).
    pub export_dir: PathBuf,
    /// The controller at the start.
    pub mode: ControlMode,
    /// Seed of the built-in simulated rig.
    pub sim_seed: u64,
    /// The simulated rig's parameters.
    pub sim_config: SimConfig,
    /// Connect right away: to `serial_port` if given, else to the
    /// simulated rig.
    pub auto_connect: bool,
    /// A serial port (path, baud) to select at the start instead of the
    /// simulated rig.
    pub serial_port: Option<(String, u32)>,
    /// The view at the start.
    pub start_view: View,
    /// Where the window remembers its port, mode and view between launches
    /// (written on exit; None: not remembered, as in tests).
    pub remember_file: Option<PathBuf>,
    /// The layout to start with (remembered from the last launch).
    pub layout: crate::remember::Layout,
    /// Said in the messages panel at the start (e.g. an unreadable
    /// remembered-settings file).
    pub startup_messages: Vec<String>,
    /// The Foxglove bridge's address, and whether it serves from the start.
    pub foxglove_addr: String,
    /// Serve the Foxglove bridge at `foxglove_addr` as soon as the window opens.
    pub foxglove_at_start: bool,
    /// Live history kept for the plots, s (at the telemetry rate).
    pub history_s: f64,
    /// Write recordings with fsync (off in tests).
    pub sync_recordings: bool,
    /// Redraw rate while armed and plotting (the env var LOADRIG_MAX_FPS
    /// sets it); None: [`FPS_HARDWARE`], or [`FPS_SOFTWARE`] once the window
    /// finds it renders in software (see [`StationApp::set_renderer`]).
    /// Connected and disarmed it redraws at half this rate, disconnected
    /// once a second; input redraws at once either way.
    pub max_fps: Option<f64>,
    /// The window benchmark's (`scripts/window-stale.sh`): arm once the
    /// session is connected, as the Arm button would. `run_gui` allows it
    /// on the built-in simulated rig only.
    pub arm_when_connected: bool,
    /// The window benchmark's: close the window this long after it opened,
    /// s (the session ends and its recording is finished, as on a close).
    pub close_after_s: Option<f64>,
}

impl Default for AppOptions {
    fn default() -> Self {
        let logs_dir = loadrig_session::dirs::recordings_dir(None);
        AppOptions {
            export_dir: loadrig_session::dirs::exports_dir(&logs_dir),
            logs_dir,
            gains_dir: None,
            presets_dir: loadrig_session::dirs::presets_dir(),
            profiles_dir: "configs/profiles".into(),
            mode: ControlMode::PositionVsPid,
            sim_seed: 1,
            sim_config: SimConfig::ht04(),
            auto_connect: true,
            serial_port: None,
            start_view: View::Operate,
            remember_file: None,
            layout: Default::default(),
            startup_messages: Vec::new(),
            foxglove_addr: "127.0.0.1:8765".into(),
            foxglove_at_start: false,
            history_s: 600.0,
            sync_recordings: true,
            max_fps: std::env::var("LOADRIG_MAX_FPS")
                .ok()
                .and_then(|s| s.parse().ok())
                .filter(|f: &f64| f.is_finite() && *f > 0.0),
            arm_when_connected: false,
            close_after_s: None,
        }
    }
}

/// Redraws per second while plotting on a GPU.
pub const FPS_HARDWARE: f64 = 30.0;
/// Redraws per second while plotting on a software renderer (llvmpipe and
/// the like): each frame of the full window costs the rasterizer tens of ms
/// on both cores, and a saturated machine stalls the control thread.
pub const FPS_SOFTWARE: f64 = 10.0;

/// Whether a renderer's name is a software rasterizer's.
pub fn is_software_renderer(name: &str) -> bool {
    let n = name.to_ascii_lowercase();
    [
        "llvmpipe",
        "softpipe",
        "swiftshader",
        "software",
        "swrast",
        "lavapipe",
    ]
    .iter()
    .any(|s| n.contains(s))
}

/// Which view fills the window.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// Connect, operate the rig live and plot it.
    Operate,
    /// Open a recorded run and look through it.
    Review,
    /// Identify the rig's parameters from measured responses.
    Characterize,
    /// Run a test plan and see its verdicts.
    Test,
}

/// How serious a message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Something that happened, for information.
    Info,
    /// A warning logged anywhere in the program (through `tracing`).
    Warning,
    /// Something failed or was refused.
    Error,
}

/// A line of the message log shown in the window: one condition, however
/// often it repeated (`count`), with when it first and last happened and,
/// for a condition the window can watch end (the device holding the drive
/// on its own), when it cleared and after how long.
#[derive(Debug, Clone, PartialEq)]
pub struct Message {
    /// The last time it happened.
    pub at: Instant,
    /// The same, on the wall clock (shown as UTC time of day).
    pub wall: SystemTime,
    /// The first time it happened (of the `count`), on the wall clock.
    pub first_wall: SystemTime,
    /// How serious it is (its colour in the log).
    pub level: Level,
    /// The message as shown, in the window's words for commands.
    pub text: String,
    /// How many times it happened in a row (1: once).
    pub count: u32,
    /// A condition with an end the window watches.
    pub condition: Option<Condition>,
    /// When the condition (its last occurrence) cleared, and how long it
    /// had lasted.
    pub cleared: Option<Cleared>,
}

/// A condition that starts with a message and ends later on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Condition {
    /// The device holds the drive on its own: its set points are late
    /// (`SETPOINT_STALE` in the telemetry's status).
    DeviceHolding,
}

impl Condition {
    /// The condition a message of the session starts, if any.
    pub fn of_text(text: &str) -> Option<Condition> {
        text.contains("SETPOINT_STALE")
            .then_some(Condition::DeviceHolding)
    }
}

/// When a condition cleared.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cleared {
    /// When it cleared, on the wall clock.
    pub wall: SystemTime,
    /// From its last start to its end.
    pub lasted: Duration,
}

/// `SystemTime` as `HH:MM:SS` UTC (the recordings' names are UTC too).
pub fn utc_time_of_day(t: SystemTime) -> String {
    let s = t
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (h, m, sec) = ((s / 3600) % 24, (s / 60) % 60, s % 60);
    format!("{h:02}:{m:02}:{sec:02}")
}

/// A duration for people: "0.35 s", "12.4 s", "3 min 5 s".
pub fn human_duration(d: Duration) -> String {
    let s = d.as_secs_f64();
    if s < 1.0 {
        format!("{s:.2} s")
    } else if s < 60.0 {
        format!("{s:.1} s")
    } else {
        format!("{} min {} s", (s / 60.0).floor(), (s % 60.0).floor())
    }
}

impl Message {
    /// The line as the window shows it: time, text, count, and the end of
    /// a condition (or that it goes on).
    pub fn display(&self) -> String {
        let mut line = format!("{} UTC  {}", utc_time_of_day(self.first_wall), self.text);
        if self.count > 1 {
            line.push_str(&format!(
                "  (×{}, last at {})",
                self.count,
                utc_time_of_day(self.wall)
            ));
        }
        match (self.condition, self.cleared) {
            (Some(_), Some(c)) => line.push_str(&format!(
                "  — cleared at {} after {}",
                utc_time_of_day(c.wall),
                human_duration(c.lasted)
            )),
            (Some(_), None) => line.push_str("  — still going on"),
            _ => {}
        }
        line
    }
}

/// The session's words for its commands (it serves the command line too)
/// as the window's buttons that send them.
pub fn window_words(text: &str) -> String {
    text.replace("(SetClutch)", "(the Engage button)")
        .replace("(ClearFault)", "(Clear fault / e-stop, in the top bar)")
        .replace("(Tare)", "(the Tare button)")
}

/// How many of the newest lines a repeated message is looked for in (a
/// line of the same level and text there counts once more).
const MERGE_WITHIN: usize = 20;

/// The message log shown in the window (the newest 150 to 200 lines; a
/// message repeated is one line with a count).
#[derive(Debug, Clone, Default)]
pub struct Messages {
    list: Vec<Message>,
}

impl Messages {
    /// A message happening now; a repeat of one of the last 20 lines adds to its count.
    pub fn push(&mut self, level: Level, text: String) {
        self.push_at(level, text, Instant::now());
    }

    /// A message of something that happened at `at` (an event noticed by
    /// the control thread a little before the window takes it).
    pub fn push_at(&mut self, level: Level, text: String, at: Instant) {
        let text = window_words(&text);
        let now = Instant::now();
        let wall = SystemTime::now()
            .checked_sub(now.saturating_duration_since(at))
            .unwrap_or_else(SystemTime::now);
        let from = self.list.len().saturating_sub(MERGE_WITHIN);
        if let Some(i) = self.list[from..]
            .iter()
            .rposition(|m| m.level == level && m.text == text)
        {
            let mut m = self.list.remove(from + i);
            m.count = m.count.saturating_add(1);
            m.at = at;
            m.wall = wall;
            m.cleared = None;
            self.list.push(m);
            return;
        }
        self.list.push(Message {
            at,
            wall,
            first_wall: wall,
            level,
            condition: Condition::of_text(&text),
            text,
            count: 1,
            cleared: None,
        });
        if self.list.len() > 200 {
            self.list.drain(..50);
        }
    }

    /// `condition` ended at `at`: its newest line says so (when, and how
    /// long its last occurrence lasted). Nothing if no line of it is open.
    pub fn clear_condition(&mut self, condition: Condition, at: Instant) {
        let now = Instant::now();
        if let Some(m) = self
            .list
            .iter_mut()
            .rev()
            .find(|m| m.condition == Some(condition))
            .filter(|m| m.cleared.is_none())
        {
            let wall = SystemTime::now()
                .checked_sub(now.saturating_duration_since(at))
                .unwrap_or_else(SystemTime::now);
            m.cleared = Some(Cleared {
                wall,
                lasted: at.saturating_duration_since(m.at),
            });
        }
    }

    /// Whether a line of `condition` is open (not cleared).
    pub fn condition_open(&self, condition: Condition) -> bool {
        self.list
            .iter()
            .rev()
            .find(|m| m.condition == Some(condition))
            .is_some_and(|m| m.cleared.is_none())
    }

    /// Log an information message.
    pub fn info(&mut self, text: impl Into<String>) {
        self.push(Level::Info, text.into());
    }

    /// An error, also logged (from this module: the window's messages
    /// layer leaves out what `loadrig_ui::app` logs, it is shown already).
    pub fn error(&mut self, text: impl Into<String>) {
        let text = text.into();
        tracing::warn!("{text}");
        self.push(Level::Error, text);
    }

    /// Oldest first.
    pub fn iter(&self) -> std::slice::Iter<'_, Message> {
        self.list.iter()
    }

    /// The newest line, if any.
    pub fn last(&self) -> Option<&Message> {
        self.list.last()
    }

    /// Lines (a repeated message is one).
    pub fn len(&self) -> usize {
        self.list.len()
    }

    /// Whether there is no line.
    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }
}

/// The station window.
pub struct StationApp {
    /// What the window was started with.
    pub options: AppOptions,
    /// The view that fills the window.
    pub view: View,
    /// Window and panel sizes, noted every frame, remembered on exit.
    pub layout: crate::remember::Layout,
    session: Option<Session>,
    live_rx: Option<Receiver<LiveSample>>,
    events_rx: Option<Receiver<SessionEvent>>,
    /// The session's state as of this frame.
    pub snapshot: Option<Snapshot>,
    /// Live history (display units, see [`signals`]).
    pub history: History,
    /// The port chosen in the connection panel (also the one to
    /// characterize, connect to at the start, and remember).
    pub connection: ConnectionState,
    /// Messages for people: errors and what happened.
    pub messages: Messages,
    /// The last session error already shown.
    last_error_seen: Option<String>,
    /// Frame timing for the status bar.
    pub frame_stats: FrameStats,
    /// Live samples taken so far.
    pub live_samples: u64,
    /// The gain sets loaded at start (from `options.gains_dir`, else the
    /// shipped ones); every new session starts with them.
    pub gain_sets: GainSets,
    /// Warnings and errors logged anywhere in the program (`tracing`).
    logged_rx: Receiver<crate::logging::LoggedMessage>,
    /// The window renders on a software rasterizer.
    pub software_rendering: bool,
    /// What the panels asked the app to do once the frame is drawn.
    requests: Vec<AppRequest>,
    /// Every panel, with its own state.
    pub panels: Panels,
    /// When the app was made (for `close_after_s`).
    opened: Instant,
    /// `arm_when_connected` was acted on.
    armed_when_connected: bool,
    /// The commands `arm_when_connected` sent, by name.
    bench_sent: Vec<&'static str>,
}

/// UI frame timing.
#[derive(Debug, Clone, Default)]
pub struct FrameStats {
    last: Option<Instant>,
    /// Smoothed frames per second.
    pub fps: f64,
    /// CPU time of the last `ui` call, ms.
    pub ui_ms: f64,
    /// Live samples per second into the history (smoothed).
    pub samples_per_s: f64,
    /// Points the live plots drew in the last frame they showed.
    pub plot_points: usize,
}

impl StationApp {
    /// The station with its session started (not connected unless
    /// `options.auto_connect`). A session that cannot start is an error
    /// message in the window, not a crash.
    pub fn new(options: AppOptions) -> Self {
        let mut messages = Messages::default();
        let shipped =
            || GainSets::shipped().unwrap_or_else(|e| panic!("the shipped gains are broken: {e}"));
        let gain_sets = match &options.gains_dir {
            None => shipped(),
            Some(dir) => match GainSets::load_dir(dir) {
                Ok(g) => g,
                Err(e) => {
                    messages.push(Level::Error, format!("using the shipped gains: {e}"));
                    shipped()
                }
            },
        };
        for text in &options.startup_messages {
            messages.push(Level::Warning, text.clone());
        }
        // The rig file against the range the gains were validated on.
        let rig = &options.sim_config.rig;
        for text in
            gain_sets.rig_warnings(rig.clutch.rotor_inertia_kg_m2, rig.stiffness_nm_per_rad())
        {
            messages.push(Level::Warning, text);
        }
        let capacity = (options.history_s.max(1.0) * 1000.0) as usize;
        let mut app = StationApp {
            view: options.start_view,
            session: None,
            live_rx: None,
            events_rx: None,
            snapshot: None,
            history: signals::new_history(capacity),
            layout: options.layout.clone(),
            connection: ConnectionState::new(options.serial_port.as_ref()),
            messages,
            last_error_seen: None,
            frame_stats: FrameStats::default(),
            live_samples: 0,
            logged_rx: crate::logging::connect_messages(),
            software_rendering: false,
            requests: Vec::new(),
            panels: Panels::new(&options, &gain_sets),
            gain_sets,
            options,
            opened: Instant::now(),
            armed_when_connected: false,
            bench_sent: Vec::new(),
        };
        if app.options.foxglove_at_start {
            let foxglove = &mut app.panels.foxglove;
            foxglove.start();
            if let Some(e) = foxglove.error.clone() {
                app.error(e);
            }
        }
        app.start_session();
        if app.options.auto_connect {
            app.connect();
        }
        app
    }

    fn start_session(&mut self) {
        let mut config = SessionConfig::new(self.panels.operate.mode, self.gain_sets);
        config.recording.log_dir = self.options.logs_dir.clone();
        config.recording.from_connect = true;
        config.recording.options.mirror = Some(self.panels.foxglove.mirror.clone());
        config.recording.options.sync_to_disk = self.options.sync_recordings;
        config.live_capacity = 1 << 15;
        match Session::start(config) {
            Ok(mut s) => {
                self.live_rx = s.take_live();
                self.events_rx = s.take_events();
                self.info(format!(
                    "recordings go to {} from the first connect",
                    self.options.logs_dir.display()
                ));
                self.session = Some(s);
            }
            Err(e) => self.error(format!("the session could not start: {e}")),
        }
    }

    /// The panels and their context for this frame (the context borrows
    /// everything of the app but the panels).
    fn split(&mut self) -> (&mut Panels, PanelContext<'_>) {
        let mode = self.mode();
        let characterizing = self.panels.characterize.running();
        let ctx = PanelContext {
            snapshot: self.snapshot.as_ref(),
            history: &self.history,
            options: &self.options,
            gain_sets: &self.gain_sets,
            frame_stats: &self.frame_stats,
            mode,
            characterizing,
            view: &mut self.view,
            layout: &mut self.layout,
            connection: &mut self.connection,
            messages: &mut self.messages,
            plan: self.panels.test.estop_flags(),
            session: &mut self.session,
            requests: &mut self.requests,
        };
        (&mut self.panels, ctx)
    }

    /// The panels' context, for what the app does as a panel would.
    fn context(&mut self) -> PanelContext<'_> {
        self.split().1
    }

    /// The session, if it started.
    pub fn session(&self) -> Option<&Session> {
        self.session.as_ref()
    }

    /// Post an information message.
    pub fn info(&mut self, text: impl Into<String>) {
        self.messages.info(text);
    }

    /// Post an error (also logged through `tracing`).
    pub fn error(&mut self, text: impl Into<String>) {
        self.messages.error(text);
    }

    /// The latest error, if the newest message is one.
    pub fn last_error(&self) -> Option<&str> {
        self.messages
            .iter()
            .rev()
            .find(|m| m.level == Level::Error)
            .map(|m| m.text.as_str())
    }

    /// Queue a command; a stopped session is an error message.
    pub fn send(&mut self, command: impl Into<Command>) {
        self.context().send(command);
    }

    /// Emergency stop: works in every state (also with no session: then
    /// there is no drive to stop, and it says so).
    pub fn estop(&mut self) {
        self.context().estop();
    }

    /// Connect to the port selected in the connection panel.
    pub fn connect(&mut self) {
        self.context().connect();
    }

    /// Whether the drive is armed, as of this frame.
    pub fn armed(&self) -> bool {
        self.snapshot.as_ref().is_some_and(|s| s.state.is_armed())
    }

    /// The mode the session runs (as of this frame), else the selected one.
    pub fn mode(&self) -> ControlMode {
        self.snapshot
            .as_ref()
            .map_or(self.panels.operate.mode, |s| s.mode)
    }

    /// Take what the session published since the last frame.
    pub fn poll_session(&mut self) {
        let logged: Vec<_> = self.logged_rx.try_iter().collect();
        for m in logged {
            let level = if m.level == tracing::Level::ERROR {
                Level::Error
            } else {
                Level::Warning
            };
            self.messages.push(level, m.text);
        }
        let Some(session) = &self.session else {
            // No session (ended for a characterization): nothing of the
            // last one is shown as if it were live.
            self.snapshot = None;
            return;
        };
        let snapshot = session.snapshot();
        let mut new_samples = 0u64;
        if let Some(rx) = &self.live_rx {
            for s in rx.try_iter() {
                new_samples += 1;
                self.history.push(s.t_s, &live_row(&s).values());
            }
        }
        self.live_samples += new_samples;
        let mut new_messages = Vec::new();
        if let Some(rx) = &self.events_rx {
            for e in rx.try_iter() {
                let level = match e.kind {
                    EventKind::Error
                    | EventKind::Fault
                    | EventKind::LinkLoss
                    | EventKind::EStop => Level::Error,
                    _ => Level::Info,
                };
                new_messages.push((level, format!("{}: {}", e.kind.as_str(), e.detail), e.at));
            }
        }
        for (level, text, at) in new_messages {
            self.messages.push_at(level, text, at);
        }
        // The device holding the drive on its own ends when the snapshot
        // says so; an episode that began and ended between two frames
        // ends now.
        if !snapshot.device_holding && self.messages.condition_open(Condition::DeviceHolding) {
            self.messages
                .clear_condition(Condition::DeviceHolding, Instant::now());
        }
        if let Some(err) = snapshot.last_error.as_deref()
            && self.last_error_seen.as_deref() != Some(err)
        {
            self.last_error_seen = Some(err.to_string());
            // Events usually carry it already; show it once more only if not.
            if !self
                .messages
                .iter()
                .rev()
                .take(5)
                .any(|m| m.text.contains(err))
            {
                self.error(err.to_string());
            }
        }
        self.snapshot = Some(snapshot);
        let stats = &mut self.frame_stats;
        let now = Instant::now();
        if let Some(last) = stats.last {
            let dt = now.duration_since(last).as_secs_f64().max(1e-4);
            let a = (dt / 0.5).min(1.0);
            stats.fps += a * (1.0 / dt - stats.fps);
            stats.samples_per_s += a * (new_samples as f64 / dt - stats.samples_per_s);
        }
        stats.last = Some(now);
    }

    /// The window benchmark's steps: once connected, in a torque mode tare
    /// and engage the clutch at the Operate panel's torque, then arm, as an
    /// operator would with the buttons (one command per frame, each sent
    /// once); close after its time.
    fn benchmark_steps(&mut self, ctx: &egui::Context) {
        use loadrig_session::{CoreCommand, SessionState};
        if self.options.arm_when_connected && !self.armed_when_connected {
            let ready = self.snapshot.as_ref().and_then(|s| {
                matches!(s.state, SessionState::Connected { armed: false }).then_some((
                    s.mode.is_torque(),
                    s.tared,
                    s.clutch.engaged,
                ))
            });
            let next = match ready {
                Some((true, false, _)) => Some(CoreCommand::Tare),
                Some((true, true, false)) => Some(CoreCommand::SetClutch {
                    engaged: true,
                    torque_nm: self.panels.operate.clutch_nm.trim().parse().unwrap_or(15.0),
                }),
                Some(_) => Some(CoreCommand::Arm),
                None => None,
            };
            if let Some(c) = next
                && !self.bench_sent.contains(&c.name())
            {
                self.bench_sent.push(c.name());
                if matches!(c, CoreCommand::Arm) {
                    self.armed_when_connected = true;
                    self.info("armed at start (--bench-arm)");
                }
                self.send(c);
            }
        }
        if let Some(after_s) = self.options.close_after_s {
            let left_s = after_s - self.opened.elapsed().as_secs_f64();
            if left_s <= 0.0 {
                ctx.send_viewport_cmd(egui::ViewportCommand::Close);
            } else {
                ctx.request_repaint_after(Duration::from_secs_f64(left_s));
            }
        }
    }

    /// Draw one frame.
    pub fn ui(&mut self, ui: &mut Ui) {
        let started = Instant::now();
        // The e-stop shortcut first, before any widget can take the key.
        if ui.input(|i| i.key_pressed(Key::Escape)) {
            self.estop();
        }
        self.poll_session();
        self.benchmark_steps(ui.ctx());
        let (panels, mut ctx) = self.split();
        panels.poll(&mut ctx);
        panels.top_bar.ui(ui, &mut ctx);
        panels.status_bar.ui(ui, &mut ctx);
        let window = ui.ctx().content_rect().size();
        ctx.layout.window = Some([window.x, window.y]);
        match *ctx.view {
            View::Operate => operate_view(ui, panels, &mut ctx),
            View::Review => panels.review.ui(ui, &mut ctx),
            View::Characterize => panels.characterize.ui(ui, &mut ctx),
            View::Test => panels.test.ui(ui, &mut ctx),
        }
        self.frame_stats.plot_points = self.panels.live_plots.view.last_points;
        for request in std::mem::take(&mut self.requests) {
            match request {
                AppRequest::RestartSession { connect } => {
                    self.restart_session();
                    if connect {
                        self.connect();
                    }
                }
            }
        }
        // Live data keeps coming: draw again soon, at the rate its state
        // calls for (input redraws at once regardless).
        if let Some(fps) = self.redraw_rate() {
            ui.ctx()
                .request_repaint_after(Duration::from_secs_f64(1.0 / fps));
        }
        self.frame_stats.ui_ms = started.elapsed().as_secs_f64() * 1e3;
    }

    /// The redraw rate now, per second (None: only on input): the full
    /// rate while armed or characterizing, half of it connected and
    /// disarmed (the plots still follow the telemetry), once a second while
    /// disconnected (the status and the port list).
    pub fn redraw_rate(&self) -> Option<f64> {
        let full = self
            .options
            .max_fps
            .unwrap_or(if self.software_rendering {
                FPS_SOFTWARE
            } else {
                FPS_HARDWARE
            })
            .clamp(1.0, 240.0);
        if self.panels.characterize.running() || self.panels.test.running() || self.armed() {
            return Some(full);
        }
        self.session.as_ref()?;
        let connected = self
            .snapshot
            .as_ref()
            .is_some_and(|s| !matches!(s.state, SessionState::Disconnected));
        Some(if connected {
            (full / 2.0).max(1.0)
        } else {
            1.0
        })
    }

    /// Say what the window renders with; a software rasterizer lowers the
    /// default redraw rate to [`FPS_SOFTWARE`].
    pub fn set_renderer(&mut self, name: &str) {
        self.software_rendering = is_software_renderer(name);
        tracing::info!("renderer: {name} (software: {})", self.software_rendering);
        if self.software_rendering {
            let fps = self.options.max_fps.map_or_else(
                || format!("{FPS_SOFTWARE}"),
                |f| format!("{f} (LOADRIG_MAX_FPS)"),
            );
            self.info(format!(
                "rendering in software ({name}): the plots redraw at most {fps} times a second; set LOADRIG_MAX_FPS to change it"
            ));
        } else {
            self.info(format!("rendering with {name}"));
        }
    }

    /// End the session (drive disabled, recording finished); the path of
    /// the recording, if it recorded anything (it records from its first
    /// connect).
    pub fn shutdown(&mut self) -> Option<PathBuf> {
        self.context().end_session()
    }

    /// Start a new session (a new recording) after [`Self::shutdown`].
    pub fn restart_session(&mut self) {
        if self.session.is_none() {
            self.history.clear();
            self.start_session();
        }
    }
}

impl Drop for StationApp {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// The operate view: the controls on the left (connection, Foxglove,
/// operate, gains), the profile editor on the right, the live plots between.
fn operate_view(ui: &mut Ui, panels: &mut Panels, ctx: &mut PanelContext<'_>) {
    let shown = egui::Panel::left("controls")
        .default_size(ctx.layout.panel("controls", 360.0))
        .resizable(true)
        .show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| {
                panels.connection.ui(ui, ctx);
                ui.separator();
                panels.foxglove.ui(ui, ctx);
                ui.separator();
                panels.operate.ui(ui, ctx);
                ui.separator();
                panels.gains.ui(ui, ctx);
            });
        });
    ctx.layout
        .note_panel("controls", shown.response.rect.width());
    let shown = egui::Panel::right("profile")
        .default_size(ctx.layout.panel("profile", 420.0))
        .resizable(true)
        .show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| panels.profile.ui(ui, ctx));
        });
    ctx.layout
        .note_panel("profile", shown.response.rect.width());
    egui::CentralPanel::default().show(ui, |ui| panels.live_plots.ui(ui, ctx));
}

/// End `session` (drive disabled, recording finished); the path of its
/// recording, if it recorded anything. A session that does not end
/// cleanly is an error message.
pub(crate) fn end_session(
    session: &mut Option<Session>,
    messages: &mut Messages,
) -> Option<PathBuf> {
    let s = session.take()?;
    let path = s.recording_path().to_path_buf();
    if let Err(e) = s.shutdown() {
        messages.error(format!("the session did not end cleanly: {e}"));
    }
    (!path.as_os_str().is_empty()).then_some(path)
}

/// A live sample in the plots' layout.
pub fn live_row(s: &LiveSample) -> Row {
    use loadrig_control::Target;
    let (ta, tt) = match s.target {
        Some(Target::Angle { angle_rad, .. }) => (Some(angle_rad), None),
        Some(Target::Torque { torque_nm }) => (None, Some(torque_nm)),
        None => (None, None),
    };
    let arc = s.internals.and_then(|i| i.arc);
    let torque_mode = s
        .internals
        .is_some_and(|i| i.mode == loadrig_control::ChainMode::Torque);
    let t = &s.telemetry;
    Row {
        target_angle_rad: ta,
        shaft_angle_rad: f64::from(t.shaft_angle_rad),
        target_torque_nm: tt,
        torque_nm: f64::from(t.torque_nm),
        theta1_hat: arc.map(|a| a.theta1_hat_nm_per_rad),
        theta2_hat: arc.map(|a| a.theta2_hat_nm),
        e1: arc.map(|a| a.e1_nm_s),
        q_c_rad: arc.map(|a| a.q_c_rad),
        zeta1_rad: s
            .internals
            .filter(|_| torque_mode)
            .map(|i| i.observer.angle_rad),
        motor_angle_rad: f64::from(t.motor_angle_rad),
        shaft_velocity_rad_s: f64::from(t.shaft_velocity_rad_s),
    }
}

/// Every mode the selector offers, with its label.
pub const MODES: [(ControlMode, &str); 6] = [
    (ControlMode::PositionPd, "Position: PD"),
    (
        ControlMode::PositionVsPid,
        "Position: velocity-sensitive PID",
    ),
    (ControlMode::PositionFc, "Position: friction-compensated PD"),
    (
        ControlMode::TorqueArc {
            lower: ArcLower::Device,
        },
        "Torque: ARC over the device servo",
    ),
    (
        ControlMode::TorqueArc {
            lower: ArcLower::Pd,
        },
        "Torque: ARC over PD",
    ),
    (
        ControlMode::TorqueArc {
            lower: ArcLower::VsPid,
        },
        "Torque: ARC over velocity-sensitive PID",
    ),
];

/// The selector's label of `mode` (`?` for a mode not in [`MODES`]).
pub fn mode_label(mode: ControlMode) -> &'static str {
    MODES
        .iter()
        .find(|(m, _)| *m == mode)
        .map_or("?", |(_, l)| l)
}
