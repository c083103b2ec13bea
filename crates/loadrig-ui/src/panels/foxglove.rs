//! The Foxglove switch: serve the session's channels live over the
//! Foxglove WebSocket protocol (`loadrig_foxglove`), fed from the
//! recorder's mirror, never from the control thread.

use std::sync::atomic::Ordering;
use std::sync::mpsc::Receiver;

use egui::Ui;
use loadrig_foxglove::{Bridge, MIRROR_CAPACITY};
use loadrig_record::{Mirror, Record};

use crate::panels::{PanelContext, PanelView};

/// The Foxglove switch and the bridge it runs.
pub struct FoxglovePanel {
    /// Where it listens (typed).
    pub addr: String,
    /// Given to every recording the session opens.
    pub mirror: Mirror,
    /// The mirror's receiving end while no bridge runs.
    spare: Option<Receiver<Record>>,
    /// The bridge serving; `None` when stopped.
    pub bridge: Option<Bridge>,
    /// Why the last start failed (shown in the panel); `None` after a start that worked.
    pub error: Option<String>,
}

impl FoxglovePanel {
    /// The switch off, set to listen at `addr` once started.
    pub fn new(addr: &str) -> Self {
        let (mirror, rx) = Mirror::new(MIRROR_CAPACITY);
        FoxglovePanel {
            addr: addr.to_string(),
            mirror,
            spare: Some(rx),
            bridge: None,
            error: None,
        }
    }

    /// Whether the bridge is serving.
    pub fn running(&self) -> bool {
        self.bridge.is_some()
    }

    /// Start serving at `self.addr`; an error is kept to show.
    pub fn start(&mut self) {
        if self.bridge.is_some() {
            return;
        }
        match Bridge::start(self.addr.trim(), &mut self.spare) {
            Ok(b) => {
                self.mirror.set_enabled(true);
                self.bridge = Some(b);
                self.error = None;
            }
            Err(e) => self.error = Some(e.to_string()),
        }
    }

    /// Stop serving and stop mirroring records (nothing if stopped).
    pub fn stop(&mut self) {
        self.mirror.set_enabled(false);
        if let Some(b) = self.bridge.take() {
            self.spare = b.stop();
        }
    }
}

impl PanelView for FoxglovePanel {
    fn ui(&mut self, ui: &mut Ui, _ctx: &mut PanelContext<'_>) {
        ui.horizontal(|ui| {
            let mut on = self.running();
            if ui
                .checkbox(&mut on, "Foxglove bridge")
                .on_hover_text(
                    "serve the session's channels live (Foxglove WebSocket protocol): open ws://ADDRESS in Foxglove, or in PlotJuggler's Foxglove bridge",
                )
                .changed()
            {
                if on {
                    self.start();
                } else {
                    self.stop();
                }
            }
            let l = ui.label("at");
            ui.add_enabled(
                !self.running(),
                egui::TextEdit::singleline(&mut self.addr).desired_width(130.0),
            )
            .labelled_by(l.id);
        });
        // A status line in every state: nothing below moves when it starts.
        if let Some(b) = &self.bridge {
            let s = b.stats();
            ui.weak(format!(
                "ws://{} — {} client(s), {} messages sent, {} missed by slow clients, {} copies dropped",
                b.local_addr(),
                s.clients.load(Ordering::Relaxed),
                s.messages_sent.load(Ordering::Relaxed),
                s.messages_lagged.load(Ordering::Relaxed),
                self.mirror.dropped()
            ));
        } else if let Some(e) = &self.error {
            ui.colored_label(egui::Color32::RED, e);
        } else {
            ui.weak("off");
        }
    }
}
