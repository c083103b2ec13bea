//! Scheduling priority for the threads that keep time: the station's control
//! thread and the simulated rig's serving thread.
//!
//! A control step takes microseconds, but on a loaded machine the scheduler
//! can leave a runnable thread waiting for tens of milliseconds (the UI's
//! software renderer alone keeps both cores of the development VM busy), and
//! a set point that late is what rings the rig up. Real-time scheduling
//! (`SCHED_FIFO`) puts these threads ahead of every normal one; it needs
//! `CAP_SYS_NICE` (root, or `setcap cap_sys_nice+ep` on the binary, or an
//! `rtprio` limit). Without it the thread asks for a lower nice value, and
//! without that it stays as it is: the station works either way, only
//! with more late steps. Stalls of the hypervisor itself are not helped.

/// What a thread got.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Priority {
    /// `SCHED_FIFO` at this priority (1-99).
    RealTime(i32),
    /// Normal scheduling at this nice value.
    Nice(i32),
    /// Left as it was (no permission to raise it, or `LOADRIG_NO_REALTIME=1`).
    Unchanged,
}

impl std::fmt::Display for Priority {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Priority::RealTime(p) => write!(f, "real-time (SCHED_FIFO {p})"),
            Priority::Nice(n) => write!(f, "nice {n}"),
            Priority::Unchanged => f.write_str("normal scheduling"),
        }
    }
}

/// `SCHED_FIFO` priority of the control thread and the simulated rig: above
/// normal threads, below the kernel's own real-time threads (50).
pub const REALTIME_PRIORITY: i32 = 20;
/// The nice value asked for when real-time scheduling is refused.
pub const FALLBACK_NICE: i32 = -10;

/// Raise the calling thread's scheduling priority as far as allowed.
/// `LOADRIG_NO_REALTIME=1` leaves it alone (to compare).
pub fn raise_this_thread() -> Priority {
    if std::env::var_os("LOADRIG_NO_REALTIME").is_some_and(|v| v == "1") {
        return Priority::Unchanged;
    }
    #[cfg(target_os = "linux")]
    {
        let param = libc::sched_param {
            sched_priority: REALTIME_PRIORITY,
        };
        // SAFETY: plain system calls on the calling thread (id 0 / gettid),
        // with a valid pointer to a local parameter block.
        unsafe {
            if libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 {
                return Priority::RealTime(REALTIME_PRIORITY);
            }
            let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
            if libc::setpriority(libc::PRIO_PROCESS, tid, FALLBACK_NICE) == 0 {
                return Priority::Nice(FALLBACK_NICE);
            }
        }
    }
    Priority::Unchanged
}

/// Keep the calling thread on one CPU (`cpu`, counted from 0), for
/// measurements that need to tell the CPUs apart (the `wakeups` bench).
/// False where that is refused or not supported.
pub fn pin_this_thread(cpu: usize) -> bool {
    #[cfg(target_os = "linux")]
    {
        if cpu >= libc::CPU_SETSIZE as usize {
            return false;
        }
        // SAFETY: a zeroed cpu_set_t is an empty set; CPU_SET writes within
        // it (cpu is below CPU_SETSIZE); the call reads the set it is given.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(cpu, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        }
    }
    #[cfg(not(target_os = "linux"))]
    {
        let _ = cpu;
        false
    }
}
