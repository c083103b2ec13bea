//! The live session's control step, as the control thread runs it on every
//! telemetry frame: the frame's bytes in → decode → `Measurement` →
//! `Chain::step` → set point clamped and framed (bytes out). The frames
//! are real ones, recorded from a lockstep run of the same controller on
//! the simulated rig, replayed in order.
//!
//!     cargo bench -p loadrig-lab --bench control_step
//!
//! Besides criterion's mean, the bench prints the p50 / p99 / max of
//! individually timed steps (200 000 of each controller).

// criterion_group! generates an undocumented public `benches` function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use loadrig_control::{
    Chain, ChainConfig, Controller, MotionLimits, MotionPlan, Reference, Target,
};
use loadrig_lab::experiments::paper::{CLUTCH_HOLD_NM, CLUTCH_SETTLE_S};
use loadrig_lab::experiments::{RunSetup, run};
use loadrig_proto::{
    Decoder, DeviceMsg, HostFrame, HostMsg, MAX_FRAME_LEN, Telemetry, encode_frame,
    encode_frame_vec,
};
use loadrig_session::RigLimits;
use loadrig_session::control_io;
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

/// One controller with its recorded telemetry frames and targets.
struct Case {
    name: &'static str,
    config: ChainConfig,
    frames: Vec<Vec<u8>>,
    targets: Vec<Target>,
}

fn case(name: &'static str, config: ChainConfig, torque: bool, gains: &GainSets) -> Case {
    let mut sim = SimConfig::ht04();
    if !torque {
        sim.rig.clutch.mounted = false;
    }
    let setup = RunSetup {
        sim,
        seed: 1,
        clutch_nm: torque.then_some(CLUTCH_HOLD_NM),
        settle_s: if torque { CLUTCH_SETTLE_S } else { 0.1 },
        duration_s: 2.0,
        servo_gains: torque.then(|| gains.device.to_wire()),
        host_stalls: None,
    };
    let plan = MotionPlan::new(0.0, 1.5, &MotionLimits::trapezoidal(6.0, 60.0)).expect("plan");
    let trace = run(&setup, &config, |t| {
        if torque {
            Target::torque((t * 50.0).min(5.0))
        } else {
            Target::from_angle_sample(plan.sample(t))
        }
    })
    .expect("the lockstep run completes");
    let frames = trace
        .samples
        .iter()
        .map(|s| encode_frame_vec(&DeviceMsg::Telemetry(s.telemetry)).expect("frame"))
        .collect();
    let targets = trace.samples.iter().map(|s| s.target).collect();
    Case {
        name,
        config,
        frames,
        targets,
    }
}

/// The control thread's work for one frame.
struct Stepper {
    chain: Chain,
    decoder: Decoder<DeviceMsg>,
    limits: RigLimits,
    prev_time_s: Option<f64>,
    seq: u32,
    out: [u8; MAX_FRAME_LEN],
}

impl Stepper {
    fn new(config: &ChainConfig) -> Stepper {
        let sim = SimConfig::ht04();
        let d = &sim.device;
        Stepper {
            chain: Chain::new(config).expect("chain"),
            decoder: Decoder::new(),
            limits: RigLimits {
                torque_limit_nm: f64::from(d.torque_limit_nm),
                torque_trip_nm: f64::from(d.torque_trip_nm),
                angle_min_rad: f64::from(d.angle_min_rad),
                angle_max_rad: f64::from(d.angle_max_rad),
                velocity_limit_rad_s: f64::from(d.velocity_limit_rad_s),
                clutch_max_nm: f64::from(d.clutch_max_nm),
            },
            prev_time_s: None,
            seq: 0,
            out: [0; MAX_FRAME_LEN],
        }
    }

    /// Bytes of one telemetry frame in, bytes of one set point frame out.
    fn step(&mut self, frame: &[u8], target: &Target) -> usize {
        let mut telemetry: Option<Telemetry> = None;
        for &b in frame {
            if let Some(Ok(DeviceMsg::Telemetry(t))) = self.decoder.push(b) {
                telemetry = Some(t);
            }
        }
        let Some(t) = telemetry else { return 0 };
        let m = control_io::measurement(&t);
        let dt_s = self.prev_time_s.map_or(1e-3, |p| (m.time_s - p).max(1e-6));
        self.prev_time_s = Some(m.time_s);
        let command = self.chain.step(&m, target, dt_s);
        let (setpoint, _clamped) = self.limits.clamp(control_io::setpoint(&command));
        self.seq = self.seq.wrapping_add(1);
        let frame = HostFrame {
            seq: self.seq,
            msg: HostMsg::SetPoint(setpoint),
        };
        encode_frame(&frame, &mut self.out).map_or(0, |f| f.len())
    }
}

fn percentiles(case: &Case) {
    const N: usize = 200_000;
    let mut stepper = Stepper::new(&case.config);
    let mut ns = Vec::with_capacity(N);
    let n_frames = case.frames.len();
    for i in 0..N {
        let k = i % n_frames;
        if k == 0 {
            // Replay from the start: a fresh time base.
            stepper.prev_time_s = None;
            stepper
                .chain
                .reset(&loadrig_control::Measurement::default());
        }
        let t0 = Instant::now();
        let n = stepper.step(&case.frames[k], &case.targets[k]);
        ns.push(t0.elapsed().as_nanos() as f64);
        black_box(n);
    }
    ns.sort_by(f64::total_cmp);
    let p = |q: f64| ns[((q * N as f64) as usize).min(N - 1)] / 1000.0;
    eprintln!(
        "control step {}: p50 {:.2} µs, p99 {:.2} µs, p99.9 {:.2} µs, max {:.1} µs ({N} steps)",
        case.name,
        p(0.5),
        p(0.99),
        p(0.999),
        ns[N - 1] / 1000.0
    );
}

fn control_step(c: &mut Criterion) {
    let gains = GainSets::shipped().expect("shipped gains parse");
    let cases = [
        case("arc_device", gains.arc, true, &gains),
        case(
            "arc_vs_pid",
            gains.arc_over(&gains.arc_vs_pid),
            true,
            &gains,
        ),
        case("vs_pid", gains.vs_pid, false, &gains),
        case("pd", gains.pd, false, &gains),
    ];
    let mut g = c.benchmark_group("control_step");
    for case in &cases {
        let mut stepper = Stepper::new(&case.config);
        let mut k = 0;
        g.bench_function(case.name, |b| {
            b.iter(|| {
                k = (k + 1) % case.frames.len();
                if k == 0 {
                    stepper.prev_time_s = None;
                }
                black_box(stepper.step(&case.frames[k], &case.targets[k]))
            })
        });
    }
    g.finish();
    for case in &cases {
        percentiles(case);
    }
}

criterion_group!(benches, control_step);
criterion_main!(benches);
