//! The loadrig station: the live session ([`session`]), the controllers'
//! link to the rig ([`control_io`]), the paper's experiments
//! ([`experiments`]), characterization, reports, the figures the experiments
//! and the reports share ([`metrics`]) and the Foxglove bridge.
//! The command line that drives them is the `loadrig` binary's (`src/cli/`
//! at the workspace root).

pub mod characterize;
pub mod control_io;
pub mod cpu;
pub mod dirs;
pub mod experiments;
pub mod foxglove;
pub mod metrics;
pub mod png_canvas;
pub mod report;
pub mod session;
