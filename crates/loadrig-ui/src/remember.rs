//! What the window remembers between launches: the last port (the
//! simulated rig or a serial port's path, with its baud rate), the mode,
//! the view and the layout (window size, panel sizes, plots shown). A small TOML file in the platform's state folder
//! (`~/.local/state/loadrig/window.toml` on Linux), written when the window
//! closes; flags given to `loadrig gui` win over it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use loadrig_session::ControlMode;
use serde::{Deserialize, Serialize};

use crate::app::{StationApp, View};

/// The port name that means the built-in simulated rig.
pub const SIMULATED: &str = "sim";

/// The remembered settings, as stored in the TOML file; a `None` field was not
/// saved (the default applies).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Remembered {
    /// [`SIMULATED`] or a serial port's path.
    pub port: Option<String>,
    /// Serial baud rate as typed in the connection panel; `None` when it did not parse.
    pub baud: Option<u32>,
    /// `position-pd`, `position-vspid` or `torque-arc`.
    pub mode: Option<String>,
    /// The ARC's lower loop (`device`, `pd`, `vspid`).
    pub lower: Option<String>,
    /// `operate`, `review` or `characterize`.
    pub view: Option<String>,
    /// Window, panel and plot layout.
    pub layout: Layout,
}

/// The window's layout: what the user resized or chose to show.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Layout {
    /// The window's inner size, points.
    pub window: Option<[f32; 2]>,
    /// Resizable panels by id: a side panel's width, a bottom panel's
    /// height, points.
    pub panels: BTreeMap<String, f32>,
    /// Which of the live view's plots are shown (in `signals::PLOTS` order).
    pub live_plots: Option<Vec<bool>>,
    /// The live view's XY plot shown.
    pub live_xy: Option<bool>,
}

/// Panel sizes outside this range (points) are not believed.
const PANEL_POINTS: std::ops::RangeInclusive<f32> = 60.0..=4000.0;
/// Window sizes outside this range (points) are not believed.
const WINDOW_POINTS: std::ops::RangeInclusive<f32> = 320.0..=16_000.0;

impl Layout {
    /// The size to open panel `id` with: the remembered one, else `default`.
    pub fn panel(&self, id: &str, default: f32) -> f32 {
        self.panels
            .get(id)
            .copied()
            .filter(|v| PANEL_POINTS.contains(v))
            .unwrap_or(default)
    }

    /// Notes the size panel `id` was drawn with.
    pub fn note_panel(&mut self, id: &str, size: f32) {
        if PANEL_POINTS.contains(&size) && self.panels.get(id) != Some(&size) {
            self.panels.insert(id.to_string(), size);
        }
    }

    /// The window size to open with, if one is remembered and plausible.
    pub fn window_size(&self) -> Option<[f32; 2]> {
        self.window
            .filter(|[w, h]| WINDOW_POINTS.contains(w) && WINDOW_POINTS.contains(h))
    }
}

/// The file's default place, if the platform has a state folder.
pub fn default_path() -> Option<PathBuf> {
    Some(loadrig_session::dirs::state_dir()?.join("window.toml"))
}

impl Remembered {
    /// The remembered settings; none (and no error) when the file does not
    /// exist yet.
    pub fn load(path: &Path) -> Result<Remembered, String> {
        match std::fs::read_to_string(path) {
            Ok(text) => toml::from_str(&text).map_err(|e| {
                format!(
                    "the window's remembered settings {} are unreadable ({e}); starting from the defaults (the file is rewritten on exit)",
                    path.display()
                )
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Remembered::default()),
            Err(e) => Err(format!("cannot read {}: {e}", path.display())),
        }
    }

    /// Write the settings (the folder is created).
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let text = toml::to_string(self).map_err(|e| e.to_string())?;
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .map_err(|e| format!("cannot create {}: {e}", parent.display()))?;
        }
        std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
    }

    /// What the window shows now.
    pub fn of(app: &StationApp) -> Remembered {
        let c = &app.connection;
        let port = match c.selected_path() {
            None => Some(SIMULATED.to_string()),
            Some(path) => Some(path).filter(|p| !p.is_empty()),
        };
        let mode = app.panels.operate.mode;
        Remembered {
            port,
            baud: c.baud.trim().parse().ok(),
            mode: Some(mode.name().to_string()),
            lower: match mode {
                ControlMode::TorqueArc { lower } => Some(lower.name().to_string()),
                _ => None,
            },
            view: Some(
                match app.view {
                    View::Operate => "operate",
                    View::Review => "review",
                    View::Characterize => "characterize",
                    View::Test => "test",
                }
                .to_string(),
            ),
            layout: {
                let live = &app.panels.live_plots.view;
                let mut layout = Layout {
                    live_plots: Some(live.visible.clone()),
                    live_xy: Some(live.xy.shown),
                    ..app.layout.clone()
                };
                layout.note_panel("live/xy_panel", live.xy.panel_width);
                layout
            },
        }
    }

    /// The remembered mode, if it is one.
    pub fn control_mode(&self) -> Option<ControlMode> {
        ControlMode::parse(self.mode.as_deref()?, self.lower.as_deref()).ok()
    }

    /// The remembered view, if it is one.
    pub fn view(&self) -> Option<View> {
        match self.view.as_deref()? {
            "operate" => Some(View::Operate),
            "review" => Some(View::Review),
            "characterize" => Some(View::Characterize),
            "test" => Some(View::Test),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_round_trip_and_a_missing_file_is_no_error() {
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("state/window.toml");
        assert_eq!(Remembered::load(&path), Ok(Remembered::default()));
        let r = Remembered {
            port: Some("/dev/serial/by-id/usb-STM32".into()),
            baud: Some(2_000_000),
            mode: Some("torque-arc".into()),
            lower: Some("vspid".into()),
            view: Some("review".into()),
            layout: Layout {
                window: Some([1280.0, 800.0]),
                panels: [("controls".to_string(), 512.5)].into(),
                live_plots: Some(vec![true, false, true]),
                live_xy: Some(true),
            },
        };
        r.save(&path).expect("saved");
        let back = Remembered::load(&path).expect("loads");
        assert_eq!(back, r);
        assert!(matches!(
            back.control_mode(),
            Some(ControlMode::TorqueArc { .. })
        ));
        assert_eq!(back.view(), Some(View::Review));
        assert_eq!(back.layout.panel("controls", 360.0), 512.5);
        assert_eq!(back.layout.panel("profile", 420.0), 420.0);
        assert_eq!(back.layout.window_size(), Some([1280.0, 800.0]));
        let absurd = Layout {
            window: Some([5.0, f32::NAN]),
            panels: [("controls".to_string(), 1e9)].into(),
            ..Layout::default()
        };
        assert_eq!(absurd.window_size(), None);
        assert_eq!(absurd.panel("controls", 360.0), 360.0);
        std::fs::write(&path, "port = 3").expect("write");
        let err = Remembered::load(&path).expect_err("a bad file is an error");
        assert!(err.contains("unreadable"), "{err}");
    }
}
