//! Are 1 kHz frames over a pty late where nothing else is? Issue 24's
//! stale-set-point episodes remained with no window open (headless `run`),
//! so this looks below the station: a writer thread sends a 40-byte frame
//! every millisecond to a pty (read through the station's own
//! `SerialTransport`, as it reads the rig) and to a Unix socket pair, while two plain 1 ms sleep
//! loops run, one pinned to each CPU. Every thread takes the station's
//! scheduling (`priority::raise_this_thread`). It counts the gaps over
//! 5 ms (the device's set-point timeout in `configs/rig/ht04.toml`) per
//! path and says, for each pty gap, whether a sleep loop on either CPU
//! stalled at the same time: if they all do, the machine stalled, not the
//! pty.
//!
//!     cargo bench -p loadrig-link --bench wakeups
//!     LOADRIG_BENCH_SECS=600 cargo bench -p loadrig-link --bench wakeups
//!
//! Run it on an idle machine (`../shared/tools/idle-check` quiet). Without
//! `--bench` (`cargo test --benches`) it runs half a second as a smoke test.

use std::io::{Read, Write};
use std::os::unix::net::UnixStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use loadrig_link::priority::{pin_this_thread, raise_this_thread};
use loadrig_link::pty::Pty;
use loadrig_link::{SerialTransport, Transport};

/// A gap longer than this is counted (the device's set-point timeout).
const LATE_S: f64 = 0.005;
/// Gaps shorter than this are not kept.
const KEPT_S: f64 = 0.003;
/// Two gaps this close (or overlapping) count as one stall.
const COINCIDE_S: f64 = 0.002;

/// Gaps of one path: (start, length), s since the start.
type Gaps = Arc<Mutex<Vec<(f64, f64)>>>;

fn main() {
    let benching = std::env::args().any(|a| a == "--bench");
    let secs: f64 = match std::env::var("LOADRIG_BENCH_SECS") {
        Ok(s) => s.parse().unwrap_or_else(|_| {
            eprintln!("LOADRIG_BENCH_SECS={s:?} is not a number of seconds; using 300");
            300.0
        }),
        Err(_) if benching => 300.0,
        Err(_) => 0.5,
    };
    if let Err(e) = run(secs) {
        eprintln!("wakeups: {e}");
        std::process::exit(1);
    }
}

fn run(secs: f64) -> std::io::Result<()> {
    let cpus = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(2);
    let start = Instant::now();
    let stop = Arc::new(AtomicBool::new(false));
    let mut pty = Pty::open()?;
    let mut slave = SerialTransport::open(&pty.path().to_string_lossy(), 115_200)
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let (mut sock_tx, mut sock_rx) = UnixStream::pair()?;
    sock_rx.set_read_timeout(Some(loadrig_link::DEFAULT_READ_TIMEOUT))?;
    let names: Vec<String> = ["pty (serial port)".to_string(), "unix socket".to_string()]
        .into_iter()
        .chain((0..cpus).map(|c| format!("sleep loop, CPU {c}")))
        .collect();
    let gaps: Vec<Gaps> = names.iter().map(|_| Gaps::default()).collect();
    let mut threads = Vec::new();
    let reader_cpu = cpus - 1;
    {
        let (stop, gaps) = (stop.clone(), gaps[0].clone());
        threads.push(std::thread::spawn(move || {
            read_loop(|b| slave.read(b), start, &stop, &gaps, reader_cpu)
        }));
    }
    {
        let (stop, gaps) = (stop.clone(), gaps[1].clone());
        threads.push(std::thread::spawn(move || {
            read_loop(|b| sock_rx.read(b), start, &stop, &gaps, reader_cpu)
        }));
    }
    for cpu in 0..cpus {
        let (stop, gaps) = (stop.clone(), gaps[2 + cpu].clone());
        threads.push(std::thread::spawn(move || {
            raise_this_thread();
            pin_this_thread(cpu);
            let mut last = start.elapsed().as_secs_f64();
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(1));
                let t = start.elapsed().as_secs_f64();
                keep(&gaps, last, t);
                last = t;
            }
        }));
    }
    let priority = raise_this_thread();
    let pinned = pin_this_thread(0);
    let frame = [0x55u8; 40];
    let mut next = Instant::now();
    while start.elapsed().as_secs_f64() < secs {
        next += Duration::from_millis(1);
        if let Some(wait) = next.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        // A full pty or socket (a reader that stalled) loses frames, which
        // shows as a gap on its side.
        let _ = pty.write(&frame);
        let _ = sock_tx.write(&frame);
    }
    stop.store(true, Ordering::Relaxed);
    for t in threads {
        let _ = t.join();
    }
    let all: Vec<Vec<(f64, f64)>> = gaps
        .iter()
        .map(|g| g.lock().map(|g| g.clone()).unwrap_or_default())
        .collect();
    println!(
        "{secs:.0} s, a frame every 1 ms from CPU 0, read on CPU {reader_cpu}; threads {priority}{}",
        if pinned {
            ""
        } else {
            "; pinning refused: the CPU numbers mean nothing"
        }
    );
    for (name, g) in names.iter().zip(&all) {
        let late = g.iter().filter(|x| x.1 > LATE_S).count();
        // Only gaps over KEPT_S are kept: with none, say so.
        let longest = g
            .iter()
            .map(|x| x.1)
            .reduce(f64::max)
            .map_or("none over 3 ms".to_string(), |s| {
                format!("{:.1} ms", 1e3 * s)
            });
        println!("{name:>17}: {late} gaps over 5 ms, longest {longest}");
    }
    let pty_late: Vec<(f64, f64)> = all[0].iter().copied().filter(|x| x.1 > LATE_S).collect();
    let mut with_sleep_stall = 0;
    for &(t, d) in &pty_late {
        let stalled: Vec<&str> = (2..names.len())
            .filter(|&j| all[j].iter().any(|&g| overlaps((t, d), g)))
            .map(|j| names[j].as_str())
            .collect();
        let socket = all[1].iter().any(|&g| overlaps((t, d), g));
        if !stalled.is_empty() {
            with_sleep_stall += 1;
        }
        println!(
            "  pty gap at {t:9.3} s, {:.1} ms: the socket {}; stalled at the same time: {}",
            d * 1e3,
            if socket { "too" } else { "not" },
            if stalled.is_empty() {
                "nothing".to_string()
            } else {
                stalled.join(", ")
            }
        );
    }
    println!(
        "{with_sleep_stall} of {} pty gaps over 5 ms came with a stall of a plain sleep loop",
        pty_late.len()
    );
    Ok(())
}

fn read_loop(
    mut read: impl FnMut(&mut [u8]) -> std::io::Result<usize>,
    start: Instant,
    stop: &AtomicBool,
    gaps: &Gaps,
    cpu: usize,
) {
    raise_this_thread();
    pin_this_thread(cpu);
    let mut buf = [0u8; 4096];
    let mut last: Option<f64> = None;
    while !stop.load(Ordering::Relaxed) {
        match read(&mut buf) {
            Ok(n) if n > 0 => {
                let t = start.elapsed().as_secs_f64();
                if let Some(l) = last {
                    keep(gaps, l, t);
                }
                last = Some(t);
            }
            // Timeouts and the like: the next read tells the gap.
            _ => {}
        }
    }
}

fn keep(gaps: &Gaps, from_s: f64, to_s: f64) {
    if to_s - from_s > KEPT_S
        && let Ok(mut g) = gaps.lock()
    {
        g.push((from_s, to_s - from_s));
    }
}

fn overlaps(a: (f64, f64), b: (f64, f64)) -> bool {
    b.0 < a.0 + a.1 + COINCIDE_S && a.0 < b.0 + b.1 + COINCIDE_S
}
