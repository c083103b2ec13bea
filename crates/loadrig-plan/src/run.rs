//! Running a plan through the session core: the [`Bench`] a runner drives
//! (the live session, or the core in lockstep), the results, the `/test`
//! marks.

use std::collections::BTreeMap;

use loadrig_record::TestMark;
use loadrig_session::{CommandError, ControlMode, CoreCommand, EventKind, SessionEvent};
use serde::{Deserialize, Serialize};

use crate::judge::{self, LimitResult, Measure, Sample, StepData, TruthSample};
use crate::model::{Action, Figure, Plan, Signal, Step};

/// What a plan runs on: the session core behind a live session or in
/// lockstep. Every rule of a session holds there (arming checks, limits,
/// e-stop, watchdog): the runner only sends the operator's commands.
pub trait Bench {
    /// Give the core one operator command and wait for its outcome.
    fn command(&mut self, command: CoreCommand) -> Result<(), CommandError>;
    /// Let about `seconds` of rig time pass, appending the frames and truth
    /// that came; an error is the rig lost (the message says why).
    fn advance(
        &mut self,
        seconds: f64,
        samples: &mut Vec<Sample>,
        truth: &mut Vec<TruthSample>,
    ) -> Result<(), String>;
    /// Session time of the newest frame, s.
    fn now_s(&self) -> f64;
    /// Append the truth up to the newest frame that has not come yet (the
    /// live session's comes a little behind its frames).
    fn catch_up(&mut self, truth: &mut Vec<TruthSample>) {
        let _ = truth;
    }
    /// Write a mark on `/test`.
    fn mark(&mut self, mark: TestMark);
    /// Attach a file to the recording.
    fn attach(&mut self, name: &str, text: &str);
    /// The operator asked to stop (Ctrl-C, the window's abort): why.
    fn stop_requested(&mut self) -> Option<String>;
    /// A fault, an e-stop or a lost link since last asked: what happened.
    fn problem(&mut self) -> Option<String>;
    /// Show `message` and wait for the operator; false: they declined.
    fn prompt(&mut self, message: &str) -> bool;
    /// The controller the session runs now.
    fn mode(&self) -> ControlMode;
}

/// A step's or the plan's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Every limit met.
    Pass,
    /// A limit failed (or a settle step timed out).
    Fail,
    /// Stopped: the envelope, a fault, the operator.
    Aborted,
}

impl Verdict {
    /// "pass", "fail" or "aborted".
    pub fn name(self) -> &'static str {
        match self {
            Verdict::Pass => "pass",
            Verdict::Fail => "fail",
            Verdict::Aborted => "aborted",
        }
    }
}

/// What a report plots for a step: the signal and the limit band.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PlotSpec {
    /// "encoder" or "transducer".
    pub signal: String,
    /// The band the limits allow around the target over the measurement
    /// window: `[t0_s, t1_s, lo, hi]` in the signal's units.
    pub band: Option<[f64; 4]>,
}

/// One step's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepResult {
    /// Position in the run, from 0.
    pub index: u32,
    /// Its name (`name [i/n]` inside a repeat).
    pub name: String,
    /// Its kind, e.g. "target".
    pub kind: String,
    /// Its verdict.
    pub verdict: Verdict,
    /// Its figures by key, in the units of files.
    pub figures: BTreeMap<String, f64>,
    /// Its limits, judged.
    pub limits: Vec<LimitResult>,
    /// Session time of its start, s.
    pub t_start_s: f64,
    /// Session time of its end, s.
    pub t_end_s: f64,
    /// Why it failed or was aborted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// What a report draws.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plot: Option<PlotSpec>,
}

/// A plan's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunResult {
    /// The plan's name.
    pub plan: String,
    /// Pass when every step passed.
    pub verdict: Verdict,
    /// The steps run, in order.
    pub steps: Vec<StepResult>,
    /// Why the plan was aborted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The operator stopped it (Ctrl-C, the window's abort).
    #[serde(default)]
    pub interrupted: bool,
}

/// Why a step stopped short.
enum Stop {
    /// The plan aborts: the reason; `operator`: asked for by the operator.
    Abort { reason: String, operator: bool },
}

/// Run `plan` on `bench`; `on_step` sees each step's result as it ends.
/// The drive is left disarmed and the clutch released whatever happened.
pub fn run(plan: &Plan, bench: &mut dyn Bench, on_step: &mut dyn FnMut(&StepResult)) -> RunResult {
    let mut r = Runner {
        plan,
        bench,
        results: Vec::new(),
        armed: false,
        target: None,
        on_step,
    };
    r.bench
        .attach(&format!("plan {}", plan_file_name(plan)), &plan.text);
    let t0 = r.bench.now_s();
    r.bench.mark(TestMark {
        t_s: t0,
        kind: "plan_start".into(),
        index: 0,
        name: plan.name.clone(),
        verdict: String::new(),
        detail: serde_json::json!({
            "description": plan.description,
            "file": plan.file_name(),
            "steps": plan.steps.len(),
        }),
    });
    let outcome = r.steps(&plan.steps, "");
    // Whatever happened: drive off, clutch released.
    let _ = r.bench.command(CoreCommand::Disarm);
    let _ = r.bench.command(CoreCommand::SetClutch {
        engaged: false,
        torque_nm: 0.0,
    });
    let (verdict, reason, interrupted) = match outcome {
        Err(Stop::Abort { reason, operator }) => (Verdict::Aborted, Some(reason), operator),
        Ok(()) if r.results.iter().all(|s| s.verdict == Verdict::Pass) => {
            (Verdict::Pass, None, false)
        }
        Ok(()) => (Verdict::Fail, None, false),
    };
    let result = RunResult {
        plan: plan.name.clone(),
        verdict,
        steps: std::mem::take(&mut r.results),
        reason,
        interrupted,
    };
    let t_end = r.bench.now_s();
    r.bench.mark(TestMark {
        t_s: t_end,
        kind: "plan_end".into(),
        index: 0,
        name: plan.name.clone(),
        verdict: verdict.name().into(),
        detail: serde_json::json!({
            "reason": result.reason,
            "interrupted": result.interrupted,
        }),
    });
    result
}

/// The attachment's file name of a plan.
pub fn plan_file_name(plan: &Plan) -> String {
    plan.path
        .file_name()
        .map_or_else(|| "plan.toml".into(), |n| n.to_string_lossy().into_owned())
}

struct Runner<'a> {
    plan: &'a Plan,
    bench: &'a mut dyn Bench,
    results: Vec<StepResult>,
    /// Armed by the runner (in `bench.mode()`).
    armed: bool,
    /// The present target, SI.
    target: Option<f64>,
    on_step: &'a mut dyn FnMut(&StepResult),
}

impl Runner<'_> {
    fn steps(&mut self, steps: &[Step], suffix: &str) -> Result<(), Stop> {
        for step in steps {
            if let Action::Repeat {
                count,
                steps,
                drift,
            } = &step.action
            {
                let first_index = self.results.len();
                for i in 1..=*count {
                    self.steps(steps, &format!("{suffix} [{i}/{count}]"))?;
                }
                if let Some(d) = drift {
                    self.drift_check(step, d, first_index, *count, suffix);
                }
                continue;
            }
            self.step(step, suffix)?;
        }
        Ok(())
    }

    fn drift_check(
        &mut self,
        step: &Step,
        d: &crate::model::DriftCheck,
        first_index: usize,
        count: u32,
        suffix: &str,
    ) {
        let name_of = |i: u32| format!("{}{suffix} [{i}/{count}]", d.step);
        let value = |name: &str| {
            self.results[first_index..]
                .iter()
                .find(|r| r.name == name)
                .and_then(|r| r.figures.get(&d.key).copied())
        };
        let (first, last) = (value(&name_of(1)), value(&name_of(count)));
        let now = self.bench.now_s();
        let key = format!("drift.{}", d.key);
        let mut figures = BTreeMap::new();
        let drift = first.zip(last).map(|(a, b)| b - a);
        if let Some(v) = drift {
            figures.insert(key.clone(), v);
        }
        let pass = drift.is_some_and(|v| v.abs() <= d.max);
        let limits = vec![LimitResult {
            figure: key,
            min: Some(-d.max),
            max: Some(d.max),
            value: drift,
            pass,
        }];
        let index = self.results.len() as u32;
        let result = StepResult {
            index,
            name: format!(
                "{}{suffix}: drift of {} between the first and last of {count}",
                step.name, d.step
            ),
            kind: "drift".into(),
            verdict: if pass { Verdict::Pass } else { Verdict::Fail },
            figures,
            limits,
            t_start_s: now,
            t_end_s: now,
            reason: (!pass).then(|| match drift {
                Some(v) => format!(
                    "{} moved by {v:.4} between the first and the last time through (limit ±{})",
                    d.key, d.max
                ),
                None => format!(
                    "{} was not produced by both the first and the last time through",
                    d.key
                ),
            }),
            plot: None,
        };
        self.finish(result);
    }

    fn finish(&mut self, result: StepResult) {
        self.bench.mark(TestMark {
            t_s: result.t_end_s,
            kind: "step_end".into(),
            index: result.index,
            name: result.name.clone(),
            verdict: result.verdict.name().into(),
            detail: serde_json::to_value(&result).unwrap_or_default(),
        });
        (self.on_step)(&result);
        self.results.push(result);
    }

    fn step(&mut self, step: &Step, suffix: &str) -> Result<(), Stop> {
        let index = self.results.len() as u32;
        let name = format!("{}{suffix}", step.name);
        let t_start_s = self.bench.now_s();
        self.bench.mark(TestMark {
            t_s: t_start_s,
            kind: "step_start".into(),
            index,
            name: name.clone(),
            verdict: String::new(),
            detail: serde_json::json!({ "kind": step.action.kind(), "line": step.line }),
        });
        let mut data = StepData::default();
        let outcome = self.act(step, &mut data);
        self.bench.catch_up(&mut data.truth);
        let t_end_s = self.bench.now_s();
        let (measure, failure, stop) = match outcome {
            Ok((m, failure)) => (m, failure, None),
            Err(stop) => (Measure::None, None, Some(stop)),
        };
        let controlled = Signal::of_mode(self.bench.mode());
        let figures = judge::figures(&data, &measure, controlled);
        let limits = judge::judge(&step.limits, &figures);
        let verdict = match (&stop, &failure) {
            (Some(_), _) => Verdict::Aborted,
            (None, Some(_)) => Verdict::Fail,
            (None, None) if limits.iter().all(|l| l.pass) => Verdict::Pass,
            (None, None) => Verdict::Fail,
        };
        let reason = match (&stop, failure) {
            (Some(Stop::Abort { reason, .. }), _) => Some(reason.clone()),
            (None, Some(f)) => Some(f),
            (None, None) => {
                let failed: Vec<String> = limits
                    .iter()
                    .filter(|l| !l.pass)
                    .map(|l| match l.value {
                        Some(v) => {
                            format!("{} = {v:.4} is not {}", l.figure, describe(l.min, l.max))
                        }
                        None => format!("{} was not measured", l.figure),
                    })
                    .collect();
                (!failed.is_empty()).then(|| failed.join("; "))
            }
        };
        let plot = self.plot_of(step, &measure, controlled);
        let result = StepResult {
            index,
            name,
            kind: step.action.kind().into(),
            verdict,
            figures,
            limits,
            t_start_s,
            t_end_s,
            reason,
            plot,
        };
        self.finish(result);
        match stop {
            Some(s) => Err(s),
            None => Ok(()),
        }
    }

    /// The limit band to draw: the target ± the tightest error limit.
    fn plot_of(&self, step: &Step, measure: &Measure, controlled: Signal) -> Option<PlotSpec> {
        let (target, t0, t1) = match *measure {
            Measure::Step {
                target,
                end_s,
                window_s,
                ..
            } => (Some(target), end_s - window_s, end_s),
            Measure::Window { window_s, end_s } => (self.target, end_s - window_s, end_s),
            Measure::Profile { start_s, end_s } => (None, start_s, end_s),
            Measure::Settled { .. } | Measure::None => return None,
        };
        let band = target.and_then(|r| {
            step.limits
                .iter()
                .filter(|l| {
                    l.signal == controlled
                        && matches!(l.figure, Figure::MaxError | Figure::MeanError)
                })
                .filter_map(|l| l.max)
                .reduce(f64::min)
                .map(|m| {
                    let r = controlled.to_display(r);
                    [t0, t1, r - m, r + m]
                })
        });
        Some(PlotSpec {
            signal: controlled.name().into(),
            band,
        })
    }

    /// Do the step; how to measure it and, for a settle step that timed
    /// out, why it failed.
    fn act(&mut self, step: &Step, data: &mut StepData) -> Result<(Measure, Option<String>), Stop> {
        match &step.action {
            Action::Target {
                mode,
                target,
                duration_s,
                window_s,
                settling_band,
            } => {
                self.arm_in(*mode)?;
                let from = match self.target {
                    Some(t) => t,
                    None => self.present_value(*mode, data)?,
                };
                let command = if mode.is_torque() {
                    CoreCommand::SetTargetTorqueNm(*target)
                } else {
                    CoreCommand::SetTargetDeg(target.to_degrees())
                };
                self.command(command, "set the target")?;
                self.target = Some(*target);
                let start_s = self.bench.now_s();
                self.run_for(*duration_s, data, |_| false)?;
                Ok((
                    Measure::Step {
                        from,
                        target: *target,
                        start_s,
                        end_s: self.bench.now_s(),
                        window_s: *window_s,
                        settling_band: *settling_band,
                    },
                    None,
                ))
            }
            Action::Hold {
                duration_s,
                window_s,
            } => {
                if !self.armed {
                    let mode = self.bench.mode();
                    self.arm_in(mode)?;
                }
                self.run_for(*duration_s, data, |_| false)?;
                Ok((
                    Measure::Window {
                        window_s: *window_s,
                        end_s: self.bench.now_s(),
                    },
                    None,
                ))
            }
            Action::Profile {
                mode,
                name,
                definition,
                text,
                duration_s,
            } => {
                self.arm_in(*mode)?;
                self.command(
                    CoreCommand::StartProfile {
                        name: name.clone(),
                        definition: definition.clone(),
                        text: text.clone(),
                    },
                    "start the profile",
                )?;
                let start_s = self.bench.now_s();
                self.run_for(*duration_s, data, |_| false)?;
                self.target = data.samples.iter().rev().find_map(|s| s.target);
                Ok((
                    Measure::Profile {
                        start_s,
                        end_s: self.bench.now_s(),
                    },
                    None,
                ))
            }
            Action::Clutch {
                engaged,
                torque_nm,
                settle_s,
            } => {
                if !engaged && self.armed && self.bench.mode().is_torque() {
                    self.disarm()?;
                }
                self.command(
                    CoreCommand::SetClutch {
                        engaged: *engaged,
                        torque_nm: *torque_nm,
                    },
                    "set the clutch",
                )?;
                self.run_for(*settle_s, data, |_| false)?;
                Ok((Measure::None, None))
            }
            Action::Tare => {
                if self.armed {
                    self.disarm()?;
                }
                self.run_for(0.2, data, |_| false)?;
                self.command(CoreCommand::Tare, "tare the transducer")?;
                self.run_for(0.05, data, |_| false)?;
                Ok((Measure::None, None))
            }
            Action::Settle {
                band,
                dwell_s,
                timeout_s,
            } => {
                let Some(target) = self.target else {
                    return Ok((Measure::None, Some("no target to settle at".into())));
                };
                if !self.armed {
                    let mode = self.bench.mode();
                    self.arm_in(mode)?;
                }
                let signal = Signal::of_mode(self.bench.mode());
                let start_s = self.bench.now_s();
                let (band, dwell_s) = (*band, *dwell_s);
                let mut inside_since: Option<f64> = None;
                let mut settled_at: Option<f64> = None;
                self.run_for(*timeout_s, data, |new| {
                    for s in new {
                        if (s.value(signal) - target).abs() <= band {
                            let since = *inside_since.get_or_insert(s.t_s);
                            if s.t_s - since >= dwell_s {
                                settled_at = Some(since);
                                return true;
                            }
                        } else {
                            inside_since = None;
                        }
                    }
                    false
                })?;
                Ok(match settled_at {
                    Some(t) => (
                        Measure::Settled {
                            settled_after_s: t - start_s,
                        },
                        None,
                    ),
                    None => (
                        Measure::None,
                        Some(format!(
                            "did not stay within ±{:.4} {} of the target for {dwell_s} s within the {timeout_s} s timeout",
                            signal.to_display(band),
                            signal.unit()
                        )),
                    ),
                })
            }
            Action::Prompt { message } => {
                if self.bench.prompt(message) {
                    Ok((Measure::None, None))
                } else {
                    // Stopped while the prompt waited (Ctrl-C), or declined.
                    let reason = self
                        .bench
                        .stop_requested()
                        .unwrap_or_else(|| format!("the operator declined the prompt {message:?}"));
                    Err(Stop::Abort {
                        reason,
                        operator: true,
                    })
                }
            }
            Action::Repeat { .. } => Ok((Measure::None, None)),
        }
    }

    /// The present reading of the mode's quantity (the step's `from` when
    /// no target was set yet).
    fn present_value(&mut self, mode: ControlMode, data: &mut StepData) -> Result<f64, Stop> {
        if data.samples.is_empty() {
            self.run_for(0.01, data, |_| false)?;
        }
        let signal = Signal::of_mode(mode);
        Ok(data.samples.last().map_or(0.0, |s| s.value(signal)))
    }

    fn command(&mut self, command: CoreCommand, what: &str) -> Result<(), Stop> {
        self.bench.command(command).map_err(|e| Stop::Abort {
            reason: format!("cannot {what}: {e}"),
            operator: false,
        })
    }

    fn disarm(&mut self) -> Result<(), Stop> {
        self.command(CoreCommand::Disarm, "disarm")?;
        self.armed = false;
        Ok(())
    }

    /// Armed in `mode`: disarm and change the mode if need be, then arm
    /// (retrying while the device is still taking the drive mode).
    fn arm_in(&mut self, mode: ControlMode) -> Result<(), Stop> {
        if self.armed && self.bench.mode() == mode {
            return Ok(());
        }
        if self.armed {
            self.disarm()?;
        }
        if self.bench.mode() != mode {
            self.command(CoreCommand::SetMode(mode), "change the mode")?;
            self.target = None;
        }
        let mut scratch = StepData::default();
        let mut waited_s = 0.0;
        loop {
            match self.bench.command(CoreCommand::Arm) {
                Ok(()) => break,
                Err(CommandError::NotReady { .. }) if waited_s < 2.0 => {
                    self.run_for(0.05, &mut scratch, |_| false)?;
                    waited_s += 0.05;
                }
                Err(e) => {
                    return Err(Stop::Abort {
                        reason: format!("cannot arm in {}: {e}", mode.name()),
                        operator: false,
                    });
                }
            }
        }
        self.armed = true;
        Ok(())
    }

    /// Let `duration_s` pass (or until `done` says so), checking the
    /// envelope, the device's faults and the operator's stop on every
    /// frame.
    fn run_for(
        &mut self,
        duration_s: f64,
        data: &mut StepData,
        mut done: impl FnMut(&[Sample]) -> bool,
    ) -> Result<(), Stop> {
        let end = self.bench.now_s() + duration_s;
        loop {
            let remaining = end - self.bench.now_s();
            if remaining <= 0.0 {
                return Ok(());
            }
            let before = data.samples.len();
            self.bench
                .advance(remaining.min(0.02), &mut data.samples, &mut data.truth)
                .map_err(|reason| Stop::Abort {
                    reason,
                    operator: false,
                })?;
            if let Some(reason) = self.bench.stop_requested() {
                return Err(Stop::Abort {
                    reason,
                    operator: true,
                });
            }
            if let Some(problem) = self.bench.problem() {
                return Err(Stop::Abort {
                    reason: problem,
                    operator: false,
                });
            }
            let new = &data.samples[before..];
            if let Some(breach) = new.iter().find_map(|s| self.breach(s)) {
                return Err(Stop::Abort {
                    reason: breach,
                    operator: false,
                });
            }
            if done(new) {
                return Ok(());
            }
        }
    }

    /// How `s` leaves the plan's envelope, if it does.
    fn breach(&self, s: &Sample) -> Option<String> {
        let e = &self.plan.envelope;
        // "Within, else breached": a reading that is not a number breaches.
        let angle_within = s.angle_rad >= e.angle_min_rad && s.angle_rad <= e.angle_max_rad;
        let torque_within = s.torque_nm.abs() <= e.torque_max_nm;
        let velocity_within = s.velocity_rad_s.abs() <= e.velocity_max_rad_s;
        if !angle_within {
            return Some(format!(
                "envelope breached at t = {:.3} s: the shaft angle {:.2}° left [{:.2}°, {:.2}°]",
                s.t_s,
                s.angle_rad.to_degrees(),
                e.angle_min_rad.to_degrees(),
                e.angle_max_rad.to_degrees()
            ));
        }
        if !torque_within {
            return Some(format!(
                "envelope breached at t = {:.3} s: the torque {:.3} N·m is beyond ±{} N·m",
                s.t_s, s.torque_nm, e.torque_max_nm
            ));
        }
        if !velocity_within {
            return Some(format!(
                "envelope breached at t = {:.3} s: the shaft velocity {:.1}°/s is beyond ±{:.1}°/s",
                s.t_s,
                s.velocity_rad_s.to_degrees(),
                e.velocity_max_rad_s.to_degrees()
            ));
        }
        None
    }
}

fn describe(min: Option<f64>, max: Option<f64>) -> String {
    match (min, max) {
        (Some(a), Some(b)) => format!("in [{a}, {b}]"),
        (Some(a), None) => format!(">= {a}"),
        (None, Some(b)) => format!("<= {b}"),
        (None, None) => "any".into(),
    }
}

/// A new file for a plan's run: `<log_dir>/<timestamp>-test.mcap`, or
/// `...-test-2.mcap` and so on when one of that name exists (two runs in
/// the same second).
pub fn new_recording_path(log_dir: &std::path::Path) -> std::path::PathBuf {
    let first = loadrig_record::default_path(log_dir, "test");
    let stem = first
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    (1..100)
        .map(|n| {
            if n == 1 {
                first.clone()
            } else {
                first.with_file_name(format!("{stem}-{n}.mcap"))
            }
        })
        .find(|p| !p.exists())
        .unwrap_or(first)
}

/// An event that ends a plan (a fault, an e-stop, the link lost), as the
/// line the run reports; `None` for any other event.
pub(crate) fn problem(e: &SessionEvent) -> Option<String> {
    matches!(
        e.kind,
        EventKind::Fault | EventKind::EStop | EventKind::LinkLoss
    )
    .then(|| format!("{} at t = {:.3} s: {}", e.kind.as_str(), e.t_s, e.detail))
}
