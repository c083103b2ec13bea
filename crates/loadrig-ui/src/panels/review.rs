//! Review: the recordings in `logs/` (or any file), their metadata, their
//! channels on one synchronised time cursor, an overlay of a second
//! recording, the paper-style error table and step metrics
//! (`loadrig_analysis::report`), and exports of the visible range (CSV, PNG).

use std::path::{Path, PathBuf};

use egui::{Color32, Ui};

use loadrig_lab::experiments::replay::{Replayed, replay_to_file};

use crate::panels::plots::{self, PlotView, Trace};
use crate::panels::{PanelContext, PanelView};
use crate::review::{self, LoadedRecording, PendingLoad, RecordingEntry};

/// Which slot a loaded recording goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Slot {
    /// The recording looked at; the what-if replays and exports use it.
    A,
    /// A second recording overlaid on A (lighter, legends marked `[B]`).
    B,
}

/// The review view: the recordings listed and opened, and their plots.
pub struct ReviewPanel {
    /// The recordings folder listed.
    pub dir: PathBuf,
    /// The folder's recordings, newest first (see [`Self::refresh`]).
    pub entries: Vec<RecordingEntry>,
    /// A recording's path typed by hand, to open.
    pub path_field: String,
    /// The recording in slot A; `None` until one is opened.
    pub a: Option<LoadedRecording>,
    /// The recording in slot B; `None` when nothing is overlaid.
    pub b: Option<LoadedRecording>,
    /// Recordings still loading on their threads, with the slot each goes to.
    pub pending: Vec<(Slot, PendingLoad)>,
    /// Shift B so that its first set point meets A's.
    pub align_starts: bool,
    /// Two test plan runs: shift B so that this step (its place and name in
    /// the plan) starts where A's does, instead of the first set points.
    pub align_step: Option<(u32, String)>,
    /// What the review plots show (range, cursor, plots shown, XY).
    pub view: PlotView,
    /// The panel's latest status line: `Ok` for news, `Err` for a failure; `None`
    /// before any.
    pub message: Option<Result<String, String>>,
    /// An open file dialog.
    pub pick: Option<crate::dialog::PendingPick>,
    /// What-if: the gain folder to replay A with, and the rig (empty: the
    /// one recorded with a simulated session).
    pub whatif_gains: String,
    /// What-if: the rig file to replay A on (empty: the one recorded with a
    /// simulated session).
    pub whatif_rig: String,
    /// A replay running on its thread.
    whatif: Option<std::sync::mpsc::Receiver<Result<Replayed, String>>>,
    /// The last replay's notes (what it could not take from the recording).
    pub whatif_notes: Vec<String>,
    /// Recordings with more telemetry frames open on their overview
    /// ([`review::FULL_READ_MAX_FRAMES`]).
    pub full_read_max_frames: u64,
    listed: bool,
}

impl ReviewPanel {
    /// The panel for the recordings in `dir` (listed on first show).
    pub fn new(dir: &Path) -> Self {
        ReviewPanel {
            dir: dir.to_path_buf(),
            entries: Vec::new(),
            path_field: String::new(),
            a: None,
            b: None,
            pending: Vec::new(),
            align_starts: true,
            align_step: None,
            view: PlotView::review(),
            message: None,
            pick: None,
            whatif_gains: "configs/gains".into(),
            whatif_rig: String::new(),
            whatif: None,
            whatif_notes: Vec::new(),
            full_read_max_frames: review::FULL_READ_MAX_FRAMES,
            listed: false,
        }
    }

    /// List the folder's recordings again (an error goes to the panel's message).
    pub fn refresh(&mut self) {
        match review::list_recordings(&self.dir) {
            Ok(e) => self.entries = e,
            Err(e) => self.message = Some(Err(e)),
        }
        self.listed = true;
    }

    /// Start loading `path` into `slot` (on a thread).
    pub fn open(&mut self, path: PathBuf, slot: Slot) {
        self.pending.retain(|(s, _)| *s != slot);
        self.message = Some(Ok(format!("loading {} …", path.display())));
        self.pending
            .push((slot, PendingLoad::start(path, self.full_read_max_frames)));
    }

    /// Replay A's scenario in lockstep with the gains in `whatif_gains`
    /// (on a thread); the replay opens as B when it is done.
    pub fn start_whatif(&mut self) {
        let Some(a) = &self.a else {
            self.message = Some(Err("open a recording as A first".into()));
            return;
        };
        let (path, gains) = (a.path.clone(), PathBuf::from(self.whatif_gains.trim()));
        let rig = Some(self.whatif_rig.trim())
            .filter(|s| !s.is_empty())
            .map(PathBuf::from);
        let (tx, rx) = std::sync::mpsc::channel();
        let spawned = std::thread::Builder::new()
            .name("replay".into())
            .spawn(move || {
                let _ = tx.send(replay_to_file(&path, &gains, rig.as_deref(), 1, None));
            });
        match spawned {
            Ok(_) => {
                self.message = Some(Ok("replaying A in lockstep …".into()));
                self.whatif = Some(rx);
            }
            Err(e) => self.message = Some(Err(format!("the replay could not start: {e}"))),
        }
    }

    /// Take finished loads; true while any is still loading.
    pub fn poll(&mut self) -> bool {
        if let Some(rx) = &self.whatif
            && let Ok(result) = rx.try_recv()
        {
            self.whatif = None;
            match result {
                Ok(done) => {
                    self.whatif_notes = done.scenario.notes.clone();
                    self.open(done.path, Slot::B);
                }
                Err(e) => self.message = Some(Err(format!("what-if: {e}"))),
            }
        }
        let mut done = Vec::new();
        self.pending.retain(|(slot, p)| match p.poll() {
            Some(r) => {
                done.push((*slot, r));
                false
            }
            None => true,
        });
        for (slot, r) in done {
            match r {
                Ok(rec) => {
                    self.message = Some(Ok(format!("opened {}", rec.name)));
                    match slot {
                        Slot::A => {
                            self.a = Some(rec);
                            self.view.zoom_all = true;
                        }
                        Slot::B => self.b = Some(rec),
                    }
                }
                Err(e) => self.message = Some(Err(e)),
            }
        }
        !self.pending.is_empty() || self.whatif.is_some()
    }

    /// How far B is shifted to meet A: the chosen step's starts, else the
    /// first set points (when asked), else not at all.
    pub fn b_offset(&self) -> f64 {
        if let (Some(a), Some(b), Some((index, name))) = (&self.a, &self.b, &self.align_step) {
            let start = |r: &LoadedRecording| {
                r.step_starts
                    .iter()
                    .find(|s| s.index == *index && s.name == *name)
                    .map(|s| s.t_s)
            };
            if let (Some(x), Some(y)) = (start(a), start(b)) {
                return x - y;
            }
        }
        match (&self.a, &self.b) {
            (Some(a), Some(b)) if self.align_starts => {
                match (a.first_setpoint_s, b.first_setpoint_s) {
                    (Some(x), Some(y)) => x - y,
                    _ => 0.0,
                }
            }
            _ => 0.0,
        }
    }
}

fn human_size(n: u64) -> String {
    if n >= 1_000_000 {
        format!("{:.1} MB", n as f64 / 1e6)
    } else {
        format!("{:.0} kB", n as f64 / 1e3)
    }
}

impl PanelView for ReviewPanel {
    fn ui(&mut self, ui: &mut Ui, ctx: &mut PanelContext<'_>) {
        let r = self;
        if !r.listed {
            r.refresh();
        }
        if r.poll() {
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(50));
        }
        let layout = &mut *ctx.layout;
        let shown = egui::Panel::left("review_files")
            .default_size(layout.panel("review_files", 380.0))
            .resizable(true)
            .show(ui, |ui| {
                let current = ctx
                    .snapshot
                    .map(|s| s.recording.path.as_ref())
                    .filter(|p: &&Path| !p.as_os_str().is_empty());
                egui::ScrollArea::vertical().show(ui, |ui| files(ui, r, current));
            });
        layout.note_panel("review_files", shown.response.rect.width());
        egui::CentralPanel::default().show(ui, |ui| {
            if r.a.is_none() {
                ui.label("Open a recording (list on the left) to review it.");
                return;
            }
            exports(ui, r, &ctx.options.export_dir);
            plots::toolbar(ui, &mut r.view, None, false);
            let b_off = r.b_offset();
            // Long recordings: read every sample of a zoomed-in range.
            let (x0, x1) = r.view.x_range;
            let mut reading = false;
            // Not while "zoom to all" is pending: the range is about to change.
            if !r.view.zoom_all {
                if let Some(a) = &mut r.a {
                    reading |= a.follow_view(x0, x1);
                }
                if let Some(b) = &mut r.b {
                    reading |= b.follow_view(x0 - b_off, x1 - b_off);
                }
            }
            if reading {
                ui.ctx()
                    .request_repaint_after(std::time::Duration::from_millis(100));
            }
            let mut traces = Vec::new();
            if let Some(a) = &r.a {
                let (history, envelope) = a.history_for(x0, x1);
                traces.push(Trace {
                    history,
                    x_offset: 0.0,
                    suffix: "",
                    real_angle: a.real_angle_legend(),
                    secondary: false,
                    envelope,
                });
            }
            if let Some(b) = &r.b {
                let (history, envelope) = b.history_for(x0 - b_off, x1 - b_off);
                traces.push(Trace {
                    history,
                    x_offset: b_off,
                    suffix: " [B]",
                    real_angle: b.real_angle_legend(),
                    secondary: true,
                    envelope,
                });
            }
            if traces.iter().any(|t| t.envelope) {
                ui.weak(if reading {
                    "reading every sample of this range …"
                } else {
                    "overview: minimum and maximum per bucket; zoom in to 60 s or less for every sample"
                });
            }
            // At least a quarter of the window: when the panel first showed
            // while a recording was still loading it kept the small size of
            // that moment (a snapshot test showed it in 1 run of 6). Larger by
            // hand, not smaller.
            let h = (ui.ctx().content_rect().height() * 0.25).max(160.0);
            let tables = egui::Panel::bottom("review_tables")
                .resizable(true)
                .default_size(layout.panel("review_tables", h).max(h))
                .min_size(h)
                .show(ui, |ui| {
                    egui::ScrollArea::both().show(ui, |ui| {
                        if let Some(a) = &r.a {
                            report_table(ui, "A", a);
                        }
                        if let Some(b) = &r.b {
                            ui.separator();
                            report_table(ui, "B", b);
                            if let Some(a) = &r.a {
                                ui.separator();
                                difference_table(ui, a, b);
                            }
                        }
                    });
                });
            layout.note_panel("review_tables", tables.response.rect.height());
            plots::show(ui, "review", &mut r.view, &traces);
        });
    }
}

fn files(ui: &mut Ui, r: &mut ReviewPanel, current: Option<&Path>) {
    ui.heading("Recordings");
    ui.horizontal(|ui| {
        ui.label(format!("in {}", r.dir.display()));
        if ui.button("Refresh").on_hover_text("List again").clicked() {
            r.refresh();
        }
    });
    ui.horizontal(|ui| {
        let l = ui.label("Recording path");
        ui.add(
            egui::TextEdit::singleline(&mut r.path_field)
                .hint_text("logs/….mcap")
                .desired_width(200.0),
        )
        .labelled_by(l.id);
        if r.pick.is_none() && ui.button("…").on_hover_text("Choose a file").clicked() {
            r.pick = Some(crate::dialog::PendingPick::open(
                "MCAP recording",
                &["mcap"],
                &r.dir,
            ));
        }
        if let Some(p) = &r.pick
            && let Some(choice) = p.poll()
        {
            r.pick = None;
            if let Some(path) = choice {
                r.path_field = path.display().to_string();
            }
        }
    });
    ui.horizontal(|ui| {
        let p = PathBuf::from(r.path_field.trim());
        let ok = !r.path_field.trim().is_empty();
        if ui.add_enabled(ok, egui::Button::new("Open as A")).clicked() {
            r.open(p.clone(), Slot::A);
        }
        if ui
            .add_enabled(ok, egui::Button::new("Overlay as B"))
            .clicked()
        {
            r.open(p, Slot::B);
        }
    });
    match &r.message {
        Some(Ok(m)) => {
            ui.weak(m);
        }
        Some(Err(e)) => {
            ui.colored_label(Color32::RED, e);
        }
        None => {}
    }
    ui.separator();
    if r.entries.is_empty() {
        ui.weak("no *.mcap files here yet");
    }
    let entries = r.entries.clone();
    egui::Grid::new("files")
        .striped(true)
        .num_columns(5)
        .show(ui, |ui| {
            for e in &entries {
                ui.label(&e.file_name)
                    .on_hover_text(e.path.display().to_string());
                ui.weak(human_size(e.size_bytes));
                if e.finished {
                    ui.weak(e.duration_s.map_or_else(
                        || "–".to_string(),
                        |d| crate::app::human_duration(std::time::Duration::from_secs_f64(d)),
                    ));
                } else if current.is_some_and(|c| c == e.path.as_path()) {
                    ui.colored_label(Color32::from_rgb(200, 120, 0), "in progress")
                        .on_hover_text("the session is recording into it now: what is written so far opens (Refresh for more)");
                } else {
                    ui.colored_label(Color32::from_rgb(200, 120, 0), "unfinished")
                        .on_hover_text("not finished by the recorder (cut short, or written by another station now): read as far as it goes");
                }
                if ui.small_button("A").on_hover_text("Open").clicked() {
                    r.open(e.path.clone(), Slot::A);
                }
                if ui.small_button("B").on_hover_text("Overlay").clicked() {
                    r.open(e.path.clone(), Slot::B);
                }
                ui.end_row();
            }
        });
    for (label, rec) in [("A", &r.a), ("B", &r.b)] {
        if let Some(rec) = rec {
            ui.separator();
            ui.strong(format!("{label}: {}", rec.name));
            for w in &rec.warnings {
                ui.colored_label(Color32::from_rgb(200, 120, 0), w);
            }
            egui::CollapsingHeader::new(format!("metadata {label}"))
                .default_open(label == "A")
                .show(ui, |ui| {
                    egui::Grid::new(("meta", label))
                        .num_columns(2)
                        .show(ui, |ui| {
                            for (k, v) in &rec.metadata {
                                ui.label(k);
                                ui.label(v);
                                ui.end_row();
                            }
                        });
                });
        }
    }
    if r.a.is_some() {
        ui.separator();
        ui.strong("What-if: A again with other gains");
        ui.weak(
            "A's mode, targets, clutch and rig, run in lockstep on the simulated rig; the replay opens as B with its error table.",
        );
        ui.horizontal(|ui| {
            let l = ui.label("Gain folder");
            ui.text_edit_singleline(&mut r.whatif_gains)
                .labelled_by(l.id);
        });
        ui.horizontal(|ui| {
            let l = ui.label("Rig file");
            ui.add(
                egui::TextEdit::singleline(&mut r.whatif_rig)
                    .hint_text("recorded rig (needed for a real bench: the identified one)"),
            )
            .labelled_by(l.id);
        });
        if ui
            .add_enabled(
                r.whatif.is_none(),
                egui::Button::new("Replay A with these gains"),
            )
            .clicked()
        {
            r.start_whatif();
        }
        for n in &r.whatif_notes {
            ui.weak(format!("replay: {n}"));
        }
    }
    if r.b.is_some() {
        ui.checkbox(&mut r.align_starts, "Align B's first set point with A's");
        // Two plan runs: the steps both have, to align on instead.
        let shared: Vec<(u32, String, String)> = match (&r.a, &r.b) {
            (Some(a), Some(b)) => a
                .step_starts
                .iter()
                .filter(|s| {
                    b.step_starts
                        .iter()
                        .any(|t| t.index == s.index && t.name == s.name)
                })
                .map(|s| (s.index, s.name.clone(), s.label()))
                .collect(),
            _ => Vec::new(),
        };
        if !shared.is_empty() {
            let shown = r
                .align_step
                .as_ref()
                .and_then(|(i, n)| {
                    shared
                        .iter()
                        .find(|(j, m, _)| j == i && m == n)
                        .map(|(_, _, l)| l.clone())
                })
                .unwrap_or_else(|| "first set points".into());
            let l = ui.label("Align B on step");
            egui::ComboBox::from_id_salt("review_align_step")
                .selected_text(shown)
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut r.align_step, None, "first set points");
                    for (i, n, label) in &shared {
                        ui.selectable_value(&mut r.align_step, Some((*i, n.clone())), label);
                    }
                })
                .response
                .labelled_by(l.id);
        }
        if ui.button("Remove B").clicked() {
            r.b = None;
        }
    }
}

fn exports(ui: &mut Ui, r: &mut ReviewPanel, dir: &Path) {
    let (t0, t1) = r.view.x_range;
    let off = r.b_offset();
    ui.horizontal(|ui| {
        ui.label(format!("visible {t0:.3} … {t1:.3} s"));
        if ui.button("Export CSV").clicked()
            && let Some(a) = &r.a
        {
            r.message = Some(match a.history_for(t0, t1) {
                (history, false) => review::export_csv(history, &a.path, t0, t1, dir)
                    .map(|p| format!("wrote {}", p.display())),
                (_, true) => Err(format!(
                    "the CSV holds every sample: zoom in to {:.0} s or less and wait for them to be read",
                    review::DETAIL_MAX_S
                )),
            });
        }
        if ui.button("Export PNG").clicked()
            && let Some(a) = &r.a
        {
            let mut traces = vec![review::PngTrace {
                history: a.history_for(t0, t1).0,
                x_offset: 0.0,
                label_suffix: "",
                real_angle: a.real_angle_legend(),
            }];
            if let Some(b) = &r.b {
                traces.push(review::PngTrace {
                    history: b.history_for(t0 - off, t1 - off).0,
                    x_offset: off,
                    label_suffix: " [B]",
                    real_angle: b.real_angle_legend(),
                });
            }
            r.message = Some(
                review::export_png(&traces, &a.path, t0, t1, dir)
                    .map(|p| format!("wrote {}", p.display())),
            );
        }
        match &r.message {
            Some(Ok(m)) => {
                ui.weak(m);
            }
            Some(Err(e)) => {
                ui.colored_label(Color32::RED, e);
            }
            None => {}
        }
    });
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or_else(|| "–".into(), |v| format!("{v:.digits$}"))
}

/// B against A, level by level (`loadrig compare`'s alignment): each
/// level's errors in both and B − A.
pub fn difference_table(ui: &mut Ui, a: &LoadedRecording, b: &LoadedRecording) {
    use loadrig_analysis::compare::{Comparison, FIGURES};
    let (Ok(ra), Ok(rb)) = (&a.report, &b.report) else {
        return;
    };
    let c = match Comparison::of(ra, rb) {
        Ok(c) => c,
        Err(e) => {
            ui.weak(format!("B − A: {e}"));
            return;
        }
    };
    let unit = c.unit;
    let signed = |v: Option<f64>| v.map_or_else(|| "–".into(), |v| format!("{v:+.4}"));
    ui.strong(format!(
        "B − A, level by level — {} levels, {} in one run only",
        c.levels.len(),
        c.unmatched
    ));
    ui.label(format!(
        "mean error {} to {} {unit} ({}); max error {} to {} {unit} ({})",
        opt(c.mean_abs_error.a, 4),
        opt(c.mean_abs_error.b, 4),
        signed(c.mean_abs_error.diff),
        opt(c.max_abs_error.a, 4),
        opt(c.max_abs_error.b, 4),
        signed(c.max_abs_error.diff),
    ));
    let col = |name: &str| FIGURES.iter().position(|f| *f == name);
    let shown = [
        ("abs error", format!("abs error ({unit})")),
        ("RMS error", format!("RMS ({unit})")),
        ("settling time s", "settling (s)".to_string()),
        ("overshoot", format!("overshoot ({unit})")),
    ];
    egui::Grid::new("report_difference")
        .striped(true)
        .num_columns(4 + 3 * shown.len())
        .show(ui, |ui| {
            ui.strong(format!("target ({unit})"));
            ui.strong("A #");
            ui.strong("B #");
            for (_, h) in &shown {
                ui.strong(format!("{h} A"));
                ui.strong("B");
                ui.strong("B − A");
            }
            ui.end_row();
            for l in &c.levels {
                ui.label(format!("{:.3}", l.target));
                let seg = |i: Option<usize>| i.map_or_else(|| "none".into(), |i| i.to_string());
                ui.label(seg(l.a_index));
                ui.label(seg(l.b_index));
                for (name, _) in &shown {
                    let p = col(name).and_then(|i| l.figures.get(i));
                    ui.label(opt(p.and_then(|p| p.a), 4));
                    ui.label(opt(p.and_then(|p| p.b), 4));
                    ui.label(signed(p.and_then(|p| p.diff)));
                }
                ui.end_row();
            }
        });
}

/// The paper-style error table of one recording.
pub fn report_table(ui: &mut Ui, label: &str, rec: &LoadedRecording) {
    let report = match &rec.report {
        Ok(r) => r,
        Err(e) => {
            ui.colored_label(Color32::RED, format!("{label}: no report: {e}"));
            return;
        }
    };
    let unit = report.unit;
    ui.strong(format!(
        "Error table {label} — {} ({}), {} segments",
        rec.name,
        report.session_mode.as_deref().unwrap_or("?"),
        report.segments.len()
    ));
    ui.horizontal_wrapped(|ui| {
        ui.label(format!(
            "mean error {} {unit}",
            opt(report.mean_abs_error, 4)
        ));
        ui.separator();
        ui.label(format!(
            "relative error {} %",
            opt(report.relative_error_pct, 3)
        ));
        ui.separator();
        ui.label(format!("max error {} {unit}", opt(report.max_abs_error, 4)));
        if report.has_truth {
            ui.separator();
            ui.label(format!(
                "true: mean {} {unit}, relative {} %",
                opt(report.mean_abs_error_true, 4),
                opt(report.relative_error_true_pct, 3)
            ));
        }
    });
    egui::Grid::new(("report", label))
        .striped(true)
        .num_columns(9)
        .show(ui, |ui| {
            for h in [
                "#".to_string(),
                format!("target ({unit})"),
                format!("mean ({unit})"),
                format!("abs error ({unit})"),
                format!("RMS ({unit})"),
                "rise (s)".into(),
                "settling (s)".into(),
                "overshoot".into(),
                "hold".into(),
            ] {
                ui.strong(h);
            }
            ui.end_row();
            for s in &report.segments {
                ui.label(format!("{}", s.index));
                ui.label(format!("{:.3}", s.target));
                ui.label(format!("{:.4}", s.mean_measured));
                ui.label(format!("{:.4}", s.abs_error));
                ui.label(format!("{:.4}", s.rms_error));
                ui.label(opt(s.rise_time_s, 3));
                ui.label(
                    s.settling_time_s
                        .map_or_else(|| "never".into(), |v| format!("{v:.3}")),
                );
                ui.label(match (s.overshoot, s.overshoot_pct) {
                    (_, Some(p)) => format!("{p:.2} %"),
                    (Some(o), None) => format!("{o:.4} {unit}"),
                    _ => "–".into(),
                });
                ui.weak(format!("{:.2}–{:.2} s", s.hold.start_s, s.hold.end_s));
                ui.end_row();
            }
        });
    for w in &report.warnings {
        ui.colored_label(Color32::from_rgb(200, 120, 0), w);
    }
}
