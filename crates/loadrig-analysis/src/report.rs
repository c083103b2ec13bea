//! `loadrig report`: the paper-style figures of one recorded run,
//! recomputed from its MCAP file alone ([`Report::from_recording`]), with
//! [`crate::metrics`], the pipeline `loadrig reproduce` uses in memory.
//! How segments, hold windows and steps are found: `docs/report.md`.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use crate::metrics::{self, Level, LevelOptions, MetricsError, Series, Span, Step};
/// What the run controlled (re-exported for the report's users).
pub use loadrig_control::Quantity;
use loadrig_record::{ChannelKind, Event, LinkStats, RecordError, Recording};
use serde::Serialize;

/// Default length of the hold window at the end of a segment.
pub const DEFAULT_HOLD_S: f64 = 0.5;
/// Default shortest segment reported.
pub const DEFAULT_MIN_SEGMENT_S: f64 = 0.3;
/// Default settling band: ±2 % of the step height.
pub const DEFAULT_SETTLING_BAND: f64 = metrics::DEFAULT_SETTLING_BAND;
/// Tolerance on segment and window boundaries.
const BOUNDARY_TOLERANCE_S: f64 = metrics::BOUNDARY_TOLERANCE_S;

/// The report's unit for a quantity: degrees for angles, N·m for torques.
pub fn unit(q: Quantity) -> &'static str {
    match q {
        Quantity::Angle => "deg",
        Quantity::Torque => "N·m",
    }
}

/// The paper's range for relative errors in [`unit()`]: 360° or 25 N·m.
pub fn range(q: Quantity) -> f64 {
    to_unit(q, metrics::range_si(q))
}

/// From SI (rad or N·m) to the report's unit.
fn to_unit(q: Quantity, si: f64) -> f64 {
    match q {
        Quantity::Angle => si.to_degrees(),
        Quantity::Torque => si,
    }
}

/// How to cut and measure the run.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportOptions {
    /// Hold window at the end of each segment (its last third when the
    /// segment lasts less than twice this). Default 0.5 s, the paper's for a
    /// staircase level; its position runs used 1 s, its constant-torque runs 2 s.
    pub hold_s: f64,
    /// Shorter segments are not reported. Default 0.3 s.
    pub min_segment_s: f64,
    /// Settling band as a fraction of the step height. Default 0.02.
    pub settling_band: f64,
    /// Report on this quantity instead of the one the recording suggests.
    pub quantity: Option<Quantity>,
}

impl Default for ReportOptions {
    fn default() -> Self {
        ReportOptions {
            hold_s: DEFAULT_HOLD_S,
            min_segment_s: DEFAULT_MIN_SEGMENT_S,
            settling_band: DEFAULT_SETTLING_BAND,
            quantity: None,
        }
    }
}

/// Why no report can be made.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// The recording cannot be read (missing, unreadable, not MCAP).
    #[error(transparent)]
    Read(#[from] RecordError),
    /// The options make no sense.
    #[error("invalid report options: `{field}` must be a positive finite number, got {value}")]
    InvalidOptions {
        /// The offending [`ReportOptions`] field, e.g. "hold_s".
        field: &'static str,
        /// Its value: not finite, or not above 0.
        value: f64,
    },
    /// The recording opened but holds no telemetry sample: nothing to report on.
    #[error(
        "{} holds no telemetry, so there is nothing to report on: {reason}",
        path.display()
    )]
    NoTelemetry {
        /// The recording read.
        path: PathBuf,
        /// What the file holds instead, for people (telemetry messages that
        /// do not decode, reading stopped before any, no telemetry channel).
        reason: String,
    },
}

/// The hold window of one segment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HoldWindow {
    /// Window start, s.
    pub start_s: f64,
    /// Window end (the segment's end, exclusive), s.
    pub end_s: f64,
    /// Its length, s.
    pub length_s: f64,
    /// "last 0.50 s" or "last third".
    pub rule: String,
    /// Telemetry samples in it.
    pub samples: usize,
}

/// One constant-target segment.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Segment {
    /// 1-based.
    pub index: usize,
    /// The target, in `unit`.
    pub target: f64,
    /// "deg" or "N·m".
    pub unit: &'static str,
    /// Where the target reached this level, s.
    pub start_s: f64,
    /// Where it left it (or the run ended), s.
    pub end_s: f64,
    /// True for the last segment, which ends with the recording.
    pub ends_with_recording: bool,
    /// Telemetry samples in the segment.
    pub samples: usize,
    /// The final hold window the errors are computed over.
    pub hold: HoldWindow,
    /// Mean measured value over the hold window, in `unit`.
    pub mean_measured: f64,
    /// The paper's absolute error |target − mean measured|, in `unit`.
    pub abs_error: f64,
    /// RMS of target − measured over the hold window, in `unit`.
    pub rms_error: f64,
    /// Mean true value over the hold window (`/sim/truth`), in `unit`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_true: Option<f64>,
    /// |target − mean true| over the hold window, in `unit`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub abs_error_true: Option<f64>,
    /// RMS of target − true over the hold window, in `unit`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rms_error_true: Option<f64>,
    /// The previous level the step came from, in `unit` (None: no step).
    pub step_from: Option<f64>,
    /// Where the step started (the target left the previous level), s.
    pub step_start_s: Option<f64>,
    /// Settling time to the band from `step_start_s`, measured signal; None
    /// when it never settled (or there is no step).
    pub settling_time_s: Option<f64>,
    /// Overshoot beyond the target in the step's direction, measured, in `unit`.
    pub overshoot: Option<f64>,
    /// The same in % of the step.
    pub overshoot_pct: Option<f64>,
    /// 10–90 % rise time, measured; None if 90 % was never reached.
    pub rise_time_s: Option<f64>,
    /// Settling time of the true signal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub settling_time_true_s: Option<f64>,
    /// Overshoot of the true signal, in `unit`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub overshoot_true: Option<f64>,
    /// Overshoot of the true signal in % of the step.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub overshoot_true_pct: Option<f64>,
    /// Rise time of the true signal.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rise_time_true_s: Option<f64>,
}

/// One set of link figures: a `/link` record, or the worst over all of them.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct LinkFigures {
    /// Session time of the record (None for the worst).
    pub t_s: Option<f64>,
    /// Valid frames received per second (None: not measured).
    pub frames_rx_per_s: Option<f64>,
    /// Frames sent per second (None: not measured).
    pub frames_tx_per_s: Option<f64>,
    /// Bytes received since the link opened.
    pub bytes_rx: u64,
    /// Bytes sent since the link opened.
    pub bytes_tx: u64,
    /// Frames rejected for a bad CRC since the link opened.
    pub crc_errors: u64,
    /// Frames rejected for bad COBS since the link opened.
    pub cobs_errors: u64,
    /// Other rejected frames (postcard decode, oversize) since the link opened.
    pub other_errors: u64,
    /// Telemetry frames missing by sequence number since the link opened.
    pub seq_gaps: u64,
    /// Heartbeat round trip, median, ms (None: none measured).
    pub rtt_ms_p50: Option<f64>,
    /// Heartbeat round trip, 99th percentile, ms (None as for the median).
    pub rtt_ms_p99: Option<f64>,
    /// Host control step duration, median, µs (None: not measured).
    pub control_step_us_p50: Option<f64>,
    /// Host control step duration, 99th percentile, µs (None: not measured).
    pub control_step_us_p99: Option<f64>,
    /// Standard deviation of the telemetry period, µs (None: not measured).
    pub period_jitter_us: Option<f64>,
    /// Records the recorder had dropped by then.
    pub dropped_records: u64,
}

/// The `/link` channel in short.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct LinkReport {
    /// `/link` records read.
    pub records: usize,
    /// The last record.
    pub last: Option<LinkFigures>,
    /// The worst of every figure over all records: the lowest rates, the
    /// highest latencies, jitter and counters.
    pub worst: Option<LinkFigures>,
}

/// The recorder's health and the file's state.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct RecorderReport {
    /// The file ends with its summary: the recorder finished it.
    pub summary_present: bool,
    /// Why reading stopped early (a crash cut the file), if it did.
    pub stopped_early: Option<String>,
    /// Finished cleanly and everything decoded.
    pub complete: bool,
    /// `/recorder` stats records read.
    pub stats_records: usize,
    /// The last stats record was the final one a clean finish writes.
    pub final_stats: bool,
    /// Messages written, from the last stats record.
    pub messages_written: Option<u64>,
    /// Records the recorder dropped (a lower bound for a cut file).
    pub dropped_records: Option<u64>,
    /// The recorder's queue capacity, records.
    pub queue_capacity: Option<u64>,
    /// File size at the last flush, bytes.
    pub file_bytes: Option<u64>,
    /// Messages that did not decode.
    pub undecodable_messages: u64,
    /// Messages on channels this version does not know.
    pub unknown_messages: u64,
    /// Messages read per topic.
    pub message_counts: BTreeMap<String, u64>,
}

/// Telemetry received against what the rate promises.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct TelemetryReport {
    /// Samples read.
    pub count: usize,
    /// From the first to the last sample, s (session time: when the station
    /// received them).
    pub duration_s: f64,
    /// The same on the device's clock (`device_time_us`), s; None when the
    /// sequence restarted (a device reset) or there are fewer than 2 samples.
    pub device_duration_s: Option<f64>,
    /// Mean rate, (count − 1) / duration, Hz.
    pub rate_hz: f64,
    /// The rate the device promised (its handshake) or, failing that, the
    /// inverse of the median sample period, Hz.
    pub nominal_rate_hz: Option<f64>,
    /// Where `nominal_rate_hz` comes from.
    pub nominal_rate_source: Option<String>,
    /// duration × nominal rate + 1.
    pub expected_count: Option<u64>,
    /// expected − count (negative: more than expected).
    pub missing_count: Option<i64>,
    /// Samples missing by sequence number.
    pub seq_gaps: u64,
    /// Times the sequence number went backwards (a device restart).
    pub seq_resets: u64,
    /// Samples whose fault bits were set.
    pub fault_samples: usize,
    /// Times the device began to hold the drive on its own because its set
    /// points were late (`SETPOINT_STALE` set in the status after a sample
    /// without it).
    pub device_holding_episodes: usize,
    /// How long it held on its own in all, s (session time, from the first
    /// sample with the bit to the first without it).
    pub device_holding_s: f64,
    /// Each episode with the longest silences before it: which side was late.
    pub device_holding: Vec<HoldingEpisode>,
}

/// One time the device held the drive on its own, and the longest
/// intervals in the 20 ms before it began: between two set points the
/// station sent, two telemetry frames it received, and two frames on the
/// device's own clock. A set-point gap about the device's timeout (5 ms on
/// the HT04 rig) says the station was late; with the device's clock
/// regular and the frames received late, the station's reading stalled;
/// with the device's clock itself jumping, the device (or the whole
/// machine) stalled.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HoldingEpisode {
    /// Session time of the first frame with `SETPOINT_STALE`, s.
    pub start_s: f64,
    /// Longest interval between set points sent, s.
    pub setpoint_gap_s: f64,
    /// Longest interval between telemetry frames received, s.
    pub telemetry_gap_s: f64,
    /// Longest interval between telemetry frames on the device's clock, s.
    pub device_clock_gap_s: f64,
}

/// Everything `loadrig report` says about one recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The file read.
    pub file: String,
    /// The quantity the segments are about.
    pub mode: Quantity,
    /// Why that quantity.
    pub mode_source: String,
    /// The session's mode from its metadata.
    pub session_mode: Option<String>,
    /// Unit of every value below: "deg" or "N·m".
    pub unit: &'static str,
    /// The paper's range for the relative error, in `unit`.
    pub range: f64,
    /// The options used.
    pub hold_s: f64,
    /// Shortest segment reported ([`ReportOptions::min_segment_s`]), s.
    pub min_segment_s: f64,
    /// Settling band, % of the step height.
    pub settling_band_pct: f64,
    /// Whether the true (simulated) values were available.
    pub has_truth: bool,
    /// The constant-target segments reported, in time order.
    pub segments: Vec<Segment>,
    /// The paper's "mean error": the mean of the segments' absolute errors.
    pub mean_abs_error: Option<f64>,
    /// The paper's "relative error": mean error / range × 100.
    pub relative_error_pct: Option<f64>,
    /// The largest absolute error of a segment.
    pub max_abs_error: Option<f64>,
    /// The mean error against the true values (`/sim/truth`), in `unit`;
    /// None unless every segment has them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mean_abs_error_true: Option<f64>,
    /// The relative error against the true values, %; None as for
    /// `mean_abs_error_true`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub relative_error_true_pct: Option<f64>,
    /// The link's figures from `/link`: the last record's and the worst.
    pub link: LinkReport,
    /// The recorder's health (`/recorder`) and the file's state.
    pub recorder: RecorderReport,
    /// Telemetry received against what its rate promises.
    pub telemetry: TelemetryReport,
    /// Every `/events` record, by session time.
    pub events: Vec<Event>,
    /// What was missing or odd, for people (a cut file, no set points, lost
    /// telemetry, an e-stop or fault); empty when nothing was.
    pub warnings: Vec<String>,
}

impl Report {
    /// Reads `path` (also a file cut short by a crash) and reports on it.
    ///
    /// Fails when the file cannot be read, is not a recording, is damaged
    /// before anything in it, or holds no telemetry at all
    /// ([`ReportError::NoTelemetry`]); a file cut short that still holds
    /// telemetry reports, with a warning.
    pub fn open(path: impl AsRef<Path>, options: &ReportOptions) -> Result<Report, ReportError> {
        let recording = Report::read(path)?;
        check_options(options)?;
        if recording.telemetry.is_empty() {
            return Err(ReportError::NoTelemetry {
                path: recording.path.clone(),
                reason: why_no_telemetry(&recording),
            });
        }
        Report::from_recording_with(&recording, options)
    }

    /// The channels a report reads; the others (the controllers'
    /// internals, commands, gains, the simulated bus) are only counted.
    pub const CHANNELS: &'static [ChannelKind] = &[
        ChannelKind::Telemetry,
        ChannelKind::SetPoint,
        ChannelKind::SimTruth,
        ChannelKind::Link,
        ChannelKind::Event,
        ChannelKind::Recorder,
    ];

    /// Reads what a report needs of the recording at `path`
    /// ([`Report::CHANNELS`]), so that a long file's other channels cost no
    /// memory; also a file cut short, like [`Recording::open`].
    pub fn read(path: impl AsRef<Path>) -> Result<Recording, ReportError> {
        Ok(Recording::open_channels(path, Report::CHANNELS)?)
    }

    /// The report with the default options.
    pub fn from_recording(recording: &Recording) -> Result<Report, ReportError> {
        Report::from_recording_with(recording, &ReportOptions::default())
    }

    /// The report. Never fails on the recording's contents: what is missing
    /// or odd (a file cut short, no set points, lost telemetry) becomes a
    /// warning.
    pub fn from_recording_with(
        recording: &Recording,
        options: &ReportOptions,
    ) -> Result<Report, ReportError> {
        check_options(options)?;
        let mut warnings = Vec::new();
        file_warnings(recording, &mut warnings);

        let session_mode = recording
            .metadata
            .get(loadrig_record::metadata_names::SESSION)
            .and_then(|m| m.get("mode"))
            .filter(|m| !m.is_empty())
            .cloned();
        let (mode, mode_source) =
            choose_quantity(recording, session_mode.as_deref(), options, &mut warnings);

        let telemetry = telemetry_report(recording, &mut warnings);
        let measured = measured_series(recording, mode, &mut warnings);
        let truth = truth_series(recording, mode, &mut warnings);

        let levels = segments(
            recording,
            mode,
            options,
            &measured,
            truth.as_deref(),
            &mut warnings,
        );
        let abs: Vec<f64> = levels.iter().map(|l| l.abs_error_si).collect();
        let summary = metrics::error_summary(mode, &abs).ok();
        let abs_true: Option<Vec<f64>> = levels.iter().map(|l| l.abs_error_true_si).collect();
        let summary_true = abs_true.and_then(|v| metrics::error_summary(mode, &v).ok());
        let segments: Vec<Segment> = levels.into_iter().map(|l| l.segment).collect();

        let link = link_report(&recording.link);
        if let Some(w) = &link.worst {
            let errors = w.crc_errors + w.cobs_errors + w.other_errors;
            if errors > 0 || w.seq_gaps > 0 {
                warnings.push(format!(
                    "the link saw {errors} bad frames and {} telemetry sequence gaps",
                    w.seq_gaps
                ));
            }
        }
        let recorder = recorder_report(recording);
        if let Some(d) = recorder.dropped_records.filter(|&d| d > 0) {
            warnings.push(format!(
                "the recorder dropped {d} records (queue full or write failure): the channels have holes"
            ));
        }
        if segments.is_empty() {
            warnings.push(format!(
                "no constant-{} segment of at least {:.2} s found: no error table",
                mode.name(),
                options.min_segment_s
            ));
        }
        let mut events: Vec<Event> = recording.events.iter().map(|e| e.value.clone()).collect();
        events.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
        for e in &events {
            if matches!(e.kind.as_str(), "estop" | "fault" | "link_loss") {
                warnings.push(format!(
                    "event `{}` at {:.3} s: {}",
                    e.kind, e.t_s, e.detail
                ));
            }
        }

        Ok(Report {
            file: recording.path.display().to_string(),
            mode,
            mode_source,
            session_mode,
            unit: unit(mode),
            range: range(mode),
            hold_s: options.hold_s,
            min_segment_s: options.min_segment_s,
            settling_band_pct: options.settling_band * 100.0,
            has_truth: truth.is_some(),
            segments,
            mean_abs_error: summary.map(|s| to_unit(mode, s.mean_abs_error)),
            relative_error_pct: summary.map(|s| s.relative_error_pct),
            max_abs_error: summary.map(|s| to_unit(mode, s.max_abs_error)),
            mean_abs_error_true: summary_true.map(|s| to_unit(mode, s.mean_abs_error)),
            relative_error_true_pct: summary_true.map(|s| s.relative_error_pct),
            link,
            recorder,
            telemetry,
            events,
            warnings,
        })
    }
}

fn check_options(options: &ReportOptions) -> Result<(), ReportError> {
    for (field, value) in [
        ("hold_s", options.hold_s),
        ("min_segment_s", options.min_segment_s),
        ("settling_band", options.settling_band),
    ] {
        if !value.is_finite() || value <= 0.0 {
            return Err(ReportError::InvalidOptions { field, value });
        }
    }
    Ok(())
}

// ---------------------------------------------------------------- the file

/// Why a recording that opened holds no telemetry, for [`ReportError::NoTelemetry`].
fn why_no_telemetry(recording: &Recording) -> String {
    let st = &recording.status;
    let telemetry = loadrig_record::ChannelKind::Telemetry.topic();
    let on_channel = recording
        .channels
        .iter()
        .filter(|c| c.topic == telemetry)
        .map(|c| c.message_count)
        .sum::<u64>();
    if on_channel > 0 {
        let detail = match &st.first_decode_error {
            Some(e) => format!("first decoding error: {e}"),
            None => "their channel's schema or encoding is not loadrig's".into(),
        };
        format!(
            "none of its {on_channel} {telemetry} messages could be used ({detail}); the file was not written by this version of loadrig"
        )
    } else if let Some(why) = &st.stopped_early {
        format!("reading stopped before any telemetry: {why}")
    } else {
        format!(
            "the file has no {telemetry} messages: the session recorded no samples (was the device connected and streaming?)"
        )
    }
}

fn file_warnings(recording: &Recording, warnings: &mut Vec<String>) {
    let st = &recording.status;
    if let Some(reason) = &st.stopped_early {
        let last_t = recording
            .telemetry
            .iter()
            .map(|s| s.value.t_s)
            .filter(|t| t.is_finite())
            .reduce(f64::max);
        let covered = last_t.map_or("no telemetry at all".to_string(), |t| {
            format!("the figures cover the first {t:.3} s")
        });
        if st.damage.as_ref().is_none_or(|d| d.is_truncation()) {
            warnings.push(format!(
                "the recording is truncated (the station stopped without finishing it): {reason}; {covered}"
            ));
        } else {
            warnings.push(format!(
                "the recording is damaged, reading stopped there: {reason}; {covered}"
            ));
        }
    } else if !st.summary_present {
        warnings.push(
            "the recording is truncated in its summary section: all its data is there, but the recorder did not finish it"
                .into(),
        );
    }
    if st.undecodable_messages > 0 {
        warnings.push(format!(
            "{} messages did not decode and were skipped (first: {})",
            st.undecodable_messages,
            st.first_decode_error.as_deref().unwrap_or("?")
        ));
    }
    if st.unknown_messages > 0 {
        warnings.push(format!(
            "{} messages on channels this version does not know were skipped",
            st.unknown_messages
        ));
    }
}

fn choose_quantity(
    recording: &Recording,
    session_mode: Option<&str>,
    options: &ReportOptions,
    warnings: &mut Vec<String>,
) -> (Quantity, String) {
    let finite = |v: Option<f64>| v.is_some_and(f64::is_finite);
    let n_angle = recording
        .setpoints
        .iter()
        .filter(|s| finite(s.value.target_angle_rad))
        .count();
    let n_torque = recording
        .setpoints
        .iter()
        .filter(|s| finite(s.value.target_torque_nm))
        .count();
    if let Some(q) = options.quantity {
        return (q, "chosen by the caller (--mode)".into());
    }
    let hint = session_mode.and_then(|m| {
        let m = m.to_ascii_lowercase();
        if m.contains("torque") || m.contains("arc") {
            Some(Quantity::Torque)
        } else if m.contains("position") || m.contains("angle") || m.contains("pos") {
            Some(Quantity::Angle)
        } else {
            None
        }
    });
    let count = |q| match q {
        Quantity::Angle => n_angle,
        Quantity::Torque => n_torque,
    };
    if let (Some(q), Some(m)) = (hint, session_mode)
        && count(q) > 0
    {
        return (q, format!("the session mode \"{m}\""));
    }
    match (n_angle, n_torque) {
        (0, 0) => {
            let q = hint.unwrap_or(Quantity::Angle);
            if !recording.setpoints.is_empty() {
                warnings.push(
                    "no set point carries a target (target_angle_rad / target_torque_nm): no segments"
                        .into(),
                );
            }
            (q, "nothing to go by (no set point carries a target)".into())
        }
        (_, 0) => (
            Quantity::Angle,
            "the set points carry target_angle_rad".into(),
        ),
        (0, _) => (
            Quantity::Torque,
            "the set points carry target_torque_nm".into(),
        ),
        _ => (
            Quantity::Torque,
            format!(
                "the set points carry both targets ({n_angle} angle, {n_torque} torque): a torque session also tracks an angle; pass --mode angle for the other"
            ),
        ),
    }
}

// ---------------------------------------------------------------- signals

/// `(t_s, value in SI)`, finite, sorted by time.
type Samples = Vec<(f64, f64)>;

fn sorted(mut v: Samples) -> Samples {
    v.sort_by(|a, b| a.0.total_cmp(&b.0));
    v
}

/// The measured signal of `quantity` in a recording: `(t_s, value in SI)`
/// (the transducer's torque, or the shaft encoder's angle), finite,
/// sorted by time: what the report's levels are computed on.
pub fn measured_signal(recording: &Recording, quantity: Quantity) -> Vec<(f64, f64)> {
    measured_series(recording, quantity, &mut Vec::new())
}

fn measured_series(recording: &Recording, mode: Quantity, warnings: &mut Vec<String>) -> Samples {
    let all = recording.telemetry.iter().map(|s| {
        let v = &s.value;
        (
            v.t_s,
            match mode {
                Quantity::Angle => v.shaft_angle_rad,
                Quantity::Torque => v.torque_nm,
            },
        )
    });
    let total = recording.telemetry.len();
    let series: Samples = all
        .filter(|(t, y)| t.is_finite() && y.is_finite())
        .collect();
    if series.len() < total {
        warnings.push(format!(
            "{} telemetry samples with a non-finite time or {} were left out",
            total - series.len(),
            mode.name()
        ));
    }
    sorted(series)
}

/// The true values from `/sim/truth`, matched to session time by `t_s`, or
/// by `device_time_us` through the telemetry when `t_s` is missing.
fn truth_series(
    recording: &Recording,
    mode: Quantity,
    warnings: &mut Vec<String>,
) -> Option<Samples> {
    if recording.sim_truth.is_empty() {
        return None;
    }
    let by_device_time: HashMap<u64, f64> = recording
        .telemetry
        .iter()
        .map(|s| (s.value.device_time_us, s.value.t_s))
        .collect();
    let mut unmatched = 0usize;
    let mut series = Samples::with_capacity(recording.sim_truth.len());
    for s in &recording.sim_truth {
        let v = &s.value;
        let t = if v.t_s.is_finite() {
            Some(v.t_s)
        } else {
            by_device_time.get(&v.device_time_us).copied()
        };
        let y = match mode {
            Quantity::Angle => v.shaft_angle_rad,
            Quantity::Torque => v.transducer_torque_nm,
        };
        match t {
            Some(t) if t.is_finite() && y.is_finite() => series.push((t, y)),
            _ => unmatched += 1,
        }
    }
    if unmatched > 0 {
        warnings.push(format!(
            "{unmatched} /sim/truth samples without a usable time or value were left out"
        ));
    }
    (!series.is_empty()).then(|| sorted(series))
}

// ---------------------------------------------------------------- segments

/// Exact equality on purpose (see the module docs); `-0.0 == 0.0`.
#[allow(clippy::float_cmp)]
fn same_target(a: f64, b: f64) -> bool {
    a == b
}

/// A run of consecutive set points with the same target.
#[derive(Debug, Clone, Copy)]
struct Run {
    first: usize,
    last: usize,
    value: f64,
    /// A set point without a target came between this run and the one before.
    after_gap: bool,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

/// A reported segment and its absolute errors in SI, for the summary.
struct ReportedLevel {
    segment: Segment,
    abs_error_si: f64,
    abs_error_true_si: Option<f64>,
}

fn segments(
    recording: &Recording,
    mode: Quantity,
    options: &ReportOptions,
    measured: &[(f64, f64)],
    truth: Option<&[(f64, f64)]>,
    warnings: &mut Vec<String>,
) -> Vec<ReportedLevel> {
    // Set points by time, each with its target (None: none recorded).
    let mut points: Vec<(f64, Option<f64>)> = recording
        .setpoints
        .iter()
        .filter(|s| s.value.t_s.is_finite())
        .map(|s| {
            let v = &s.value;
            let target = match mode {
                Quantity::Angle => v.target_angle_rad,
                Quantity::Torque => v.target_torque_nm,
            };
            (v.t_s, target.filter(|x| x.is_finite()))
        })
        .collect();
    if points.is_empty() {
        if !measured.is_empty() {
            warnings.push("the recording has telemetry but no set points: no segments".into());
        }
        return Vec::new();
    }
    points.sort_by(|a, b| a.0.total_cmp(&b.0));

    let mut runs: Vec<Run> = Vec::new();
    let mut gap = false;
    for (i, &(_, target)) in points.iter().enumerate() {
        match (target, runs.last_mut()) {
            (None, _) => gap = true,
            (Some(v), Some(run)) if !gap && run.last + 1 == i && same_target(run.value, v) => {
                run.last = i;
            }
            (Some(v), _) => {
                runs.push(Run {
                    first: i,
                    last: i,
                    value: v,
                    after_gap: gap,
                });
                gap = false;
            }
        }
    }
    let period_s = median(points.windows(2).map(|w| w[1].0 - w[0].0).collect()).unwrap_or(0.0);
    let last_t = points[points.len() - 1].0;
    let end_of = |run: &Run| -> (f64, bool) {
        match points.get(run.last + 1) {
            Some(&(t, _)) => (t, false),
            None => (last_t + period_s, true),
        }
    };

    let mut out = Vec::new();
    // The previous held level: (value, index of its last set point).
    let mut origin: Option<(f64, usize)> = None;
    for (k, run) in runs.iter().enumerate() {
        if run.after_gap {
            origin = None;
        }
        let start_s = points[run.first].0;
        let (end_s, ends_with_recording) = end_of(run);
        let duration_s = end_s - start_s;
        let held = duration_s >= options.min_segment_s - BOUNDARY_TOLERANCE_S;
        let is_first = k == 0 && run.first == 0;
        if held {
            match segment(
                out.len() + 1,
                mode,
                options,
                run.value,
                (start_s, end_s, ends_with_recording),
                origin
                    .filter(|(v, _)| !same_target(*v, run.value))
                    .map(|(v, last)| (v, points[last + 1].0)),
                measured,
                truth,
            ) {
                Ok(s) => out.push(s),
                Err(e) => warnings.push(format!(
                    "the segment at {start_s:.3}–{end_s:.3} s (target {:.4} {}) was left out: {e}",
                    to_unit(mode, run.value),
                    unit(mode)
                )),
            }
        }
        if held || is_first {
            origin = Some((run.value, run.last));
        }
    }
    if let Some(last) = out.last().map(|l| &l.segment)
        && last.ends_with_recording
        && recording.status.stopped_early.is_some()
    {
        warnings.push(format!(
            "segment {} ends where the truncated recording ends: its hold window is the last {:.3} s that were saved",
            last.index, last.hold.length_s
        ));
    }
    out
}

#[allow(clippy::too_many_arguments)]
fn segment(
    index: usize,
    mode: Quantity,
    options: &ReportOptions,
    target: f64,
    (start_s, end_s, ends_with_recording): (f64, f64, bool),
    step: Option<(f64, f64)>,
    measured: &[(f64, f64)],
    truth: Option<&[(f64, f64)]>,
) -> Result<ReportedLevel, MetricsError> {
    let level = Level {
        target,
        span: Span::new(start_s, end_s),
        step: step.map(|(from, start_s)| Step { from, start_s }),
    };
    let how = LevelOptions {
        hold_s: options.hold_s,
        settling_band: options.settling_band,
    };
    let measured = Series::new(mode, measured);
    let truth = truth.map(|tr| Series::new(mode, tr));
    let m = metrics::hold_figures(measured, &level, &how)?;
    let t = truth.and_then(|tr| metrics::hold_figures(tr, &level, &how).ok());
    let step_m = metrics::step_figures(measured, &level, &how).ok().flatten();
    let step_t = truth.and_then(|tr| metrics::step_figures(tr, &level, &how).ok().flatten());
    let o = |v: f64| to_unit(mode, v);
    let segment = Segment {
        index,
        target: o(target),
        unit: unit(mode),
        start_s,
        end_s,
        ends_with_recording,
        samples: m.level_samples,
        hold: HoldWindow {
            start_s: m.window.span.start_s,
            end_s: m.window.span.end_s,
            length_s: m.window.length_s,
            rule: m.window.rule.to_string(),
            samples: m.hold_samples,
        },
        mean_measured: o(m.mean),
        abs_error: o(m.abs_error),
        rms_error: o(m.rms_error),
        mean_true: t.as_ref().map(|t| o(t.mean)),
        abs_error_true: t.as_ref().map(|t| o(t.abs_error)),
        rms_error_true: t.as_ref().map(|t| o(t.rms_error)),
        step_from: step.map(|(from, _)| o(from)),
        step_start_s: step.map(|(_, t0)| t0),
        settling_time_s: step_m.and_then(|s| s.settling_time_s),
        overshoot: step_m.map(|s| o(s.overshoot)),
        overshoot_pct: step_m.map(|s| s.overshoot_pct),
        rise_time_s: step_m.and_then(|s| s.rise_time_s),
        settling_time_true_s: step_t.and_then(|s| s.settling_time_s),
        overshoot_true: step_t.map(|s| o(s.overshoot)),
        overshoot_true_pct: step_t.map(|s| s.overshoot_pct),
        rise_time_true_s: step_t.and_then(|s| s.rise_time_s),
    };
    Ok(ReportedLevel {
        segment,
        abs_error_si: m.abs_error,
        abs_error_true_si: t.map(|t| t.abs_error),
    })
}

// ---------------------------------------------------------------- link, recorder, telemetry

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn link_figures(l: &LinkStats) -> LinkFigures {
    LinkFigures {
        t_s: finite(l.t_s),
        frames_rx_per_s: finite(l.frames_rx_per_s),
        frames_tx_per_s: finite(l.frames_tx_per_s),
        bytes_rx: l.bytes_rx,
        bytes_tx: l.bytes_tx,
        crc_errors: l.crc_errors,
        cobs_errors: l.cobs_errors,
        other_errors: l.other_errors,
        seq_gaps: l.seq_gaps,
        rtt_ms_p50: finite(l.rtt_ms_p50),
        rtt_ms_p99: finite(l.rtt_ms_p99),
        control_step_us_p50: finite(l.control_step_us_p50),
        control_step_us_p99: finite(l.control_step_us_p99),
        period_jitter_us: finite(l.period_jitter_us),
        dropped_records: l.dropped_records,
    }
}

fn link_report(link: &[loadrig_record::Stamped<LinkStats>]) -> LinkReport {
    let all: Vec<LinkFigures> = link.iter().map(|l| link_figures(&l.value)).collect();
    let pick = |a: Option<f64>, b: Option<f64>, f: fn(f64, f64) -> f64| match (a, b) {
        (Some(a), Some(b)) => Some(f(a, b)),
        (a, b) => a.or(b),
    };
    let worst = all.iter().cloned().reduce(|w, l| LinkFigures {
        t_s: None,
        frames_rx_per_s: pick(w.frames_rx_per_s, l.frames_rx_per_s, f64::min),
        frames_tx_per_s: pick(w.frames_tx_per_s, l.frames_tx_per_s, f64::min),
        bytes_rx: w.bytes_rx.max(l.bytes_rx),
        bytes_tx: w.bytes_tx.max(l.bytes_tx),
        crc_errors: w.crc_errors.max(l.crc_errors),
        cobs_errors: w.cobs_errors.max(l.cobs_errors),
        other_errors: w.other_errors.max(l.other_errors),
        seq_gaps: w.seq_gaps.max(l.seq_gaps),
        rtt_ms_p50: pick(w.rtt_ms_p50, l.rtt_ms_p50, f64::max),
        rtt_ms_p99: pick(w.rtt_ms_p99, l.rtt_ms_p99, f64::max),
        control_step_us_p50: pick(w.control_step_us_p50, l.control_step_us_p50, f64::max),
        control_step_us_p99: pick(w.control_step_us_p99, l.control_step_us_p99, f64::max),
        period_jitter_us: pick(w.period_jitter_us, l.period_jitter_us, f64::max),
        dropped_records: w.dropped_records.max(l.dropped_records),
    });
    LinkReport {
        records: all.len(),
        worst: worst.map(|mut w| {
            w.t_s = None;
            w
        }),
        last: all.last().cloned(),
    }
}

fn recorder_report(recording: &Recording) -> RecorderReport {
    let last = recording.recorder.last().map(|s| &s.value);
    RecorderReport {
        summary_present: recording.status.summary_present,
        stopped_early: recording.status.stopped_early.clone(),
        complete: recording.is_complete(),
        stats_records: recording.recorder.len(),
        final_stats: last.is_some_and(|s| s.is_final),
        messages_written: last.map(|s| s.messages_written),
        dropped_records: recording.dropped_records(),
        queue_capacity: last.map(|s| s.queue_capacity),
        file_bytes: last.map(|s| s.file_bytes),
        undecodable_messages: recording.status.undecodable_messages,
        unknown_messages: recording.status.unknown_messages,
        message_counts: recording.message_counts(),
    }
}

/// `telemetry_rate_hz` anywhere in the device's handshake JSON.
fn handshake_rate_hz(recording: &Recording) -> Option<f64> {
    fn find(v: &serde_json::Value) -> Option<f64> {
        match v {
            serde_json::Value::Object(m) => m
                .get("telemetry_rate_hz")
                .and_then(serde_json::Value::as_f64)
                .or_else(|| m.values().find_map(find)),
            serde_json::Value::Array(a) => a.iter().find_map(find),
            _ => None,
        }
    }
    let text = recording
        .metadata
        .get(loadrig_record::metadata_names::DEVICE)?
        .get("handshake")?;
    let v: serde_json::Value = serde_json::from_str(text).ok()?;
    find(&v).filter(|r| r.is_finite() && *r > 0.0)
}

fn telemetry_report(recording: &Recording, warnings: &mut Vec<String>) -> TelemetryReport {
    let mut times: Vec<f64> = recording
        .telemetry
        .iter()
        .map(|s| s.value.t_s)
        .filter(|t| t.is_finite())
        .collect();
    times.sort_by(f64::total_cmp);
    let count = recording.telemetry.len();
    let duration_s = match (times.first(), times.last()) {
        (Some(a), Some(b)) => b - a,
        _ => 0.0,
    };
    let rate_hz = if duration_s > 0.0 {
        (times.len() - 1) as f64 / duration_s
    } else {
        0.0
    };
    let (nominal_rate_hz, nominal_rate_source) = match handshake_rate_hz(recording) {
        Some(r) => (Some(r), Some("the device's handshake".to_string())),
        None => {
            match median(times.windows(2).map(|w| w[1] - w[0]).collect()).filter(|p| *p > 0.0) {
                Some(p) => (
                    Some(1.0 / p),
                    Some("the median telemetry period".to_string()),
                ),
                None => (None, None),
            }
        }
    };
    let expected_count = nominal_rate_hz
        .filter(|_| count > 0)
        .map(|r| (duration_s * r).round() as u64 + 1);
    let missing_count = expected_count.map(|e| e as i64 - count as i64);

    let (mut seq_gaps, mut seq_resets) = (0u64, 0u64);
    for w in recording.telemetry.windows(2) {
        let d = w[1].value.seq.wrapping_sub(w[0].value.seq);
        if d > u32::MAX / 2 {
            seq_resets += 1;
        } else {
            seq_gaps += u64::from(d.saturating_sub(1));
        }
    }
    let device_duration_s = match (recording.telemetry.first(), recording.telemetry.last()) {
        (Some(a), Some(b)) if seq_resets == 0 && count > 1 => Some(
            b.value
                .device_time_us
                .saturating_sub(a.value.device_time_us) as f64
                * 1e-6,
        ),
        _ => None,
    };
    let fault_samples = recording
        .telemetry
        .iter()
        .filter(|s| s.value.faults != 0)
        .count();
    let (device_holding_s, device_holding) = holding_episodes(recording);
    let device_holding_episodes = device_holding.len();
    if device_holding_episodes > 0 {
        warnings.push(format!(
            "the device held the drive on its own {device_holding_episodes} times ({device_holding_s:.3} s in all): its set points were late (SETPOINT_STALE)"
        ));
    }
    if count == 0 {
        warnings.push("the recording holds no telemetry".into());
    } else if let Some(m) = missing_count.filter(|&m| m > 0) {
        let rate = nominal_rate_hz.unwrap_or(0.0);
        let device_note = match device_duration_s {
            Some(d) if d < duration_s - 1.5 / rate.max(1e-9) => format!(
                "; the device's clock covers only {d:.3} s of them: it ran slow against the station's"
            ),
            _ => String::new(),
        };
        warnings.push(format!(
            "{m} telemetry samples fewer than {duration_s:.3} s × {rate:.1} Hz promise ({seq_gaps} missing by sequence number{device_note})"
        ));
    } else if seq_gaps > 0 {
        warnings.push(format!(
            "{seq_gaps} telemetry samples missing by sequence number"
        ));
    }
    if fault_samples > 0 {
        warnings.push(format!(
            "{fault_samples} telemetry samples report fault bits"
        ));
    }
    TelemetryReport {
        count,
        duration_s,
        device_duration_s,
        rate_hz,
        nominal_rate_hz,
        nominal_rate_source,
        expected_count,
        missing_count,
        seq_gaps,
        seq_resets,
        fault_samples,
        device_holding_episodes,
        device_holding_s,
        device_holding,
    }
}

/// Looked back over for the station's set points before an episode, s.
const HOST_GAP_WINDOW_S: f64 = 0.020;

/// The longest interval between the sorted times `sorted` in the
/// [`HOST_GAP_WINDOW_S`] before `t` (the window's start and `t` count as
/// edges).
fn longest_gap_before(sorted: &[f64], t: f64) -> f64 {
    let t0 = t - HOST_GAP_WINDOW_S;
    let (a, b) = (
        sorted.partition_point(|&x| x < t0),
        sorted.partition_point(|&x| x <= t),
    );
    let mut edges = vec![t0];
    edges.extend_from_slice(&sorted[a..b]);
    edges.push(t);
    edges.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max)
}

/// The `SETPOINT_STALE` episodes in the telemetry: their total length, s,
/// and each with the silences before it.
fn holding_episodes(recording: &Recording) -> (f64, Vec<HoldingEpisode>) {
    use loadrig_proto::status::SETPOINT_STALE;
    let (mut starts, mut total_s, mut since) = (Vec::new(), 0.0f64, None::<f64>);
    let mut last_t = f64::NAN;
    // Received times, and the device's clock mapped onto session time by
    // the first frame (the same frame in both).
    let (mut received, mut device) = (Vec::new(), Vec::new());
    let mut clock_origin = None::<(u64, f64)>;
    for s in &recording.telemetry {
        let (t, holding) = (s.value.t_s, s.value.status & SETPOINT_STALE != 0);
        if !t.is_finite() {
            continue;
        }
        received.push(t);
        let (us0, t0) = *clock_origin.get_or_insert((s.value.device_time_us, t));
        device.push(t0 + (s.value.device_time_us.wrapping_sub(us0)) as f64 * 1e-6);
        match (holding, since) {
            (true, None) => {
                starts.push(t);
                since = Some(t);
            }
            (false, Some(t0)) => {
                total_s += (t - t0).max(0.0);
                since = None;
            }
            _ => {}
        }
        last_t = t;
    }
    if let Some(t0) = since {
        total_s += (last_t - t0).max(0.0);
    }
    let mut sent: Vec<f64> = recording
        .setpoints
        .iter()
        .map(|s| s.value.t_s)
        .filter(|t| t.is_finite())
        .collect();
    sent.sort_by(f64::total_cmp);
    received.sort_by(f64::total_cmp);
    // The device's clock of the frames received up to each episode.
    let episodes = starts
        .iter()
        .map(|&t| {
            let n = received.partition_point(|&x| x <= t);
            let mut clock: Vec<f64> = device[..n.min(device.len())].to_vec();
            clock.sort_by(f64::total_cmp);
            // On the device's clock, the window ends at the episode's frame.
            let end = clock.last().copied().unwrap_or(t);
            HoldingEpisode {
                start_s: t,
                setpoint_gap_s: longest_gap_before(&sent, t),
                telemetry_gap_s: longest_gap_before(&received, t),
                device_clock_gap_s: longest_gap_before(&clock, end),
            }
        })
        .collect();
    (total_s, episodes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use loadrig_record::{Stamped, TelemetrySample};

    #[test]
    fn holding_episodes_are_counted_from_the_status_bit_with_their_length() {
        let stale = loadrig_proto::status::SETPOINT_STALE;
        let mut rec = Recording::default();
        // 1 kHz; stale from 0.100 to 0.150 s, and from 0.300 s to the end (0.399 s).
        for ms in 0..400u32 {
            let holding = (100..150).contains(&ms) || ms >= 300;
            rec.telemetry.push(Stamped {
                log_time_ns: u64::from(ms) * 1_000_000,
                value: TelemetrySample {
                    t_s: f64::from(ms) * 1e-3,
                    // The device's clock runs 1 s ahead, with one 6 ms
                    // stall before the first episode.
                    device_time_us: 1_000_000
                        + u64::from(ms) * 1000
                        + if ms >= 95 { 6000 } else { 0 },
                    status: if holding { stale | 1 } else { 1 },
                    ..TelemetrySample::default()
                },
            });
        }
        // Set points sent every 1 ms, but none from 0.292 s to the second episode.
        for ms in (0..400u32).filter(|ms| !(292..300).contains(ms)) {
            rec.setpoints.push(Stamped {
                log_time_ns: u64::from(ms) * 1_000_000,
                value: loadrig_record::SetPointSample {
                    t_s: f64::from(ms) * 1e-3 - 0.0005,
                    ..Default::default()
                },
            });
        }
        let (s, e) = holding_episodes(&rec);
        assert_eq!(e.len(), 2);
        assert!((s - (0.050 + 0.099)).abs() < 1e-9, "{s}");
        // On time before the first (1 ms apart); before the second, none
        // from 0.2905 s (sent for 291 ms) to 0.2995 s (for 300 ms): 9 ms.
        assert!((e[0].setpoint_gap_s - 0.001).abs() < 1e-9, "{e:?}");
        assert!((e[1].setpoint_gap_s - 0.009).abs() < 1e-9, "{e:?}");
        // Telemetry received every 1 ms; the device's clock jumped 7 ms
        // before the first episode and ran evenly before the second.
        assert!((e[1].telemetry_gap_s - 0.001).abs() < 1e-9, "{e:?}");
        assert!((e[0].device_clock_gap_s - 0.007).abs() < 1e-9, "{e:?}");
        assert!((e[1].device_clock_gap_s - 0.001).abs() < 1e-9, "{e:?}");
        let mut warnings = Vec::new();
        let t = telemetry_report(&rec, &mut warnings);
        assert_eq!(t.device_holding_episodes, 2);
        assert!(
            warnings
                .iter()
                .any(|w| w.contains("held the drive on its own 2 times")),
            "{warnings:?}"
        );
    }
}
