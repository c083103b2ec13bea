//! `loadrig gui`: the station window's flags, handed to
//! `loadrig_ui::run_gui`.

use std::path::PathBuf;

use loadrig_session::ControlMode;

#[derive(Debug, Clone, Default, clap::Args)]
#[command(group(clap::ArgGroup::new("device").args(["sim", "port", "no_connect"])))]
pub struct GuiArgs {
    /// Connect to the built-in simulated rig at start (the default when no
    /// port was used before).
    #[arg(long)]
    pub sim: bool,
    /// Connect to this serial port at start (see `loadrig ports`).
    #[arg(long, value_name = "PATH")]
    pub port: Option<String>,
    /// Baud rate of --port.
    #[arg(long, value_name = "BAUD")]
    pub baud: Option<u32>,
    /// Open without connecting (to review recordings, say): nothing is
    /// recorded until you connect.
    #[arg(long)]
    pub no_connect: bool,
    /// The controller at the start (default: the last one used).
    #[arg(long, value_parser = ["position-pd", "position-vspid", "position-fc", "torque-arc"])]
    pub mode: Option<String>,
    /// The ARC's lower loop (torque-arc only; default device).
    #[arg(long, value_parser = ["pd", "vspid", "device"], requires = "mode")]
    pub lower: Option<String>,
    /// Folder of the recordings (default: $LOADRIG_LOG_DIR, else the
    /// platform's data folder, ~/.local/share/loadrig/recordings on Linux).
    #[arg(long, value_name = "DIR")]
    pub log_dir: Option<PathBuf>,
    /// Folder with the gain files to start from (default: the shipped set).
    #[arg(long, value_name = "DIR")]
    pub gains: Option<PathBuf>,
    /// The simulated rig's file (default: configs/rig/ht04.toml, compiled in).
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Noise seed of the simulated rig.
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Serve the session's channels live over the Foxglove WebSocket
    /// protocol at this address from the start (also a switch in the
    /// window, default address 127.0.0.1:8765).
    #[arg(long, value_name = "HOST:PORT")]
    pub foxglove: Option<String>,
    /// Renderer: glow (OpenGL, the default; light on software rendering)
    /// or wgpu (Vulkan or GL; in a build with `--features wgpu`). Also
    /// LOADRIG_RENDERER.
    #[arg(long, value_parser = ["glow", "wgpu"])]
    pub renderer: Option<String>,
    /// For the window benchmark (scripts/window-stale.sh): arm as soon as
    /// the built-in simulated rig is connected (refused with --port).
    #[arg(long, hide = true)]
    pub bench_arm: bool,
    /// For the window benchmark: close the window after this many seconds
    /// (the recording is finished as on any close).
    #[arg(long, value_name = "S", hide = true)]
    pub close_after_s: Option<f64>,
}

impl GuiArgs {
    /// The mode asked for, if any.
    pub fn control_mode(&self) -> anyhow::Result<Option<ControlMode>> {
        self.mode
            .as_deref()
            .map(|m| ControlMode::parse(m, self.lower.as_deref()).map_err(anyhow::Error::msg))
            .transpose()
    }
}

/// Open the window with these flags.
pub fn run(args: GuiArgs) -> anyhow::Result<()> {
    let mode = args.control_mode()?;
    loadrig_ui::run_gui(loadrig_ui::GuiOptions {
        sim: args.sim,
        port: args.port,
        baud: args.baud,
        no_connect: args.no_connect,
        mode,
        log_dir: args.log_dir,
        gains: args.gains,
        rig: args.rig,
        seed: args.seed,
        foxglove: args.foxglove,
        renderer: args.renderer,
        bench_arm: args.bench_arm,
        close_after_s: args.close_after_s,
    })
}
