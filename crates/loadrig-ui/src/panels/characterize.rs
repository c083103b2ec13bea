//! Characterize: run the identification sequence on the connected rig
//! (the simulated one in virtual time or in real time, or a serial port),
//! with progress and an abort; show the identified values with their
//! uncertainties beside the rig file's, torque against twist and the Bode
//! gains; save the report (page, plots, JSON, rig fragment).
//!
//! Connected, the sequence runs within the live session, as its frame
//! client: the session arms it, checks its set points, records it in its
//! present file (phase markers, the results attached) and stays connected;
//! the e-stop works as ever. Not connected, it runs on the selected port
//! on its own (in lockstep, or on a session of its own), recorded once.

use std::path::PathBuf;

use egui::{Color32, RichText, Ui};
use egui_plot::{Legend, Line, Plot, PlotPoints, Points};
use loadrig_lab::characterize::job::{Job, JobRig, JobUpdate};
use loadrig_lab::characterize::report::{KnownRig, rows, significant, write_report};
use loadrig_lab::characterize::{Characterization, Options, PHASES, Progress, fragment};

use crate::panels::connection::PortChoice;
use crate::panels::{PanelContext, PanelView};

/// The characterize view: the maxima typed, the sequence running, its
/// results and the report's folder.
pub struct CharacterizePanel {
    /// Maximum torque the sequence may apply, N·m, as typed.
    pub max_torque_nm: String,
    /// Maximum shaft velocity, degrees per second, as typed (sent in rad/s).
    pub max_velocity_deg_s: String,
    /// Clutch torque while holding, N·m, as typed.
    pub clutch_nm: String,
    /// On the simulated rig: in real time over its pty (else virtual time).
    pub real_time: bool,
    /// The sequence running; `None` when idle.
    pub job: Option<Job>,
    /// The running sequence's latest progress; `None` before its first update.
    pub progress: Option<Progress>,
    /// The last sequence's identified values; `None` before one ended.
    pub result: Option<Box<Characterization>>,
    /// The simulated rig's true values for comparison; `None` on a real bench.
    pub known: Option<KnownRig>,
    /// What the last sequence ran on (the rig's description), for the results'
    /// heading and the report.
    pub source: String,
    /// Where the last sequence was recorded, or why it was not; `None` until one ends.
    pub recording: Option<Result<PathBuf, String>>,
    /// Folder the report is written into, as typed.
    pub report_dir: String,
    /// The panel's latest status line: `Ok` for news, `Err` for a failure; `None`
    /// before any.
    pub message: Option<Result<String, String>>,
    /// The running sequence is the live session's frame client.
    on_session: bool,
}

impl CharacterizePanel {
    /// The panel at rest, its report folder under `logs_dir`.
    pub fn new(logs_dir: &std::path::Path) -> Self {
        CharacterizePanel {
            max_torque_nm: "15".into(),
            max_velocity_deg_s: format!("{:.0}", 6f64.to_degrees()),
            clutch_nm: "25".into(),
            real_time: false,
            job: None,
            progress: None,
            result: None,
            known: None,
            source: String::new(),
            recording: None,
            report_dir: logs_dir.join("characterization").display().to_string(),
            message: None,
            on_session: false,
        }
    }

    /// Whether a sequence is running.
    pub fn running(&self) -> bool {
        self.job.is_some()
    }
}

fn parse(field: &str, what: &str) -> Result<f64, String> {
    field
        .trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| format!("{what}: {field:?} is not a number"))
}

impl PanelView for CharacterizePanel {
    /// Take the job's updates.
    fn poll(&mut self, ctx: &mut PanelContext<'_>) {
        let Some(job) = self.job.as_mut() else {
            return;
        };
        let mut done = None;
        for u in job.poll() {
            match u {
                JobUpdate::Progress(p) => self.progress = Some(p),
                JobUpdate::Done { result, recording } => done = Some((result, recording)),
            }
        }
        if let Some((result, recording)) = done {
            self.job = None;
            let text = match &result.stopped {
                None => Ok(format!(
                    "characterization finished: {:.1} s of rig time",
                    result.rig_time_s
                )),
                Some(why) => Err(format!("characterization stopped: {why}")),
            };
            match &text {
                Ok(t) => ctx.info(t.clone()),
                Err(t) => ctx.error(t.clone()),
            }
            let recording = if std::mem::take(&mut self.on_session) {
                self.attach_results(ctx, &result)
            } else {
                recording
            };
            if let Err(e) = &recording {
                ctx.error(e.clone());
            }
            self.message = Some(text);
            self.result = Some(result);
            self.recording = Some(recording);
        }
    }

    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        let shown = egui::Panel::left("characterize_controls")
            .default_size(ctx.layout.panel("characterize_controls", 380.0))
            .resizable(true)
            .show(ui, |ui| {
                egui::ScrollArea::vertical().show(ui, |ui| self.controls(ui, ctx));
            });
        ctx.layout
            .note_panel("characterize_controls", shown.response.rect.width());
        egui::CentralPanel::default().show(ui, |ui| {
            egui::ScrollArea::vertical().show(ui, |ui| self.results(ui));
        });
    }
}

impl CharacterizePanel {
    /// Start the sequence on the port chosen in the connection panel.
    pub fn start(&mut self, ctx: &mut PanelContext<'_>) {
        let opts = (|| -> Result<(f64, f64, f64), String> {
            Ok((
                parse(&self.max_torque_nm, "maximum torque")?,
                parse(&self.max_velocity_deg_s, "maximum velocity")?.to_radians(),
                parse(&self.clutch_nm, "clutch torque")?,
            ))
        })();
        let (max_torque_nm, max_velocity_rad_s, clutch_hold_nm) = match opts {
            Ok(v) => v,
            Err(e) => {
                self.message = Some(Err(e));
                return;
            }
        };
        let port = match ctx.selected_port() {
            Ok(p) => p,
            Err(e) => {
                self.message = Some(Err(e));
                return;
            }
        };
        let rig = match port {
            PortChoice::Simulated { config, seed } if self.real_time => {
                JobRig::SimulatedPty { sim: config, seed }
            }
            PortChoice::Simulated { config, seed } => JobRig::Lockstep { sim: config, seed },
            PortChoice::Serial { path, baud } => JobRig::Serial { path, baud },
        };
        let sim = ctx.options.sim_config.rig.clone();
        let options = Options {
            max_torque_nm,
            max_velocity_rad_s,
            clutch_hold_nm,
            ..Options::for_rig(&sim, *ctx.gain_sets)
        };
        let connected = ctx.snapshot.and_then(|s| match s.state {
            loadrig_session::SessionState::Connected { armed } => {
                Some((armed, s.handshake, s.port.clone()))
            }
            _ => None,
        });
        let job = if let Some((armed, handshake, port)) = connected {
            // Within the live session: it stays connected and records the run.
            if armed {
                self.message = Some(Err(
                    "disarm first: the characterization arms the drive itself".into(),
                ));
                return;
            }
            let (Some(handshake), Some(session)) = (handshake, ctx.session.as_ref()) else {
                self.message = Some(Err("the live session has no handshake yet".into()));
                return;
            };
            let client = match session.attach_client() {
                Ok(c) => c,
                Err(e) => {
                    self.message = Some(Err(format!(
                        "the live session refused the characterization: {e}"
                    )));
                    return;
                }
            };
            let known = rig.known();
            let source = format!(
                "the live session on {}",
                port.as_deref().unwrap_or("the device")
            );
            self.on_session = true;
            Job::on_session(client, handshake.capabilities, options, source, known)
        } else {
            self.on_session = false;
            let rig_toml = sim.to_toml_string();
            Job::start(rig, options, ctx.options.logs_dir.clone(), rig_toml)
        };
        self.source = job.source.clone();
        self.known = job.known;
        self.progress = None;
        self.result = None;
        self.recording = None;
        self.message = Some(Ok(format!("characterizing {}", job.source)));
        if job.failed_to_start() {
            self.on_session = false;
            self.message = Some(Err("the characterization thread could not start".into()));
        } else {
            self.job = Some(job);
        }
    }

    /// The results of a run within the live session, attached to its
    /// recording (`characterization.json`); the recording's path.
    fn attach_results(
        &self,
        ctx: &mut PanelContext<'_>,
        result: &Characterization,
    ) -> Result<PathBuf, String> {
        let Some(session) = ctx.session.as_ref() else {
            return Err("the live session ended before the results could be attached".into());
        };
        let json = serde_json::to_string_pretty(result).map_err(|e| e.to_string())?;
        let t_s = session.snapshot().t_s;
        ctx.send(loadrig_session::Command::Attach(
            loadrig_record::FileAttachment {
                name: "characterization.json".into(),
                media_type: "application/json".into(),
                t_s,
                data: json.into_bytes(),
            },
        ));
        match ctx.session.as_ref().map(|s| s.recording_path()) {
            Some(p) if !p.as_os_str().is_empty() => Ok(p),
            _ => Err("the live session records nothing".into()),
        }
    }

    /// Write the report into the folder typed in the panel.
    fn save_report(&mut self, sim: &loadrig_sim::RigParams) {
        let Some(c) = self.result.as_deref() else {
            return;
        };
        let dir = PathBuf::from(self.report_dir.trim());
        let write = || -> Result<PathBuf, String> {
            let json = serde_json::to_string_pretty(c).map_err(|e| e.to_string())?;
            let frag = fragment::rig_fragment(c, sim, "ht04");
            write_report(&dir, c, self.known.as_ref(), &self.source, &json, &frag)
                .map_err(|e| e.to_string())
        };
        self.message = Some(match write() {
            Ok(page) => Ok(format!("report written to {}", page.display())),
            Err(e) => Err(format!("the report could not be written: {e}")),
        });
    }

    fn controls(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        ui.heading("Characterize the rig");
        ui.label(
            "A fixed sequence within the device's limits and the maxima below: transducer zero \
             and noise, friction (clutch released), stiction, the inertia, the position loop's \
             response, stiffness and backlash (clutch holding), the torsional mode, the torque \
             loop's response. About 95 s of rig time. Connected, it runs within the live session \
             (recorded in its file); otherwise on the selected port (the simulated rig in \
             virtual time unless real time is ticked).",
        );
        let running = self.running();
        ui.add_enabled_ui(!running, |ui| {
            egui::Grid::new("characterize_fields")
                .num_columns(2)
                .show(ui, |ui| {
                    let l = ui.label("maximum torque (N·m)");
                    ui.text_edit_singleline(&mut self.max_torque_nm)
                        .labelled_by(l.id);
                    ui.end_row();
                    let l = ui.label("maximum velocity (°/s)");
                    ui.text_edit_singleline(&mut self.max_velocity_deg_s)
                        .labelled_by(l.id);
                    ui.end_row();
                    let l = ui.label("clutch while holding (N·m)");
                    ui.text_edit_singleline(&mut self.clutch_nm)
                        .labelled_by(l.id);
                    ui.end_row();
                });
            ui.checkbox(
                &mut self.real_time,
                "simulated rig: in real time over its pty (else in virtual time)",
            );
            ui.label(format!(
                "port: {}",
                ctx.selected_port().map_or_else(|e| e, |p| p.describe())
            ));
        });
        ui.horizontal(|ui| {
            if ui
                .add_enabled(!running, egui::Button::new("Start characterization"))
                .clicked()
            {
                self.start(ctx);
            }
            if ui
                .add_enabled(running, egui::Button::new("Abort"))
                .on_hover_text("Drive off, clutch released; the phases finished so far are kept")
                .clicked()
                && let Some(j) = &self.job
            {
                j.abort();
            }
        });
        let (frac, label, stopped) = progress_line(self.progress, running, self.result.as_deref());
        // One bar in one place, in every state.
        let bar = egui::ProgressBar::new(frac).text(label);
        ui.add(if stopped {
            bar.fill(Color32::from_rgb(150, 30, 30))
        } else {
            bar
        });
        match &self.message {
            Some(Ok(m)) => {
                ui.label(m);
            }
            Some(Err(m)) => {
                ui.label(RichText::new(m).color(Color32::RED));
            }
            None => {}
        }
        if let Some(rec) = &self.recording {
            match rec {
                Ok(p) => ui.label(format!("recorded to {}", p.display())),
                Err(e) => ui.label(RichText::new(e).color(Color32::RED)),
            };
        }
        let has_result = self.result.is_some();
        if has_result {
            ui.separator();
            ui.horizontal(|ui| {
                let l = ui.label("report folder");
                ui.text_edit_singleline(&mut self.report_dir)
                    .labelled_by(l.id);
            });
            if ui.button("Save report").clicked() {
                self.save_report(&ctx.options.sim_config.rig);
            }
        }
        ui.separator();
        ui.label(RichText::new("Phases").strong());
        for (i, name) in PHASES.iter().enumerate() {
            let mark = phase_mark(i, self.progress, running, self.result.as_deref());
            ui.label(format!("{name}: {mark}"));
        }
    }

    fn results(&self, ui: &mut Ui) {
        let Some(c) = self.result.as_deref() else {
            ui.label("No characterization yet: start one on the left.");
            return;
        };
        ui.heading(format!("Results: {}", self.source));
        if let Some(why) = &c.stopped {
            ui.label(
                RichText::new(format!("Stopped early, results partial: {why}")).color(Color32::RED),
            );
        }
        egui::Grid::new("characterize_results")
            .striped(true)
            .num_columns(5)
            .show(ui, |ui| {
                for h in ["quantity", "identified", "unit", "rig file", "error"] {
                    ui.label(RichText::new(h).strong());
                }
                ui.end_row();
                for r in rows(c, self.known.as_ref()) {
                    let (unit, scale) = (r.unit, r.scale);
                    ui.label(r.name);
                    ui.label(r.estimate.map_or("—".into(), |e| {
                        format!(
                            "{} ± {}",
                            significant(e.value * scale, 4),
                            significant(e.std * scale, 2)
                        )
                    }));
                    ui.label(unit);
                    ui.label(r.truth.map_or(String::new(), |t| significant(t * scale, 4)));
                    ui.label(match (r.estimate, r.truth) {
                        (Some(e), Some(t)) => format!("{:+.1} %", 100.0 * (e.value - t) / t),
                        _ => String::new(),
                    });
                    ui.end_row();
                }
            });
        if let Some(b) = c.arc_bounds {
            ui.label(format!(
                "ARC bounds from these: θ1 {:.0} to {:.0} N·m/rad, θ2 {:.2} to {:.2} N·m",
                b.theta1_min_nm_per_rad, b.theta1_max_nm_per_rad, b.theta2_min_nm, b.theta2_max_nm
            ));
        }
        for f in &c.fit_failures {
            ui.label(RichText::new(format!("fit failed: {f}")).color(Color32::RED));
        }
        loops_table(ui, c);
        ui.separator();
        let h = 260.0;
        ui.label(RichText::new("Torque against twist (shaft held)").strong());
        if c.raw.ramp.is_empty() {
            ui.weak("not measured: the sequence stopped before the stiffness phase");
        } else {
            Plot::new("characterize_twist")
                .height(h)
                // Top left: the flanks run from bottom left to top right.
                .legend(Legend::default().position(egui_plot::Corner::LeftTop))
                .custom_x_axes(vec![crate::panels::axes::x_axis("twist (°)")])
                .y_axis_label("torque (N·m)")
                .x_grid_spacer(crate::panels::axes::x_marks)
                .y_grid_spacer(crate::panels::axes::y_marks)
                .y_axis_formatter(crate::panels::axes::format)
                .show(ui, |p| {
                    let twist: Vec<[f64; 2]> = c
                        .raw
                        .ramp
                        .iter()
                        .map(|s| {
                            [
                                (s.motor_angle_rad - s.shaft_angle_rad).to_degrees(),
                                s.torque_nm,
                            ]
                        })
                        .collect();
                    p.points(
                        Points::new("reported twist (quantized)", PlotPoints::new(twist))
                            .radius(1.0)
                            .color(Color32::GRAY),
                    );
                    if let Some(f) = &c.raw.spring {
                        let cross: Vec<[f64; 2]> = f
                            .crossings
                            .iter()
                            .map(|x| [x.twist_rad.to_degrees(), x.torque_nm])
                            .collect();
                        p.points(
                            Points::new("level crossings", PlotPoints::new(cross))
                                .radius(3.0)
                                .color(Color32::RED),
                        );
                        // The fitted flanks, from contact to the largest torque.
                        let k = f.stiffness_nm_per_rad.value;
                        let t_max = c
                            .raw
                            .ramp
                            .iter()
                            .map(|s| s.torque_nm.abs())
                            .fold(0.0, f64::max);
                        for (name, contact, sign) in [
                            ("fit, positive flank", f.contact_positive_rad.value, 1.0),
                            ("fit, negative flank", f.contact_negative_rad.value, -1.0),
                        ] {
                            let pts = vec![
                                [contact.to_degrees(), 0.0],
                                [(contact + sign * t_max / k).to_degrees(), sign * t_max],
                            ];
                            p.line(Line::new(name, PlotPoints::new(pts)).width(2.0));
                        }
                    }
                });
        }
        ui.label(RichText::new("Gain against frequency").strong());
        if c.raw.torsional_frf.is_empty() && c.torque_loop.is_none() && c.position_loop.is_none() {
            ui.weak("not measured: the sequence stopped before the position loop phase");
            return;
        }
        Plot::new("characterize_bode")
            .height(h)
            // Bottom left: at low frequency every response is near 0 dB.
            .legend(Legend::default().position(egui_plot::Corner::LeftBottom))
            .custom_x_axes(vec![crate::panels::axes::x_axis("log10 frequency (Hz)")])
            .y_axis_label("gain (dB)")
            .x_grid_spacer(crate::panels::axes::x_marks)
            .y_grid_spacer(crate::panels::axes::y_marks)
            .y_axis_formatter(crate::panels::axes::format)
            .show(ui, |p| {
                let line = |frf: &[loadrig_ident::FrfPoint]| -> Vec<[f64; 2]> {
                    frf.iter()
                        .map(|q| [q.frequency_hz.log10(), q.gain_db])
                        .collect()
                };
                if !c.raw.torsional_frf.is_empty() {
                    p.line(Line::new(
                        "torque command to transducer (clutch held)",
                        PlotPoints::new(line(&c.raw.torsional_frf)),
                    ));
                }
                if let Some(l) = &c.torque_loop {
                    p.line(Line::new("torque loop T", PlotPoints::new(line(&l.frf))));
                }
                if let Some(l) = &c.position_loop {
                    p.line(Line::new("position loop T", PlotPoints::new(line(&l.frf))));
                }
            });
    }
}

/// The progress bar's fraction and text, and whether it shows a stop:
/// the phase running, or once the sequence is over how it ended (never a
/// running phase after a stop).
pub fn progress_line(
    progress: Option<Progress>,
    running: bool,
    result: Option<&Characterization>,
) -> (f32, String, bool) {
    let count = PHASES.len();
    if running {
        return match progress {
            Some(p) if p.index < p.count => (
                p.index as f32 / p.count.max(1) as f32,
                format!(
                    "phase {}/{}: {} (rig time {:.1} s)",
                    p.index + 1,
                    p.count,
                    p.phase,
                    p.rig_time_s
                ),
                false,
            ),
            Some(p) => (
                1.0,
                format!("finishing (rig time {:.1} s)", p.rig_time_s),
                false,
            ),
            None => (0.0, "connecting".into(), false),
        };
    }
    match result {
        None => (0.0, "not started".into(), false),
        Some(c) => {
            let done = c.completed.len();
            let frac = done as f32 / count as f32;
            match &c.stopped {
                None => (1.0, format!("done (rig time {:.1} s)", c.rig_time_s), false),
                Some(_) => {
                    let at = progress
                        .filter(|p| p.index < p.count)
                        .map_or(String::new(), |p| {
                            format!(" in phase {}/{} ({})", p.index + 1, p.count, p.phase)
                        });
                    (
                        frac,
                        format!(
                            "stopped{at} after {:.1} s of rig time: {done} of {count} phases done",
                            c.rig_time_s
                        ),
                        true,
                    )
                }
            }
        }
    }
}

/// What the phase list says of phase `i`.
pub fn phase_mark(
    i: usize,
    progress: Option<Progress>,
    running: bool,
    result: Option<&Characterization>,
) -> &'static str {
    let name = PHASES[i];
    if result.is_some_and(|c| c.completed.contains(&name)) {
        return "done";
    }
    match (running, progress, result) {
        // While it runs, the phases before the running one are finished.
        (true, Some(p), _) if i < p.index => "done",
        (true, Some(p), _) if i == p.index => "running",
        (false, Some(p), Some(c)) if c.stopped.is_some() && i == p.index => "stopped here",
        (false, _, Some(c)) if c.stopped.is_some() => "not run",
        _ => "to do",
    }
}

/// The loops' figures: bandwidth, gain and phase margins, crossover, peak
/// sensitivity ("—" where no crossover falls in the measured band).
fn loops_table(ui: &mut Ui, c: &Characterization) {
    if c.position_loop.is_none() && c.torque_loop.is_none() {
        return;
    }
    ui.separator();
    ui.label(RichText::new("Loops").strong());
    let opt =
        |v: Option<f64>, unit: &str| v.map_or("—".to_string(), |v| format!("{v:.1} {unit}"));
    egui::Grid::new("characterize_loops")
        .striped(true)
        .num_columns(7)
        .show(ui, |ui| {
            for h in [
                "loop",
                "controller",
                "bandwidth",
                "gain margin",
                "phase margin",
                "gain crossover",
                "peak |S|",
            ] {
                ui.label(RichText::new(h).strong());
            }
            ui.end_row();
            for (name, l) in [
                ("position (clutch released)", &c.position_loop),
                ("torque (clutch holding)", &c.torque_loop),
            ] {
                let Some(l) = l else { continue };
                ui.label(name);
                ui.label(&l.controller);
                ui.label(opt(l.bandwidth_hz.map(|b| b.value), "Hz"));
                ui.label(opt(l.gain_margin_db, "dB"));
                ui.label(opt(l.phase_margin_deg, "°"));
                ui.label(opt(l.gain_crossover_hz, "Hz"));
                ui.label(opt(l.peak_sensitivity_db, "dB"));
                ui.end_row();
            }
        });
}
