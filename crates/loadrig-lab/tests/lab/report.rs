//! `loadrig report`'s library: real closed-loop lockstep runs written as
//! recordings with `experiments::record_trace`, reported on, and checked
//! against what `experiments::paper` computes on the same traces in memory
//! (both through `loadrig_analysis::metrics`).

use std::path::PathBuf;
use std::sync::OnceLock;

use loadrig_analysis::metrics::{Level, LevelOptions, Span, Step};
use loadrig_analysis::report::{Quantity, Report, ReportError, ReportOptions, Segment};
use loadrig_control::Target;
use loadrig_control::metrics::{self, TimeWindow};
use loadrig_lab::experiments::paper::{self, TargetSpec};
use loadrig_lab::experiments::{Trace, record_trace, record_trace_with};
use loadrig_record::{
    Event, Recorder, RecorderOptions, Recording, SessionMetadata, TelemetrySample,
};
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

const STAIR_NM: [f64; 3] = [0.0, 2.5, 5.0];
const STAIR_STEP_S: f64 = 1.5;
const POSITION_TARGET_DEG: f64 = 100.0;

fn tmp(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("loadrig-lab-report");
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    let path = dir.join(format!("{}-{name}", std::process::id()));
    // Recordings never overwrite a file: clear what an earlier run left.
    let _ = std::fs::remove_file(&path);
    path
}

fn run_one(job: paper::Job) -> Trace {
    paper::run_jobs(std::slice::from_ref(&job), 1)
        .pop()
        .expect("one result")
        .unwrap_or_else(|e| panic!("{} failed: {e}", job.describe()))
}

/// The ARC staircase 0 → 2.5 → 5 N·m with the shipped gains, seed 1.
fn staircase() -> &'static Trace {
    static TRACE: OnceLock<Trace> = OnceLock::new();
    TRACE.get_or_init(|| {
        let g = GainSets::shipped().expect("the shipped gains load");
        let spec = TargetSpec::TorqueLevels {
            levels_nm: STAIR_NM.to_vec(),
            step_s: STAIR_STEP_S,
        };
        let run_s = STAIR_STEP_S * STAIR_NM.len() as f64;
        run_one(paper::torque_job(
            &SimConfig::ht04(),
            &g,
            &g.arc,
            1,
            spec,
            run_s,
        ))
    })
}

/// The VS-PID position step 0 → 100° of the paper's Table 2.
fn position_step() -> &'static Trace {
    static TRACE: OnceLock<Trace> = OnceLock::new();
    TRACE.get_or_init(|| {
        let g = GainSets::shipped().expect("the shipped gains load");
        let job = paper::position_jobs(&SimConfig::ht04(), &g.vs_pid)
            .into_iter()
            .next()
            .expect("a 100° job");
        run_one(job)
    })
}

fn close(a: f64, b: f64, tol: f64, what: &str) {
    assert!(
        (a - b).abs() <= tol,
        "{what}: report {a} vs paper {b} (Δ {:e})",
        (a - b).abs()
    );
}

fn close_opt(a: Option<f64>, b: Option<f64>, tol: f64, what: &str) {
    match (a, b) {
        (Some(a), Some(b)) => close(a, b, tol, what),
        (None, None) => {}
        _ => panic!("{what}: report {a:?} vs paper {b:?}"),
    }
}

/// The report's figures of each segment against `paper::level_figures` on
/// the trace in memory, for the same level (`level_of`: a segment's level
/// in SI) and options: the same samples through the one pipeline, so the
/// same numbers bit for bit once put in the report's unit (`unit`).
/// Returns the segments checked.
fn same_figures_in_memory(
    report: &Report,
    trace: &Trace,
    options: &ReportOptions,
    level_of: impl Fn(&Segment) -> Level,
    unit: impl Fn(f64) -> f64,
) -> usize {
    let how = LevelOptions {
        hold_s: options.hold_s,
        settling_band: options.settling_band,
    };
    for s in &report.segments {
        let level = level_of(s);
        let p = paper::level_figures(trace, report.mode, &level, &how).expect("in-memory figures");
        let what = |f: &str| format!("segment {} {f}", s.index);
        let u = |v: Option<f64>| v.map(&unit);
        assert_eq!(s.samples, p.hold.level_samples, "{}", what("samples"));
        assert_eq!(
            s.hold.samples,
            p.hold.hold_samples,
            "{}",
            what("hold samples")
        );
        assert_eq!(
            s.hold.start_s,
            p.hold.window.span.start_s,
            "{}",
            what("hold")
        );
        assert_eq!(
            s.hold.rule,
            p.hold.window.rule.to_string(),
            "{}",
            what("rule")
        );
        assert_eq!(s.mean_measured, unit(p.hold.mean), "{}", what("mean"));
        assert_eq!(s.abs_error, unit(p.hold.abs_error), "{}", what("abs error"));
        assert_eq!(s.rms_error, unit(p.hold.rms_error), "{}", what("RMS"));
        assert_eq!(
            s.mean_true,
            Some(unit(p.hold_true.mean)),
            "{}",
            what("mean true")
        );
        let abs_true = Some(unit(p.hold_true.abs_error));
        assert_eq!(s.abs_error_true, abs_true, "{}", what("true abs error"));
        let rms_true = Some(unit(p.hold_true.rms_error));
        assert_eq!(s.rms_error_true, rms_true, "{}", what("true RMS"));
        let (m, t) = (p.step, p.step_true);
        assert_eq!(s.step_from.is_some(), m.is_some(), "{}", what("step"));
        let settling = m.and_then(|m| m.settling_time_s);
        assert_eq!(s.settling_time_s, settling, "{}", what("settling"));
        assert_eq!(
            s.overshoot,
            u(m.map(|m| m.overshoot)),
            "{}",
            what("overshoot")
        );
        let pct = m.map(|m| m.overshoot_pct);
        assert_eq!(s.overshoot_pct, pct, "{}", what("overshoot %"));
        assert_eq!(
            s.rise_time_s,
            m.and_then(|m| m.rise_time_s),
            "{}",
            what("rise")
        );
        let settling = t.and_then(|t| t.settling_time_s);
        assert_eq!(
            s.settling_time_true_s,
            settling,
            "{}",
            what("true settling")
        );
        let overshoot = u(t.map(|t| t.overshoot));
        assert_eq!(s.overshoot_true, overshoot, "{}", what("true overshoot"));
        let pct = t.map(|t| t.overshoot_pct);
        assert_eq!(s.overshoot_true_pct, pct, "{}", what("true overshoot %"));
        let rise = t.and_then(|t| t.rise_time_s);
        assert_eq!(s.rise_time_true_s, rise, "{}", what("true rise"));
    }
    report.segments.len()
}

/// A torque segment's level: the report's torques are N·m, SI already.
fn torque_level(s: &Segment) -> Level {
    Level {
        target: s.target,
        span: Span::new(s.start_s, s.end_s),
        step: s
            .step_from
            .zip(s.step_start_s)
            .map(|(from, start_s)| Step { from, start_s }),
    }
}

#[test]
fn staircase_segments_and_errors_match_the_paper_metrics() {
    let trace = staircase();
    let path = tmp("staircase.mcap");
    record_trace(trace, &path, "torque-arc").expect("recorded");
    let report = Report::open(&path, &ReportOptions::default()).expect("a report");

    assert_eq!(report.mode, Quantity::Torque);
    assert!(
        report.mode_source.contains("torque-arc"),
        "{}",
        report.mode_source
    );
    assert_eq!(report.unit, "N·m");
    assert!(report.warnings.is_empty(), "{:#?}", report.warnings);
    assert!(report.recorder.complete);
    assert!(report.has_truth);

    // The segments are the levels driven: each starts where the 50 N·m/s
    // ramp reaches it and ends where the next ramp starts, within one
    // sample: which 1 kHz sample is the first off a level depends on how
    // t_s rounds against the level's nominal end (the sample at 1.5 s has
    // t_s = 1.4999999999999998 here, so it still targets 0 N·m).
    let targets: Vec<f64> = report.segments.iter().map(|s| s.target).collect();
    assert_eq!(targets, STAIR_NM);
    for (i, s) in report.segments.iter().enumerate() {
        let from = if i == 0 { 0.0 } else { STAIR_NM[i - 1] };
        let ramp_s = (STAIR_NM[i] - from).abs() / paper::TORQUE_SLEW_NM_PER_S;
        let level_start_s = i as f64 * STAIR_STEP_S;
        close(s.start_s, level_start_s + ramp_s, 1.5e-3, "segment start");
        close(s.end_s, level_start_s + STAIR_STEP_S, 1.5e-3, "segment end");
        assert_eq!(s.hold.rule, "last 0.50 s");
        // 1 kHz telemetry: 500 samples in the 0.5 s window.
        assert_eq!(s.hold.samples, 500, "segment {}", s.index);
    }

    // (1) The in-memory path on the same samples: each of the report's
    // levels given to `paper::level_figures` gives the report's figures, bit
    // for bit.
    let checked = same_figures_in_memory(
        &report,
        trace,
        &ReportOptions::default(),
        torque_level,
        |v| v,
    );
    assert_eq!(checked, STAIR_NM.len());

    // (1b) `paper::torque_hold`, the function `loadrig reproduce` computes
    // Table 4 with, over the report's boundaries: its level starts with the
    // step's ramp, the report's where the ramp ends, but both last at least
    // twice the hold, so the hold windows and the steps are the same and so
    // are the figures.
    for (i, s) in report.segments.iter().enumerate() {
        let from = if i == 0 { 0.0 } else { STAIR_NM[i - 1] };
        let start = s.step_start_s.unwrap_or(s.start_s);
        let p = paper::torque_hold(
            trace,
            1,
            start,
            s.end_s,
            paper::STAIR_HOLD_S,
            from,
            STAIR_NM[i],
        )
        .expect("paper metrics");
        let what = |f: &str| format!("segment {} {f}", s.index);
        assert_eq!(s.mean_measured, p.real_nm, "{}", what("mean"));
        assert_eq!(s.abs_error, p.abs_error_nm, "{}", what("abs error"));
        assert_eq!(s.rms_error, p.rms_error_nm, "{}", what("RMS"));
        let t = s.abs_error_true.expect("true abs error");
        assert_eq!(t, p.abs_error_true_nm, "{}", what("true abs error"));
        let rms_t = s.rms_error_true.expect("true RMS");
        assert_eq!(rms_t, p.rms_error_true_nm, "{}", what("true RMS"));
        if i == 0 {
            // No previous level: no step (the paper's 0 → 0 is settled).
            assert_eq!(s.step_from, None);
            assert_eq!(s.settling_time_s, None);
            assert_eq!(p.settling_time_s, Some(0.0));
            continue;
        }
        assert_eq!(s.step_from, Some(from));
        // The step starts with the ramp, as the paper's does.
        let t0 = s.step_start_s.expect("step start");
        close(t0, i as f64 * STAIR_STEP_S, 1.5e-3, &what("step start"));
        assert_eq!(
            s.settling_time_true_s,
            p.settling_time_s,
            "{}",
            what("true settling")
        );
        assert_eq!(
            s.overshoot_true,
            Some(p.overshoot_true_nm),
            "{}",
            what("true overshoot")
        );
        assert!(s.rise_time_s.is_some() && s.overshoot.is_some());
    }

    // (2) The paper's nominal windows, exactly as `loadrig reproduce` calls
    // it ([i·1.5, (i+1)·1.5) s, hold [end − 0.5, end)): the report ends a
    // level where the set points left it, one sample after the nominal end
    // when that sample's time rounded low and the target still held, so
    // the windows may differ by a sample at each end (of 500) and the
    // errors agree within one transducer ADC code (40 N·m / 4096), not
    // bit for bit.
    const ADC_CODE_NM: f64 = 40.0 / 4096.0;
    let mut paper_abs = Vec::new();
    for (i, s) in report.segments.iter().enumerate() {
        let from = if i == 0 { 0.0 } else { STAIR_NM[i - 1] };
        let start = i as f64 * STAIR_STEP_S;
        let p = paper::torque_hold(
            trace,
            1,
            start,
            start + STAIR_STEP_S,
            paper::STAIR_HOLD_S,
            from,
            STAIR_NM[i],
        )
        .expect("paper metrics");
        let what = |f: &str| format!("segment {} {f}, nominal window", s.index);
        close(s.abs_error, p.abs_error_nm, ADC_CODE_NM, &what("abs error"));
        let t = s.abs_error_true.expect("true");
        close(t, p.abs_error_true_nm, ADC_CODE_NM, &what("true abs error"));
        paper_abs.push(p.abs_error_nm);
    }
    let report_abs: Vec<f64> = report.segments.iter().map(|s| s.abs_error).collect();
    close(
        report.mean_abs_error.expect("mean"),
        metrics::mean(&report_abs).expect("mean"),
        1e-12,
        "mean error",
    );
    let mean = metrics::mean(&paper_abs).expect("mean");
    close(
        report.mean_abs_error.expect("mean"),
        mean,
        ADC_CODE_NM,
        "mean error, nominal windows",
    );
    close(
        report.relative_error_pct.expect("relative"),
        report.mean_abs_error.expect("mean") / 25.0 * 100.0,
        1e-9,
        "relative error",
    );

    // Measured and true errors agree to the sensors' resolution (the
    // transducer through a 12-bit ADC), and both are small with the ARC:
    // within 0.05 N·m on the faithful rig, whose ARC over the motor's PD
    // leaves up to 0.03 N·m on a level (docs/reproduction.md; the previous
    // rig's 0.02 is not met).
    for s in &report.segments {
        let t = s.abs_error_true.expect("true");
        assert!(
            s.abs_error < 0.05 && t < 0.05,
            "segment {}: {} / {t}",
            s.index,
            s.abs_error
        );
        assert!((s.abs_error - t).abs() < 0.02, "segment {}", s.index);
        assert!(s.mean_true.is_some());
    }

    // Link, recorder, telemetry, events.
    assert_eq!(report.telemetry.count, trace.samples.len());
    assert_eq!(report.telemetry.missing_count, Some(0));
    assert_eq!(report.telemetry.seq_gaps, 0);
    close(report.telemetry.rate_hz, 1000.0, 1.0, "telemetry rate");
    assert!(report.link.records >= 4, "{}", report.link.records);
    let last = report.link.last.as_ref().expect("a last /link record");
    assert_eq!(last.rtt_ms_p50, None, "lockstep has no round trip");
    assert!(
        last.frames_rx_per_s
            .is_some_and(|r| (r - 1000.0).abs() < 2.0)
    );
    assert_eq!(report.recorder.dropped_records, Some(0));
    assert!(report.recorder.final_stats);
    let kinds: Vec<&str> = report.events.iter().map(|e| e.kind.as_str()).collect();
    assert_eq!(kinds.first(), Some(&"connect"));
    assert!(
        kinds.contains(&"arm") && kinds.last() == Some(&"disarm"),
        "{kinds:?}"
    );

    // The JSON carries the fields the CLI promises.
    let json = serde_json::to_value(&report).expect("serializes");
    for key in [
        "mode",
        "segments",
        "mean_abs_error",
        "relative_error_pct",
        "link",
        "telemetry",
        "events",
        "warnings",
    ] {
        assert!(json.get(key).is_some(), "no `{key}` in the JSON");
    }
    assert_eq!(json["mode"], "torque");
    let seg = &json["segments"][1];
    for key in [
        "target",
        "unit",
        "start_s",
        "end_s",
        "mean_measured",
        "abs_error",
        "rms_error",
        "abs_error_true",
        "settling_time_s",
        "overshoot",
        "rise_time_s",
    ] {
        assert!(seg.get(key).is_some(), "no `{key}` in a segment");
    }
    let _ = std::fs::remove_file(&path);
}

#[test]
fn position_step_matches_the_paper_metrics() {
    let trace = position_step();
    let path = tmp("position.mcap");
    record_trace(trace, &path, "position-vs-pid").expect("recorded");
    let recording = Recording::open(&path).expect("opens");

    // The paper's Table 2 hold window is the last 1 s of the run.
    let report = Report::from_recording_with(
        &recording,
        &ReportOptions {
            hold_s: paper::POSITION_HOLD_S,
            ..ReportOptions::default()
        },
    )
    .expect("a report");
    assert_eq!(report.mode, Quantity::Angle);
    assert_eq!(report.unit, "deg");
    assert!(report.warnings.is_empty(), "{:#?}", report.warnings);
    // The trajectory starts at 0 at t = 0 (one set point: too short to
    // report) and holds 100° from where the profile ends to the end.
    assert_eq!(report.segments.len(), 1, "{:#?}", report.segments);
    let s = &report.segments[0];
    close(s.target, POSITION_TARGET_DEG, 1e-9, "target");
    close(s.end_s, paper::POSITION_RUN_S, 1.5e-6, "end");
    assert!(s.start_s > 0.2 && s.start_s < 0.6, "start {}", s.start_s);
    assert_eq!(s.hold.samples, 1000);
    assert_eq!(s.step_from, Some(0.0));

    // The paper's window is the span [3, 4) s, the report's [3, end) with
    // end the last set point + one period, 4 s to rounding: with the spans'
    // 1 µs tolerance both hold the run's last 1000 samples, so the figures
    // agree to rounding; were it not so, this says why.
    let in_paper_window = trace
        .samples
        .iter()
        .filter(|x| {
            x.t_s >= paper::POSITION_RUN_S - paper::POSITION_HOLD_S - 1e-6
                && x.t_s < paper::POSITION_RUN_S - 1e-6
        })
        .count();
    assert_eq!(
        in_paper_window, s.hold.samples,
        "the windows hold different samples"
    );
    // And the report's own level, in memory, gives its figures bit for bit
    // (the target in rad as the set points carried it; degrees for display).
    let Some(Target::Angle { angle_rad, .. }) = trace.samples.last().map(|x| x.target) else {
        panic!("a position run tracks an angle");
    };
    let checked = same_figures_in_memory(
        &report,
        trace,
        &ReportOptions {
            hold_s: paper::POSITION_HOLD_S,
            ..ReportOptions::default()
        },
        |s| Level {
            target: angle_rad,
            span: Span::new(s.start_s, s.end_s),
            step: s.step_start_s.map(|start_s| Step { from: 0.0, start_s }),
        },
        f64::to_degrees,
    );
    assert_eq!(checked, 1);
    let p = paper::position_controller(std::slice::from_ref(trace)).expect("paper metrics");
    let p = &p.per_target[0];
    close(s.abs_error, p.abs_error_deg, 1e-9, "abs error (°)");
    close(
        s.abs_error_true.expect("true"),
        p.abs_error_true_deg,
        1e-9,
        "true abs error (°)",
    );
    close(s.rms_error, p.rms_error_deg, 1e-9, "RMS (°)");
    close_opt(s.rise_time_true_s, p.rise_time_s, 1e-9, "true rise time");
    close(
        s.overshoot_true_pct.expect("overshoot"),
        p.overshoot_pct,
        1e-9,
        "true overshoot (%)",
    );
    // The paper measures settling from t = 0, the report from the first set
    // point that left 0 (one 1 ms sample later): the same instant of settling.
    let t0 = s.step_start_s.expect("step start");
    close(t0, 1e-3, 1e-6, "step start");
    close_opt(
        s.settling_time_true_s.map(|v| v + t0),
        p.settling_time_s,
        1e-9,
        "true settling instant",
    );
    close(
        report.mean_abs_error.expect("mean"),
        p.abs_error_deg,
        1e-9,
        "mean",
    );
    close(
        report.relative_error_pct.expect("relative"),
        p.abs_error_deg / 360.0 * 100.0,
        1e-9,
        "relative",
    );

    // The default window (last 0.5 s) is the same metric over [3.5, 4.0) s.
    let default = Report::from_recording(&recording).expect("a report");
    let d = &default.segments[0];
    assert_eq!(d.hold.samples, 500);
    let measured: Vec<(f64, f64)> = trace
        .samples
        .iter()
        .map(|s| (s.t_s, f64::from(s.telemetry.shaft_angle_rad)))
        .collect();
    let e = metrics::steady_state_error(
        &measured,
        POSITION_TARGET_DEG.to_radians(),
        TimeWindow::new(3.5 - 1e-6, 4.0),
    )
    .expect("metric");
    close(
        d.abs_error,
        e.to_degrees(),
        1e-9,
        "abs error over the last 0.5 s",
    );
    // Measured and true agree within a few shaft-encoder counts (0.088°).
    let t = d.abs_error_true.expect("true");
    assert!(
        (d.abs_error - t).abs() < 3.0 * 0.088,
        "{} vs {t}",
        d.abs_error
    );
    let _ = std::fs::remove_file(&path);
}

#[test]
fn truncated_recordings_still_report_with_a_warning() {
    let trace = staircase();
    let path = tmp("staircase-chunked.mcap");
    // Small chunks, as a long live session has: many to cut through.
    record_trace_with(
        trace,
        &path,
        SessionMetadata::new("torque-arc"),
        RecorderOptions {
            chunk_size: 64 * 1024,
            ..RecorderOptions::default()
        },
    )
    .expect("recorded");
    let full = Report::open(&path, &ReportOptions::default()).expect("full report");
    let bytes = std::fs::read(&path).expect("read back");
    // Where the last chunk ends: a cut after it (in the metadata, the
    // overview attachment or the summary) loses no telemetry.
    let data_end = mcap::Summary::read(&bytes[..])
        .expect("summary")
        .expect("present")
        .chunk_indexes
        .iter()
        .map(|c| c.chunk_start_offset + c.chunk_length)
        .max()
        .expect("chunks") as usize;
    let mut with_segments = 0;
    for percent in [1, 5, 10, 20, 35, 50, 65, 80, 90, 95, 99] {
        let cut = tmp(&format!("cut{percent}.mcap"));
        std::fs::write(&cut, &bytes[..bytes.len() * percent / 100]).expect("write the cut file");
        let r = match Report::open(&cut, &ReportOptions::default()) {
            Ok(r) => r,
            // Cut before the first telemetry: nothing to report on.
            Err(e @ ReportError::NoTelemetry { .. }) => {
                let rec =
                    Recording::open(&cut).unwrap_or_else(|e| panic!("cut at {percent}%: {e}"));
                assert!(rec.telemetry.is_empty(), "cut at {percent}%: {e}");
                assert!(
                    e.to_string().contains("cut short"),
                    "cut at {percent}%: {e}"
                );
                let _ = std::fs::remove_file(&cut);
                continue;
            }
            Err(e) => panic!("cut at {percent}%: {e}"),
        };
        assert!(
            r.warnings.iter().any(|w| w.contains("truncated")),
            "cut at {percent}%: {:#?}",
            r.warnings
        );
        assert!(!r.recorder.summary_present && !r.recorder.complete);
        let cut_at = bytes.len() * percent / 100;
        if r.recorder.stopped_early.is_some() && cut_at < data_end {
            assert!(r.telemetry.count < trace.samples.len(), "cut at {percent}%");
        } else {
            assert!(
                r.telemetry.count <= trace.samples.len(),
                "cut at {percent}%"
            );
        }
        // What was saved reports as it did in the full file.
        for (a, b) in r.segments.iter().zip(&full.segments) {
            assert_eq!(a.target, b.target, "cut at {percent}%");
            close(a.start_s, b.start_s, 1e-12, "start of a cut segment");
        }
        if let Some(first) = r.segments.first()
            && r.segments.len() > 1
        {
            close(
                first.abs_error,
                full.segments[0].abs_error,
                1e-12,
                "first segment",
            );
        }
        with_segments += usize::from(!r.segments.is_empty());
        let _ = std::fs::remove_file(&cut);
    }
    let _ = std::fs::remove_file(&path);
    assert!(with_segments >= 5, "{with_segments} cut files had segments");
}

#[test]
fn files_that_are_not_recordings_give_an_error_naming_them() {
    let path = tmp("not-a-recording.mcap");
    std::fs::write(&path, "time,torque\n0,1\n").expect("write");
    let e = Report::open(&path, &ReportOptions::default()).expect_err("not MCAP");
    assert!(matches!(e, ReportError::Read(_)));
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(msg.contains("not an MCAP"), "{msg}");
    let _ = std::fs::remove_file(&path);

    let missing = tmp("missing.mcap");
    let msg = Report::open(&missing, &ReportOptions::default())
        .expect_err("missing")
        .to_string();
    assert!(msg.contains(&missing.display().to_string()), "{msg}");

    let bad = ReportOptions {
        hold_s: 0.0,
        ..ReportOptions::default()
    };
    let path = tmp("empty.mcap");
    let rec = Recorder::create(&path, RecorderOptions::default(), SessionMetadata::new("x"))
        .expect("create");
    rec.finish().expect("finish");
    assert!(matches!(
        Report::open(&path, &bad),
        Err(ReportError::InvalidOptions {
            field: "hold_s",
            ..
        })
    ));
    let _ = std::fs::remove_file(&path);
}

#[test]
fn odd_recordings_report_with_warnings_instead_of_failing() {
    // Telemetry with a hole and a fault, no set points, an e-stop.
    let path = tmp("odd.mcap");
    let rec = Recorder::create(
        &path,
        RecorderOptions::default(),
        SessionMetadata::new("sim"),
    )
    .expect("create");
    for i in (0u32..2000).filter(|i| !(500..600).contains(i)) {
        rec.record_blocking(TelemetrySample {
            t_s: f64::from(i) * 1e-3,
            device_time_us: u64::from(i) * 1000,
            seq: i,
            torque_nm: if i == 7 { f64::NAN } else { 1.0 },
            faults: u16::from(i >= 1990),
            ..TelemetrySample::default()
        })
        .expect("record");
    }
    rec.record_blocking(Event {
        t_s: 1.99,
        kind: "estop".into(),
        detail: "operator".into(),
    })
    .expect("record");
    rec.finish().expect("finish");

    let r = Report::open(
        &path,
        &ReportOptions {
            quantity: Some(Quantity::Torque),
            ..ReportOptions::default()
        },
    )
    .expect("a report");
    assert!(r.segments.is_empty());
    assert_eq!(r.mean_abs_error, None);
    assert_eq!(r.telemetry.seq_gaps, 100);
    assert_eq!(r.telemetry.missing_count, Some(100));
    assert_eq!(r.telemetry.fault_samples, 10);
    let all = r.warnings.join("\n");
    for needle in [
        "no set points",
        "fewer than",
        "fault bits",
        "estop",
        "non-finite",
        "no constant-torque segment",
    ] {
        assert!(
            all.contains(needle),
            "no warning about {needle:?} in\n{all}"
        );
    }
    let _ = std::fs::remove_file(&path);
}

/// The records of an MCAP file after its magic: (opcode, offset, length
/// including opcode and length field), up to the first one cut short.
fn top_level_records(bytes: &[u8]) -> Vec<(u8, usize, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while let Some(head) = bytes.get(at..at + 9) {
        let mut len = [0u8; 8];
        len.copy_from_slice(&head[1..]);
        let total = 9 + usize::try_from(u64::from_le_bytes(len)).expect("small");
        out.push((head[0], at, total));
        at += total;
    }
    out
}

/// A chunk record declaring 2^62 bytes, with a few bytes of body.
fn hostile_chunk() -> Vec<u8> {
    let mut out = vec![0x06];
    out.extend_from_slice(&(1u64 << 62).to_le_bytes());
    out.extend_from_slice(&[0; 40]);
    out
}

#[test]
fn recordings_without_telemetry_are_an_error_naming_the_file_and_the_reason() {
    // Finished cleanly, but only an event in it.
    let path = tmp("no-telemetry.mcap");
    let rec = Recorder::create(
        &path,
        RecorderOptions::default(),
        SessionMetadata::new("sim"),
    )
    .expect("create");
    rec.record_blocking(Event {
        t_s: 0.5,
        kind: "note".into(),
        detail: "no device".into(),
    })
    .expect("record");
    rec.finish().expect("finish");
    let e = Report::open(&path, &ReportOptions::default()).expect_err("no telemetry");
    assert!(matches!(e, ReportError::NoTelemetry { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(msg.contains("no /telemetry messages"), "{msg}");
    // The library's report of the recording itself still works (the UI's review).
    let recording = Recording::open(&path).expect("opens");
    let r = Report::from_recording(&recording).expect("a report");
    assert!(r.warnings.iter().any(|w| w.contains("no telemetry")));
    let _ = std::fs::remove_file(&path);

    // The start of a real recording (its metadata), then a chunk declaring
    // 2^62 bytes instead of the telemetry: the file opens, holds nothing.
    let full = tmp("with-telemetry.mcap");
    let rec = Recorder::create(
        &full,
        RecorderOptions::default(),
        SessionMetadata::new("sim"),
    )
    .expect("create");
    for i in 0..100u32 {
        rec.record_blocking(TelemetrySample {
            t_s: f64::from(i) * 1e-3,
            seq: i,
            ..TelemetrySample::default()
        })
        .expect("record");
    }
    rec.finish().expect("finish");
    let bytes = std::fs::read(&full).expect("read back");
    let records = top_level_records(&bytes);
    // The first chunk with messages: the one message index records follow
    // (the chunk before it holds the schemas and channels).
    let first_messages = records
        .windows(2)
        .find(|w| w[0].0 == 0x06 && w[1].0 == 0x07)
        .map(|w| w[0].1)
        .expect("a chunk of messages");
    let before: Vec<u8> = records
        .iter()
        .take_while(|r| r.1 < first_messages)
        .map(|r| r.0)
        .collect();
    assert!(
        before.contains(&0x06) && before.contains(&0x0C),
        "a chunk of schemas and channels and the metadata come first: {before:?}"
    );
    let path = tmp("hostile-after-metadata.mcap");
    std::fs::write(&path, [&bytes[..first_messages], &hostile_chunk()].concat()).expect("write");
    let e = Report::open(&path, &ReportOptions::default()).expect_err("no telemetry");
    assert!(matches!(e, ReportError::NoTelemetry { .. }), "{e}");
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(
        msg.contains("declares a chunk record of 4611686018427387904 bytes"),
        "{msg}"
    );
    assert!(msg.contains("not a loadrig recording"), "{msg}");
    let _ = std::fs::remove_file(&path);

    // Nothing but the header before the hostile chunk: the reader refuses it.
    let &(_, header_at, header_len) = records.first().expect("a header");
    let path = tmp("hostile.mcap");
    std::fs::write(
        &path,
        [&bytes[..header_at + header_len], &hostile_chunk()].concat(),
    )
    .expect("write");
    let e = Report::open(&path, &ReportOptions::default()).expect_err("hostile");
    assert!(matches!(e, ReportError::Read(_)), "{e}");
    let msg = e.to_string();
    assert!(msg.contains(&path.display().to_string()), "{msg}");
    assert!(msg.contains("corrupt or not a loadrig recording"), "{msg}");
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&full);
}
