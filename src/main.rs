//! The `loadrig` binary: a thin shell. Without arguments, or with `gui`, it
//! opens the station window (`loadrig_ui::run_gui`: on the built-in
//! simulated rig unless told otherwise); with another subcommand it is the
//! headless CLI (`loadrig_station::cli`).
//!
//! Exit codes: 0 done, 1 failed, 2 bad arguments (clap), 130 stopped by
//! Ctrl-C after a clean shutdown (`loadrig_station::cli::Interrupted`).

use std::process::ExitCode;

fn main() -> ExitCode {
    let result = if std::env::args().len() == 1 {
        loadrig_ui::run_gui(loadrig_station::cli::GuiArgs::default())
    } else {
        loadrig_station::cli::main_with(loadrig_ui::run_gui)
    };
    if let Err(e) = &result {
        eprintln!("Error: {e:?}");
    }
    ExitCode::from(loadrig_station::cli::exit_code(&result))
}
