//! Round trip host -> simulated rig -> host over a real pty, at 1 kHz and
//! 2 kHz telemetry, as the control loop runs it: the newest telemetry frame
//! is answered at once with one frame (a heartbeat, so that its echo times
//! the round trip; frames that a stall left queued behind a newer one are
//! skipped, as a control loop skips stale data), and every frame lost on
//! the way is counted.
//!
//!     cargo bench -p loadrig-link --bench roundtrip
//!     LOADRIG_BENCH_SECS=60 cargo bench -p loadrig-link --bench roundtrip
//!
//! The measuring thread and the simulated rig's thread take the scheduling
//! the station's threads take (`priority::raise_this_thread`: real-time
//! where allowed; `LOADRIG_NO_REALTIME=1` to compare without).
//!
//! Environment: `LOADRIG_BENCH_SECS` (run length per rate, default 10),
//! `LOADRIG_BENCH_RATES` (comma-separated telemetry rates in Hz, default
//! `1000,2000`). Without cargo bench's `--bench` argument (`cargo test
//! --benches`) it runs half a second per rate as a smoke test.

use std::time::{Duration, Instant};

use loadrig_link::{ConnectOptions, Link, LinkError, SerialTransport, percentile_sorted};
use loadrig_proto::{DeviceMsg, HostMsg};
use loadrig_sim::{SimConfig, start_simulated_pty};

fn main() {
    let benching = std::env::args().any(|a| a == "--bench");
    let secs: f64 = match std::env::var("LOADRIG_BENCH_SECS") {
        Ok(s) => s.parse().unwrap_or_else(|_| {
            eprintln!("LOADRIG_BENCH_SECS={s:?} is not a number of seconds; using 10");
            10.0
        }),
        Err(_) if benching => 10.0,
        Err(_) => 0.5,
    };
    let rates: Vec<u16> = std::env::var("LOADRIG_BENCH_RATES")
        .unwrap_or_else(|_| "1000,2000".into())
        .split(',')
        .filter_map(|r| r.trim().parse().ok())
        .collect();
    let priority = loadrig_link::priority::raise_this_thread();
    println!(
        "round trip over a pty, {secs} s per rate, host thread {priority} ({} cores, load {})",
        std::thread::available_parallelism().map_or(0, |n| n.get()),
        std::fs::read_to_string("/proc/loadavg")
            .ok()
            .and_then(|l| l.split_whitespace().next().map(str::to_string))
            .unwrap_or_else(|| "?".into())
    );
    for rate in rates {
        if let Err(e) = run(rate, Duration::from_secs_f64(secs)) {
            eprintln!("{rate} Hz: {e}");
            std::process::exit(1);
        }
    }
}

fn run(rate_hz: u16, dur: Duration) -> Result<(), LinkError> {
    let mut config = SimConfig::ht04();
    config.device.telemetry_rate_hz = rate_hz;
    config.device.max_telemetry_rate_hz = config.device.max_telemetry_rate_hz.max(rate_hz);
    let sim = start_simulated_pty(config, 1).map_err(|e| LinkError::Simulator {
        detail: e.to_string(),
    })?;
    let transport = SerialTransport::open(&sim.path_str(), 921_600)?;
    let (mut link, reply) = Link::connect(transport, ConnectOptions::default())?;
    assert_eq!(reply.capabilities.telemetry_rate_hz, rate_hz);

    // Settle, then measure.
    let settle = Instant::now() + Duration::from_millis(300);
    while Instant::now() < settle {
        let _ = link.poll();
        link.heartbeat_if_due(Instant::now())?;
    }
    let before = link.stats();
    let mut rtt_ms: Vec<f64> = Vec::with_capacity(dur.as_secs() as usize * 2100 + 1000);
    let mut step_us: Vec<f64> = Vec::with_capacity(rtt_ms.capacity());
    let mut telemetry = 0u64;
    let mut stale = 0u64;
    let mut lost_events = 0u64;
    let mut in_loss = false;
    let mut first_last: Option<(u32, u32)> = None;
    let start = Instant::now();
    while start.elapsed() < dur {
        let polled = link.poll();
        if let Err(LinkError::Lost { .. }) = polled {
            lost_events += u64::from(!in_loss);
            in_loss = true;
        } else {
            in_loss = false;
        }
        match polled {
            Ok(Some(DeviceMsg::Telemetry(t))) => {
                let got = Instant::now();
                telemetry += 1;
                first_last = Some(first_last.map_or((t.seq, t.seq), |(f, _)| (f, t.seq)));
                if link.pending() > 0 {
                    stale += 1;
                    continue;
                }
                let host_time_us = link.host_time_us(Instant::now());
                link.send(HostMsg::Heartbeat { host_time_us })?;
                step_us.push(got.elapsed().as_secs_f64() * 1e6);
            }
            Ok(Some(DeviceMsg::HeartbeatEcho { host_time_us, .. })) => {
                let now_us = link.host_time_us(Instant::now());
                if let Some(d) = now_us.checked_sub(host_time_us) {
                    rtt_ms.push(d as f64 / 1000.0);
                }
            }
            Ok(_) => {}
            Err(LinkError::Lost { .. }) => {}
            Err(e) => return Err(e),
        }
    }
    let wall = start.elapsed().as_secs_f64();
    let s = link.stats();
    drop(link);
    let serve = sim.close().map_err(|e| LinkError::Simulator {
        detail: e.to_string(),
    })?;

    rtt_ms.sort_unstable_by(f64::total_cmp);
    step_us.sort_unstable_by(f64::total_cmp);
    let sent_by_seq = first_last.map_or(0, |(f, l)| u64::from(l.wrapping_sub(f)) + 1);
    let missing = s.telemetry_missing - before.telemetry_missing;
    let jitter = s.telemetry_jitter_host_ms;
    println!("\n== {rate_hz} Hz telemetry, {wall:.1} s");
    println!(
        "telemetry: {telemetry} received ({:.1} Hz), {sent_by_seq} sent by sequence number, {missing} lost; {stale} stale (not answered); decode errors {}; device dropped {} frames (pty full)",
        telemetry as f64 / wall,
        s.decode_errors() - before.decode_errors(),
        serve.frames_dropped
    );
    println!(
        "round trip ms over {} echoes: p50 {:.3}  p90 {:.3}  p99 {:.3}  p99.9 {:.3}  max {:.3}",
        rtt_ms.len(),
        percentile_sorted(&rtt_ms, 0.50),
        percentile_sorted(&rtt_ms, 0.90),
        percentile_sorted(&rtt_ms, 0.99),
        percentile_sorted(&rtt_ms, 0.999),
        rtt_ms.last().copied().unwrap_or(f64::NAN),
    );
    println!(
        "host side of a step (telemetry decoded -> reply written) us: p50 {:.1}  p99 {:.1}  max {:.1}",
        percentile_sorted(&step_us, 0.50),
        percentile_sorted(&step_us, 0.99),
        step_us.last().copied().unwrap_or(f64::NAN),
    );
    if let Some(j) = jitter {
        println!(
            "arrival jitter |dt - period| ms (last {} frames): p50 {:.3}  p99 {:.3}  max {:.3}",
            j.samples, j.p50, j.p99, j.max
        );
    }
    println!(
        "simulator: {} clock slips ({:.1} ms starved in all); link reported lost {lost_events} times (silences past the 50 ms floor)",
        serve.slips,
        serve.slipped_us as f64 / 1000.0
    );
    Ok(())
}
