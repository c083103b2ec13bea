//! The `loadrig` binary: the command line (`cli`, one file per subcommand
//! under `src/cli/`) over the libraries. Without a subcommand, or with
//! `gui`, it opens the station window (`loadrig_ui::run_gui`: on the
//! built-in simulated rig unless told otherwise); the other subcommands are
//! headless.
//!
//! Exit codes: 0 done, 1 failed, 2 bad arguments (clap), 3 a test plan
//! failed (`loadrig test`), 130 stopped by Ctrl-C after a clean shutdown
//! (`cli::Interrupted`), 141 when whatever read the output went away
//! (`loadrig report F --json | head`), 101 a bug.

use std::process::ExitCode;

mod cli;

/// What Rust's `println!` panics with when stdout is a closed pipe.
const STDOUT_CLOSED: &str = "failed printing to stdout";

fn panic_text(payload: &(dyn std::any::Any + Send)) -> &str {
    payload
        .downcast_ref::<&str>()
        .copied()
        .or_else(|| payload.downcast_ref::<String>().map(String::as_str))
        .unwrap_or("")
}

/// Panics, for people: a closed stdout says nothing (the reader has gone;
/// the session's destructors still finish its recording as the panic
/// unwinds); any other panic is a bug, said in one line with where, and
/// with a backtrace only when LOADRIG_BACKTRACE=1 (RUST_BACKTRACE alone
/// does not print one at an operator).
fn install_panic_hook() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let text = panic_text(info.payload());
        if text.starts_with(STDOUT_CLOSED) {
            return;
        }
        if std::env::var_os("LOADRIG_BACKTRACE").is_some_and(|v| v == "1") {
            return default(info);
        }
        let at = info
            .location()
            .map_or_else(String::new, |l| format!(" at {}:{}", l.file(), l.line()));
        eprintln!(
            "loadrig hit a bug{at}: {text}\n(please report it with the command line; LOADRIG_BACKTRACE=1 adds a backtrace)"
        );
    }));
}

/// Mesa's software rasteriser (llvmpipe: a machine without a GPU, a VM,
/// Xvfb) draws each frame on as many threads as there are cores. On a
/// 2-core machine that takes both for every frame of the window, and the
/// control thread then reads the device's telemetry milliseconds late: with
/// the window open and armed on the built-in rig (`scripts/window-stale.sh`),
/// 26 stale-set-point episodes in 3 min with two rasteriser threads, 1 in
/// 2 min with one. So one thread, unless the user set `LP_NUM_THREADS`; it
/// changes nothing on a GPU, and the headless subcommands draw nothing.
#[allow(unsafe_code)]
fn one_software_render_thread() {
    if std::env::var_os("LP_NUM_THREADS").is_none() {
        // SAFETY: called first in `main`, before any thread of this process
        // exists, so no other thread reads the environment while it changes.
        unsafe { std::env::set_var("LP_NUM_THREADS", "1") };
    }
}

fn main() -> ExitCode {
    one_software_render_thread();
    install_panic_hook();
    let result = match std::panic::catch_unwind(cli::main) {
        Ok(r) => r,
        Err(payload) if panic_text(&*payload).starts_with(STDOUT_CLOSED) => {
            return ExitCode::from(141);
        }
        Err(_) => return ExitCode::from(101),
    };
    if let Err(e) = &result {
        // The message and its causes, never a backtrace: an operator reads
        // this (`{e:?}` would print one whenever RUST_BACKTRACE is set).
        eprintln!("Error: {e}");
        for cause in e.chain().skip(1) {
            eprintln!("  because: {cause}");
        }
    }
    ExitCode::from(cli::exit_code(&result))
}
