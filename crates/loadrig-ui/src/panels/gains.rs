//! Gains: a numeric drag field for every gain of the controllers in use
//! (steps that fit each gain, Shift finer, click to type), applied live
//! (`CoreCommand::SetGains`, recorded by the session as a gain change) when a
//! drag ends or a value is typed, except a large change while armed, held
//! until Apply; reset to the shipped defaults; presets saved to and loaded
//! from the presets folder (the platform's config directory), the shipped
//! files offered read-only.

use std::path::{Path, PathBuf};

use egui::{Color32, Ui};
use loadrig_control::{ChainConfig, LowerConfig};
use loadrig_session::gains::{DeviceGainsFile, GainSets, ServoGainsToml};
use loadrig_session::{ControlMode, CoreCommand, GainUpdate};

use crate::panels::{PanelContext, PanelView};

/// One gain: where it lives, its unit and range, and how a drag steps it.
pub struct GainField {
    /// The controller it belongs to (`PD`, `VS-PID`, …): its group in the panel.
    pub group: &'static str,
    /// Name shown beside its drag field (`Kp1`, `torque limit`, …).
    pub label: &'static str,
    /// Unit shown after the value (`N·m/rad`, `Hz`, …); the values are SI.
    pub unit: &'static str,
    /// Lowest value a drag or typed entry may reach.
    pub min: f64,
    /// Highest value a drag or typed entry may reach.
    pub max: f64,
    /// Its useful values span decades: a drag steps it by a fraction of
    /// its value ([`RELATIVE_STEP_PER_POINT`] per point), not by a fixed
    /// amount (the limits and the signed bounds, whose scale is the range).
    pub log: bool,
    get: fn(&Gains) -> Option<f64>,
    set: fn(&mut Gains, f64),
}

/// The gains being edited: the chain of the mode, and the device servo.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// The mode's controller chain (outer loop and lower loop).
    pub chain: ChainConfig,
    /// The device's own position servo (used when the lower loop is the device's).
    pub servo: ServoGainsToml,
}

macro_rules! lower {
    ($variant:ident, $field:ident) => {
        (
            |g: &Gains| match &g.chain.lower {
                LowerConfig::$variant(c) => Some(c.$field),
                _ => None,
            },
            |g: &mut Gains, v: f64| {
                if let LowerConfig::$variant(c) = &mut g.chain.lower {
                    c.$field = v;
                }
            },
        )
    };
}

macro_rules! upper {
    ($field:ident) => {
        (
            |g: &Gains| g.chain.upper.map(|u| u.$field),
            |g: &mut Gains, v: f64| {
                if let Some(u) = &mut g.chain.upper {
                    u.$field = v;
                }
            },
        )
    };
}

macro_rules! field {
    ($group:expr, $label:expr, $unit:expr, $min:expr, $max:expr, $log:expr, $acc:expr) => {{
        let (get, set) = $acc;
        GainField {
            group: $group,
            label: $label,
            unit: $unit,
            min: $min,
            max: $max,
            log: $log,
            get,
            set,
        }
    }};
}

/// Every gain the station can edit; those of the running controllers show.
pub fn fields() -> Vec<GainField> {
    vec![
        field!(
            "PD",
            "Kp1",
            "N·m/rad",
            0.0,
            500.0,
            true,
            lower!(Pd, kp_nm_per_rad)
        ),
        field!(
            "PD",
            "Kd1",
            "N·m·s/rad",
            0.0,
            10.0,
            true,
            lower!(Pd, kd_nm_s_per_rad)
        ),
        field!(
            "PD",
            "derivative cutoff",
            "Hz",
            1.0,
            500.0,
            true,
            lower!(Pd, derivative_cutoff_hz)
        ),
        field!(
            "PD",
            "torque limit",
            "N·m",
            0.0,
            18.0,
            false,
            lower!(Pd, torque_limit_nm)
        ),
        field!(
            "VS-PID",
            "Kp (outer)",
            "1/s",
            0.0,
            500.0,
            true,
            lower!(VsPid, outer_kp_per_s)
        ),
        field!(
            "VS-PID",
            "Kd (outer)",
            "",
            0.0,
            1.0,
            true,
            lower!(VsPid, outer_kd)
        ),
        field!(
            "VS-PID",
            "Kp2 (inner)",
            "N·m·s/rad",
            0.0,
            20.0,
            true,
            lower!(VsPid, inner_kp_nm_s_per_rad)
        ),
        field!(
            "VS-PID",
            "Ki (inner)",
            "N·m/rad",
            0.0,
            100.0,
            true,
            lower!(VsPid, inner_ki_nm_per_rad)
        ),
        field!(
            "VS-PID",
            "Kd2 (inner)",
            "N·m·s²/rad",
            0.0,
            0.1,
            true,
            lower!(VsPid, inner_kd_nm_s2_per_rad)
        ),
        field!(
            "VS-PID",
            "inertia feed-forward",
            "kg·m²",
            0.0,
            0.05,
            true,
            lower!(VsPid, inertia_ff_kg_m2)
        ),
        field!(
            "VS-PID",
            "derivative cutoff",
            "Hz",
            1.0,
            500.0,
            true,
            lower!(VsPid, derivative_cutoff_hz)
        ),
        field!(
            "VS-PID",
            "torque limit",
            "N·m",
            0.0,
            18.0,
            false,
            lower!(VsPid, torque_limit_nm)
        ),
        field!(
            "VS-PID",
            "anti-windup tracking",
            "1/s",
            0.0,
            200.0,
            true,
            lower!(VsPid, tracking_gain_per_s)
        ),
        field!("ARC", "k1", "1/s", 0.01, 200.0, true, upper!(k1_per_s)),
        field!(
            "ARC",
            "ε1",
            "N²·m²·s",
            1.0,
            1e7,
            true,
            upper!(epsilon1_nm2_s)
        ),
        field!("ARC", "δ", "N·m", 0.0, 10.0, false, upper!(delta_nm)),
        field!(
            "ARC",
            "Γ1",
            "1/(rad²·s²)",
            1.0,
            1e7,
            true,
            upper!(gamma1_per_rad2_s2)
        ),
        field!("ARC", "Γ2", "1/s²", 0.01, 1e4, true, upper!(gamma2_per_s2)),
        field!(
            "ARC",
            "θ1 min",
            "N·m/rad",
            1.0,
            1e4,
            true,
            upper!(theta1_min_nm_per_rad)
        ),
        field!(
            "ARC",
            "θ1 max",
            "N·m/rad",
            1.0,
            1e4,
            true,
            upper!(theta1_max_nm_per_rad)
        ),
        field!(
            "ARC",
            "θ2 min",
            "N·m",
            -20.0,
            20.0,
            false,
            upper!(theta2_min_nm)
        ),
        field!(
            "ARC",
            "θ2 max",
            "N·m",
            -20.0,
            20.0,
            false,
            upper!(theta2_max_nm)
        ),
        field!(
            "ARC",
            "θ1 initial",
            "N·m/rad",
            1.0,
            1e4,
            true,
            upper!(theta1_init_nm_per_rad)
        ),
        field!(
            "ARC",
            "θ2 initial",
            "N·m",
            -20.0,
            20.0,
            false,
            upper!(theta2_init_nm)
        ),
        field!(
            "Observer",
            "bandwidth ω",
            "rad/s",
            1.0,
            2000.0,
            true,
            (
                |g: &Gains| g.chain.upper.map(|_| g.chain.observer.bandwidth_rad_s),
                |g: &mut Gains, v: f64| g.chain.observer.bandwidth_rad_s = v
            )
        ),
        field!(
            "Device servo",
            "position Kp",
            "1/s",
            0.0,
            2000.0,
            true,
            (
                |g: &Gains| matches!(g.chain.lower, LowerConfig::Device(_))
                    .then_some(g.servo.pos_kp_per_s),
                |g: &mut Gains, v: f64| g.servo.pos_kp_per_s = v
            )
        ),
        field!(
            "Device servo",
            "velocity Kp",
            "N·m·s/rad",
            0.0,
            20.0,
            true,
            (
                |g: &Gains| matches!(g.chain.lower, LowerConfig::Device(_))
                    .then_some(g.servo.vel_kp_nm_s_per_rad),
                |g: &mut Gains, v: f64| g.servo.vel_kp_nm_s_per_rad = v
            )
        ),
        field!(
            "Device servo",
            "velocity Ki",
            "N·m/rad",
            0.0,
            200.0,
            true,
            (
                |g: &Gains| matches!(g.chain.lower, LowerConfig::Device(_))
                    .then_some(g.servo.vel_ki_nm_per_rad),
                |g: &mut Gains, v: f64| g.servo.vel_ki_nm_per_rad = v
            )
        ),
        field!(
            "Device servo",
            "inertia feed-forward",
            "kg·m²",
            0.0,
            0.05,
            true,
            (
                |g: &Gains| matches!(g.chain.lower, LowerConfig::Device(_))
                    .then_some(g.servo.inertia_ff_kg_m2),
                |g: &mut Gains, v: f64| g.servo.inertia_ff_kg_m2 = v
            )
        ),
    ]
}

/// A drag of one point changes a gain of decades by this fraction of its
/// value (30 points: about ×1.16); with Shift held, a tenth of it.
pub const RELATIVE_STEP_PER_POINT: f64 = 0.005;

/// A change while armed beyond this factor (either way) of a gain of
/// decades, or beyond this fraction of a linear gain's range, waits for
/// the operator to confirm it with Apply.
pub const LARGE_FACTOR: f64 = 1.5;
/// A change while armed beyond this fraction of a linear gain's range waits for
/// Apply (see [`LARGE_FACTOR`]).
pub const LARGE_FRACTION_OF_RANGE: f64 = 0.1;

/// 1, 2 or 5 × a power of ten, the nearest to `x` from below.
fn nice_step(x: f64) -> f64 {
    if !(x.is_finite() && x > 0.0) {
        return 1.0;
    }
    let p = 10f64.powf(x.log10().floor());
    let m = x / p;
    p * if m >= 5.0 {
        5.0
    } else if m >= 2.0 {
        2.0
    } else {
        1.0
    }
}

impl GainField {
    /// The gain's value in `g`; `None` when `g`'s chain has no such controller.
    pub fn get(&self, g: &Gains) -> Option<f64> {
        (self.get)(g)
    }

    /// Set the gain in `g` to `v` (nothing when `g`'s chain has no such controller).
    pub fn set(&self, g: &mut Gains, v: f64) {
        (self.set)(g, v)
    }

    /// How much one point of drag changes the gain at `value` (Shift: a
    /// tenth): a fraction of the value for a gain of decades (never less
    /// than a ten-thousandth of its range, so that a zero can be left), a
    /// fixed step of about a thousandth of the range for the others.
    pub fn step_per_point(&self, value: f64) -> f64 {
        let span = (self.max - self.min).abs();
        if self.log {
            (value.abs() * RELATIVE_STEP_PER_POINT).max(nice_step(span * 1e-4))
        } else {
            nice_step(span / 1000.0)
        }
    }

    /// Whether going from `from` to `to` is a large change (one that
    /// waits for a confirmation while armed).
    pub fn is_large_change(&self, from: f64, to: f64) -> bool {
        if self.log && from > 0.0 && to > 0.0 {
            (to / from).max(from / to) > LARGE_FACTOR
        } else if self.log {
            // To or from zero (or a sign change): large unless tiny in the range.
            (to - from).abs() > LARGE_FRACTION_OF_RANGE * (self.max - self.min).abs() * 0.01
        } else {
            (to - from).abs() > LARGE_FRACTION_OF_RANGE * (self.max - self.min).abs()
        }
    }

    /// The label shown beside it (and its accessible name).
    pub fn title(&self) -> String {
        if self.unit.is_empty() {
            self.label.to_string()
        } else {
            format!("{} ({})", self.label, self.unit)
        }
    }
}

/// The gains of `to` that differ from `from` by a large change, as
/// "k1 64.03 to 2 1/s" lines.
pub fn large_changes(from: &Gains, to: &Gains) -> Vec<String> {
    fields()
        .iter()
        .filter_map(|f| {
            let (a, b) = (f.get(from)?, f.get(to)?);
            f.is_large_change(a, b).then(|| {
                format!(
                    "{} {} to {} {}",
                    f.label,
                    significant(a),
                    significant(b),
                    f.unit
                )
            })
        })
        .collect()
}

/// Up to 6 significant digits, without trailing zeros.
fn significant(v: f64) -> String {
    let s = format!("{v:.6}");
    let g = format!("{}", (v * 1e6).round() / 1e6);
    if g.len() < s.len() { g } else { s }
}

/// The gains panel: the gains being edited and its presets.
#[derive(Debug, Clone)]
pub struct GainsPanel {
    /// The mode whose gains are shown.
    pub mode: ControlMode,
    /// The gains as the fields show them (applied when a drag ends or a
    /// value is typed, unless a large change is held).
    pub gains: Gains,
    /// What the session runs (last applied).
    pub applied: Gains,
    /// Name to save the next preset under, as typed.
    pub preset_name: String,
    /// Preset files found in the presets folder (see [`list_presets`]).
    pub presets: Vec<PathBuf>,
    /// The panel's latest status line: `Ok` for news, `Err` for a failure; `None`
    /// before any.
    pub message: Option<Result<String, String>>,
    /// A large change made while armed, waiting for Apply (or Revert).
    pub held: Vec<String>,
}

impl GainsPanel {
    /// The panel showing `mode`'s gains from `sets`, taken as applied.
    pub fn new(mode: ControlMode, sets: &GainSets) -> Self {
        let gains = Gains {
            chain: mode.chain_config(sets),
            servo: sets.device,
        };
        GainsPanel {
            mode,
            gains,
            applied: gains,
            preset_name: "my-gains".into(),
            presets: Vec::new(),
            message: None,
            held: Vec::new(),
        }
    }

    /// The session changed mode: show the gains it runs now (that mode's,
    /// with the live changes made the last time it was in use).
    pub fn set_mode(&mut self, mode: ControlMode, running: Gains) {
        let presets = std::mem::take(&mut self.presets);
        *self = GainsPanel {
            mode,
            gains: running,
            applied: running,
            presets,
            preset_name: std::mem::take(&mut self.preset_name),
            message: None,
            held: Vec::new(),
        };
    }

    /// The update to send for the present values, or why they are unusable.
    pub fn update(&self) -> Result<GainUpdate, String> {
        self.gains.chain.validate().map_err(|e| e.to_string())?;
        let uses_servo = matches!(self.gains.chain.lower, LowerConfig::Device(_));
        Ok(GainUpdate {
            chain: Some(self.gains.chain),
            device_servo: uses_servo.then_some(self.gains.servo),
        })
    }
}

/// The presets in `dir`: its `*.toml` gain files, one per preset: a
/// `<name>.servo.toml` beside `<name>.toml` is that preset's device servo
/// (loaded with it), not a preset of its own.
pub fn list_presets(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect()
        })
        .unwrap_or_default();
    let companion_of = |p: &Path| -> Option<PathBuf> {
        let name = p.file_name()?.to_str()?;
        let stem = name.strip_suffix(".servo.toml")?;
        Some(p.with_file_name(format!("{stem}.toml")))
    };
    let all = v.clone();
    v.retain(|p| companion_of(p).is_none_or(|chain| !all.contains(&chain)));
    v.sort();
    v
}

/// A preset's name as the menu shows it: the file's stem, and whether it
/// brings device servo gains.
pub fn preset_label(path: &Path) -> String {
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let stem = name.strip_suffix(".toml").unwrap_or(&name);
    if path.with_extension("servo.toml").exists() {
        format!("{stem} (with the device servo's gains)")
    } else {
        stem.to_string()
    }
}

/// The names of the shipped gain files: a preset may not take one (it
/// would read as the shipped set).
pub const SHIPPED_NAMES: [&str; 6] = ["pd", "vs_pid", "arc", "device", "arc_pd", "arc_vs_pid"];

/// The shipped gain files, compiled in (read-only: the same the CLI uses).
pub fn shipped_files() -> [(&'static str, &'static str); 6] {
    use loadrig_session::gains as g;
    [
        ("pd.toml", g::PD_TOML),
        ("vs_pid.toml", g::VS_PID_TOML),
        ("arc.toml", g::ARC_TOML),
        ("device.toml", g::DEVICE_TOML),
        ("arc_pd.toml", g::ARC_PD_TOML),
        ("arc_vs_pid.toml", g::ARC_VS_PID_TOML),
    ]
}

/// Save the chain (and for the device servo its gains, in `<name>.servo.toml`)
/// into the presets folder `dir`.
pub fn save_preset(dir: &Path, name: &str, g: &Gains) -> Result<PathBuf, String> {
    let name = name.trim();
    if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
        return Err(format!(
            "{name:?} is not a usable preset name: use letters, digits, - and _"
        ));
    }
    if SHIPPED_NAMES.contains(&name) {
        return Err(format!(
            "{name:?} is the name of a shipped gain file: choose another name (the shipped sets stay as they are)"
        ));
    }
    g.chain.validate().map_err(|e| e.to_string())?;
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let text = toml::to_string(&g.chain).map_err(|e| e.to_string())?;
    let path = dir.join(format!("{name}.toml"));
    let header = "# Gain preset saved from the loadrig station (Gains panel).\n";
    std::fs::write(&path, format!("{header}{text}"))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    if matches!(g.chain.lower, LowerConfig::Device(_)) {
        let servo = toml::to_string(&DeviceGainsFile {
            servo: g.servo,
            servo_cascade: None,
        })
        .map_err(|e| e.to_string())?;
        let sp = dir.join(format!("{name}.servo.toml"));
        std::fs::write(&sp, format!("{header}{servo}"))
            .map_err(|e| format!("cannot write {}: {e}", sp.display()))?;
    }
    Ok(path)
}

/// Load a preset into `g`: a chain file (its lower loop must be the kind
/// the mode runs) or a device-servo file (`[servo]`).
pub fn load_preset(path: &Path, g: &mut Gains) -> Result<String, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    // A chain preset with a servo companion brings it along.
    let companion = std::fs::read_to_string(path.with_extension("servo.toml")).ok();
    load_preset_text(&path.display().to_string(), &text, companion.as_deref(), g)
}

/// [`load_preset`] from a file's text (`name` for messages).
pub fn load_preset_text(
    name: &str,
    text: &str,
    companion: Option<&str>,
    g: &mut Gains,
) -> Result<String, String> {
    if let Ok(dev) = toml::from_str::<DeviceGainsFile>(text) {
        g.servo = dev.servo;
        return Ok(format!("device servo gains from {name}"));
    }
    let chain = ChainConfig::from_toml_str(text).map_err(|e| format!("{name}: {e}"))?;
    let kind = |l: &LowerConfig| std::mem::discriminant(l);
    if kind(&chain.lower) != kind(&g.chain.lower)
        || chain.upper.is_some() != g.chain.upper.is_some()
    {
        return Err(format!(
            "{name} is for another controller ({}): pick a preset of the running one, or change the mode first",
            describe(&chain)
        ));
    }
    g.chain = chain;
    if let Some(t) = companion
        && let Ok(dev) = toml::from_str::<DeviceGainsFile>(t)
    {
        g.servo = dev.servo;
    }
    Ok(format!("gains from {name}"))
}

fn describe(c: &ChainConfig) -> &'static str {
    match (c.upper.is_some(), &c.lower) {
        (false, LowerConfig::Pd(_)) => "position PD",
        (false, LowerConfig::VsPid(_)) => "position VS-PID",
        (false, LowerConfig::Device(_)) => "device servo",
        (true, LowerConfig::Pd(_)) => "ARC over PD",
        (true, LowerConfig::VsPid(_)) => "ARC over VS-PID",
        (true, LowerConfig::Device(_)) => "ARC over the device servo",
    }
}

impl GainsPanel {
    /// Load a preset with `load` into the panel's gains and apply them, or
    /// say why not.
    fn take_preset(
        &mut self,
        ctx: &mut PanelContext<'_>,
        load: impl FnOnce(&mut Gains) -> Result<String, String>,
    ) {
        let mut g = self.gains;
        match load(&mut g) {
            Ok(m) => {
                self.gains = g;
                self.message = Some(Ok(m));
                let large = large_changes(&self.applied, &self.gains);
                if ctx.armed() && !large.is_empty() {
                    self.held = large;
                } else {
                    self.apply(ctx);
                }
            }
            Err(e) => self.message = Some(Err(e)),
        }
    }

    /// Apply the gains now.
    pub fn apply(&mut self, ctx: &mut PanelContext<'_>) {
        match self.update() {
            Ok(u) => {
                self.applied = self.gains;
                self.held.clear();
                self.message = Some(Ok("applied".into()));
                ctx.send(CoreCommand::SetGains(Box::new(u)));
            }
            Err(e) => self.message = Some(Err(format!("not applied: {e}"))),
        }
    }
}

impl PanelView for GainsPanel {
    /// The session changed mode: show the gains it runs now.
    fn poll(&mut self, ctx: &mut PanelContext<'_>) {
        if let Some(s) = ctx.snapshot
            && s.mode != self.mode
        {
            let running = Gains {
                chain: s.chain_config,
                servo: s.servo_gains,
            };
            self.set_mode(s.mode, running);
        }
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.heading("Gains");
        ui.weak(format!(
            "{} — drag a value (Shift: finer) or click it to type one; applied live when you let go or press Enter",
            describe(&self.gains.chain)
        ));
        let mut release = false;
        let mut group = "";
        egui::Grid::new("gains")
            .num_columns(2)
            .striped(true)
            .show(ui, |ui| {
                for f in fields() {
                    let Some(mut v) = f.get(&self.gains) else {
                        continue;
                    };
                    if f.group != group {
                        group = f.group;
                        ui.strong(group);
                        ui.end_row();
                    }
                    let l = ui.label(f.title());
                    let step = f.step_per_point(v);
                    let drag = egui::DragValue::new(&mut v)
                        .range(f.min..=f.max)
                        .clamp_existing_to_range(false)
                        .speed(step)
                        .max_decimals(6)
                        .update_while_editing(false);
                    let how = if f.log {
                        format!(
                            "{} % of the value per point of drag",
                            RELATIVE_STEP_PER_POINT * 100.0
                        )
                    } else {
                        format!("{} {} per point of drag", significant(step), f.unit)
                    };
                    let r = ui
                        .add_sized([140.0, 18.0], drag)
                        .labelled_by(l.id)
                        .on_hover_text(format!(
                            "{} … {} {}; {how} (Shift: a tenth of it); click to type a value, Enter to apply",
                            significant(f.min),
                            significant(f.max),
                            f.unit
                        ));
                    if r.changed() && v.is_finite() {
                        f.set(&mut self.gains, v);
                    }
                    // Apply when a drag ends or a value was typed (not on every frame of a drag).
                    if r.drag_stopped() || (r.changed() && !r.dragged()) {
                        release = true;
                    }
                    ui.end_row();
                }
            });
        if release && self.gains != self.applied {
            let large = large_changes(&self.applied, &self.gains);
            if ctx.armed() && !large.is_empty() {
                // Armed: a large change waits to be confirmed.
                self.held = large;
            } else {
                self.apply(ctx);
            }
        }
        // The line for a held change is always there, so nothing below moves.
        let pending = self.gains != self.applied;
        ui.add(
            egui::Label::new(if self.held.is_empty() {
                egui::RichText::new(if pending {
                    "changed, not applied yet"
                } else {
                    " "
                })
                .weak()
            } else {
                egui::RichText::new(format!(
                    "a large change while armed, not applied: {}. Apply to send it, Revert to go back.",
                    self.held.join(", ")
                ))
                .color(Color32::from_rgb(220, 120, 0))
            })
            .wrap(),
        );
        ui.horizontal(|ui| {
            if ui
                .add_enabled(pending, egui::Button::new("Apply"))
                .on_hover_text(
                    "Send the values shown to the controller now. A change is applied by itself when you let go of a drag or press Enter; a large one while armed (more than ×1.5, or a tenth of the range) waits here for Apply.",
                )
                .clicked()
            {
                self.apply(ctx);
            }
            if ui
                .add_enabled(pending, egui::Button::new("Revert"))
                .on_hover_text("Back to the values the controller runs")
                .clicked()
            {
                self.gains = self.applied;
                self.held.clear();
            }
            if ui.button("Reset to defaults").clicked() {
                match GainSets::shipped() {
                    Ok(sets) => {
                        self.gains = Gains {
                            chain: self.mode.chain_config(&sets),
                            servo: sets.device,
                        };
                        let large = large_changes(&self.applied, &self.gains);
                        if ctx.armed() && !large.is_empty() {
                            self.held = large;
                        } else {
                            self.apply(ctx);
                        }
                    }
                    Err(e) => self.message = Some(Err(e.to_string())),
                }
            }
        });
        let options = ctx.options;
        let dir = &options.presets_dir;
        ui.horizontal(|ui| {
            let l = ui.label("Preset");
            ui.add(egui::TextEdit::singleline(&mut self.preset_name).desired_width(120.0))
                .labelled_by(l.id);
            if ui.button("Save").clicked() {
                self.message = Some(
                    save_preset(dir, &self.preset_name, &self.gains)
                        .map(|p| format!("saved {}", p.display())),
                );
                self.presets = list_presets(dir);
            }
        });
        ui.horizontal(|ui| {
            let menu = ui.menu_button("Load preset…", |ui| {
                for p in self.presets.clone() {
                    if ui
                        .button(preset_label(&p))
                        .on_hover_text(p.display().to_string())
                        .clicked()
                    {
                        self.take_preset(ctx, |g| load_preset(&p, g));
                        ui.close();
                    }
                }
                if self.presets.is_empty() {
                    ui.label(format!("no presets in {} yet", dir.display()));
                }
                ui.separator();
                // The shipped sets, read-only (the same files the CLI uses).
                for (file, text) in shipped_files() {
                    if ui.button(format!("shipped: {file}")).clicked() {
                        let name = format!("the shipped {file}");
                        self.take_preset(ctx, |g| load_preset_text(&name, text, None, g));
                        ui.close();
                    }
                }
            });
            if menu.response.clicked() {
                self.presets = list_presets(dir);
            }
        });
        match &self.message {
            Some(Ok(m)) => {
                ui.weak(m);
            }
            Some(Err(e)) => {
                ui.colored_label(Color32::RED, e);
            }
            None => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_preset_with_its_servo_file_is_listed_once() {
        let dir = tempfile::tempdir().expect("dir");
        for f in [
            "mine.toml",
            "mine.servo.toml",
            "other.toml",
            "lone.servo.toml",
        ] {
            std::fs::write(dir.path().join(f), "").expect("write");
        }
        let names: Vec<String> = list_presets(dir.path())
            .iter()
            .map(|p| preset_label(p))
            .collect();
        assert_eq!(
            names,
            [
                "lone.servo",
                "mine (with the device servo's gains)",
                "other"
            ],
            "{names:?}"
        );
    }

    #[test]
    fn drag_steps_fit_each_gain() {
        let all = fields();
        let k1 = all.iter().find(|f| f.label == "k1").expect("k1");
        // A gain of decades: half a percent of its value per point.
        assert!((k1.step_per_point(64.03) - 0.32015).abs() < 1e-9);
        assert!(k1.step_per_point(0.0) > 0.0, "a zero can be left");
        assert!(k1.is_large_change(64.03, 2.0));
        assert!(!k1.is_large_change(64.03, 80.0));
        // A limit: a fixed step of about a thousandth of its range.
        let limit = all
            .iter()
            .find(|f| f.group == "PD" && f.label == "torque limit")
            .expect("limit");
        assert_eq!(limit.step_per_point(18.0), 0.01);
        assert!(limit.is_large_change(18.0, 10.0));
        assert!(!limit.is_large_change(18.0, 17.0));
    }

    #[test]
    fn every_mode_shows_its_gains_and_presets_round_trip() {
        let sets = GainSets::shipped().expect("gains");
        let dir = tempfile::tempdir().expect("dir");
        for (mode, _) in crate::app::MODES {
            let st = GainsPanel::new(mode, &sets);
            let shown = fields()
                .iter()
                .filter(|f| f.get(&st.gains).is_some())
                .count();
            assert!(shown >= 4, "{mode}: {shown}");
            let mut g = st.gains;
            let f = fields()
                .into_iter()
                .find(|f| f.get(&g).is_some())
                .expect("a field");
            let v = f.get(&g).expect("v") * 1.1 + 0.01;
            f.set(&mut g, v);
            let p = save_preset(dir.path(), "t", &g).expect("save");
            let mut back = st.gains;
            load_preset(&p, &mut back).expect("load");
            assert_eq!(f.get(&back), Some(v), "{mode}");
        }
        assert!(
            save_preset(
                dir.path(),
                "../x",
                &GainsPanel::new(ControlMode::PositionPd, &sets).gains
            )
            .is_err()
        );
        // A shipped file's name is refused; the shipped texts load.
        let pd = GainsPanel::new(ControlMode::PositionPd, &sets).gains;
        let e = save_preset(dir.path(), "pd", &pd).expect_err("refused");
        assert!(e.contains("shipped"), "{e}");
        assert!(!dir.path().join("pd.toml").exists());
        let mut g = pd;
        load_preset_text("the shipped pd.toml", shipped_files()[0].1, None, &mut g)
            .expect("the shipped PD loads into the PD mode");
        assert_eq!(g.chain, sets.pd);
    }
}
