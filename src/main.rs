//! The `loadrig` binary: a thin shell. Without arguments it opens the
//! station window on the built-in simulated rig (`loadrig_ui::run_app`);
//! with a subcommand it is the headless CLI (`loadrig_station::cli`).
//!
//! Exit codes: 0 done, 1 failed, 2 bad arguments (clap), 130 stopped by
//! Ctrl-C after a clean shutdown (`loadrig_station::cli::Interrupted`).

use std::process::ExitCode;

fn main() -> ExitCode {
    let result = if std::env::args().len() == 1 {
        loadrig_ui::run_app(loadrig_ui::RunOptions::default())
    } else {
        loadrig_station::cli::main()
    };
    if let Err(e) = &result {
        eprintln!("Error: {e:?}");
    }
    ExitCode::from(loadrig_station::cli::exit_code(&result))
}
