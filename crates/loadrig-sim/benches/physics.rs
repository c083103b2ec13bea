//! Cost of the rig physics: one physics step, one sensor read, one simulated
//! second of a closed position loop (10 000 steps + 1 000 reads; 1 ms of
//! wall time for it would be 1000x real time), and building a rig.
//!
//! Run: `cargo bench -p loadrig-sim --bench physics`.

// criterion_group! generates an undocumented public `benches` function.
#![allow(missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use loadrig_sim::{Physics, RigParams};

/// A rig in motion: the shaft slipping against the clutch, the motor driven
/// by a slowly varying command (the common, event-free step).
fn moving_rig() -> Physics {
    let mut phys = Physics::new(&RigParams::ht04(), 1);
    phys.set_clutch(true, 4.0);
    phys.advance(1.0);
    phys.set_current_command(8.0 / phys.torque_constant_nm_per_a());
    phys.advance(0.05);
    phys
}

fn bench_step(c: &mut Criterion) {
    let mut phys = moving_rig();
    let kt = phys.torque_constant_nm_per_a();
    let mut n = 0u64;
    c.bench_function("physics step (slipping, event-free)", |b| {
        b.iter(|| {
            n += 1;
            if n.is_multiple_of(10) {
                phys.set_current_command(black_box((8.0 + ((n / 10) % 7) as f64 * 0.1) / kt));
            }
            phys.step();
        })
    });

    // A stick-slip-heavy step mix: a PD loop settling against the friction
    // dead zone and the backlash (events every few steps at first).
    let fresh = Physics::new(&RigParams::ht04(), 2);
    c.bench_function(
        "closed loop: 1 s of a PD step to 100 deg (10k steps, 1k reads)",
        |b| {
            b.iter(|| {
                let mut phys = fresh.clone();
                let target = 100f64.to_radians();
                let mut previous = 0.0;
                for _ in 0..1000 {
                    let s = phys.read_sensors();
                    let v = (s.motor_angle_rad - previous) / 1e-3;
                    previous = s.motor_angle_rad;
                    let u = 20.0 * (target - s.shaft_angle_rad) - 0.4 * v;
                    phys.set_current_command(u / kt);
                    for _ in 0..10 {
                        phys.step();
                    }
                }
                black_box(phys.truth())
            })
        },
    );
}

fn bench_construction(c: &mut Criterion) {
    let params = RigParams::ht04();
    c.bench_function("Physics::new (8 matrix exponentials)", |b| {
        b.iter(|| black_box(Physics::new(black_box(&params), 3)))
    });
}

fn bench_sensors(c: &mut Criterion) {
    let mut phys = moving_rig();
    c.bench_function("read_sensors", |b| {
        b.iter(|| black_box(phys.read_sensors()))
    });
    c.bench_function("truth", |b| b.iter(|| black_box(phys.truth())));
}

criterion_group!(benches, bench_step, bench_sensors, bench_construction);
criterion_main!(benches);
