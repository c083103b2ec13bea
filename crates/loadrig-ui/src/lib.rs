//! The loadrig station window (egui): connect to the rig (the built-in
//! simulated rig by default), operate it live (modes, targets, profiles,
//! arm, e-stop), tune gains in drag fields, plot everything live, and review
//! recorded runs.
//!
//! - [`app`]: the state ([`StationApp`]) and one frame ([`StationApp::ui`]);
//! - [`panels`]: one file per panel, each a struct with its own state
//!   behind [`panels::PanelView`];
//! - [`history`]: the plots' history store with min/max summaries and its
//!   decimation (ten minutes at 1 kHz without slowing the UI);
//! - [`review`], [`profile_edit`]: the models of the review view and the
//!   profile editor;
//! - [`run_app`]: open the window (the `loadrig` binary without arguments).

pub mod app;
pub mod dialog;
pub mod history;
pub mod logging;
pub mod panels;
pub mod presets;
pub mod profile_edit;
pub mod remember;
pub mod review;
pub mod signals;

pub use app::{AppOptions, StationApp, View};

/// Which renderer the window uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Renderer {
    /// wgpu (Vulkan, or GL through EGL).
    Wgpu,
    /// OpenGL through glow: the default. On a software rasterizer (Mesa's
    /// llvmpipe, under Xvfb or without a GPU driver) a frame of the window
    /// costs about a fifth of what it costs through wgpu (`scripts/cpu.sh`:
    /// 44 % against 134 % of a core idle-connected, both at the software
    /// redraw rate).
    #[default]
    Glow,
}

/// How the window opens.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// What the station starts with (connection, mode, folders).
    pub app: AppOptions,
    /// OpenGL or wgpu (`LOADRIG_RENDERER=wgpu` selects wgpu by default).
    pub renderer: Renderer,
    /// Initial window size, points.
    pub size: [f32; 2],
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            app: AppOptions::default(),
            renderer: match std::env::var("LOADRIG_RENDERER").as_deref() {
                Ok("wgpu") => Renderer::Wgpu,
                _ => Renderer::Glow,
            },
            size: [1600.0, 1000.0],
        }
    }
}

/// Called before every frame with the app and the seconds since the window
/// opened (demos and screenshots drive the app with it).
pub type FrameHook = Box<dyn FnMut(&mut StationApp, f64)>;

struct EframeApp {
    app: StationApp,
    hook: Option<FrameHook>,
    opened: std::time::Instant,
}

impl eframe::App for EframeApp {
    fn ui(&mut self, ui: &mut egui::Ui, _frame: &mut eframe::Frame) {
        if let Some(hook) = &mut self.hook {
            hook(&mut self.app, self.opened.elapsed().as_secs_f64());
        }
        self.app.ui(ui);
    }

    fn on_exit(&mut self, _gl: Option<&eframe::glow::Context>) {
        if let Some(path) = &self.app.options.remember_file
            && let Err(e) = remember::Remembered::of(&self.app).save(path)
        {
            tracing::warn!("the window's settings were not remembered: {e}");
        }
        let _ = self.app.shutdown();
    }
}

/// What `loadrig gui` was asked for (the binary's flags; every field
/// optional: bare `loadrig` is the default).
#[derive(Debug, Clone, Default)]
pub struct GuiOptions {
    /// Connect to the simulated rig at start.
    pub sim: bool,
    /// Connect to this serial port at start.
    pub port: Option<String>,
    /// Serial baud rate; `None`: the remembered one, else the session's default.
    pub baud: Option<u32>,
    /// Open without connecting.
    pub no_connect: bool,
    /// Control mode at start; `None`: the remembered one, else the default.
    pub mode: Option<loadrig_session::ControlMode>,
    /// Recordings folder; `None`: the standard one.
    pub log_dir: Option<std::path::PathBuf>,
    /// Folder of gain-set files to load; `None`: the built-in gains.
    pub gains: Option<std::path::PathBuf>,
    /// Rig file (TOML) for the simulated rig; `None`: the default rig.
    pub rig: Option<std::path::PathBuf>,
    /// Simulator noise seed; `None`: the default seed (1).
    pub seed: Option<u64>,
    /// Serve the Foxglove bridge at this address from the start.
    pub foxglove: Option<String>,
    /// "glow" or "wgpu".
    pub renderer: Option<String>,
    /// Arm once connected (the window benchmark's; the built-in simulated
    /// rig only).
    pub bench_arm: bool,
    /// Close the window after this long, s (the window benchmark's).
    pub close_after_s: Option<f64>,
}

/// `loadrig gui` (and bare `loadrig`): the window with its flags, falling
/// back on what it remembers from the last launch (port, mode, view), then
/// on the defaults. A remembered serial port is selected but not connected
/// to (a real bench is connected to only when asked: `--port`, or the
/// Connect button); the simulated rig is connected to at once.
pub fn run_gui(args: GuiOptions) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let mut options = RunOptions::default();
    let app = &mut options.app;
    let remember_file = remember::default_path();
    let remembered = match remember_file.as_deref().map(remember::Remembered::load) {
        Some(Ok(r)) => r,
        Some(Err(e)) => {
            app.startup_messages.push(e);
            remember::Remembered::default()
        }
        None => remember::Remembered::default(),
    };
    app.logs_dir = loadrig_session::dirs::recordings_dir(args.log_dir.as_deref());
    app.export_dir = loadrig_session::dirs::exports_dir(&app.logs_dir);
    if args.gains.is_some() {
        app.gains_dir = args.gains.clone();
    }
    if let Some(rig) = &args.rig {
        app.sim_config = loadrig_sim::SimConfig::load(rig)
            .with_context(|| format!("cannot use rig file {}", rig.display()))?;
    }
    if let Some(seed) = args.seed {
        app.sim_seed = seed;
    }
    app.mode = args.mode.or(remembered.control_mode()).unwrap_or(app.mode);
    let baud = args
        .baud
        .or(remembered.baud)
        .unwrap_or(loadrig_session::DEFAULT_BAUD);
    if args.no_connect {
        app.auto_connect = false;
    } else if let Some(port) = &args.port {
        app.serial_port = Some((port.clone(), baud));
    } else if !args.sim
        && let Some(port) = remembered
            .port
            .as_deref()
            .filter(|p| *p != remember::SIMULATED)
    {
        app.serial_port = Some((port.to_string(), baud));
        app.auto_connect = false;
    }
    if args.bench_arm {
        if app.serial_port.is_some() || args.no_connect {
            anyhow::bail!(
                "--bench-arm arms the built-in simulated rig only, for the window benchmark: drop --port or --no-connect"
            );
        }
        app.arm_when_connected = true;
    }
    if let Some(s) = args.close_after_s {
        if !(s.is_finite() && s > 0.0) {
            anyhow::bail!("--close-after-s must be a positive number of seconds, got {s}");
        }
        app.close_after_s = Some(s);
    }
    if let Some(addr) = &args.foxglove {
        app.foxglove_addr = addr.clone();
        app.foxglove_at_start = true;
    }
    if let Some(view) = remembered.view() {
        app.start_view = view;
    }
    app.layout = remembered.layout.clone();
    app.remember_file = remember_file;
    if let Some(size) = remembered.layout.window_size() {
        options.size = size;
    }
    if let Some(r) = args.renderer.as_deref() {
        options.renderer = if r == "wgpu" {
            Renderer::Wgpu
        } else {
            Renderer::Glow
        };
    }
    run_app(options)
}

/// The adapter eframe renders with: wgpu's adapter name (marked when its
/// type is a CPU), or OpenGL's `GL_RENDERER` string (e.g. "llvmpipe (LLVM
/// 15.0.6, 256 bits)").
fn renderer_name(cc: &eframe::CreationContext<'_>) -> Option<String> {
    #[cfg(feature = "wgpu")]
    if let Some(rs) = &cc.wgpu_render_state {
        let info = rs.adapter.get_info();
        let cpu = info.device_type == eframe::wgpu::DeviceType::Cpu;
        return Some(format!(
            "{}{}",
            info.name,
            if cpu { " (software)" } else { "" }
        ));
    }
    cc.gl.as_ref().map(|gl| {
        use eframe::glow::HasContext as _;
        // SAFETY: a plain string query on the context eframe created and
        // made current for this callback; no state is changed.
        #[allow(unsafe_code)]
        unsafe {
            gl.get_parameter_string(eframe::glow::RENDERER)
        }
    })
}

/// Open the station window and run until it is closed. The session ends
/// (drive disabled, recording finished) when the window closes.
pub fn run_app(options: RunOptions) -> anyhow::Result<()> {
    run_app_with(options, None)
}

/// [`run_app`] with a hook called before every frame.
pub fn run_app_with(options: RunOptions, hook: Option<FrameHook>) -> anyhow::Result<()> {
    let log_file = logging::init_window(logging::default_log_file());
    let native = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_title("loadrig station")
            .with_inner_size(options.size),
        renderer: match options.renderer {
            #[cfg(feature = "wgpu")]
            Renderer::Wgpu => eframe::Renderer::Wgpu,
            #[cfg(not(feature = "wgpu"))]
            Renderer::Wgpu => anyhow::bail!(
                "this build has no wgpu renderer: use the default (OpenGL), or build with `--features wgpu`"
            ),
            Renderer::Glow => eframe::Renderer::Glow,
        },
        ..Default::default()
    };
    let app_options = options.app;
    eframe::run_native(
        "loadrig",
        native,
        Box::new(move |cc| {
            let mut app = StationApp::new(app_options);
            if let Some(name) = renderer_name(cc) {
                app.set_renderer(&name);
            }
            match &log_file {
                Ok(path) => app.info(format!("log file: {}", path.display())),
                Err(e) => app.error(format!("no log file ({e}); warnings still show here")),
            }
            Ok(Box::new(EframeApp {
                app,
                hook,
                opened: std::time::Instant::now(),
            }))
        }),
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "the station window could not open: {e}; without a display, use the headless commands (`loadrig --help`), or try the other renderer (--renderer wgpu, or LOADRIG_RENDERER=wgpu)"
        )
    })
}
