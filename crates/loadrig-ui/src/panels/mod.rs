//! One file per panel. Each panel is a struct that owns its own state and
//! implements [`PanelView`] (as egui's demos implement their `View`): it
//! draws itself from and into that state, and reaches what it shares with
//! the rest of the window through a [`PanelContext`]: the session's
//! snapshot, the live history, the options, and a way to send commands
//! and to post messages. [`StationApp`](crate::app::StationApp) holds the
//! panels ([`Panels`]) and builds the context each frame.

pub mod axes;
pub mod characterize;
pub mod connection;
pub mod foxglove;
pub mod gains;
pub mod operate;
pub mod plots;
pub mod profile;
pub mod review;
pub mod status;
pub mod test;
pub mod xy;

use std::path::PathBuf;

use egui::Ui;
use loadrig_session::gains::GainSets;
use loadrig_session::{Command, ControlMode, CoreCommand, Session, Snapshot};

use crate::app::{AppOptions, FrameStats, Messages, View};
use crate::history::History;
use crate::remember::Layout;

/// A panel of the station window.
pub trait PanelView {
    /// Draw the panel into `ui`.
    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>);

    /// Called once every frame before anything is drawn, whether the panel
    /// shows or not (default: nothing), to take what its background work
    /// or the session brought.
    fn poll(&mut self, _ctx: &mut PanelContext<'_>) {}
}

/// What the app does for a panel once the frame is drawn (what needs the
/// whole app, not only what the context reaches).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum AppRequest {
    /// Start a new session after [`PanelContext::end_session`], and connect
    /// it to the port selected in the connection panel if `connect`.
    RestartSession { connect: bool },
}

/// What a panel reaches beyond its own state, for one frame.
pub struct PanelContext<'a> {
    /// The session's state as of this frame (None if the session never
    /// started).
    pub snapshot: Option<&'a Snapshot>,
    /// Live history (display units, see [`crate::signals`]).
    pub history: &'a History,
    /// What the window was started with (folders, simulated rig, addresses).
    pub options: &'a AppOptions,
    /// The gain sets the station started with.
    pub gain_sets: &'a GainSets,
    /// Frame timing for the status bar.
    pub frame_stats: &'a FrameStats,
    /// The mode the session runs (as of this frame), else the one
    /// selected in the operate panel.
    pub mode: ControlMode,
    /// A characterization runs (within the live session when it was
    /// connected, else on a link of its own).
    pub characterizing: bool,
    /// Which view fills the window (the top bar switches it).
    pub view: &'a mut View,
    /// Window and panel sizes, noted as they are drawn, remembered on exit.
    pub layout: &'a mut Layout,
    /// The port chosen in the connection panel (characterization runs on
    /// it too, and the window remembers it).
    pub connection: &'a mut connection::ConnectionState,
    pub(crate) messages: &'a mut Messages,
    /// The running test plan's flags (its E-STOP), None when none runs.
    pub(crate) plan: Option<std::sync::Arc<test::Flags>>,
    pub(crate) session: &'a mut Option<Session>,
    pub(crate) requests: &'a mut Vec<AppRequest>,
}

impl PanelContext<'_> {
    /// Queue a command to the session; a stopped session is an error
    /// message.
    pub fn send(&mut self, command: impl Into<Command>) {
        let command = command.into();
        let name = command.name();
        let result = match &*self.session {
            Some(s) => s.send(command),
            None => Err(loadrig_session::CommandError::Stopped),
        };
        if let Err(e) = result {
            self.messages.error(format!("{name}: {e}"));
        }
    }

    /// Emergency stop: works in every state (also with no session: then
    /// there is no drive to stop, and it says so).
    pub fn estop(&mut self) {
        if let Some(flags) = &self.plan {
            // The plan's thread sends it to its session core at once.
            flags.estop.store(true, std::sync::atomic::Ordering::SeqCst);
            self.messages
                .error("E-STOP pressed: sent to the test plan's session, the plan is aborted");
            return;
        }
        match &*self.session {
            Some(s) => {
                let running = s.estop();
                let _ = s.send(CoreCommand::EStop);
                if running {
                    self.messages.error("E-STOP pressed: sent to the device, latched until you clear it (the top bar says when the device confirms it)");
                } else {
                    self.messages.error("E-STOP could NOT be sent: the control thread has stopped. The device's watchdog disables the drive within its period; cut the motor's power if unsure, then restart the station");
                }
            }
            None => self
                .messages
                .error("E-STOP: no session is running, nothing is driven"),
        }
    }

    /// The port the connection panel's fields describe, or what is wrong
    /// with them.
    pub fn selected_port(&self) -> Result<connection::PortChoice, String> {
        self.connection.selected_port(self.options)
    }

    /// Connect to the port selected in the connection panel.
    pub fn connect(&mut self) {
        match self.selected_port() {
            Ok(port) => {
                self.info(format!("connecting to {}", port.describe()));
                self.send(Command::Connect(port.into_port()));
            }
            Err(e) => self.error(e),
        }
    }

    /// Whether the drive is armed, as of this frame.
    pub fn armed(&self) -> bool {
        self.snapshot.is_some_and(|s| s.state.is_armed())
    }

    /// Whether a session is there whose control thread no longer runs
    /// (nothing sent is acted on).
    pub fn control_stopped(&self) -> bool {
        self.session.as_ref().is_some_and(|s| !s.is_running())
    }

    /// End the session (drive disabled, recording finished); the path of
    /// the recording, if it recorded anything. Start it again with
    /// [`Self::restart_session`].
    pub fn end_session(&mut self) -> Option<PathBuf> {
        crate::app::end_session(self.session, self.messages)
    }

    /// Start a new session once this frame is drawn (after
    /// [`Self::end_session`]; nothing if one runs), connected to the
    /// selected port if `connect`.
    pub fn restart_session(&mut self, connect: bool) {
        self.requests.push(AppRequest::RestartSession { connect });
    }

    /// Messages for people: errors and what happened.
    pub fn messages(&self) -> &Messages {
        self.messages
    }

    /// An information message.
    pub fn info(&mut self, text: impl Into<String>) {
        self.messages.info(text);
    }

    /// An error message (also logged).
    pub fn error(&mut self, text: impl Into<String>) {
        self.messages.error(text);
    }
}

/// Every panel of the window, each with its own state.
pub struct Panels {
    /// View switcher, E-STOP and clear fault, across the top.
    pub top_bar: status::TopBar,
    /// Link, device, rates, timing, arming and recording, along the bottom.
    pub status_bar: status::StatusBar,
    /// Port selection, connect and disconnect.
    pub connection: connection::ConnectionPanel,
    /// The Foxglove bridge's address and its start/stop.
    pub foxglove: foxglove::FoxglovePanel,
    /// Mode, targets, arm and e-stop.
    pub operate: operate::OperatePanel,
    /// Gain drag fields and presets.
    pub gains: gains::GainsPanel,
    /// Profile editor and runner.
    pub profile: profile::ProfilePanel,
    /// The operate view's time plots.
    pub live_plots: plots::LivePlots,
    /// The review view: recordings, their plots and exports.
    pub review: review::ReviewPanel,
    /// The characterize view: the identification sequence and its report.
    pub characterize: characterize::CharacterizePanel,
    /// The test view: a test plan, its run and its verdicts.
    pub test: test::TestPanel,
}

impl Panels {
    /// The panels as the window opens with `options`.
    pub fn new(options: &AppOptions, gain_sets: &GainSets) -> Self {
        Panels {
            top_bar: status::TopBar,
            status_bar: status::StatusBar,
            connection: connection::ConnectionPanel,
            foxglove: foxglove::FoxglovePanel::new(&options.foxglove_addr),
            operate: operate::OperatePanel::new(options.mode),
            gains: gains::GainsPanel::new(options.mode, gain_sets),
            profile: profile::ProfilePanel::new(options.mode),
            live_plots: plots::LivePlots::new(&options.layout),
            review: {
                let mut r = review::ReviewPanel::new(&options.logs_dir);
                r.whatif_gains = options
                    .gains_dir
                    .as_ref()
                    .map_or_else(|| "configs/gains".into(), |d| d.display().to_string());
                r
            },
            characterize: characterize::CharacterizePanel::new(&options.logs_dir),
            test: test::TestPanel::new(&options.profiles_dir),
        }
    }

    /// Every panel's [`PanelView::poll`], in the order they are listed.
    pub fn poll(&mut self, ctx: &mut PanelContext<'_>) {
        let all: [&mut dyn PanelView; 11] = [
            &mut self.top_bar,
            &mut self.status_bar,
            &mut self.connection,
            &mut self.foxglove,
            &mut self.operate,
            &mut self.gains,
            &mut self.profile,
            &mut self.live_plots,
            &mut self.review,
            &mut self.characterize,
            &mut self.test,
        ];
        for panel in all {
            panel.poll(ctx);
        }
    }
}
