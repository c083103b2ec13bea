//! The lockstep [`Bench`]: the live station's own session core against the
//! simulated rig in virtual time (`loadrig_lab`'s `LockstepHost`: real
//! frames both ways), recorded to MCAP like a live session, the rig's truth
//! beside it. A plan that takes a minute on the pty takes seconds here.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use loadrig_control::Chain;
use loadrig_lab::experiments::harness::LockstepHost;
use loadrig_link::{LinkError, LinkStats};
use loadrig_proto::{HostMsg, PROTOCOL_VERSION};
use loadrig_record::{
    FileAttachment, Record, RecorderHandle, RecorderOptions, SessionMetadata, SimTruth, TestMark,
};
use loadrig_session::core::{
    Connected, CoreConfig, Input, LinkSink, PublishSink, RecordSink, SessionCore,
};
use loadrig_session::gains::GainSets;
use loadrig_session::{
    CommandError, ControlMode, CoreCommand, LiveSample, SessionConfig, SessionEvent,
};
use loadrig_sim::SimConfig;

use crate::judge::{Sample, TruthSample};
use crate::live::sample_of;
use crate::run::Bench;

/// Why a lockstep bench could not start.
#[derive(Debug, thiserror::Error)]
pub enum LockstepError {
    /// The simulated rig or the controller could not be built.
    #[error("the lockstep rig cannot start: {0}")]
    Start(String),
    /// The recording could not be made.
    #[error("cannot record the run: {0}")]
    Record(#[from] loadrig_record::RecordError),
}

/// What the core's sinks collected during one call.
struct Sinks<'a> {
    host: &'a mut LockstepHost,
    recorder: &'a RecorderHandle,
    live: &'a mut Vec<LiveSample>,
    events: &'a mut Vec<SessionEvent>,
}

impl LinkSink for Sinks<'_> {
    fn send(&mut self, msg: HostMsg) -> Result<u32, LinkError> {
        Ok(self.host.send(msg))
    }

    fn link_stats(&mut self) -> Option<LinkStats> {
        None
    }
}

impl RecordSink for Sinks<'_> {
    fn recording(&self) -> bool {
        true
    }

    fn record(&mut self, record: Record) {
        // Virtual time outruns the writer: wait for room rather than drop.
        let _ = self.recorder.record_blocking(record);
    }

    fn dropped_records(&self) -> u64 {
        self.recorder.dropped()
    }

    fn metadata(&mut self, name: &str, meta: BTreeMap<String, String>) {
        let _ = self.recorder.write_metadata(name, meta);
    }

    fn attach(&mut self, attachment: FileAttachment) -> Result<(), String> {
        self.recorder
            .try_attach(attachment)
            .map_err(|e| e.to_string())
    }
}

impl PublishSink for Sinks<'_> {
    fn event(&mut self, event: SessionEvent) -> bool {
        self.events.push(event);
        true
    }

    fn live(&mut self, sample: LiveSample) -> bool {
        self.live.push(sample);
        true
    }
}

/// A [`Bench`] in virtual time.
pub struct LockstepBench {
    core: SessionCore,
    host: LockstepHost,
    recorder: Option<RecorderHandle>,
    epoch: Instant,
    now: Instant,
    mode: ControlMode,
    live: Vec<LiveSample>,
    events: Vec<SessionEvent>,
    problems: Vec<String>,
    frames: u64,
    pending_mode: Option<ControlMode>,
    prompt: Box<dyn FnMut(&str) -> bool>,
    stop: Box<dyn FnMut() -> bool>,
}

impl LockstepBench {
    /// The simulated rig `sim` (noise seed `seed`), connected, the session
    /// core starting in `mode` with `gains`, recording to `path`;
    /// `prompt` asks the operator, `stop` says whether they want to stop.
    #[allow(clippy::too_many_arguments)]
    pub fn start(
        sim: &SimConfig,
        rig_toml: &str,
        seed: u64,
        mode: ControlMode,
        gains: GainSets,
        path: &Path,
        prompt: Box<dyn FnMut(&str) -> bool>,
        stop: Box<dyn FnMut() -> bool>,
    ) -> Result<LockstepBench, LockstepError> {
        let session = SessionConfig::new(mode, gains);
        let chain_config = mode.chain_config(&gains);
        let chain = Chain::new(&chain_config).map_err(|e| LockstepError::Start(e.to_string()))?;
        let config = CoreConfig {
            mode,
            gains,
            backoff: session.backoff,
            auto_reconnect: false,
            angle_motion: session.angle_motion,
            torque_slew_nm_per_s: session.torque_slew_nm_per_s,
            ack_timeout: session.ack_timeout,
            require_recording: true,
            catch_up: false,
            external_target: false,
        };
        let mut meta = SessionMetadata::new(mode.name());
        meta.start_time = SystemTime::now();
        meta.software_version = format!("loadrig {} (lockstep)", env!("CARGO_PKG_VERSION"));
        meta.rig_config_toml = rig_toml.to_string();
        meta.extra.insert(
            "controller".into(),
            [("mode".to_string(), mode.describe())].into(),
        );
        let options = RecorderOptions {
            sync_to_disk: false,
            ..RecorderOptions::default()
        };
        let recorder = loadrig_record::Recorder::create(path, options, meta)?;
        let epoch = Instant::now();
        let host = LockstepHost::new(sim, seed).map_err(|e| LockstepError::Start(e.to_string()))?;
        let mut bench = LockstepBench {
            core: SessionCore::new(epoch, config, chain_config, chain),
            host,
            recorder: Some(recorder),
            epoch,
            now: epoch,
            mode,
            live: Vec::new(),
            events: Vec::new(),
            problems: Vec::new(),
            frames: 0,
            pending_mode: None,
            prompt,
            stop,
        };
        bench.host.send(HostMsg::Hello {
            protocol_version: PROTOCOL_VERSION,
        });
        let first = bench
            .host
            .next_telemetry()
            .map_err(|e| LockstepError::Start(e.to_string()))?;
        bench.now = bench.epoch + Duration::from_micros(first.time_us);
        let handshake = bench.host.handshake_reply().copied().ok_or_else(|| {
            LockstepError::Start("the simulated device did not answer the handshake".into())
        })?;
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        bench.feed(Input::Connected(Connected {
            handshake,
            port: Arc::from("the lockstep simulated rig"),
            reconnect: false,
            reply: Some(tx),
            note: String::new(),
        }));
        for _ in 0..1000 {
            if let Ok(r) = rx.try_recv() {
                r.map_err(|e| LockstepError::Start(e.to_string()))?;
                return Ok(bench);
            }
            bench
                .step(&mut Vec::new(), &mut Vec::new())
                .map_err(LockstepError::Start)?;
        }
        Err(LockstepError::Start(
            "the drive mode was never acknowledged".into(),
        ))
    }

    /// Finish the recording; the file's summary.
    pub fn finish(
        mut self,
    ) -> Result<loadrig_record::RecordingSummary, loadrig_record::RecordError> {
        self.feed(Input::Disconnect {
            why: "the plan ended".into(),
        });
        match self.recorder.take() {
            Some(r) => r.finish(),
            None => Err(loadrig_record::RecordError::Closed),
        }
    }

    fn t_s(&self) -> f64 {
        self.now.saturating_duration_since(self.epoch).as_secs_f64()
    }

    fn feed(&mut self, input: Input<'_>) {
        let Some(recorder) = self.recorder.as_ref() else {
            return;
        };
        let mut sinks = Sinks {
            host: &mut self.host,
            recorder,
            live: &mut self.live,
            events: &mut self.events,
        };
        self.core.handle(self.now, input, &mut sinks);
        for e in self.events.drain(..) {
            self.problems.extend(crate::run::problem(&e));
        }
    }

    /// One telemetry frame through the core, its truth recorded.
    fn step(
        &mut self,
        samples: &mut Vec<Sample>,
        truth: &mut Vec<TruthSample>,
    ) -> Result<(), String> {
        let t = self.host.next_telemetry().map_err(|e| e.to_string())?;
        self.now = self.epoch + Duration::from_micros(t.time_us);
        for m in self.host.replies() {
            self.feed(Input::Device(m));
        }
        self.feed(Input::Telemetry {
            newest: t,
            stale: &[],
            external: None,
        });
        self.feed(Input::Tick);
        let t_s = self.t_s();
        if let Some(tr) = self.host.rig().truth_at_telemetry() {
            truth.push(TruthSample {
                t_s,
                angle_rad: tr.shaft_angle_rad,
                torque_nm: tr.transducer_torque_nm,
            });
            if let Some(r) = &self.recorder {
                let _ = r.record_blocking(SimTruth {
                    t_s,
                    device_time_us: t.time_us,
                    shaft_angle_rad: tr.shaft_angle_rad,
                    motor_angle_rad: tr.motor_angle_rad,
                    shaft_velocity_rad_s: tr.shaft_velocity_rad_s,
                    motor_velocity_rad_s: tr.motor_velocity_rad_s,
                    transducer_torque_nm: tr.transducer_torque_nm,
                    current_a: tr.current_a,
                    clutch_torque_nm: tr.clutch_torque_nm,
                });
            }
        }
        samples.extend(self.live.drain(..).map(|l| sample_of(&l)));
        // A heartbeat every 10 frames, as the live link sends one when idle
        // (harmless beside the set points while armed).
        self.frames += 1;
        if self.frames.is_multiple_of(10) {
            self.host.send(HostMsg::Heartbeat {
                host_time_us: t.time_us,
            });
        }
        Ok(())
    }
}

impl Bench for LockstepBench {
    fn command(&mut self, command: CoreCommand) -> Result<(), CommandError> {
        if let CoreCommand::SetMode(m) = &command {
            self.pending_mode = Some(*m);
        }
        let (tx, rx) = std::sync::mpsc::sync_channel(1);
        self.feed(Input::Command(command, Some(tx)));
        // Commands the device acknowledges are answered when the ack comes.
        for _ in 0..2000 {
            if let Ok(result) = rx.try_recv() {
                if let (Ok(()), Some(m)) = (&result, self.pending_mode.take()) {
                    self.mode = m;
                }
                self.pending_mode = None;
                return result;
            }
            if let Err(e) = self.step(&mut Vec::new(), &mut Vec::new()) {
                return Err(CommandError::Invalid(e));
            }
        }
        Err(CommandError::Timeout { timeout_ms: 2000 })
    }

    fn advance(
        &mut self,
        seconds: f64,
        samples: &mut Vec<Sample>,
        truth: &mut Vec<TruthSample>,
    ) -> Result<(), String> {
        let end = self.t_s() + seconds;
        while self.t_s() < end {
            self.step(samples, truth)?;
        }
        Ok(())
    }

    fn now_s(&self) -> f64 {
        self.t_s()
    }

    fn mark(&mut self, mark: TestMark) {
        if let Some(r) = &self.recorder {
            let _ = r.record_blocking(mark);
        }
    }

    fn attach(&mut self, name: &str, text: &str) {
        if let Some(r) = &self.recorder {
            let _ = r.try_attach(FileAttachment {
                name: name.into(),
                media_type: loadrig_record::TOML_MEDIA_TYPE.into(),
                t_s: self.t_s(),
                data: text.as_bytes().to_vec(),
            });
        }
    }

    fn stop_requested(&mut self) -> Option<String> {
        (self.stop)().then(|| "stopped by the operator".to_string())
    }

    fn problem(&mut self) -> Option<String> {
        (!self.problems.is_empty()).then(|| self.problems.remove(0))
    }

    fn prompt(&mut self, message: &str) -> bool {
        (self.prompt)(message)
    }

    fn mode(&self) -> ControlMode {
        self.mode
    }
}
