//! The `loadrig` binary: the command line (`cli`, one file per subcommand
//! under `src/cli/`) over the libraries. Without a subcommand, or with
//! `gui`, it opens the station window (`loadrig_ui::run_gui`: on the
//! built-in simulated rig unless told otherwise); the other subcommands are
//! headless.
//!
//! Exit codes: 0 done, 1 failed, 2 bad arguments (clap), 130 stopped by
//! Ctrl-C after a clean shutdown (`cli::Interrupted`).

use std::process::ExitCode;

mod cli;

fn main() -> ExitCode {
    let result = cli::main();
    if let Err(e) = &result {
        eprintln!("Error: {e:?}");
    }
    ExitCode::from(cli::exit_code(&result))
}
