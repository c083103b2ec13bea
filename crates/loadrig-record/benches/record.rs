//! Recording throughput: telemetry-sized records through a `RecorderHandle`
//! into a real file, `finish` included.
//!
//! `cargo bench -p loadrig-record --bench record`

// `criterion_group!` defines `pub fn benches` with no doc comment, and a
// doc comment on the macro call does not reach it.
#![allow(missing_docs)]

use std::hint::black_box;
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use loadrig_record::{Recorder, RecorderOptions, SessionMetadata, TelemetrySample};

/// Records per measured recording.
const N: u32 = 100_000;

fn telemetry(i: u32) -> TelemetrySample {
    let t = f64::from(i) * 1e-3;
    TelemetrySample {
        t_s: t,
        device_time_us: 1_000_000 + u64::from(i) * 1000,
        seq: i,
        motor_angle_rad: (t * 3.0).sin() * 0.1,
        shaft_angle_rad: (t * 3.0).sin() * 0.099 + 1e-5 * (t * 917.0).sin(),
        motor_velocity_rad_s: (t * 3.0).cos() * 0.3,
        shaft_velocity_rad_s: (t * 3.0).cos() * 0.297,
        torque_nm: 2.5 + 0.1 * (t * 7.0).sin() + 0.01 * (t * 1234.5).sin(),
        current_a: 2.77 + 0.11 * (t * 7.0).sin(),
        state: "Enabled".into(),
        state_code: 1,
        mode: "Position".into(),
        mode_code: 2,
        faults: 0,
        status: 0b101,
        last_setpoint_seq: i.saturating_sub(1),
    }
}

fn record_to_file(c: &mut Criterion) {
    let dir = tempfile::Builder::new()
        .prefix("loadrig-record-bench-")
        .tempdir()
        .expect("a temporary folder");
    let mut group = c.benchmark_group("record");
    group.throughput(Throughput::Elements(u64::from(N)));
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(15));
    let mut run = 0u64;
    group.bench_function("telemetry_to_file_zstd", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                run += 1;
                let path = dir.path().join(format!("bench-{run}.mcap"));
                let start = Instant::now();
                let recorder = Recorder::create(
                    &path,
                    RecorderOptions::default(),
                    SessionMetadata::new("bench"),
                )
                .expect("create");
                for i in 0..N {
                    recorder
                        .record_blocking(black_box(telemetry(i)))
                        .expect("queued");
                }
                let summary = recorder.finish().expect("finish");
                total += start.elapsed();
                assert_eq!(summary.dropped_records, 0);
                assert_eq!(summary.messages_per_topic["/telemetry"], u64::from(N));
                std::fs::remove_file(&path).expect("remove");
            }
            total
        });
    });
    group.finish();
}

criterion_group!(benches, record_to_file);
criterion_main!(benches);
