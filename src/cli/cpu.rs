//! CPU time of this process and of its threads, from `/proc` (Linux; None
//! elsewhere): how much the station costs while it runs and records.

use std::time::Instant;

/// Clock ticks per second of `/proc/*/stat` times (`USER_HZ`, 100 on
/// every Linux architecture the station runs on).
const TICKS_PER_S: f64 = 100.0;

/// CPU time consumed so far.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuSample {
    pub at: Instant,
    /// User + system time of the whole process, s.
    pub process_s: f64,
    /// Per thread: (name, user + system time, s).
    pub threads: Vec<(String, f64)>,
}

/// CPU use between two samples, in % of one core.
#[derive(Debug, Clone, PartialEq)]
pub struct CpuUsage {
    pub wall_s: f64,
    pub process_pct: f64,
    /// Per thread name (threads of one name added up), largest first.
    pub threads_pct: Vec<(String, f64)>,
}

impl CpuUsage {
    /// The share of the threads whose name starts with `prefix`.
    pub fn thread_pct(&self, prefix: &str) -> f64 {
        self.threads_pct
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .map(|(_, p)| p)
            .sum()
    }
}

/// utime + stime of a `/proc/.../stat` line, s.
fn stat_cpu_s(stat: &str) -> Option<f64> {
    // The command name is in parentheses and may hold spaces: fields are
    // counted from after its closing parenthesis (field 3 first).
    let rest = stat.get(stat.rfind(')')? + 1..)?;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / TICKS_PER_S)
}

/// The CPU time used so far (None where `/proc` is not available).
pub fn sample() -> Option<CpuSample> {
    let at = Instant::now();
    let process_s = stat_cpu_s(&std::fs::read_to_string("/proc/self/stat").ok()?)?;
    let mut threads = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/proc/self/task") {
        for entry in dir.flatten() {
            let path = entry.path();
            let name = std::fs::read_to_string(path.join("comm"))
                .map(|s| s.trim().to_string())
                .unwrap_or_default();
            if let Some(cpu) = std::fs::read_to_string(path.join("stat"))
                .ok()
                .and_then(|s| stat_cpu_s(&s))
            {
                threads.push((name, cpu));
            }
        }
    }
    Some(CpuSample {
        at,
        process_s,
        threads,
    })
}

/// Use between `a` and `b` (threads started after `a` count from zero).
pub fn usage(a: &CpuSample, b: &CpuSample) -> CpuUsage {
    let wall_s = b.at.saturating_duration_since(a.at).as_secs_f64().max(1e-9);
    let pct = |s: f64| 100.0 * s / wall_s;
    let before = |name: &str| -> f64 {
        a.threads
            .iter()
            .filter(|(n, _)| n == name)
            .map(|(_, s)| s)
            .sum()
    };
    let mut names: Vec<String> = b.threads.iter().map(|(n, _)| n.clone()).collect();
    names.sort();
    names.dedup();
    let mut threads_pct: Vec<(String, f64)> = names
        .into_iter()
        .map(|name| {
            let now: f64 = b
                .threads
                .iter()
                .filter(|(n, _)| *n == name)
                .map(|(_, s)| s)
                .sum();
            let used = (now - before(&name)).max(0.0);
            (name, pct(used))
        })
        .collect();
    threads_pct.sort_by(|x, y| y.1.total_cmp(&x.1));
    CpuUsage {
        wall_s,
        process_pct: pct((b.process_s - a.process_s).max(0.0)),
        threads_pct,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_stat_lines_with_spaces_in_the_name() {
        let line = "1234 (loadrig ctl (x)) S 1 2 3 4 5 6 7 8 9 10 250 50 0 0 20 0 4 0";
        assert_eq!(stat_cpu_s(line), Some(3.0));
        assert_eq!(stat_cpu_s("garbage"), None);
    }

    #[test]
    fn measures_this_process() {
        let Some(a) = sample() else { return };
        let t = Instant::now();
        let mut x = 0u64;
        while t.elapsed().as_millis() < 50 {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
        }
        std::hint::black_box(x);
        let b = sample().expect("still there");
        let u = usage(&a, &b);
        assert!(u.process_pct >= 0.0 && u.process_pct < 400.0, "{u:?}");
        assert!(!u.threads_pct.is_empty());
    }
}
