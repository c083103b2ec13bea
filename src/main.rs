//! The `loadrig` binary: the command line (`cli`, one file per subcommand
//! under `src/cli/`) over the libraries. Without a subcommand, or with
//! `gui`, it opens the station window (`loadrig_ui::run_gui`: on the
//! built-in simulated rig unless told otherwise); the other subcommands are
//! headless.
//!
//! Exit codes: 0 done, 1 failed, 2 bad arguments (clap), 3 a test plan
//! failed (`loadrig test`), 130 stopped by
//! Ctrl-C after a clean shutdown (`cli::Interrupted`).

use std::process::ExitCode;

mod cli;

fn main() -> ExitCode {
    let result = cli::main();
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
