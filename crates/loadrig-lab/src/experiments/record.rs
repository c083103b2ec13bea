//! A lockstep [`Trace`] written as a session recording, in the format the
//! live session writes (`loadrig-record`), so that `loadrig report`, MCAP
//! viewers and the review view read simulated runs like real ones. What each
//! record holds: `docs/report.md`, "Recordings of lockstep runs".

use std::path::Path;

use loadrig_control::DriveCommand;
use loadrig_record::{
    Event, LinkStats, RecordError, Recorder, RecorderHandle, RecorderOptions, RecordingSummary,
    SessionMetadata, SetPointSample, SimTruth, TelemetrySample,
};

use super::harness::{Sample, Trace};

/// Writes `trace` to a new recording at `path` whose session mode is
/// `mode` (e.g. "torque-arc"), with the recorder's default options.
pub fn record_trace(
    trace: &Trace,
    path: &Path,
    mode: &str,
) -> Result<RecordingSummary, RecordError> {
    let mut metadata = SessionMetadata::new(mode);
    metadata.software_version =
        concat!("loadrig ", env!("CARGO_PKG_VERSION"), " (lockstep)").into();
    record_trace_with(trace, path, metadata, RecorderOptions::default())
}

/// [`record_trace`] with the session metadata and recorder options given.
pub fn record_trace_with(
    trace: &Trace,
    path: &Path,
    metadata: SessionMetadata,
    options: RecorderOptions,
) -> Result<RecordingSummary, RecordError> {
    let rec = Recorder::create(path, options, metadata)?;
    write_trace(&rec, trace)?;
    rec.finish()
}

/// The `/telemetry` record of one sample (the live session's conversion).
pub fn telemetry_sample(s: &Sample) -> TelemetrySample {
    loadrig_session::records::telemetry(s.t_s, &s.telemetry)
}

/// The `/setpoint` record of one sample (`seq` numbers the run's set points).
pub fn setpoint_sample(s: &Sample, seq: u32) -> SetPointSample {
    let mut out = SetPointSample {
        t_s: s.t_s,
        seq,
        ..SetPointSample::default()
    };
    match s.internals.command {
        DriveCommand::Torque { torque_nm } => {
            out.kind = "torque".into();
            out.torque_nm = Some(torque_nm);
        }
        DriveCommand::Position {
            angle_rad,
            velocity_rad_s,
            accel_rad_s2,
            torque_ff_nm,
        } => {
            out.kind = "position".into();
            out.angle_rad = Some(angle_rad);
            out.velocity_rad_s = Some(velocity_rad_s);
            out.accel_rad_s2 = Some(accel_rad_s2);
            out.torque_nm = Some(torque_ff_nm);
        }
    }
    loadrig_session::records::with_target(&mut out, &s.target);
    out
}

/// The `/sim/truth` record of one sample (the live session's conversion).
pub fn truth_sample(s: &Sample) -> SimTruth {
    crate::builtin::truth_record(s.t_s, s.telemetry.time_us, &s.truth)
}

fn write_trace(rec: &RecorderHandle, trace: &Trace) -> Result<(), RecordError> {
    let Some(first) = trace.samples.first() else {
        return Ok(());
    };
    rec.record_blocking(Event {
        t_s: first.t_s,
        kind: "connect".into(),
        detail: "lockstep simulated rig".into(),
    })?;
    rec.record_blocking(Event {
        t_s: first.t_s,
        kind: "arm".into(),
        detail: "drive enabled".into(),
    })?;
    // Link figures over each second of run time.
    let mut period_start_s = first.t_s;
    let mut in_period = 0u64;
    let mut periods_us: Vec<f64> = Vec::new();
    let mut seq_gaps = 0u64;
    let mut prev: Option<&Sample> = None;
    for (i, s) in trace.samples.iter().enumerate() {
        if let Some(p) = prev {
            let d = s.telemetry.seq.wrapping_sub(p.telemetry.seq);
            seq_gaps += u64::from(d.saturating_sub(1));
            periods_us.push(s.telemetry.time_us.saturating_sub(p.telemetry.time_us) as f64);
        }
        prev = Some(s);
        rec.record_blocking(telemetry_sample(s))?;
        rec.record_blocking(setpoint_sample(s, (i as u32).wrapping_add(1)))?;
        rec.record_blocking(truth_sample(s))?;
        in_period += 1;
        let elapsed_s = s.t_s - period_start_s;
        if elapsed_s >= 1.0 - 1e-9 {
            rec.record_blocking(link_stats(
                s.t_s,
                in_period as f64 / elapsed_s.max(1e-9),
                seq_gaps,
                &periods_us,
                rec.dropped(),
            ))?;
            period_start_s = s.t_s;
            in_period = 0;
            periods_us.clear();
        }
    }
    let last = prev.map_or(first.t_s, |s| s.t_s);
    if in_period > 1 {
        let elapsed_s = last - period_start_s;
        rec.record_blocking(link_stats(
            last,
            in_period as f64 / elapsed_s.max(1e-3),
            seq_gaps,
            &periods_us,
            rec.dropped(),
        ))?;
    }
    if !trace.rejects.is_empty() {
        rec.record_blocking(Event {
            t_s: last,
            kind: "note".into(),
            detail: format!(
                "the device refused {} commands during the run: {:?}",
                trace.rejects.len(),
                trace.rejects
            ),
        })?;
    }
    rec.record_blocking(Event {
        t_s: last,
        kind: "disarm".into(),
        detail: "drive disabled at the end of the run".into(),
    })?;
    Ok(())
}

fn link_stats(
    t_s: f64,
    rate_per_s: f64,
    seq_gaps: u64,
    periods_us: &[f64],
    dropped_records: u64,
) -> LinkStats {
    let n = periods_us.len().max(1) as f64;
    let mean = periods_us.iter().sum::<f64>() / n;
    let var = periods_us
        .iter()
        .map(|p| (p - mean) * (p - mean))
        .sum::<f64>()
        / n;
    LinkStats {
        t_s,
        frames_rx_per_s: rate_per_s,
        frames_tx_per_s: rate_per_s,
        bytes_rx: 0,
        bytes_tx: 0,
        crc_errors: 0,
        cobs_errors: 0,
        other_errors: 0,
        seq_gaps,
        rtt_ms_p50: f64::NAN,
        rtt_ms_p99: f64::NAN,
        control_step_us_p50: f64::NAN,
        control_step_us_p99: f64::NAN,
        period_jitter_us: var.sqrt(),
        dropped_records,
    }
}
