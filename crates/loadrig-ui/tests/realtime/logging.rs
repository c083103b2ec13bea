//! Warnings logged anywhere in the program show in the window's messages
//! as they happen (and the window's own are not shown twice).

use crate::common;

use loadrig_session::ControlMode;
use loadrig_ui::StationApp;
use loadrig_ui::app::Level;
use loadrig_ui::logging::MessagesLayer;
use tracing_subscriber::layer::SubscriberExt;

use common::*;

#[test]
fn a_warning_from_the_link_shows_in_the_messages() {
    let _one = serial();
    let dir = tempfile::tempdir().expect("temp dir");
    let subscriber = tracing_subscriber::registry().with(MessagesLayer);
    tracing::subscriber::with_default(subscriber, || {
        let app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
        let mut h = harness(app);
        h.run();
        tracing::warn!(target: "loadrig_link::ports", "the port list could not be read: EACCES");
        h.run();
        let app = h.state();
        let m = app
            .messages
            .iter()
            .find(|m| m.text.contains("EACCES"))
            .expect("the warning is in the messages");
        assert_eq!(m.level, Level::Warning);
        assert!(shows(&h, "the port list could not be read: EACCES"));
        // An error the app shows itself is there once.
        h.state_mut().error("shown by the window");
        h.run();
        let n = h
            .state()
            .messages
            .iter()
            .filter(|m| m.text == "shown by the window")
            .count();
        assert_eq!(n, 1);
    });
}
