//! What a session is started with: the controller, the gains, where to
//! record, how to supervise the link.

use std::collections::BTreeMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::time::Duration;

use loadrig_control::{ChainConfig, LowerConfig, MotionLimits, Quantity};
use loadrig_link::{Backoff, ConnectOptions, LinkError, Transport};
use loadrig_record::RecorderOptions;

use crate::gains::{GainSets, ServoGainsToml};

/// The lower loop under the ARC in torque loading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArcLower {
    /// The device's own servo loop (position set points with feed-forward).
    Device,
    /// Conventional PD on the PC (torque set points).
    Pd,
    /// Velocity-sensitive PID on the PC (torque set points).
    VsPid,
}

impl ArcLower {
    /// The name used on the command line: `device`, `pd`, `vspid`.
    pub fn name(self) -> &'static str {
        match self {
            ArcLower::Device => "device",
            ArcLower::Pd => "pd",
            ArcLower::VsPid => "vspid",
        }
    }
}

/// Which controller the session runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControlMode {
    /// Position loading with the conventional PD (eq. 15) on the PC.
    PositionPd,
    /// Position loading with the velocity-sensitive PID (eq. 16) on the PC.
    PositionVsPid,
    /// Position loading with the friction-compensated PD on the PC (beyond
    /// the paper: `loadrig_control::fc`).
    PositionFc,
    /// Torque loading: ARC + differential observer over `lower`.
    TorqueArc {
        /// The loop under the ARC.
        lower: ArcLower,
    },
}

impl ControlMode {
    /// `position-pd`, `position-vspid`, `position-fc` or `torque-arc` (the
    /// recording's mode).
    pub fn name(self) -> &'static str {
        match self {
            ControlMode::PositionPd => "position-pd",
            ControlMode::PositionVsPid => "position-vspid",
            ControlMode::PositionFc => "position-fc",
            ControlMode::TorqueArc { .. } => "torque-arc",
        }
    }

    /// The name with the ARC's lower loop, e.g. `torque-arc (lower: device)`.
    pub fn describe(self) -> String {
        match self {
            ControlMode::TorqueArc { lower } => format!("torque-arc (lower: {})", lower.name()),
            other => other.name().to_string(),
        }
    }

    /// Parse `position-pd | position-vspid | position-fc | torque-arc` and the optional
    /// lower loop (`device | pd | vspid`, torque-arc only; default device).
    pub fn parse(mode: &str, lower: Option<&str>) -> Result<ControlMode, String> {
        let lower = match lower {
            None => None,
            Some("device") => Some(ArcLower::Device),
            Some("pd") => Some(ArcLower::Pd),
            Some("vspid") | Some("vs-pid") => Some(ArcLower::VsPid),
            Some(other) => {
                return Err(format!(
                    "unknown lower loop `{other}`: use device, pd or vspid"
                ));
            }
        };
        match (mode, lower) {
            ("position-pd", None) => Ok(ControlMode::PositionPd),
            ("position-vspid" | "position-vs-pid", None) => Ok(ControlMode::PositionVsPid),
            ("position-fc", None) => Ok(ControlMode::PositionFc),
            ("position-pd" | "position-vspid" | "position-vs-pid" | "position-fc", Some(_)) => {
                Err(format!(
                    "--lower applies to torque-arc only: {mode} closes its own position loop on the PC"
                ))
            }
            ("torque-arc", lower) => Ok(ControlMode::TorqueArc {
                lower: lower.unwrap_or(ArcLower::Device),
            }),
            (other, _) => Err(format!(
                "unknown mode `{other}`: use position-pd, position-vspid, position-fc or torque-arc"
            )),
        }
    }

    /// True for torque loading.
    pub fn is_torque(self) -> bool {
        matches!(self, ControlMode::TorqueArc { .. })
    }

    /// What the targets are.
    pub fn quantity(self) -> Quantity {
        if self.is_torque() {
            Quantity::Torque
        } else {
            Quantity::Angle
        }
    }

    /// The mode that runs `chain` (an ARC on top: torque loading over its
    /// lower loop; none: position loading with the lower loop's
    /// controller; a bare device servo loop counts as PD on the device).
    pub fn of_chain(chain: &ChainConfig) -> ControlMode {
        use loadrig_control::LowerConfig;
        match (chain.upper.is_some(), chain.lower) {
            (true, LowerConfig::Device(_)) => ControlMode::TorqueArc {
                lower: ArcLower::Device,
            },
            (true, LowerConfig::Pd(_)) => ControlMode::TorqueArc {
                lower: ArcLower::Pd,
            },
            (true, LowerConfig::VsPid(_)) => ControlMode::TorqueArc {
                lower: ArcLower::VsPid,
            },
            // The station has no ARC over the friction-compensated loop
            // (it is a position loop for the loaded shaft): a chain that
            // puts one there is torque loading over a PD-like PC loop.
            (true, LowerConfig::FrictionComp(_)) => ControlMode::TorqueArc {
                lower: ArcLower::Pd,
            },
            (false, LowerConfig::VsPid(_)) => ControlMode::PositionVsPid,
            (false, LowerConfig::FrictionComp(_)) => ControlMode::PositionFc,
            (false, LowerConfig::Pd(_) | LowerConfig::Device(_)) => ControlMode::PositionPd,
        }
    }

    /// The controller chain for this mode from the gain sets.
    pub fn chain_config(self, gains: &GainSets) -> ChainConfig {
        match self {
            ControlMode::PositionPd => gains.pd,
            ControlMode::PositionVsPid => gains.vs_pid,
            ControlMode::PositionFc => gains.fc,
            ControlMode::TorqueArc {
                lower: ArcLower::Device,
            } => gains.arc,
            ControlMode::TorqueArc {
                lower: ArcLower::Pd,
            } => gains.arc_over(&gains.arc_pd),
            ControlMode::TorqueArc {
                lower: ArcLower::VsPid,
            } => gains.arc_over(&gains.arc_vs_pid),
        }
    }
}

impl ControlMode {
    /// Keep `config` (this mode's chain, retuned live) in `gains`, so that
    /// leaving the mode and coming back finds the gains as they were left.
    /// The inverse of [`ControlMode::chain_config`]: over a PC lower loop
    /// the ARC and observer part goes to `arc` (shared by the three torque
    /// chains, as in the gain files), the lower loop to `arc_pd` /
    /// `arc_vs_pid`.
    pub fn store_chain_config(self, gains: &mut GainSets, config: ChainConfig) {
        let upper_to_arc = |gains: &mut GainSets| {
            gains.arc.upper = config.upper;
            gains.arc.observer = config.observer;
            gains.arc.max_dt_s = config.max_dt_s;
        };
        match self {
            ControlMode::PositionPd => gains.pd = config,
            ControlMode::PositionVsPid => gains.vs_pid = config,
            ControlMode::PositionFc => gains.fc = config,
            ControlMode::TorqueArc {
                lower: ArcLower::Device,
            } => gains.arc = config,
            ControlMode::TorqueArc {
                lower: ArcLower::Pd,
            } => {
                upper_to_arc(gains);
                gains.arc_pd.lower = config.lower;
            }
            ControlMode::TorqueArc {
                lower: ArcLower::VsPid,
            } => {
                upper_to_arc(gains);
                gains.arc_vs_pid.lower = config.lower;
            }
        }
    }
}

impl fmt::Display for ControlMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.describe())
    }
}

/// True when the chain's lower loop is the device's own servo.
pub(crate) fn uses_device_servo(config: &ChainConfig) -> bool {
    matches!(config.lower, LowerConfig::Device(_))
}

/// Opens a transport to the device (for [`Port::Opener`]).
pub type Opener = Box<dyn FnMut() -> Result<Box<dyn Transport>, LinkError> + Send>;

/// Where the device is.
pub enum Port {
    /// A serial port (a USB-serial adapter, the STM32's CDC port, or a
    /// simulated rig's pty started elsewhere, e.g. by `loadrig sim`).
    Serial {
        /// The port's path, e.g. `/dev/ttyACM0`.
        path: String,
        /// Baud rate ([`DEFAULT_BAUD`] by default).
        baud: u32,
    },
    /// A rig the session starts itself (the built-in simulated rig,
    /// `loadrig_lab::builtin`): started at connect on a pty and reached
    /// through the pty's path with the serial transport, exactly as a real
    /// port. What it hands over besides (its ground truth, its motor bus)
    /// is recorded (`/sim/truth`, `/sim/can`).
    BuiltIn(Box<dyn BuiltInRig>),
    /// Any transport, opened (and reopened after a loss) by `open`: for
    /// tests and benches (e.g. `InProcessTransport`).
    Opener {
        /// How it is shown to people and recorded.
        name: String,
        /// Opens the transport, at each connect and reconnect.
        open: Opener,
    },
}

impl Port {
    /// A serial port at the default 921 600 baud.
    pub fn serial(path: impl Into<String>) -> Port {
        Port::Serial {
            path: path.into(),
            baud: DEFAULT_BAUD,
        }
    }

    /// For messages: the path, `simulated rig` or the opener's name.
    pub fn describe(&self) -> String {
        match self {
            Port::Serial { path, baud } => format!("{path} at {baud} baud"),
            Port::BuiltIn(rig) => rig.describe(),
            Port::Opener { name, .. } => name.clone(),
        }
    }
}

impl fmt::Debug for Port {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.describe())
    }
}

/// The motion profile every position step follows (both controllers): a
/// trapezoid at 6 rad/s (344°/s) and 60 rad/s², well inside the HT04's
/// 25 rad/s and 18 N·m.
pub const POSITION_LIMITS: (f64, f64) = (6.0, 60.0);
/// Slew limit of every torque change: a 2.5 N·m step takes 50 ms, the
/// 10 N·m start 0.2 s. The clutch-held shaft is a stiff spring behind
/// backlash: an instantaneous torque step makes the teeth strike and the
/// torque overshoot through the transducer's range (a test bench protects
/// its specimen the same way).
pub const TORQUE_SLEW_NM_PER_S: f64 = 50.0;

/// A rig that [`Port::BuiltIn`] starts at connect and stops at disconnect.
pub trait BuiltInRig: Send {
    /// For messages, e.g. `the built-in simulated rig (seed 1)`.
    fn describe(&self) -> String;
    /// Its parameters as TOML text, for the recording's metadata.
    fn config_toml(&self) -> String;
    /// Start it; the error says why it could not.
    fn start(self: Box<Self>) -> Result<Box<dyn RunningRig>, String>;
}

/// A started [`BuiltInRig`].
pub trait RunningRig: Send {
    /// For messages.
    fn describe(&self) -> String;
    /// The serial port (a pty) it answers on.
    fn path(&self) -> &Path;
    /// Hand over what it produced since the last call, oldest first, each
    /// record stamped with the device's clock (`t_s` in device seconds).
    fn drain(&mut self, sink: &mut dyn FnMut(RigRecord));
    /// Stop it: its counters for the recording's `simulator` metadata, or
    /// why it stopped badly.
    fn close(self: Box<Self>) -> Result<BTreeMap<String, String>, String>;
}

/// What a [`RunningRig`] hands over beside its port.
#[derive(Debug, Clone, PartialEq)]
pub enum RigRecord {
    /// Its ground truth at a device instant.
    Truth(loadrig_record::SimTruth),
    /// One frame of its motor bus.
    Can(loadrig_record::SimCan),
}

/// Baud rate of [`Port::serial`] and of the simulated rig's pty.
pub const DEFAULT_BAUD: u32 = 921_600;

/// Where and how the session is recorded.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingConfig {
    /// The file; default `<log_dir>/<timestamp>-<mode>.mcap`.
    pub path: Option<PathBuf>,
    /// Folder of the default file name (default `logs`; the CLI and the
    /// window pass [`crate::dirs::recordings_dir`]).
    pub log_dir: PathBuf,
    /// The recorder's queue, chunking and flushing.
    pub options: RecorderOptions,
    /// Begin the first file at the first connect instead of at
    /// [`Session::start`](super::Session::start): a window opened only to
    /// review writes nothing. Arming needs a recording either way.
    pub from_connect: bool,
    /// Fault injection (a slow disk): a new file's opening thread waits
    /// this long before creating it. Zero by default.
    pub open_delay: std::time::Duration,
}

impl Default for RecordingConfig {
    fn default() -> Self {
        RecordingConfig {
            path: None,
            log_dir: PathBuf::from("logs"),
            options: RecorderOptions::default(),
            from_connect: false,
            open_delay: std::time::Duration::ZERO,
        }
    }
}

/// Everything [`Session::start`](super::Session::start) needs.
#[derive(Debug, Clone)]
pub struct SessionConfig {
    /// The controller at the start (changeable with `CoreCommand::SetMode`).
    pub mode: ControlMode,
    /// The gain sets (`configs/gains`, or a folder of the same files).
    pub gains: GainSets,
    /// The rig configuration for the recording's metadata, as TOML text
    /// (empty: unknown; for `Port::Simulated` the simulator's own
    /// parameters are written at connect).
    pub rig_config_toml: String,
    /// Where and how it is recorded.
    pub recording: RecordingConfig,
    /// Handshake, heartbeat and loss detection of the first connect.
    pub connect: ConnectOptions,
    /// Handshake timeout of reconnect attempts (shorter, so that commands
    /// such as e-stop are taken promptly between attempts).
    pub reconnect_handshake_timeout: Duration,
    /// Reconnect after a link loss, waiting this between attempts.
    pub backoff: Backoff,
    /// Reconnect on its own after a link loss (default true).
    pub auto_reconnect: bool,
    /// How angle targets are approached: rate and acceleration limits of
    /// the move (default the paper's 6 rad/s and 60 rad/s²).
    pub angle_motion: MotionLimits,
    /// Slew limit of torque targets (default the paper's 50 N·m/s).
    pub torque_slew_nm_per_s: f64,
    /// How long the device may take to acknowledge a command.
    pub ack_timeout: Duration,
    /// Capacity of the live sample buffer (samples; 0: none).
    pub live_capacity: usize,
    /// Capacity of the event buffer.
    pub events_capacity: usize,
    /// More metadata records for the recording.
    pub extra_metadata: BTreeMap<String, BTreeMap<String, String>>,
}

impl SessionConfig {
    /// Defaults around a mode and gain sets.
    pub fn new(mode: ControlMode, gains: GainSets) -> Self {
        SessionConfig {
            mode,
            gains,
            rig_config_toml: String::new(),
            recording: RecordingConfig::default(),
            connect: ConnectOptions::default(),
            reconnect_handshake_timeout: Duration::from_millis(500),
            backoff: Backoff::default(),
            auto_reconnect: true,
            angle_motion: MotionLimits::trapezoidal(POSITION_LIMITS.0, POSITION_LIMITS.1),
            torque_slew_nm_per_s: TORQUE_SLEW_NM_PER_S,
            ack_timeout: Duration::from_millis(500),
            live_capacity: 8192,
            events_capacity: 1024,
            extra_metadata: BTreeMap::new(),
        }
    }
}

/// New gains, applied at a step boundary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainUpdate {
    /// The whole chain (retuned in place with `Chain::retune`: state kept
    /// where the kind of a part is unchanged).
    pub chain: Option<ChainConfig>,
    /// The device's own servo loop gains (sent with `SetServoGains`).
    pub device_servo: Option<ServoGainsToml>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_friction_compensated_mode_parses_names_itself_and_finds_its_gains() {
        let mode = ControlMode::parse("position-fc", None).expect("parses");
        assert_eq!(mode, ControlMode::PositionFc);
        assert_eq!(mode.name(), "position-fc");
        assert_eq!(mode.describe(), "position-fc");
        assert!(!mode.is_torque());
        assert!(ControlMode::parse("position-fc", Some("pd")).is_err());
        let unknown = ControlMode::parse("position-xyz", None).expect_err("unknown");
        assert!(unknown.contains("position-fc"), "{unknown}");
        let mut gains = GainSets::shipped().expect("shipped gains");
        let chain = mode.chain_config(&gains);
        assert!(matches!(chain.lower, LowerConfig::FrictionComp(_)));
        assert_eq!(ControlMode::of_chain(&chain), mode);
        // Retuned live and stored back: found again, the others untouched.
        let mut retuned = chain;
        if let LowerConfig::FrictionComp(c) = &mut retuned.lower {
            c.kv_nm_s_per_rad *= 2.0;
        }
        let before = gains;
        mode.store_chain_config(&mut gains, retuned);
        assert_eq!(mode.chain_config(&gains), retuned);
        assert_eq!(
            GainSets {
                fc: before.fc,
                ..gains
            },
            before
        );
    }
}
