//! `loadrig relay`: a corrupting relay between a station and a device, for
//! fault injection by hand. The station side is a new pseudo-terminal (its
//! path is the first line of stdout) or `--port`; the device side is `--to`
//! (a serial port) or `--sim` (the simulated rig on its own pty). Both
//! directions go through a seeded `loadrig_link::Corruptor`.

use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use loadrig_link::{
    Corruption, CorruptionCounters, CorruptionHandle, PtyTransport, RelayCounters, SerialTransport,
    Stall, StallBytes, Transport,
};
use loadrig_sim::{SimConfig, start_simulated_pty};

#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("device").required(true).args(["sim", "to"])))]
pub struct RelayArgs {
    /// The device's serial port.
    #[arg(long, value_name = "PATH")]
    pub to: Option<String>,
    /// Relay to the built-in simulated rig (started on its own pty).
    #[arg(long)]
    pub sim: bool,
    /// Serve the station on this serial port (for example one end of a
    /// `socat` pty pair) instead of on a new pseudo-terminal.
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Baud rate of --to and --port.
    #[arg(long, default_value_t = loadrig_session::DEFAULT_BAUD)]
    pub baud: u32,
    /// Probability per byte that one of its bits is inverted.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub flip_rate: f64,
    /// Probability per byte that it is dropped.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub drop_rate: f64,
    /// Probability per byte that it is sent twice.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub dup_rate: f64,
    /// Extra delay of every byte, ms (on top of the relay's own, about 1 ms).
    #[arg(long, value_name = "MS", default_value_t = 0.0)]
    pub delay_ms: f64,
    /// A stall, DURATION_MS@START: nothing passes for DURATION_MS from
    /// START after the relay started (`3s`, `2500ms`; a bare number is
    /// seconds). Repeat for more.
    #[arg(long, value_name = "MS@START")]
    pub stall_ms: Vec<String>,
    /// What becomes of the bytes due during a stall.
    #[arg(long, value_parser = ["dropped", "held"], default_value = "dropped")]
    pub stall_bytes: String,
    /// Which way to corrupt.
    #[arg(long, value_parser = ["both", "to-device", "to-host"], default_value = "both")]
    pub direction: String,
    /// Seed of the corruption: the same seed and the same bytes give the
    /// same damage.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rig description for --sim (default: configs/rig/ht04.toml).
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Noise seed of the simulated rig (--sim).
    #[arg(long, default_value_t = 1)]
    pub sim_seed: u64,
}

/// Ctrl-C presses since the relay started.
static INTERRUPTS: AtomicUsize = AtomicUsize::new(0);

/// How long a write to the station side may wait before its bytes are
/// dropped (the station is not reading: not connected yet, or stalled).
const STATION_WRITE_TIMEOUT: Duration = Duration::from_millis(5);

/// Parse `200@3s` into a stall of 0.2 s starting at 3 s.
fn parse_stall(text: &str) -> anyhow::Result<Stall> {
    let hint = || format!("--stall-ms {text}: write DURATION_MS@START, for example 200@3s");
    let (duration, start) = text.split_once('@').with_context(hint)?;
    let duration_ms: f64 = duration.trim().parse().with_context(hint)?;
    let start = start.trim();
    let start_s = if let Some(ms) = start.strip_suffix("ms") {
        ms.trim().parse::<f64>().with_context(hint)? / 1e3
    } else {
        start
            .strip_suffix('s')
            .unwrap_or(start)
            .trim()
            .parse::<f64>()
            .with_context(hint)?
    };
    Ok(Stall {
        start_s,
        duration_s: duration_ms / 1e3,
    })
}

fn corruption(args: &RelayArgs) -> anyhow::Result<Corruption> {
    let stalls = args
        .stall_ms
        .iter()
        .map(|s| parse_stall(s))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let c = Corruption {
        drop_rate: args.drop_rate,
        flip_rate: args.flip_rate,
        dup_rate: args.dup_rate,
        delay_s: args.delay_ms / 1e3,
        stalls,
        stall_bytes: if args.stall_bytes == "held" {
            StallBytes::Held
        } else {
            StallBytes::Dropped
        },
    };
    c.validate().context("the corruption cannot be applied")?;
    Ok(c)
}

fn counters_line(t_s: f64, k: &RelayCounters, unread: u64) -> String {
    fn way(name: &str, c: &CorruptionCounters) -> String {
        format!(
            "{name}: {} in, {} out, {} flipped, {} dropped, {} duplicated, {} stalled",
            c.bytes_in, c.bytes_out, c.flipped, c.dropped, c.duplicated, c.stalled
        )
    }
    let mut line = format!(
        "t={t_s:.0}s {}; {}",
        way("to device", &k.to_device),
        way("to station", &k.to_host)
    );
    if unread > 0 {
        line.push_str(&format!(
            "; {unread} bytes not taken by the station (not reading)"
        ));
    }
    line
}

pub fn run(args: RelayArgs) -> anyhow::Result<()> {
    let c = corruption(&args)?;
    let (to_device, to_host) = match args.direction.as_str() {
        "to-device" => (c, Corruption::none()),
        "to-host" => (Corruption::none(), c),
        _ => (c.clone(), c),
    };

    // The device side.
    let mut sim = None;
    let (device_path, device_name) = if args.sim {
        let config = match &args.rig {
            Some(path) => SimConfig::load(path)
                .with_context(|| format!("cannot use rig file {}", path.display()))?,
            None => SimConfig::ht04(),
        };
        let pty = start_simulated_pty(config, args.sim_seed)
            .context("cannot start the simulated rig on a pseudo-terminal")?;
        let path = pty.path_str();
        sim = Some(pty);
        (path.clone(), format!("the simulated rig on {path}"))
    } else {
        let path = args.to.clone().unwrap_or_default();
        (path.clone(), path)
    };
    let device = SerialTransport::open(&device_path, args.baud)
        .with_context(|| format!("cannot open the device side {device_name}"))?;

    // The station side.
    let (station, station_path): (Box<dyn Transport>, String) = match &args.port {
        Some(path) => (
            Box::new(
                SerialTransport::open(path, args.baud)
                    .with_context(|| format!("cannot open the station side --port {path}"))?,
            ),
            path.clone(),
        ),
        None => {
            let mut pty = PtyTransport::open().context("cannot serve the station")?;
            pty.set_write_timeout(STATION_WRITE_TIMEOUT);
            let path = pty.path().display().to_string();
            (Box::new(pty), path)
        }
    };

    let handle = CorruptionHandle::new(to_device, to_host, args.seed)
        .context("the corruption cannot be applied")?;
    let mut device = handle.wrap(device);
    let mut station = station;
    let mut out = std::io::stdout().lock();
    writeln!(out, "{station_path}")?;
    out.flush()?;
    eprintln!(
        "relaying {station_path} (station side) <-> {device_name} (device side), seed {}; \
         open {station_path} as the station's port; Ctrl-C to stop",
        args.seed
    );
    if let Err(e) = ctrlc::set_handler(|| {
        if INTERRUPTS.fetch_add(1, Ordering::SeqCst) > 0 {
            std::process::exit(130);
        }
    }) {
        eprintln!("warning: Ctrl-C will end the relay without its final counters ({e})");
    }

    let mut buf = vec![0u8; 4096];
    let mut unread: u64 = 0;
    let start = Instant::now();
    let mut next_print = start + Duration::from_secs(1);
    while INTERRUPTS.load(Ordering::SeqCst) == 0 {
        let n = station
            .read(&mut buf)
            .with_context(|| format!("the station side {station_path} failed"))?;
        if n > 0 {
            device
                .write_all(&buf[..n])
                .with_context(|| format!("cannot write to the device side {device_name}"))?;
        }
        let n = device.read(&mut buf).with_context(|| {
            format!("the device side {device_name} failed: is it still plugged in?")
        })?;
        if n > 0 {
            match station.write_all(&buf[..n]) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => unread += n as u64,
                Err(e) => {
                    return Err(e).with_context(|| {
                        format!("cannot write to the station side {station_path}")
                    });
                }
            }
        }
        let now = Instant::now();
        if now >= next_print {
            next_print += Duration::from_secs(1);
            let line = counters_line(
                now.duration_since(start).as_secs_f64(),
                &handle.counters(),
                unread,
            );
            writeln!(out, "{line}")?;
            out.flush()?;
        }
        if let Some(s) = &sim
            && !s.is_serving()
        {
            bail!("the simulated rig stopped serving");
        }
    }
    let line = counters_line(start.elapsed().as_secs_f64(), &handle.counters(), unread);
    writeln!(out, "final {line}")?;
    out.flush()?;
    if let Some(s) = sim {
        s.close().context("the simulated rig stopped badly")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stalls_parse_from_the_command_line() {
        let s = parse_stall("200@3s").expect("valid");
        assert_eq!((s.duration_s, s.start_s), (0.2, 3.0));
        let s = parse_stall("50@2500ms").expect("valid");
        assert_eq!((s.duration_s, s.start_s), (0.05, 2.5));
        let s = parse_stall("1000@1.5").expect("valid");
        assert_eq!((s.duration_s, s.start_s), (1.0, 1.5));
        for bad in ["200", "@3s", "x@3s", "200@", "200@3h"] {
            let e = parse_stall(bad).expect_err(bad);
            assert!(e.to_string().contains("DURATION_MS@START"), "{e}");
        }
    }
}
