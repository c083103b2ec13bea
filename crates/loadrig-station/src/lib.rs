//! The loadrig station: the CLI subcommands, the controllers' link to the
//! rig ([`control_io`]) and the paper's experiments ([`experiments`]).

pub mod characterize;
pub mod cli;
pub mod control_io;
pub mod cpu;
pub mod dirs;
pub mod experiments;
pub mod foxglove;
pub mod png_canvas;
pub mod report;
pub mod session;
