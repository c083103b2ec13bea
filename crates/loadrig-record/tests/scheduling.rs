//! The writer thread runs at normal priority even when the recorder is
//! created from a real-time thread (the station's control thread starts a
//! new file at a mode change).
#![cfg(target_os = "linux")]
// Unsafe here only for a real-time scheduling call, as the control thread makes.
#![allow(unsafe_code)]

mod common;

use std::time::{Duration, Instant};

use common::*;
use loadrig_record::{Recorder, RecorderOptions};

/// (policy, nice) of the thread of this process named `name` (as
/// /proc shows it: at most 15 characters).
fn scheduling_of(name: &str) -> Option<(u32, i64)> {
    for task in std::fs::read_dir("/proc/self/task").ok()?.flatten() {
        let comm = std::fs::read_to_string(task.path().join("comm")).unwrap_or_default();
        if comm.trim_end() != name {
            continue;
        }
        let stat = std::fs::read_to_string(task.path().join("stat")).ok()?;
        // Fields after the command's closing parenthesis start at field 3.
        let rest = &stat[stat.rfind(')')? + 1..];
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let nice = fields.get(19 - 3)?.parse().ok()?;
        let policy = fields.get(41 - 3)?.parse().ok()?;
        return Some((policy, nice));
    }
    None
}

#[test]
fn the_writer_thread_is_not_real_time_when_its_creator_is() {
    let dir = temp_dir();
    let path = path_in(&dir, "rt.mcap");
    let outcome = std::thread::spawn(move || {
        let param = libc::sched_param { sched_priority: 10 };
        // SAFETY: a system call on the calling thread with a valid pointer.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            return None;
        }
        let recorder =
            Recorder::create(&path, RecorderOptions::default(), metadata()).expect("create");
        let until = Instant::now() + Duration::from_secs(2);
        let mut seen = scheduling_of("loadrig-recorde");
        while seen.is_none_or(|(policy, _)| policy != 0) && Instant::now() < until {
            std::thread::sleep(Duration::from_millis(5));
            seen = scheduling_of("loadrig-recorde");
        }
        recorder.finish().expect("finish");
        Some(seen)
    })
    .join()
    .expect("the test thread runs");
    match outcome {
        None => eprintln!(
            "skipped: this process may not use SCHED_FIFO (needs CAP_SYS_NICE), so a real-time creator cannot be made here"
        ),
        Some(seen) => assert_eq!(
            seen,
            Some((libc::SCHED_OTHER as u32, 0)),
            "the writer thread (policy, nice); SCHED_FIFO is {}",
            libc::SCHED_FIFO
        ),
    }
}
