//! Recorded runs for the review view: listing `logs/`, loading a recording
//! into the plots' signal layout, its report, and exports (CSV, PNG).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::mpsc::{Receiver, TryRecvError, channel};
use std::time::SystemTime;

use loadrig_analysis::report::Report;
use loadrig_record::overview::{Overview, OverviewSignal};
use loadrig_record::{ChannelKind, IndexedRecording, Recording};
use plotters::prelude::*;

use crate::history::History;
use crate::signals::{self, NAMES, Row, col};

/// A file in the recordings folder.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordingEntry {
    /// Where the file is.
    pub path: PathBuf,
    /// Its file name, as listed.
    pub file_name: String,
    /// File size, bytes (0 when its metadata could not be read).
    pub size_bytes: u64,
    /// Last modification time (the list is sorted by it, newest first); `None` when
    /// the platform or file does not say.
    pub modified: Option<SystemTime>,
    /// The session mode from the file name (`<timestamp>-<mode>.mcap`).
    pub mode_hint: String,
    /// From its first to its last message, s (None: not finished, so no
    /// index says).
    pub duration_s: Option<f64>,
    /// The recorder finished it (it has its summary); an unfinished file
    /// is being written now, or was cut short.
    pub finished: bool,
}

/// The `*.mcap` files in `dir`, newest first. A missing folder is an empty list.
pub fn list_recordings(dir: &Path) -> Result<Vec<RecordingEntry>, String> {
    let rd = match std::fs::read_dir(dir) {
        Ok(rd) => rd,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(format!("cannot list {}: {e}", dir.display())),
    };
    let mut out: Vec<RecordingEntry> = rd
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .map(|e| {
            let meta = e.metadata().ok();
            let file_name = e.file_name().to_string_lossy().into_owned();
            let stem = file_name.trim_end_matches(".mcap");
            let mode_hint = stem
                .split_once('-')
                .map(|(_, m)| m.to_string())
                .unwrap_or_default();
            let indexed = IndexedRecording::open(e.path()).ok();
            RecordingEntry {
                duration_s: indexed
                    .as_ref()
                    .and_then(IndexedRecording::time_span_s)
                    .map(|(a, b)| (b - a).max(0.0)),
                finished: indexed.is_some(),
                path: e.path(),
                size_bytes: meta.as_ref().map_or(0, |m| m.len()),
                modified: meta.and_then(|m| m.modified().ok()),
                file_name,
                mode_hint,
            }
        })
        .collect();
    out.sort_by(|a, b| {
        b.modified
            .cmp(&a.modified)
            .then(b.file_name.cmp(&a.file_name))
    });
    Ok(out)
}

/// A finished recording with more telemetry frames than this (10 minutes at
/// 1 kHz) opens on its overview; a shorter one, or one without an overview
/// (cut short, or written before overviews), is read whole.
pub const FULL_READ_MAX_FRAMES: u64 = 600_000;
/// Every sample is read for a visible range up to this long, s.
pub const DETAIL_MAX_S: f64 = 60.0;
/// The channels a range read decodes: what the plots show.
const PLOTTED: [ChannelKind; 4] = [
    ChannelKind::Telemetry,
    ChannelKind::SetPoint,
    ChannelKind::Arc,
    ChannelKind::Observer,
];

/// A recording read back and laid out for the plots.
pub struct LoadedRecording {
    /// Where the file is.
    pub path: PathBuf,
    /// Its file name, shown in the panel and legends.
    pub name: String,
    /// Every sample (a recording read whole), or the overview's envelope
    /// (min and max per bucket) of a long one: see [`LoadedRecording::index`].
    pub history: History,
    /// A long recording's index, and the samples of the range last read.
    pub index: Option<Indexed>,
    /// Session mode from the metadata (e.g. `position-pd`).
    pub mode: String,
    /// Metadata lines for people (`key: value`).
    pub metadata: Vec<(String, String)>,
    /// The run's analysis (tracking errors and the like), or why it could not be made.
    pub report: Result<Report, String>,
    /// Time of the first set point (the run's start), s.
    pub first_setpoint_s: Option<f64>,
    /// A test plan's run: where each of its steps started (`/test`'s
    /// `step_start` marks), in order; empty for any other run.
    pub step_starts: Vec<StepStart>,
    /// Warnings about the file (cut short, undecodable messages).
    pub warnings: Vec<String>,
}

/// Where one step of a test plan's run started.
#[derive(Debug, Clone, PartialEq)]
pub struct StepStart {
    /// The step's position in the run, from 0.
    pub index: u32,
    /// Its name in the plan.
    pub name: String,
    /// Session time of its start, s.
    pub t_s: f64,
}

impl StepStart {
    /// "3. to 30°": its place and name, as a menu shows it.
    pub fn label(&self) -> String {
        format!("{}. {}", self.index + 1, self.name)
    }
}

/// A long recording opened by its index: the file, and every sample of one
/// time range read through the chunk index when the view zooms in.
pub struct Indexed {
    /// The recording, opened by its chunk index (shared with the detail threads).
    pub file: Arc<IndexedRecording>,
    /// The overview's bucket width, s.
    pub bucket_s: f64,
    /// Every sample of `[t0_s, t1_s]`.
    pub detail: Option<Detail>,
    pending: Option<PendingDetail>,
}

/// Every sample of a time range of a long recording.
pub struct Detail {
    /// Start of the range, seconds (the recording's time).
    pub t0_s: f64,
    /// End of the range, seconds.
    pub t1_s: f64,
    /// The range's samples, in the [`crate::signals`] layout.
    pub history: History,
    /// Damage met in the range (a skipped chunk).
    pub warning: Option<String>,
}

struct PendingDetail {
    t0_s: f64,
    t1_s: f64,
    rx: Receiver<Detail>,
}

impl LoadedRecording {
    /// Opens `path`: by its index and overview when it is long (see
    /// [`FULL_READ_MAX_FRAMES`]), else whole.
    pub fn open(path: &Path) -> Result<LoadedRecording, String> {
        Self::open_with(path, FULL_READ_MAX_FRAMES)
    }

    /// [`open`](LoadedRecording::open) with the frame count above which the
    /// overview is used.
    pub fn open_with(path: &Path, full_read_max_frames: u64) -> Result<LoadedRecording, String> {
        if let Ok(file) = IndexedRecording::open(path)
            && file.message_count(ChannelKind::Telemetry) > full_read_max_frames
        {
            match file.overview() {
                Ok(Some(overview)) => return Ok(Self::from_index(file, &overview)),
                Ok(None) => {}
                Err(e) => tracing::warn!("{e}"),
            }
        }
        let rec = Recording::open(path).map_err(|e| e.to_string())?;
        Ok(Self::from_recording(&rec))
    }

    /// A long recording on its overview; the report is left to `loadrig
    /// report` (it needs every sample).
    pub fn from_index(file: IndexedRecording, overview: &Overview) -> LoadedRecording {
        let head = file.head();
        let frames = file.message_count(ChannelKind::Telemetry);
        let minutes = file
            .time_span_s()
            .map_or(0.0, |(a, b)| (b - a).max(0.0) / 60.0);
        let warnings = vec![format!(
            "a long recording ({frames} telemetry frames, {minutes:.1} min): the plots show \
             the minimum and maximum per {:.2} s until you zoom in to {DETAIL_MAX_S:.0} s or \
             less, where every sample is read",
            overview.bucket_s
        )];
        LoadedRecording {
            name: file_name(&head.path),
            path: head.path.clone(),
            history: overview_history(overview),
            mode: session_mode(head),
            metadata: metadata_lines(head),
            report: Err(format!(
                "not computed in review for a recording this long ({frames} telemetry \
                 frames): run `loadrig report {}`",
                head.path.display()
            )),
            first_setpoint_s: None,
            step_starts: Vec::new(),
            warnings,
            index: Some(Indexed {
                bucket_s: overview.bucket_s,
                file: Arc::new(file),
                detail: None,
                pending: None,
            }),
        }
    }

    /// A recording read whole, laid out for the plots.
    pub fn from_recording(rec: &Recording) -> LoadedRecording {
        let mut warnings = Vec::new();
        if let Some(why) = &rec.status.stopped_early {
            warnings.push(format!("the file is incomplete: {why}"));
        }
        if let Some(e) = &rec.status.first_decode_error {
            warnings.push(format!(
                "{} messages could not be decoded (first: {e})",
                rec.status.undecodable_messages
            ));
        }
        let history = layout(rec);
        let first_setpoint_s = rec.setpoints.first().map(|s| s.value.t_s);
        let step_starts = rec
            .test
            .iter()
            .filter(|m| m.value.kind == "step_start" && m.value.t_s.is_finite())
            .map(|m| StepStart {
                index: m.value.index,
                name: m.value.name.clone(),
                t_s: m.value.t_s,
            })
            .collect();
        let report = Report::from_recording(rec).map_err(|e| e.to_string());
        LoadedRecording {
            name: file_name(&rec.path),
            path: rec.path.clone(),
            history,
            index: None,
            mode: session_mode(rec),
            metadata: metadata_lines(rec),
            report,
            first_setpoint_s,
            step_starts,
            warnings,
        }
    }

    /// Legend of the shaft angle for this recording's mode
    /// ([`signals::real_angle_legend`]).
    pub fn real_angle_legend(&self) -> &'static str {
        signals::real_angle_legend(&self.mode)
    }

    /// What to plot for the visible range `[t0, t1]` (this recording's own
    /// times): the samples read for it when they cover it, else
    /// [`history`](LoadedRecording::history). True when that is an
    /// overview's envelope rather than samples.
    pub fn history_for(&self, t0: f64, t1: f64) -> (&History, bool) {
        match &self.index {
            None => (&self.history, false),
            Some(ix) => match &ix.detail {
                Some(d) if d.t0_s <= t0 && t1 <= d.t1_s => (&d.history, false),
                _ => (&self.history, true),
            },
        }
    }

    /// For a long recording: starts reading every sample around `[t0, t1]`
    /// when that range is short enough and not read yet, and takes a read
    /// that finished. True while a read runs.
    pub fn follow_view(&mut self, t0: f64, t1: f64) -> bool {
        let Some(ix) = &mut self.index else {
            return false;
        };
        if let Some(p) = &ix.pending {
            match p.rx.try_recv() {
                Ok(detail) => {
                    ix.detail = Some(detail);
                    ix.pending = None;
                }
                Err(TryRecvError::Empty) => {}
                Err(TryRecvError::Disconnected) => ix.pending = None,
            }
        }
        let span = t1 - t0;
        if !(span.is_finite() && span > 0.0 && span <= DETAIL_MAX_S) {
            return ix.pending.is_some();
        }
        let covers = |a: f64, b: f64| a <= t0 && t1 <= b;
        let have = ix.detail.as_ref().is_some_and(|d| covers(d.t0_s, d.t1_s));
        let coming = ix.pending.as_ref().is_some_and(|p| covers(p.t0_s, p.t1_s));
        if !have && !coming {
            // Half the span again on each side: a small pan needs no new read.
            let (a, b) = (t0 - span / 2.0, t1 + span / 2.0);
            ix.pending = Some(PendingDetail::start(ix.file.clone(), a, b));
        }
        ix.pending.is_some()
    }
}

impl PendingDetail {
    fn start(file: Arc<IndexedRecording>, t0_s: f64, t1_s: f64) -> PendingDetail {
        let (tx, rx) = channel();
        std::thread::Builder::new()
            .name("loadrig-review-range".into())
            .spawn(move || {
                let _ = tx.send(read_detail(&file, t0_s, t1_s));
            })
            .map(|_| ())
            .unwrap_or_else(|e| tracing::error!("cannot start the range reader thread: {e}"));
        PendingDetail { t0_s, t1_s, rx }
    }
}

/// Every sample of `[t0_s, t1_s]`, laid out for the plots.
pub fn read_detail(file: &IndexedRecording, t0_s: f64, t1_s: f64) -> Detail {
    let rec = file.read_range(t0_s, t1_s, &PLOTTED);
    Detail {
        t0_s,
        t1_s,
        history: layout(&rec),
        warning: rec.status.stopped_early.clone(),
    }
}

/// The overview's envelope as history rows: per bucket, one row of the
/// minima at its start and one of the maxima at its middle, so that the
/// plots' min/max decimation draws the band the samples filled.
pub fn overview_history(overview: &Overview) -> History {
    use OverviewSignal as S;
    let columns: [(S, usize, bool); col::COUNT] = [
        (S::TargetAngle, col::TARGET_ANGLE, true),
        (S::ShaftAngle, col::SHAFT_ANGLE, true),
        (S::TargetTorque, col::TARGET_TORQUE, false),
        (S::Torque, col::TORQUE, false),
        (S::AngleError, col::ANGLE_ERROR, true),
        (S::TorqueError, col::TORQUE_ERROR, false),
        (S::Theta1Hat, col::THETA1, false),
        (S::Theta2Hat, col::THETA2, false),
        (S::E1, col::E1, false),
        (S::ObserverInput, col::Q_C, true),
        (S::Zeta1, col::ZETA1, true),
        (S::MotorAngle, col::MOTOR_ANGLE, true),
        (S::ShaftVelocity, col::SHAFT_VELOCITY, true),
    ];
    let buckets = overview.buckets();
    let mut h = signals::new_history((2 * buckets).max(1));
    for i in 0..buckets {
        let mut lo = [f32::NAN; col::COUNT];
        let mut hi = [f32::NAN; col::COUNT];
        let mut any = false;
        for (signal, c, degrees) in columns {
            if let Some((a, b)) = overview.get(signal, i) {
                (lo[c], hi[c]) = if degrees {
                    (a.to_degrees(), b.to_degrees())
                } else {
                    (a, b)
                };
                any = true;
            }
        }
        if any {
            let t = i as f64 * overview.bucket_s;
            h.push(t, &lo);
            h.push(t + overview.bucket_s / 2.0, &hi);
        }
    }
    h
}

fn file_name(path: &Path) -> String {
    path.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string())
}

fn session_mode(rec: &Recording) -> String {
    rec.metadata
        .get(loadrig_record::metadata_names::SESSION)
        .and_then(|m| m.get("mode"))
        .cloned()
        .unwrap_or_default()
}

/// The metadata records as `record.key: value` lines, long values as their size.
fn metadata_lines(rec: &Recording) -> Vec<(String, String)> {
    let mut metadata = Vec::new();
    for (name, record) in &rec.metadata {
        for (k, v) in record {
            if k == "text" || v.len() > 200 {
                metadata.push((format!("{name}.{k}"), format!("({} bytes)", v.len())));
            } else {
                metadata.push((format!("{name}.{k}"), v.clone()));
            }
        }
    }
    metadata
}

/// A value recorded at most this long before a telemetry frame belongs to
/// it (the overview's errors pair the same way).
const STALE_S: f64 = loadrig_record::overview::STALE_S;

/// The recording's channels on the telemetry's time axis: for each frame,
/// the latest set point, ARC and observer record not older than `STALE_S`.
pub fn layout(rec: &Recording) -> History {
    let mut h = signals::new_history(rec.telemetry.len().max(1));
    let (mut isp, mut iarc, mut iobs) = (0usize, 0usize, 0usize);
    for t in &rec.telemetry {
        let t = &t.value;
        let now = t.t_s + 1e-9;
        while isp < rec.setpoints.len() && rec.setpoints[isp].value.t_s <= now {
            isp += 1;
        }
        while iarc < rec.arc.len() && rec.arc[iarc].value.t_s <= now {
            iarc += 1;
        }
        while iobs < rec.observer.len() && rec.observer[iobs].value.t_s <= now {
            iobs += 1;
        }
        let fresh = |ts: f64| t.t_s - ts <= STALE_S;
        let sp = isp
            .checked_sub(1)
            .map(|i| &rec.setpoints[i].value)
            .filter(|s| fresh(s.t_s));
        let arc = iarc
            .checked_sub(1)
            .map(|i| &rec.arc[i].value)
            .filter(|s| fresh(s.t_s));
        let obs = iobs
            .checked_sub(1)
            .map(|i| &rec.observer[i].value)
            .filter(|s| fresh(s.t_s));
        let row = Row {
            target_angle_rad: sp.and_then(|s| s.target_angle_rad),
            shaft_angle_rad: t.shaft_angle_rad,
            target_torque_nm: sp.and_then(|s| s.target_torque_nm),
            torque_nm: t.torque_nm,
            theta1_hat: arc.map(|a| a.theta1_hat_nm_per_rad),
            theta2_hat: arc.map(|a| a.theta2_hat_nm),
            e1: arc.map(|a| a.e1_nm_s),
            q_c_rad: obs.map(|o| o.input_rad),
            zeta1_rad: obs.map(|o| o.zeta1_rad),
            motor_angle_rad: t.motor_angle_rad,
            shaft_velocity_rad_s: t.shaft_velocity_rad_s,
        };
        h.push(t.t_s, &row.values());
    }
    h
}

/// A recording loading on its own thread.
pub struct PendingLoad {
    /// The file being opened.
    pub path: PathBuf,
    rx: Receiver<Result<LoadedRecording, String>>,
}

impl PendingLoad {
    /// Opens `path` on a thread ([`LoadedRecording::open_with`]).
    pub fn start(path: PathBuf, full_read_max_frames: u64) -> PendingLoad {
        let (tx, rx) = channel();
        let p = path.clone();
        std::thread::Builder::new()
            .name("loadrig-review-load".into())
            .spawn(move || {
                let _ = tx.send(LoadedRecording::open_with(&p, full_read_max_frames));
            })
            .map(|_| ())
            .unwrap_or_else(|e| tracing::error!("cannot start the loader thread: {e}"));
        PendingLoad { path, rx }
    }

    /// The result once there is one.
    pub fn poll(&self) -> Option<Result<LoadedRecording, String>> {
        match self.rx.try_recv() {
            Ok(r) => Some(r),
            Err(TryRecvError::Empty) => None,
            Err(TryRecvError::Disconnected) => Some(Err(format!(
                "loading {} failed (the loader stopped)",
                self.path.display()
            ))),
        }
    }
}

fn stem(path: &Path) -> String {
    path.file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "recording".into())
}

/// `<dir>/<recording>_<t0>-<t1>s.<ext>`, the folder created.
fn export_path(dir: &Path, source: &Path, t0: f64, t1: f64, ext: &str) -> Result<PathBuf, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    Ok(dir.join(format!("{}_{t0:.3}-{t1:.3}s.{ext}", stem(source))))
}

/// Every sample of `h` in `[t0, t1]`, all columns, as CSV. Returns the file written.
pub fn export_csv(
    h: &History,
    source: &Path,
    t0: f64,
    t1: f64,
    dir: &Path,
) -> Result<PathBuf, String> {
    let path = export_path(dir, source, t0, t1, "csv")?;
    let mut text = String::from("t_s");
    for n in NAMES {
        text.push(',');
        text.push_str(n);
    }
    text.push('\n');
    let columns: Vec<Vec<(f64, f32)>> = (0..col::COUNT).map(|c| h.samples(c, t0, t1)).collect();
    let rows = columns.first().map_or(0, Vec::len);
    for i in 0..rows {
        text.push_str(&format!("{:.6}", columns[0][i].0));
        for c in &columns {
            let v = c.get(i).map_or(f32::NAN, |s| s.1);
            if v.is_finite() {
                text.push_str(&format!(",{v}"));
            } else {
                text.push(',');
            }
        }
        text.push('\n');
    }
    std::fs::write(&path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(path)
}

/// One trace of a PNG export.
pub struct PngTrace<'a> {
    /// The samples to draw (display units, [`crate::signals`] layout).
    pub history: &'a History,
    /// Added to the history's times, seconds (aligns an overlay's start).
    pub x_offset: f64,
    /// Appended to every legend (e.g. `" [B]"` for an overlay).
    pub label_suffix: &'a str,
    /// Legend of the shaft angle ([`crate::signals::real_angle_legend`]).
    pub real_angle: &'static str,
}

/// The angle and torque plots of `[t0, t1]` as a PNG (drawn with plotters
/// from the data, decimated to the image width).
pub fn export_png(
    traces: &[PngTrace<'_>],
    source: &Path,
    t0: f64,
    t1: f64,
    dir: &Path,
) -> Result<PathBuf, String> {
    let path = export_path(dir, source, t0, t1, "png")?;
    draw_png(traces, &path, t0, t1).map_err(|e| format!("cannot draw {}: {e}", path.display()))?;
    Ok(path)
}

/// (title, y label, two (column, legend) lines).
type PngPanel = (
    &'static str,
    &'static str,
    [(usize, Option<&'static str>); 2],
);
/// (legend, points, colour).
type PngSeries = (String, Vec<(f64, f64)>, RGBColor);

fn draw_png(
    traces: &[PngTrace<'_>],
    path: &Path,
    t0: f64,
    t1: f64,
) -> Result<(), Box<dyn std::error::Error>> {
    if t0.is_nan() || t1.is_nan() || t1 <= t0 {
        return Err("the visible range is empty".into());
    }
    let (w, h) = (1200u32, 800u32);
    let mut canvas = loadrig_analysis::png_canvas::PngCanvas::new(path, (w, h));
    {
        let root = canvas.root();
        root.fill(&WHITE)?;
        let areas = root.split_evenly((2, 1));
        let panels: [PngPanel; 2] = [
            (
                "Angle",
                "angle (°)",
                [
                    (col::TARGET_ANGLE, Some("TargetAngle")),
                    (col::SHAFT_ANGLE, None),
                ],
            ),
            (
                "Torque",
                "torque (N·m)",
                [
                    (col::TARGET_TORQUE, Some("TargetTorque")),
                    (col::TORQUE, Some("RealTorque")),
                ],
            ),
        ];
        let palette = [RED, BLUE, GREEN, MAGENTA];
        for (area, (title, y_desc, lines)) in areas.iter().zip(panels) {
            let mut series: Vec<PngSeries> = Vec::new();
            for (k, tr) in traces.iter().enumerate() {
                for (j, (c, legend)) in lines.iter().enumerate() {
                    let d = tr
                        .history
                        .decimate(*c, t0 - tr.x_offset, t1 - tr.x_offset, w as usize);
                    if d.points.is_empty() {
                        continue;
                    }
                    series.push((
                        format!("{}{}", legend.unwrap_or(tr.real_angle), tr.label_suffix),
                        d.points
                            .iter()
                            .map(|p| (p[0] + tr.x_offset, p[1]))
                            .filter(|p| p.0 >= t0 && p.0 <= t1)
                            .collect(),
                        palette[(k * 2 + j) % palette.len()],
                    ));
                }
            }
            let (mut y0, mut y1) = (f64::MAX, f64::MIN);
            for (_, pts, _) in &series {
                for p in pts {
                    y0 = y0.min(p.1);
                    y1 = y1.max(p.1);
                }
            }
            if y0 > y1 {
                (y0, y1) = (-1.0, 1.0);
            }
            let pad = ((y1 - y0) * 0.08).max(1e-3);
            let mut chart = ChartBuilder::on(area)
                .caption(title, ("sans-serif", 22))
                .margin(10)
                .x_label_area_size(40)
                .y_label_area_size(70)
                .build_cartesian_2d(t0..t1, (y0 - pad)..(y1 + pad))?;
            chart
                .configure_mesh()
                .x_desc("time (s)")
                .y_desc(y_desc)
                .draw()?;
            for (label, pts, color) in series {
                chart
                    .draw_series(LineSeries::new(pts, color.stroke_width(2)))?
                    .label(label)
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()?;
        }
        root.present()?;
    }
    canvas.save()?;
    Ok(())
}
