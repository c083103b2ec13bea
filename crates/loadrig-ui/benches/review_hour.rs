//! Review's open time and memory for a one-hour recording.
//!
//!     cargo bench -p loadrig-ui --bench review_hour
//!
//! Writes a one-hour session through the real recorder (default options:
//! zstd chunks, 1 s flushes) unless the file exists: per millisecond a
//! `/telemetry`, `/setpoint`, `/arc`, `/observer` and `/sim/truth` record
//! and two `/sim/can` frames each way (2 kHz MIT commands and replies), a
//! `/link` record per second: the channels and rates of a simulated
//! torque-loading session. Then, each in a fresh process so that the peak
//! memory is its own: review's open (`LoadedRecording::open`, on the
//! overview), and every sample of a 60 s range (what a zoom reads).
//!
//! `LOADRIG_HOUR_FILE` names the file (default: `loadrig-hour.mcap` in the
//! system's temporary folder; kept for the next run); `LOADRIG_HOUR_WHOLE=1`
//! also measures the whole-file read that review used before (minutes, and
//! gigabytes of memory). Goal: open under 2 s.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use loadrig_record::{
    ArcInternals, LinkStats, ObserverState, Recorder, RecorderOptions, SessionMetadata,
    SetPointSample, SimCan, SimTruth, TelemetrySample,
};
use loadrig_ui::review::{self, LoadedRecording};

const SECONDS: u32 = 3600;

/// A small deterministic noise source (xorshift), so that the JSON holds
/// full-precision numbers as the real recordings do.
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }
}

fn generate(path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let started = Instant::now();
    let mut meta = SessionMetadata::new("torque-arc");
    meta.software_version = "loadrig (review_hour bench)".into();
    let options = RecorderOptions {
        // Generated faster than real time: wait for the writer, drop nothing.
        queue_capacity: 65_536,
        ..RecorderOptions::default()
    };
    let rec = Recorder::create(path, options, meta)?;
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15);
    for ms in 0..SECONDS * 1000 {
        let t = f64::from(ms) * 1e-3;
        // The paper's staircase: 0-10-0 N·m in 2.5 N·m steps, 2 s each.
        let step = ((t / 2.0) as u32) % 8;
        let target = 2.5 * f64::from(if step <= 4 { step } else { 8 - step });
        let torque = target + 0.05 * noise.next();
        let shaft = 0.001 * noise.next();
        let motor = torque / 1500.0 + 0.002 * noise.next();
        rec.record_blocking(TelemetrySample {
            t_s: t,
            device_time_us: 1_000_000 + u64::from(ms) * 1000,
            seq: ms,
            motor_angle_rad: motor,
            shaft_angle_rad: shaft,
            motor_velocity_rad_s: 0.3 * noise.next(),
            shaft_velocity_rad_s: 0.01 * noise.next(),
            torque_nm: torque,
            current_a: torque / 6.0 / 0.8 + 0.01 * noise.next(),
            state: "Enabled".into(),
            state_code: 1,
            mode: "Position".into(),
            mode_code: 2,
            faults: 0,
            status: 0,
            last_setpoint_seq: ms.saturating_sub(1),
        })?;
        rec.record_blocking(SetPointSample {
            t_s: t + 2e-4,
            seq: ms,
            kind: "position".into(),
            torque_nm: None,
            angle_rad: Some(motor + 1e-4 * noise.next()),
            velocity_rad_s: Some(0.1 * noise.next()),
            accel_rad_s2: Some(noise.next()),
            target_angle_rad: None,
            target_torque_nm: Some(target),
        })?;
        rec.record_blocking(ArcInternals {
            t_s: t,
            theta1_hat_nm_per_rad: 1500.0 + 10.0 * noise.next(),
            theta2_hat_nm: 0.2 * noise.next(),
            e1_nm_s: 0.01 * noise.next(),
            torque_nm: torque,
            torque_target_nm: target,
            torque_error_nm: target - torque,
            q_ca_rad: target / 1500.0,
            q_cs_rad: 1e-4 * noise.next(),
            q_csn_rad: 1e-5 * noise.next(),
            h_nm: 0.7,
            feedback_gain_rad_per_nm_s: 0.35,
            q_c_rad: motor,
            saturated: false,
        })?;
        rec.record_blocking(ObserverState {
            t_s: t,
            zeta1_rad: motor + 1e-5 * noise.next(),
            zeta2_rad_s: 0.1 * noise.next(),
            zeta3_rad_s2: noise.next(),
            input_rad: motor,
        })?;
        rec.record_blocking(SimTruth {
            t_s: t,
            device_time_us: 1_000_000 + u64::from(ms) * 1000,
            shaft_angle_rad: shaft,
            motor_angle_rad: motor,
            shaft_velocity_rad_s: 0.01 * noise.next(),
            motor_velocity_rad_s: 0.3 * noise.next(),
            transducer_torque_nm: torque,
            current_a: torque / 4.8,
            clutch_torque_nm: -torque,
        })?;
        for k in 0..2 {
            let at = t + f64::from(k) * 5e-4;
            let word = (noise.next().to_bits() >> 8) & 0xffff_ffff_ffff;
            rec.record_blocking(SimCan {
                t_s: at,
                id: 1,
                dir: "to_motor".into(),
                data_hex: format!("{word:012x}7ff0"),
            })?;
            rec.record_blocking(SimCan {
                t_s: at + 2.4e-4,
                id: 1,
                dir: "from_motor".into(),
                data_hex: format!("01{:010x}", word & 0xff_ffff_ffff),
            })?;
        }
        if ms % 1000 == 999 {
            rec.record_blocking(LinkStats {
                t_s: t,
                frames_rx_per_s: 1000.0,
                frames_tx_per_s: 1000.0,
                bytes_rx: u64::from(ms) * 48,
                bytes_tx: u64::from(ms) * 30,
                crc_errors: 0,
                cobs_errors: 0,
                other_errors: 0,
                seq_gaps: 0,
                rtt_ms_p50: 0.8,
                rtt_ms_p99: 2.0,
                control_step_us_p50: 30.0,
                control_step_us_p99: 60.0,
                period_jitter_us: 20.0,
                dropped_records: 0,
            })?;
        }
    }
    let summary = rec.finish()?;
    println!(
        "generated {}: {:.1} MB, {} messages, {} dropped, in {:.0} s",
        path.display(),
        summary.file_size_bytes as f64 / 1e6,
        summary.messages_written,
        summary.dropped_records,
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

/// This process's peak and present resident memory, MiB (Linux).
fn memory_mib() -> (f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find(|l| l.starts_with(name))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (field("VmHWM:"), field("VmRSS:"))
}

/// One measurement, in this (child) process.
fn measure(what: &str, path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let started = Instant::now();
    let line = match what {
        "open" => {
            let loaded = LoadedRecording::open(path)?;
            let s = started.elapsed().as_secs_f64();
            format!(
                "review open: {s:.3} s, {} overview rows, on the overview: {}",
                loaded.history.len(),
                loaded.index.is_some()
            )
        }
        "zoom" => {
            let file = loadrig_record::IndexedRecording::open(path)?;
            let (t0, t1) = (1800.0, 1860.0);
            let bytes = file.range_bytes(t0, t1);
            let detail = review::read_detail(&file, t0, t1);
            let s = started.elapsed().as_secs_f64();
            format!(
                "zoom to 60 s (open + read {:.1} MB of chunks): {s:.3} s, {} samples",
                bytes as f64 / 1e6,
                detail.history.len()
            )
        }
        "whole" => {
            let loaded = LoadedRecording::open_with(path, u64::MAX)?;
            let s = started.elapsed().as_secs_f64();
            format!(
                "whole-file read (as before): {s:.1} s, {} samples",
                loaded.history.len()
            )
        }
        other => return Err(format!("unknown measurement {other}").into()),
    };
    let (peak, now) = memory_mib();
    println!("{line}; peak resident {peak:.0} MiB, resident after {now:.0} MiB");
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--measure") {
        let what = args.get(i + 1).ok_or("--measure needs a name")?;
        let path = args.get(i + 2).ok_or("--measure needs a file")?;
        return measure(what, Path::new(path));
    }
    if args.iter().any(|a| a == "--list") {
        // `cargo bench -- --list`: nothing to list for this harness.
        return Ok(());
    }
    let path = std::env::var_os("LOADRIG_HOUR_FILE")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("loadrig-hour.mcap"));
    if !path.exists() {
        generate(&path)?;
    }
    let size = std::fs::metadata(&path)?.len();
    println!("{}: {:.1} MB", path.display(), size as f64 / 1e6);
    let mut runs = vec!["open", "open", "zoom"];
    if std::env::var_os("LOADRIG_HOUR_WHOLE").is_some_and(|v| v == "1") {
        runs.push("whole");
    }
    let me = std::env::current_exe()?;
    for what in runs {
        let status = Command::new(&me)
            .arg("--measure")
            .arg(what)
            .arg(&path)
            .status()?;
        if !status.success() {
            return Err(format!("the {what} measurement failed ({status})").into());
        }
    }
    Ok(())
}
