//! The port list is read again while disconnected; the selection stays on
//! the same port, and a port that vanished is kept as a typed path instead
//! of being swapped for another.

use crate::common;

use loadrig_link::PortEntry;
use loadrig_session::ControlMode;
use loadrig_ui::StationApp;

use common::*;

#[test]
fn relisting_keeps_the_selection_on_the_same_port() {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    // The simulated rig stays selected.
    app.connection.selected = 0;
    app.connection.relist();
    assert_eq!(app.connection.selected, 0);
    assert_eq!(app.connection.ports[0], PortEntry::Simulated);

    // A port that is no longer there (unplugged) becomes a typed path.
    let gone = "/dev/loadrig-test-unplugged".to_string();
    app.connection.ports.push(PortEntry::Serial {
        path: gone.clone(),
        description: "USB test".into(),
        usb: None,
    });
    app.connection.selected = app.connection.ports.len() - 1;
    app.connection.relist();
    assert_eq!(app.connection.selected, app.connection.ports.len());
    assert_eq!(app.connection.custom_path, gone);
    assert!(
        !app.connection
            .ports
            .iter()
            .any(|p| matches!(p, PortEntry::Serial { path, .. } if *path == gone))
    );
}
