//! The window's logging: every `tracing` event at info and above (or what
//! `RUST_LOG` chooses) appended to a log file in the platform's state
//! directory (`~/.local/state/loadrig/loadrig.log` on Linux), and warnings
//! and errors of the whole program forwarded to the window's messages as
//! they happen ([`MessagesLayer`]).

use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::mpsc::{Receiver, Sender, channel};

use tracing::field::{Field, Visit};
use tracing::{Event, Level, Subscriber};
use tracing_subscriber::Layer;
use tracing_subscriber::layer::{Context, SubscriberExt};
use tracing_subscriber::util::SubscriberInitExt;

/// A warning or error logged somewhere in the program.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedMessage {
    /// Severity: `WARN` or `ERROR`.
    pub level: Level,
    /// The `tracing` target of the event (its module path, as a rule).
    pub target: String,
    /// The event's message, with its other fields appended.
    pub text: String,
}

static SINK: Mutex<Option<Sender<LoggedMessage>>> = Mutex::new(None);

/// Where [`MessagesLayer`] sends from now on (the newest window's messages).
pub fn connect_messages() -> Receiver<LoggedMessage> {
    let (tx, rx) = channel();
    if let Ok(mut s) = SINK.lock() {
        *s = Some(tx);
    }
    rx
}

/// Forwards warnings and errors to the window, except the window's own
/// (`loadrig_ui::app` already shows what it logs).
pub struct MessagesLayer;

struct Text(String);

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        } else {
            self.0.push_str(&format!(" {}={value:?}", field.name()));
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0 = value.to_string();
        } else {
            self.0.push_str(&format!(" {}={value}", field.name()));
        }
    }
}

impl<S: Subscriber> Layer<S> for MessagesLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        if *meta.level() > Level::WARN || meta.target().starts_with("loadrig_ui::app") {
            return;
        }
        let mut text = Text(String::new());
        event.record(&mut text);
        if let Ok(s) = SINK.lock()
            && let Some(tx) = s.as_ref()
        {
            let _ = tx.send(LoggedMessage {
                level: *meta.level(),
                target: meta.target().to_string(),
                text: text.0,
            });
        }
    }
}

/// The log file's default place: the platform's state directory (data
/// directory where there is none), else None.
pub fn default_log_file() -> Option<PathBuf> {
    Some(loadrig_session::dirs::state_dir()?.join("loadrig.log"))
}

/// Install the window's subscriber: the log file (appended; its folder
/// created) and the forwarding to the messages. Returns the log file used,
/// or why there is none (the messages are forwarded either way). A second
/// call keeps the first subscriber.
pub fn init_window(log_file: Option<PathBuf>) -> Result<PathBuf, String> {
    use tracing_subscriber::EnvFilter;
    let filter = std::env::var("RUST_LOG")
        .ok()
        .and_then(|v| EnvFilter::try_new(v).ok())
        .unwrap_or_else(|| EnvFilter::new("info"));
    let file = log_file
        .ok_or_else(|| "no state directory on this platform".to_string())
        .and_then(|path| {
            if let Some(dir) = path.parent() {
                std::fs::create_dir_all(dir)
                    .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
            }
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&path)
                .map(|f| (path.clone(), f))
                .map_err(|e| format!("cannot open {}: {e}", path.display()))
        });
    let registry = tracing_subscriber::registry().with(MessagesLayer);
    match file {
        Ok((path, f)) => {
            let _ = registry
                .with(
                    tracing_subscriber::fmt::layer()
                        .with_writer(Mutex::new(f))
                        .with_ansi(false)
                        .with_filter(filter),
                )
                .try_init();
            Ok(path)
        }
        Err(e) => {
            let _ = registry.try_init();
            Err(e)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warnings_reach_the_messages_and_the_windows_own_do_not() {
        let subscriber = tracing_subscriber::registry().with(MessagesLayer);
        let rx = connect_messages();
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(target: "loadrig_link::ports", "a port could not be listed: {}", "EACCES");
            tracing::info!(target: "loadrig_link::ports", "not forwarded: info");
            tracing::error!(target: "loadrig_ui::app", "shown already by the app");
        });
        let got: Vec<LoggedMessage> = rx.try_iter().collect();
        assert_eq!(got.len(), 1, "{got:?}");
        assert_eq!(got[0].level, Level::WARN);
        assert_eq!(got[0].text, "a port could not be listed: EACCES");
        assert_eq!(got[0].target, "loadrig_link::ports");
    }
}
