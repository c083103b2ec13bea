//! The live [`Bench`]: a [`Session`] (the station's control thread over a
//! serial port or the built-in simulated rig's pty), its live samples, its
//! events and, on the simulated rig, its ground truth from the recorder's
//! mirror.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Receiver;
use std::time::{Duration, Instant};

use loadrig_control::Target;
use loadrig_record::{FileAttachment, Record, TestMark};
use loadrig_session::{
    Command, CommandError, ControlMode, CoreCommand, LiveSample, Session, SessionEvent,
};

use crate::judge::{Sample, TruthSample};
use crate::run::Bench;

/// How long a command may take to be answered.
const REQUEST_TIMEOUT: Duration = Duration::from_secs(3);

/// A [`Bench`] over a live session.
pub struct LiveBench<'a> {
    session: &'a Session,
    live: Receiver<LiveSample>,
    events: Receiver<SessionEvent>,
    truth: Option<Receiver<Record>>,
    /// Truth taken from the mirror and not handed out yet (newer than the
    /// newest frame handed out).
    truth_buf: std::collections::VecDeque<TruthSample>,
    /// Session time of the newest truth sample seen.
    truth_t_s: f64,
    now_s: f64,
    stop: Arc<AtomicBool>,
    problems: Vec<String>,
    prompt: Box<dyn FnMut(&str) -> bool + 'a>,
    on_event: Box<dyn FnMut(&SessionEvent) + 'a>,
}

impl<'a> LiveBench<'a> {
    /// Over `session` (connected), its live samples and events (taken from
    /// it), and, on the simulated rig, the recorder's mirror (switched on
    /// here) for the truth; `stop` set: the operator stops the plan;
    /// `prompt` asks the operator; `on_event` sees every session event.
    pub fn new(
        session: &'a Session,
        live: Receiver<LiveSample>,
        events: Receiver<SessionEvent>,
        truth: Option<(loadrig_record::Mirror, Receiver<Record>)>,
        stop: Arc<AtomicBool>,
        prompt: Box<dyn FnMut(&str) -> bool + 'a>,
        on_event: Box<dyn FnMut(&SessionEvent) + 'a>,
    ) -> Self {
        let truth = truth.map(|(mirror, rx)| {
            mirror.set_enabled(true);
            rx
        });
        let now_s = session.snapshot().t_s;
        LiveBench {
            session,
            live,
            events,
            truth,
            truth_buf: std::collections::VecDeque::new(),
            truth_t_s: f64::NEG_INFINITY,
            now_s,
            stop,
            problems: Vec::new(),
            prompt,
            on_event,
        }
    }

    /// Move the mirror's truth into the buffer.
    fn pull_truth(&mut self) {
        if let Some(rx) = &self.truth {
            while let Ok(r) = rx.try_recv() {
                if let Record::SimTruth(t) = r {
                    self.truth_t_s = self.truth_t_s.max(t.t_s);
                    self.truth_buf.push_back(TruthSample {
                        t_s: t.t_s,
                        angle_rad: t.shaft_angle_rad,
                        torque_nm: t.transducer_torque_nm,
                    });
                }
            }
        }
    }

    /// Hand out the buffered truth up to `t_s`.
    fn hand_truth(&mut self, t_s: f64, truth: &mut Vec<TruthSample>) {
        while self.truth_buf.front().is_some_and(|s| s.t_s <= t_s) {
            truth.extend(self.truth_buf.pop_front());
        }
    }

    fn take_events(&mut self) {
        while let Ok(e) = self.events.try_recv() {
            self.problems.extend(crate::run::problem(&e));
            (self.on_event)(&e);
        }
    }
}

/// A live sample as a step sees it.
pub fn sample_of(l: &LiveSample) -> Sample {
    Sample {
        t_s: l.t_s,
        armed: l.armed,
        angle_rad: f64::from(l.telemetry.shaft_angle_rad),
        velocity_rad_s: f64::from(l.telemetry.shaft_velocity_rad_s),
        torque_nm: f64::from(l.telemetry.torque_nm),
        target: l.target.map(|t| match t {
            Target::Angle { angle_rad, .. } => angle_rad,
            Target::Torque { torque_nm } => torque_nm,
        }),
    }
}

impl Bench for LiveBench<'_> {
    fn command(&mut self, command: CoreCommand) -> Result<(), CommandError> {
        self.session.request(command, REQUEST_TIMEOUT)
    }

    fn advance(
        &mut self,
        seconds: f64,
        samples: &mut Vec<Sample>,
        truth: &mut Vec<TruthSample>,
    ) -> Result<(), String> {
        let end_s = self.now_s + seconds;
        // A frame a millisecond: the wall clock bounds the wait when frames
        // stop coming.
        let deadline = Instant::now() + Duration::from_secs_f64(seconds + 0.5);
        loop {
            match self.live.recv_timeout(Duration::from_millis(5)) {
                Ok(l) => {
                    self.now_s = self.now_s.max(l.t_s);
                    samples.push(sample_of(&l));
                    while let Ok(l) = self.live.try_recv() {
                        self.now_s = self.now_s.max(l.t_s);
                        samples.push(sample_of(&l));
                    }
                }
                Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                    return Err("the session's control thread stopped".into());
                }
            }
            self.pull_truth();
            self.hand_truth(self.now_s, truth);
            self.take_events();
            if self.now_s >= end_s || self.stop.load(Ordering::SeqCst) {
                return Ok(());
            }
            if Instant::now() >= deadline {
                if !self.session.is_running() {
                    return Err("the session's control thread stopped".into());
                }
                // No frames (disarmed and not connected?): time passes on
                // the wall clock.
                self.now_s = self.now_s.max(self.session.snapshot().t_s).max(end_s);
                return Ok(());
            }
        }
    }

    fn now_s(&self) -> f64 {
        self.now_s
    }

    fn catch_up(&mut self, truth: &mut Vec<TruthSample>) {
        if self.truth.is_none() {
            return;
        }
        // The truth comes through the recorder's writer thread, a little
        // behind the frames: wait (at most a second) until it has passed
        // the newest frame.
        let deadline = Instant::now() + Duration::from_secs(1);
        loop {
            self.pull_truth();
            if self.truth_t_s >= self.now_s || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        self.hand_truth(self.now_s, truth);
    }

    fn mark(&mut self, mark: TestMark) {
        let _ = self
            .session
            .request(Command::Record(Box::new(mark.into())), REQUEST_TIMEOUT);
    }

    fn attach(&mut self, name: &str, text: &str) {
        let _ = self.session.request(
            Command::Attach(FileAttachment {
                name: name.into(),
                media_type: loadrig_record::TOML_MEDIA_TYPE.into(),
                t_s: self.now_s,
                data: text.as_bytes().to_vec(),
            }),
            REQUEST_TIMEOUT,
        );
    }

    fn stop_requested(&mut self) -> Option<String> {
        self.stop
            .load(Ordering::SeqCst)
            .then(|| "stopped by the operator".to_string())
    }

    fn problem(&mut self) -> Option<String> {
        self.take_events();
        (!self.problems.is_empty()).then(|| self.problems.remove(0))
    }

    fn prompt(&mut self, message: &str) -> bool {
        (self.prompt)(message)
    }

    fn mode(&self) -> ControlMode {
        self.session.snapshot().mode
    }
}
