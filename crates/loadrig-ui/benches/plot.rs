//! CPU time per UI frame of the live plots with 8 signals × 10 minutes ×
//! 1 kHz of history (4.8 million samples): the plot panel run in a
//! headless egui context (layout, decimation, egui_plot, tessellation; the
//! GPU's share is not counted), N frames per scenario, percentiles printed.
//!
//!     cargo bench -p loadrig-ui --bench plot
//!
//! Scenarios: following the newest 10 s while 16 new samples arrive per
//! frame (live at 60 fps), and the whole 10 minutes in view (the
//! decimation's worst case). Goal: p95 ≤ 8 ms on the 2-core machine.
//! `LOADRIG_BENCH_FRAMES` sets N (default 300).

use std::time::Instant;

use loadrig_ui::history::History;
use loadrig_ui::panels::plots::{self, PlotView, Trace};
use loadrig_ui::signals::{self, col};

const RATE_HZ: f64 = 1000.0;
const SECONDS: f64 = 600.0;

fn sample(i: usize) -> [f32; col::COUNT] {
    let t = i as f64 / RATE_HZ;
    let mut v = [f32::NAN; col::COUNT];
    let target = 100.0 * ((t / 20.0).floor() % 3.0 + 1.0);
    let shaft = target - 2.0 * (-(t % 20.0)).exp() + 0.05 * (t * 377.0).sin();
    v[col::TARGET_ANGLE] = target as f32;
    v[col::SHAFT_ANGLE] = shaft as f32;
    v[col::TARGET_TORQUE] = (2.5 * ((t / 1.5).floor() % 5.0)) as f32;
    v[col::TORQUE] = v[col::TARGET_TORQUE] + (0.06 * (t * 800.0).sin()) as f32;
    v[col::ANGLE_ERROR] = (target - shaft) as f32;
    v[col::TORQUE_ERROR] = (0.06 * (t * 800.0).sin()) as f32;
    v[col::THETA1] = (1500.0 + 100.0 * (t * 0.1).sin()) as f32;
    v[col::THETA2] = (4.4 + 0.2 * (t * 0.3).cos()) as f32;
    v
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn run(name: &str, frames: usize, history: &mut History, view: &mut PlotView, live: bool) {
    let ctx = egui::Context::default();
    let mut next = history.len();
    let mut times = Vec::with_capacity(frames);
    let mut points = 0;
    for frame in 0..frames + 10 {
        if live {
            for _ in 0..16 {
                history.push(next as f64 / RATE_HZ, &sample(next));
                next += 1;
            }
        }
        let input = egui::RawInput {
            screen_rect: Some(egui::Rect::from_min_size(
                egui::Pos2::ZERO,
                egui::vec2(1200.0, 900.0),
            )),
            time: Some(frame as f64 / 60.0),
            ..Default::default()
        };
        let start = Instant::now();
        let mut output = ctx.run_ui(input, |ui| {
            egui::CentralPanel::default().show(ui, |ui| {
                plots::toolbar(ui, view, history.time_span().map(|s| s.1), true);
                let trace = Trace {
                    history,
                    x_offset: 0.0,
                    suffix: "",
                    real_angle: "RealAngle_PID_V",
                    secondary: false,
                    envelope: false,
                };
                plots::show(ui, "bench", view, &[trace]);
            });
        });
        output.textures_delta.clear();
        let primitives = ctx.tessellate(output.shapes, output.pixels_per_point);
        std::hint::black_box(primitives);
        let dt = start.elapsed().as_secs_f64() * 1e3;
        if frame >= 10 {
            times.push(dt);
            points = view.last_points;
        }
    }
    times.sort_by(f64::total_cmp);
    println!(
        "{name:<40} frames {frames:>4}  p50 {:6.2} ms  p95 {:6.2} ms  max {:6.2} ms  ({} points to egui_plot per frame)",
        percentile(&times, 0.5),
        percentile(&times, 0.95),
        times.last().copied().unwrap_or(0.0),
        points
    );
}

fn main() {
    let frames: usize = std::env::var("LOADRIG_BENCH_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let n = (SECONDS * RATE_HZ) as usize;
    let fill = Instant::now();
    let mut history = signals::new_history(n);
    for i in 0..n {
        history.push(i as f64 / RATE_HZ, &sample(i));
    }
    println!(
        "history: 8 signals × {n} samples ({SECONDS} s at {RATE_HZ} Hz) filled in {:.2} s",
        fill.elapsed().as_secs_f64()
    );

    let mut view = PlotView::live();
    run(
        "live, follow newest 10 s, +16 samples/frame",
        frames,
        &mut history,
        &mut view,
        true,
    );

    let mut view = PlotView::live();
    view.window_s = SECONDS;
    run(
        "live, follow newest 600 s (all)",
        frames,
        &mut history,
        &mut view,
        true,
    );

    let mut view = PlotView::review();
    view.zoom_all = true;
    run(
        "paused, all 10 minutes in view",
        frames,
        &mut history,
        &mut view,
        false,
    );

    // The decimation alone, for reference.
    let (t0, t1) = history.time_span().expect("span");
    let start = Instant::now();
    let reps = 50;
    let mut pts = 0;
    for _ in 0..reps {
        for c in 0..8 {
            pts += history.decimate(c, t0, t1, 1100).points.len();
        }
    }
    println!(
        "decimate 8 signals × 600 000 samples to 1100 columns: {:.2} ms per frame ({} points)",
        start.elapsed().as_secs_f64() * 1e3 / reps as f64,
        pts / reps
    );
}
