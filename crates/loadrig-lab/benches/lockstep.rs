//! Lockstep speed: simulated seconds per wall second of a closed position
//! loop (PD on the PC, real frames both ways, device core, physics at
//! 10 kHz), i.e. exactly what `loadrig reproduce` runs.
//!
//!     cargo bench -p loadrig-lab --bench lockstep

// criterion_group! generates an undocumented public `benches` function.
#![allow(missing_docs)]

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use loadrig_control::{MotionLimits, MotionPlan, Reference, Target};
use loadrig_lab::experiments::{RunSetup, run};
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

fn closed_position_loop(c: &mut Criterion) {
    let gains = GainSets::shipped().expect("shipped gains parse");
    let mut sim = SimConfig::ht04();
    sim.rig.clutch.mounted = false;
    let setup = RunSetup {
        sim,
        seed: 1,
        clutch_nm: None,
        settle_s: 0.0,
        duration_s: 1.0,
        servo_gains: None,
        host_stalls: None,
    };
    let plan =
        MotionPlan::new(0.0, 1.0, &MotionLimits::trapezoidal(6.0, 60.0)).expect("valid plan");
    let mut g = c.benchmark_group("lockstep");
    // One element = one simulated second (plus the 50 ms tare idle).
    g.throughput(Throughput::Elements(1));
    g.sample_size(20);
    g.bench_function("pd_position_loop_1s", |b| {
        b.iter(|| {
            run(&setup, &gains.pd, |t| {
                Target::from_angle_sample(plan.sample(t))
            })
            .expect("run completes")
        })
    });
    g.finish();
}

criterion_group!(benches, closed_position_loop);
criterion_main!(benches);
