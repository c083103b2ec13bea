//! The plan file: its TOML form, the checked [`Plan`] it becomes, and the
//! refusals of a bad plan ([`PlanError`], with the file, line and column).
//!
//! Angles are written in degrees in the file (as the window shows them) and
//! held in radians here; torques in N·m, times in seconds.

use std::path::{Path, PathBuf};

use loadrig_control::ProfileDefinition;
use loadrig_control::profile_file::{parse_profile_csv, parse_profile_toml};
use loadrig_control::{ProfileLimits, Quantity};
use loadrig_session::{ControlMode, RigLimits};
use serde::Deserialize;
use toml::Spanned;

/// A plan that was refused before anything moved: where, and what to write
/// instead.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}:{column}: {message}")]
pub struct PlanError {
    /// The plan file as given.
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// 1-based column (in characters).
    pub column: usize,
    /// What is wrong and what to write instead.
    pub message: String,
}

/// 1-based line and column of byte `offset` in `text`.
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before.get(line_start..).map_or(0, |s| s.chars().count()) + 1;
    (line, column)
}

/// Which sensor a figure is taken on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Signal {
    /// The loaded shaft's encoder (angle; shown in degrees).
    Encoder,
    /// The torque transducer (N·m).
    Transducer,
}

impl Signal {
    /// "encoder" or "transducer".
    pub fn name(self) -> &'static str {
        match self {
            Signal::Encoder => "encoder",
            Signal::Transducer => "transducer",
        }
    }

    /// The quantity it measures.
    pub fn quantity(self) -> Quantity {
        match self {
            Signal::Encoder => Quantity::Angle,
            Signal::Transducer => Quantity::Torque,
        }
    }

    /// The signal a mode controls.
    pub fn of_mode(mode: ControlMode) -> Signal {
        if mode.is_torque() {
            Signal::Transducer
        } else {
            Signal::Encoder
        }
    }

    /// The unit of its figures in files and reports: "deg" or "nm".
    pub fn unit(self) -> &'static str {
        match self {
            Signal::Encoder => "deg",
            Signal::Transducer => "nm",
        }
    }

    /// SI to the unit of files and reports.
    pub fn to_display(self, si: f64) -> f64 {
        match self {
            Signal::Encoder => si.to_degrees(),
            Signal::Transducer => si,
        }
    }

    /// The unit of files and reports to SI.
    pub fn to_si(self, shown: f64) -> f64 {
        match self {
            Signal::Encoder => shown.to_radians(),
            Signal::Transducer => shown,
        }
    }
}

/// Measured by the station, or the simulated rig's ground truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Source {
    /// What the station measured (telemetry).
    Measured,
    /// The simulated rig's truth (`/sim/truth`): only on a simulated rig.
    True,
}

/// A figure a step can be judged on (`loadrig_analysis::metrics`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Figure {
    /// `|mean(target − y)|` over the measurement window.
    MeanError,
    /// The largest `|target − y|` over the window.
    MaxError,
    /// `sqrt(mean((target − y)²))` over the window.
    RmsError,
    /// From the step's start to the last entry into the settling band, s.
    SettlingTime,
    /// Beyond the target in the step's direction, % of the step.
    Overshoot,
    /// RMS about the window's own mean.
    Ripple,
    /// Mean of the window's second half minus that of its first half.
    Drift,
    /// Mean over the window.
    Mean,
}

impl Figure {
    /// Every figure, in the order reports list them.
    pub const ALL: [Figure; 8] = [
        Figure::MeanError,
        Figure::MaxError,
        Figure::RmsError,
        Figure::SettlingTime,
        Figure::Overshoot,
        Figure::Ripple,
        Figure::Drift,
        Figure::Mean,
    ];

    /// Its name in plan files.
    pub fn name(self) -> &'static str {
        match self {
            Figure::MeanError => "mean_error",
            Figure::MaxError => "max_error",
            Figure::RmsError => "rms_error",
            Figure::SettlingTime => "settling_time",
            Figure::Overshoot => "overshoot",
            Figure::Ripple => "ripple",
            Figure::Drift => "drift",
            Figure::Mean => "mean",
        }
    }

    /// The figure of `name`.
    pub fn parse(name: &str) -> Option<Figure> {
        Figure::ALL.into_iter().find(|f| f.name() == name)
    }

    /// It compares with a target (only on the signal the mode controls).
    pub fn needs_target(self) -> bool {
        !matches!(self, Figure::Ripple | Figure::Drift | Figure::Mean)
    }

    /// Its unit on `signal`: "s", "pct", or the signal's.
    pub fn unit(self, signal: Signal) -> &'static str {
        match self {
            Figure::SettlingTime => "s",
            Figure::Overshoot => "pct",
            _ => signal.unit(),
        }
    }

    /// The key of its value in results and reports, e.g.
    /// `encoder.rms_error_deg` or `true.transducer.ripple_nm`.
    pub fn key(self, signal: Signal, source: Source) -> String {
        let prefix = match source {
            Source::Measured => "",
            Source::True => "true.",
        };
        format!(
            "{prefix}{}.{}_{}",
            signal.name(),
            self.name(),
            self.unit(signal)
        )
    }
}

/// One limit of a step: the figure must lie within `[min, max]` (either may
/// be absent), in the units of files (deg, N·m, s, %).
#[derive(Debug, Clone, PartialEq)]
pub struct Limit {
    /// The figure judged.
    pub figure: Figure,
    /// On which sensor.
    pub signal: Signal,
    /// Measured or true.
    pub source: Source,
    /// Lowest value that passes.
    pub min: Option<f64>,
    /// Highest value that passes.
    pub max: Option<f64>,
}

impl Limit {
    /// The key of the figure it judges.
    pub fn key(&self) -> String {
        self.figure.key(self.signal, self.source)
    }

    /// Whether `value` passes.
    pub fn passes(&self, value: f64) -> bool {
        value.is_finite()
            && self.min.is_none_or(|m| value >= m)
            && self.max.is_none_or(|m| value <= m)
    }

    /// "≤ 0.5", "≥ 1", "in [1, 2]".
    pub fn describe(&self) -> String {
        match (self.min, self.max) {
            (Some(a), Some(b)) => format!("in [{a}, {b}]"),
            (Some(a), None) => format!(">= {a}"),
            (None, Some(b)) => format!("<= {b}"),
            (None, None) => "any".into(),
        }
    }
}

/// The plan-wide envelope: leaving it aborts the plan (drive off, clutch
/// released, recording kept). SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// Lowest loaded-shaft angle, rad.
    pub angle_min_rad: f64,
    /// Highest loaded-shaft angle, rad.
    pub angle_max_rad: f64,
    /// Largest |transducer torque|, N·m.
    pub torque_max_nm: f64,
    /// Largest |shaft velocity|, rad/s.
    pub velocity_max_rad_s: f64,
    /// Largest clutch set torque a step may ask for, N·m.
    pub clutch_max_nm: f64,
}

/// What a step does.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Arm in `mode` (disarming to change it) and go to a constant target;
    /// measured over `duration_s` from the change of target, the errors
    /// over the last `window_s`.
    Target {
        /// The controller.
        mode: ControlMode,
        /// The target, SI (rad or N·m).
        target: f64,
        /// How long the step lasts, s.
        duration_s: f64,
        /// The measurement window at its end, s.
        window_s: f64,
        /// Settling band, a fraction of the step's height.
        settling_band: f64,
    },
    /// Keep the present mode and target for `duration_s`; measured over
    /// the last `window_s`.
    Hold {
        /// How long, s.
        duration_s: f64,
        /// The measurement window at its end, s.
        window_s: f64,
    },
    /// Arm in `mode` and run a profile to its end; the errors over all of it.
    Profile {
        /// The controller.
        mode: ControlMode,
        /// The profile's name (its file's name, or "inline").
        name: String,
        /// Its segments.
        definition: ProfileDefinition,
        /// Its text (attached to the recording when it starts).
        text: String,
        /// Its length, s.
        duration_s: f64,
    },
    /// Engage the clutch at `torque_nm` (or release it) and wait `settle_s`.
    Clutch {
        /// Engage (true) or release.
        engaged: bool,
        /// Set torque, N·m (0 to release).
        torque_nm: f64,
        /// The wait after the device acknowledged, s.
        settle_s: f64,
    },
    /// Take the transducer's present reading as zero (disarms first).
    Tare,
    /// Wait until the controlled signal stays within `band` (SI) of the
    /// target for `dwell_s`; the step fails after `timeout_s`.
    Settle {
        /// Half-width of the band, SI.
        band: f64,
        /// How long it must stay inside, s.
        dwell_s: f64,
        /// Failure after this long, s.
        timeout_s: f64,
    },
    /// Show a message and wait for the operator (or go on with `--yes`).
    Prompt {
        /// What to tell them.
        message: String,
    },
    /// Run `steps` `count` times.
    Repeat {
        /// How many times.
        count: u32,
        /// The block.
        steps: Vec<Step>,
        /// Compare one figure of one step of the block between the first
        /// and the last time through.
        drift: Option<DriftCheck>,
    },
}

impl Action {
    /// The step kind as written in files.
    pub fn kind(&self) -> &'static str {
        match self {
            Action::Target { .. } => "target",
            Action::Hold { .. } => "hold",
            Action::Profile { .. } => "profile",
            Action::Clutch { .. } => "clutch",
            Action::Tare => "tare",
            Action::Settle { .. } => "settle",
            Action::Prompt { .. } => "prompt",
            Action::Repeat { .. } => "repeat",
        }
    }
}

/// A drift check of a repeat block: `figure` of the step named `step`, last
/// time through minus first time through, must lie within `max` (in the
/// figure's units, either sign).
#[derive(Debug, Clone, PartialEq)]
pub struct DriftCheck {
    /// The step of the block.
    pub step: String,
    /// The figure's key (see [`Figure::key`]).
    pub key: String,
    /// Largest |last − first|.
    pub max: f64,
}

/// One step of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Its name in results (default: its kind and position).
    pub name: String,
    /// 1-based line where it starts in the file.
    pub line: usize,
    /// What it does.
    pub action: Action,
    /// What it must meet.
    pub limits: Vec<Limit>,
}

/// A checked plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Its name.
    pub name: String,
    /// What it tests, for people.
    pub description: String,
    /// The file it was read from (empty for a plan from text).
    pub path: PathBuf,
    /// The file's text (attached to the recording).
    pub text: String,
    /// Plan-wide envelope.
    pub envelope: Envelope,
    /// The steps, in order.
    pub steps: Vec<Step>,
}

impl Plan {
    /// The file name shown in messages.
    pub fn file_name(&self) -> String {
        if self.path.as_os_str().is_empty() {
            "<plan>".into()
        } else {
            self.path.display().to_string()
        }
    }
}

// ----------------------------------------------------------------- the file

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPlan {
    name: String,
    #[serde(default)]
    description: String,
    envelope: RawEnvelope,
    #[serde(default)]
    step: Vec<Spanned<RawStep>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawEnvelope {
    angle_min_deg: f64,
    angle_max_deg: f64,
    torque_max_nm: f64,
    velocity_max_deg_s: f64,
    clutch_max_nm: f64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStep {
    kind: Spanned<String>,
    name: Option<String>,
    mode: Option<Spanned<String>>,
    lower: Option<String>,
    angle_deg: Option<Spanned<f64>>,
    torque_nm: Option<Spanned<f64>>,
    duration_s: Option<f64>,
    window_s: Option<f64>,
    settling_band: Option<f64>,
    file: Option<Spanned<String>>,
    profile: Option<Spanned<toml::Table>>,
    release: Option<bool>,
    settle_s: Option<f64>,
    band_deg: Option<f64>,
    band_nm: Option<f64>,
    dwell_s: Option<f64>,
    timeout_s: Option<f64>,
    message: Option<String>,
    count: Option<Spanned<u32>>,
    #[serde(default)]
    step: Vec<Spanned<RawStep>>,
    drift: Option<Spanned<RawDrift>>,
    #[serde(default)]
    limit: Vec<Spanned<RawLimit>>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawLimit {
    figure: Spanned<String>,
    signal: Option<Spanned<String>>,
    source: Option<Spanned<String>>,
    min: Option<f64>,
    max: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDrift {
    step: String,
    figure: String,
    signal: Option<String>,
    max: f64,
}

/// The step kinds a file may name.
pub const STEP_KINDS: [&str; 8] = [
    "target", "hold", "profile", "clutch", "tare", "settle", "prompt", "repeat",
];

/// What the rig allows, for the checks before anything moves.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigContext {
    /// The rig's limits (from its file, or the device's handshake).
    pub limits: RigLimits,
    /// The rig is simulated: limits on true figures can be judged.
    pub has_truth: bool,
}

impl RigContext {
    /// A simulated rig: its limits as its file states them (what the
    /// simulated device puts in its handshake), true figures available.
    pub fn simulated(config: &loadrig_sim::SimConfig) -> RigContext {
        let d = &config.device;
        RigContext {
            limits: RigLimits {
                torque_limit_nm: f64::from(d.torque_limit_nm).abs(),
                torque_trip_nm: f64::from(d.torque_trip_nm).abs(),
                angle_min_rad: f64::from(d.angle_min_rad),
                angle_max_rad: f64::from(d.angle_max_rad),
                velocity_limit_rad_s: f64::from(d.velocity_limit_rad_s).abs(),
                clutch_max_nm: f64::from(d.clutch_max_nm).abs(),
            },
            has_truth: true,
        }
    }
}

/// Read and check a plan file. `rig`: the rig's limits and whether it is
/// simulated. Profile files are looked up beside the plan.
pub fn load(path: &Path, rig: &RigContext) -> Result<Plan, PlanError> {
    let text = std::fs::read_to_string(path).map_err(|e| PlanError {
        file: path.display().to_string(),
        line: 1,
        column: 1,
        message: format!("cannot read the plan file: {e}; give the path of a *.toml plan"),
    })?;
    parse(&text, path, rig)
}

/// Check a plan given as text; `path` names it in messages and is where
/// profile files are looked up from.
pub fn parse(text: &str, path: &Path, rig: &RigContext) -> Result<Plan, PlanError> {
    let mut p = Parser {
        text,
        path,
        rig,
        mode: None,
        clutch_nm: 0.0,
        tared: false,
    };
    let raw: RawPlan = toml::from_str(text).map_err(|e| {
        let offset = e.span().map_or(0, |s| s.start);
        p.error(offset, e.message().trim().to_string())
    })?;
    let envelope = Envelope {
        angle_min_rad: raw.envelope.angle_min_deg.to_radians(),
        angle_max_rad: raw.envelope.angle_max_deg.to_radians(),
        torque_max_nm: raw.envelope.torque_max_nm,
        velocity_max_rad_s: raw.envelope.velocity_max_deg_s.to_radians(),
        clutch_max_nm: raw.envelope.clutch_max_nm,
    };
    let at_envelope = text.find("[envelope]").unwrap_or(0);
    let finite = [
        envelope.angle_min_rad,
        envelope.angle_max_rad,
        envelope.torque_max_nm,
        envelope.velocity_max_rad_s,
        envelope.clutch_max_nm,
    ]
    .iter()
    .all(|v| v.is_finite());
    if !finite
        || envelope.angle_min_rad >= envelope.angle_max_rad
        || envelope.torque_max_nm <= 0.0
        || envelope.velocity_max_rad_s <= 0.0
        || envelope.clutch_max_nm < 0.0
    {
        return Err(p.error(
            at_envelope,
            "the envelope must have angle_min_deg < angle_max_deg and positive torque_max_nm, velocity_max_deg_s (clutch_max_nm >= 0)".into(),
        ));
    }
    let l = &rig.limits;
    if envelope.angle_min_rad < l.angle_min_rad
        || envelope.angle_max_rad > l.angle_max_rad
        || envelope.torque_max_nm > l.torque_trip_nm
        || envelope.velocity_max_rad_s > l.velocity_limit_rad_s * 1.5
        || envelope.clutch_max_nm > l.clutch_max_nm
    {
        return Err(p.error(
            at_envelope,
            format!(
                "the envelope reaches beyond the rig's limits (angle [{:.1}°, {:.1}°], torque trip {:.1} N·m, velocity {:.0}°/s, clutch {:.1} N·m): narrow it",
                l.angle_min_rad.to_degrees(),
                l.angle_max_rad.to_degrees(),
                l.torque_trip_nm,
                (l.velocity_limit_rad_s * 1.5).to_degrees(),
                l.clutch_max_nm
            ),
        ));
    }
    let mut steps = Vec::new();
    for (i, s) in raw.step.into_iter().enumerate() {
        steps.push(p.step(s, &envelope, &format!("{}", i + 1))?);
    }
    if steps.is_empty() {
        return Err(p.error(
            text.len(),
            "the plan has no steps: add [[step]] tables".into(),
        ));
    }
    Ok(Plan {
        name: raw.name,
        description: raw.description,
        path: path.to_path_buf(),
        text: text.to_string(),
        envelope,
        steps,
    })
}

struct Parser<'a> {
    text: &'a str,
    path: &'a Path,
    rig: &'a RigContext,
    /// The mode armed by the steps so far.
    mode: Option<ControlMode>,
    /// The clutch torque set by the steps so far (0: released).
    clutch_nm: f64,
    tared: bool,
}

impl Parser<'_> {
    fn error(&self, offset: usize, message: String) -> PlanError {
        error_at(self.text, self.path, offset, message)
    }

    fn step(
        &mut self,
        s: Spanned<RawStep>,
        envelope: &Envelope,
        position: &str,
    ) -> Result<Step, PlanError> {
        let at = s.span().start;
        let line = line_column(self.text, at).0;
        let raw = s.into_inner();
        let kind_at = raw.kind.span().start;
        let kind = raw.kind.get_ref().as_str();
        if !STEP_KINDS.contains(&kind) {
            return Err(self.error(
                kind_at,
                format!(
                    "unknown step kind {kind:?}: write one of {}",
                    STEP_KINDS.join(", ")
                ),
            ));
        }
        let (text, path) = (self.text, self.path);
        let need = |v: Option<f64>, field: &str| -> Result<f64, PlanError> {
            match v {
                Some(v) if v.is_finite() && v >= 0.0 => Ok(v),
                Some(v) => Err(error_at(
                    text,
                    path,
                    at,
                    format!("{field} = {v} must be a number of seconds >= 0"),
                )),
                None => Err(error_at(
                    text,
                    path,
                    at,
                    format!("a {kind} step needs {field} (seconds): add `{field} = ...`"),
                )),
            }
        };
        let action = match kind {
            "target" => {
                let mode = self.mode_of(&raw, at)?;
                let (target, target_at) = match (mode.is_torque(), &raw.angle_deg, &raw.torque_nm) {
                    (false, Some(a), None) => (a.get_ref().to_radians(), a.span().start),
                    (true, None, Some(t)) => (*t.get_ref(), t.span().start),
                    (false, _, _) => {
                        return Err(self.error(
                            at,
                            format!(
                                "a target step in {} needs angle_deg (and no torque_nm)",
                                mode.name()
                            ),
                        ));
                    }
                    (true, _, _) => {
                        return Err(self.error(
                            at,
                            "a target step in torque-arc needs torque_nm (and no angle_deg)".into(),
                        ));
                    }
                };
                self.check_target(mode, target, target_at, envelope)?;
                let duration_s = need(raw.duration_s, "duration_s")?;
                let window_s = raw.window_s.unwrap_or(duration_s / 3.0);
                if !(window_s > 0.0 && window_s <= duration_s) {
                    return Err(self.error(
                        at,
                        format!("window_s = {window_s} must be > 0 and at most duration_s = {duration_s}"),
                    ));
                }
                self.mode = Some(mode);
                Action::Target {
                    mode,
                    target,
                    duration_s,
                    window_s,
                    settling_band: raw
                        .settling_band
                        .unwrap_or(loadrig_analysis::metrics::DEFAULT_SETTLING_BAND),
                }
            }
            "hold" => {
                if self.mode.is_none() {
                    return Err(self.error(
                        kind_at,
                        "a hold keeps the present target, and no step before it set one: put a target step first".into(),
                    ));
                }
                let duration_s = need(raw.duration_s, "duration_s")?;
                let window_s = raw.window_s.unwrap_or(duration_s);
                if !(window_s > 0.0 && window_s <= duration_s) {
                    return Err(self.error(
                        at,
                        format!("window_s = {window_s} must be > 0 and at most duration_s = {duration_s}"),
                    ));
                }
                Action::Hold {
                    duration_s,
                    window_s,
                }
            }
            "profile" => {
                let mode = self.mode_of(&raw, at)?;
                let (name, text, definition, def_at) = self.profile_of(&raw, at)?;
                if let Some(q) = definition.quantity
                    && q != mode.quantity()
                {
                    return Err(self.error(
                        def_at,
                        format!(
                            "the profile is of {} but {} loads {}: pick the other mode or another profile",
                            q.name(),
                            mode.name(),
                            mode.quantity().name()
                        ),
                    ));
                }
                let limits = if mode.is_torque() {
                    let m = envelope
                        .torque_max_nm
                        .min(self.rig.limits.torque_target_max_nm());
                    ProfileLimits::torque(-m, m)
                } else {
                    ProfileLimits::angle(envelope.angle_min_rad, envelope.angle_max_rad)
                };
                let start = definition.start_value.unwrap_or(0.0);
                let profile = definition
                    .build::<{ loadrig_control::profile::DEFAULT_PROFILE_CAPACITY }>(
                        start, &limits,
                    );
                if let Err(e) = profile {
                    return Err(self.error(
                        def_at,
                        format!("the profile {name} does not fit this plan's envelope: {e}"),
                    ));
                }
                if mode.is_torque() {
                    self.need_torque_ready(at)?;
                }
                self.mode = Some(mode);
                let duration_s = definition.segments.iter().map(|s| s.duration_s()).sum();
                Action::Profile {
                    mode,
                    name,
                    definition,
                    text,
                    duration_s,
                }
            }
            "clutch" => {
                let release = raw.release.unwrap_or(false);
                let torque_nm = match (&raw.torque_nm, release) {
                    (Some(t), false) => {
                        let v = *t.get_ref();
                        if !(v.is_finite() && v > 0.0 && v <= envelope.clutch_max_nm) {
                            return Err(self.error(
                                t.span().start,
                                format!(
                                    "the clutch torque {v} N·m is outside the envelope's (0, {}] N·m: lower it or widen clutch_max_nm",
                                    envelope.clutch_max_nm
                                ),
                            ));
                        }
                        v
                    }
                    (None, true) => 0.0,
                    _ => {
                        return Err(self.error(
                            at,
                            "a clutch step needs torque_nm = ... (engage) or release = true".into(),
                        ));
                    }
                };
                self.clutch_nm = torque_nm;
                Action::Clutch {
                    engaged: !release,
                    torque_nm,
                    settle_s: raw.settle_s.unwrap_or(if release { 0.2 } else { 1.0 }),
                }
            }
            "tare" => {
                self.tared = true;
                Action::Tare
            }
            "settle" => {
                let Some(mode) = self.mode else {
                    return Err(self.error(
                        kind_at,
                        "a settle step waits for the present target, and no step before it set one: put a target step first".into(),
                    ));
                };
                let band = match (mode.is_torque(), raw.band_deg, raw.band_nm) {
                    (false, Some(b), None) => b.to_radians(),
                    (true, None, Some(b)) => b,
                    _ => {
                        return Err(self.error(
                            at,
                            format!(
                                "a settle step in {} needs {}",
                                mode.name(),
                                if mode.is_torque() {
                                    "band_nm"
                                } else {
                                    "band_deg"
                                }
                            ),
                        ));
                    }
                };
                if !(band.is_finite() && band > 0.0) {
                    return Err(self.error(at, "the settle band must be > 0".into()));
                }
                Action::Settle {
                    band,
                    dwell_s: need(raw.dwell_s, "dwell_s")?,
                    timeout_s: need(raw.timeout_s, "timeout_s")?,
                }
            }
            "prompt" => Action::Prompt {
                message: raw.message.clone().ok_or_else(|| {
                    self.error(at, "a prompt step needs message = \"...\"".into())
                })?,
            },
            _ => {
                // "repeat"
                let count_at = raw.count.as_ref().map_or(at, |c| c.span().start);
                let count = raw.count.as_ref().map_or(0, |c| *c.get_ref());
                if count == 0 {
                    return Err(
                        self.error(count_at, "a repeat step needs count = N (N >= 1)".into())
                    );
                }
                if raw.step.is_empty() {
                    return Err(self.error(
                        at,
                        "a repeat step needs its block: [[step.step]] tables".into(),
                    ));
                }
                let mut steps = Vec::new();
                for (i, s) in raw.step.into_iter().enumerate() {
                    steps.push(self.step(s, envelope, &format!("{position}.{}", i + 1))?);
                }
                let drift = match raw.drift {
                    None => None,
                    Some(d) => {
                        let d_at = d.span().start;
                        let d = d.into_inner();
                        let Some(target) = steps.iter().find(|s| s.name == d.step) else {
                            return Err(self.error(
                                d_at,
                                format!(
                                    "the drift check names step {:?}, which is not in this block: name one of {}",
                                    d.step,
                                    steps.iter().map(|s| format!("{:?}", s.name)).collect::<Vec<_>>().join(", ")
                                ),
                            ));
                        };
                        let figure = Figure::parse(&d.figure).ok_or_else(|| {
                            self.error(
                                d_at,
                                format!(
                                    "unknown figure {:?}: write one of {}",
                                    d.figure,
                                    figure_names()
                                ),
                            )
                        })?;
                        let signal = match d.signal.as_deref() {
                            None => None,
                            Some(s) => Some(parse_signal(s).ok_or_else(|| {
                                self.error(
                                    d_at,
                                    format!("unknown signal {s:?}: write encoder or transducer"),
                                )
                            })?),
                        };
                        let produced = produces(&target.action, self.mode);
                        let signal = signal
                            .unwrap_or_else(|| self.mode.map_or(Signal::Encoder, Signal::of_mode));
                        if !produced.contains(&(figure, signal)) {
                            return Err(self.error(
                                d_at,
                                format!(
                                    "step {:?} ({}) does not produce {} on the {}: {}",
                                    target.name,
                                    target.action.kind(),
                                    figure.name(),
                                    signal.name(),
                                    produced_list(&produced)
                                ),
                            ));
                        }
                        Some(DriftCheck {
                            step: d.step,
                            key: figure.key(signal, Source::Measured),
                            max: d.max,
                        })
                    }
                };
                Action::Repeat {
                    count,
                    steps,
                    drift,
                }
            }
        };
        let produced = produces(&action, self.mode);
        let mut limits = Vec::new();
        for l in raw.limit {
            let l_at = l.span().start;
            let l = l.into_inner();
            let figure = Figure::parse(l.figure.get_ref()).ok_or_else(|| {
                self.error(
                    l.figure.span().start,
                    format!(
                        "unknown figure {:?}: write one of {}",
                        l.figure.get_ref(),
                        figure_names()
                    ),
                )
            })?;
            let signal = match &l.signal {
                None => self.mode.map_or(Signal::Encoder, Signal::of_mode),
                Some(s) => parse_signal(s.get_ref()).ok_or_else(|| {
                    self.error(
                        s.span().start,
                        format!(
                            "unknown signal {:?}: write encoder or transducer",
                            s.get_ref()
                        ),
                    )
                })?,
            };
            let source = match &l.source {
                None => Source::Measured,
                Some(s) if s.get_ref() == "measured" => Source::Measured,
                Some(s) if s.get_ref() == "true" => {
                    if !self.rig.has_truth {
                        return Err(self.error(
                            s.span().start,
                            "a limit on the true figure needs a simulated rig (--sim or --lockstep): write source = \"measured\"".into(),
                        ));
                    }
                    Source::True
                }
                Some(s) => {
                    return Err(self.error(
                        s.span().start,
                        format!("unknown source {:?}: write measured or true", s.get_ref()),
                    ));
                }
            };
            if !produced.contains(&(figure, signal)) {
                return Err(self.error(
                    l.figure.span().start,
                    format!(
                        "a {} step does not produce {} on the {}: {}",
                        action.kind(),
                        figure.name(),
                        signal.name(),
                        produced_list(&produced)
                    ),
                ));
            }
            if l.min.is_none() && l.max.is_none() {
                return Err(self.error(
                    l_at,
                    "a limit needs min = ... or max = ... (or both)".into(),
                ));
            }
            if [l.min, l.max].iter().flatten().any(|v| !v.is_finite()) {
                return Err(self.error(l_at, "a limit's min and max must be finite numbers".into()));
            }
            limits.push(Limit {
                figure,
                signal,
                source,
                min: l.min,
                max: l.max,
            });
        }
        let name = raw
            .name
            .clone()
            .unwrap_or_else(|| format!("{position} {}", action.kind()));
        Ok(Step {
            name,
            line,
            action,
            limits,
        })
    }

    fn mode_of(&mut self, raw: &RawStep, at: usize) -> Result<ControlMode, PlanError> {
        let Some(m) = &raw.mode else {
            return Err(self.error(
                at,
                "this step needs mode = \"position-pd\", \"position-vspid\", \"position-fc\" or \"torque-arc\""
                    .into(),
            ));
        };
        let mode = ControlMode::parse(m.get_ref(), raw.lower.as_deref())
            .map_err(|e| self.error(m.span().start, e))?;
        Ok(mode)
    }

    fn need_torque_ready(&self, at: usize) -> Result<(), PlanError> {
        if self.clutch_nm <= 0.0 || !self.tared {
            return Err(self.error(
                at,
                "torque loading arms only with the clutch engaged and the transducer tared: put a clutch step (torque_nm = ...) and a tare step before this one".into(),
            ));
        }
        Ok(())
    }

    fn check_target(
        &self,
        mode: ControlMode,
        target: f64,
        at: usize,
        envelope: &Envelope,
    ) -> Result<(), PlanError> {
        if mode.is_torque() {
            let max = envelope
                .torque_max_nm
                .min(self.rig.limits.torque_target_max_nm());
            if !(target.is_finite() && target.abs() <= max) {
                return Err(self.error(
                    at,
                    format!("the torque target {target} N·m is outside ±{max:.2} N·m (the envelope and the rig's limit): choose a smaller one"),
                ));
            }
            self.need_torque_ready(at)
        } else {
            let (lo, hi) = (
                envelope.angle_min_rad.max(self.rig.limits.angle_min_rad),
                envelope.angle_max_rad.min(self.rig.limits.angle_max_rad),
            );
            if !(target.is_finite() && target >= lo && target <= hi) {
                return Err(self.error(
                    at,
                    format!(
                        "the angle target {:.2}° is outside [{:.2}°, {:.2}°] (the envelope and the rig's range): choose one inside",
                        target.to_degrees(),
                        lo.to_degrees(),
                        hi.to_degrees()
                    ),
                ));
            }
            Ok(())
        }
    }

    /// The profile of a step: by `file` (beside the plan) or `profile`
    /// (inline, the profile file's keys).
    fn profile_of(
        &self,
        raw: &RawStep,
        at: usize,
    ) -> Result<(String, String, ProfileDefinition, usize), PlanError> {
        match (&raw.file, &raw.profile) {
            (Some(f), None) => {
                let f_at = f.span().start;
                let rel = Path::new(f.get_ref());
                let full = if rel.is_absolute() {
                    rel.to_path_buf()
                } else {
                    self.path.parent().unwrap_or(Path::new(".")).join(rel)
                };
                let text = std::fs::read_to_string(&full).map_err(|e| {
                    self.error(f_at, format!("cannot read the profile file {}: {e}; give its path relative to the plan", full.display()))
                })?;
                let ext = full.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
                let parsed = match ext.as_deref() {
                    Some("toml") => parse_profile_toml(&text),
                    Some("csv") => parse_profile_csv(&text),
                    _ => {
                        return Err(self.error(f_at, format!("{}: name a profile *.toml or *.csv", full.display())));
                    }
                };
                let definition = parsed.map_err(|e| {
                    self.error(f_at, format!("the profile file {} does not load: {e}", full.display()))
                })?;
                let name = full
                    .file_name()
                    .map_or_else(|| f.get_ref().clone(), |n| n.to_string_lossy().into_owned());
                Ok((name, text, definition, f_at))
            }
            (None, Some(t)) => {
                let t_at = t.span().start;
                let text = toml::to_string(t.get_ref()).map_err(|e| self.error(t_at, format!("the inline profile cannot be written out: {e}")))?;
                let definition = parse_profile_toml(&text)
                    .map_err(|e| self.error(t_at, format!("the inline profile does not load: {e}")))?;
                Ok(("inline.toml".into(), text, definition, t_at))
            }
            _ => Err(self.error(
                at,
                "a profile step needs file = \"...\" (a profile file) or an inline [step.profile] table, not both".into(),
            )),
        }
    }
}

fn error_at(text: &str, path: &Path, offset: usize, message: String) -> PlanError {
    let (line, column) = line_column(text, offset);
    PlanError {
        file: path.display().to_string(),
        line,
        column,
        message,
    }
}

fn parse_signal(s: &str) -> Option<Signal> {
    match s {
        "encoder" => Some(Signal::Encoder),
        "transducer" => Some(Signal::Transducer),
        _ => None,
    }
}

fn figure_names() -> String {
    Figure::ALL.map(Figure::name).join(", ")
}

fn produced_list(p: &[(Figure, Signal)]) -> String {
    if p.is_empty() {
        "it produces no figures, so it takes no limits".into()
    } else {
        format!(
            "it produces {}",
            p.iter()
                .map(|(f, s)| format!("{} ({})", f.name(), s.name()))
                .collect::<Vec<_>>()
                .join(", ")
        )
    }
}

/// The figures a step produces, on which signal; `mode`: the mode in force
/// (after the step, for a target or profile step).
pub fn produces(action: &Action, mode: Option<ControlMode>) -> Vec<(Figure, Signal)> {
    let controlled = match action {
        Action::Target { mode, .. } | Action::Profile { mode, .. } => Signal::of_mode(*mode),
        _ => mode.map_or(Signal::Encoder, Signal::of_mode),
    };
    let other = match controlled {
        Signal::Encoder => Signal::Transducer,
        Signal::Transducer => Signal::Encoder,
    };
    let mut out = Vec::new();
    match action {
        Action::Target { .. } | Action::Hold { .. } => {
            for f in Figure::ALL {
                let step_only = matches!(f, Figure::SettlingTime | Figure::Overshoot);
                if step_only && matches!(action, Action::Hold { .. }) {
                    continue;
                }
                out.push((f, controlled));
                if !f.needs_target() {
                    out.push((f, other));
                }
            }
        }
        Action::Profile { .. } => {
            for f in [Figure::MeanError, Figure::MaxError, Figure::RmsError] {
                out.push((f, controlled));
            }
        }
        Action::Settle { .. } => out.push((Figure::SettlingTime, controlled)),
        _ => {}
    }
    out
}
