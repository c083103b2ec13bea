//! The layout the window remembers is the one it opens with: panel sizes
//! and the plots shown, read back from what the real window drew.

use crate::common;

use common::*;
use loadrig_session::ControlMode;
use loadrig_ui::StationApp;
use loadrig_ui::remember::Layout;

#[test]
fn the_window_opens_with_the_remembered_panel_sizes_and_plots() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut options = options(dir.path(), ControlMode::PositionPd);
    // Drawn once with the defaults: what it notes is the default size.
    let mut h = harness(StationApp::new(options.clone()));
    h.run();
    let default_width = h.state().layout.panel("controls", f32::NAN);
    assert!((355.0..=365.0).contains(&default_width), "{default_width}");

    options.layout = Layout {
        panels: [
            ("controls".to_string(), 520.0),
            ("profile".to_string(), 480.0),
        ]
        .into(),
        live_plots: Some(vec![true, true, false, false, false, false]),
        live_xy: Some(true),
        ..Layout::default()
    };
    let mut h = harness(StationApp::new(options));
    h.run();
    let app = h.state();
    let drawn = |id: &str| app.layout.panel(id, f32::NAN);
    assert!(
        (515.0..=525.0).contains(&drawn("controls")),
        "{}",
        drawn("controls")
    );
    assert!(
        (475.0..=485.0).contains(&drawn("profile")),
        "{}",
        drawn("profile")
    );
    assert_eq!(
        app.panels.live_plots.view.visible,
        [true, true, false, false, false, false]
    );
    assert!(app.panels.live_plots.view.xy.shown);
    let remembered = loadrig_ui::remember::Remembered::of(app);
    assert_eq!(remembered.layout.live_xy, Some(true));
    assert!(remembered.layout.window.is_some());
}
