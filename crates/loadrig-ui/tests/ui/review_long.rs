//! Review of a long recording, through the real window: it opens on the
//! overview the recorder attached (no report, a warning that says so), and
//! zooming in to a short range reads every sample of that range through
//! the chunk index. The threshold is lowered so that a 90 s file counts as
//! long; the one-hour figures come from `cargo bench -p loadrig-ui --bench
//! review_hour`.

use crate::common;

use std::time::Duration;

use common::*;
use egui_kittest::kittest::Queryable;
use loadrig_record::{Recorder, RecorderOptions, SessionMetadata, SetPointSample, TelemetrySample};
use loadrig_session::ControlMode;
use loadrig_ui::StationApp;
use loadrig_ui::signals::col;

const SECONDS: u32 = 90;

/// 90 s at 1 kHz: a torque that steps by 1 N·m every 10 s, and its target.
fn write_recording(path: &std::path::Path) {
    let recorder = Recorder::create(
        path,
        RecorderOptions {
            chunk_size: 64 * 1024,
            ..RecorderOptions::default()
        },
        SessionMetadata::new("torque-arc"),
    )
    .expect("create");
    for ms in 0..SECONDS * 1000 {
        let t_s = f64::from(ms) * 1e-3;
        let target = f64::from(ms / 10_000);
        recorder
            .record_blocking(TelemetrySample {
                t_s,
                seq: ms,
                torque_nm: target + 0.01 * (t_s * 50.0).sin(),
                ..TelemetrySample::default()
            })
            .expect("telemetry");
        recorder
            .record_blocking(SetPointSample {
                t_s,
                seq: ms,
                kind: "torque".into(),
                torque_nm: Some(target),
                target_torque_nm: Some(target),
                ..SetPointSample::default()
            })
            .expect("setpoint");
    }
    recorder.finish().expect("finish");
}

#[test]
fn a_long_recording_opens_on_its_overview_and_reads_samples_when_zoomed() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("long.mcap");
    write_recording(&path);

    let mut app = StationApp::new(options(dir.path(), ControlMode::PositionPd));
    app.panels.review.full_read_max_frames = 10_000;
    let mut h = harness(app);
    h.get_by_label("Review").click();
    h.run();
    let field = h.get_by_label("Recording path");
    field.focus();
    field.type_text(&path.display().to_string());
    h.run();
    h.get_by_label("Open as A").click();
    wait_until(
        &mut h,
        Duration::from_secs(20),
        "the recording opened",
        |a| a.panels.review.a.is_some() || matches!(a.panels.review.message, Some(Err(_))),
    );
    h.run();
    assert!(
        h.state().panels.review.a.is_some(),
        "{:?} (path field {:?})",
        h.state().panels.review.message,
        h.state().panels.review.path_field
    );
    assert!(shows(&h, "a long recording (90000 telemetry frames"));
    assert!(shows(&h, "no report: not computed in review"));
    assert!(shows(&h, "overview: minimum and maximum per bucket"));
    {
        let a = h.state().panels.review.a.as_ref().expect("opened");
        let index = a.index.as_ref().expect("opened by its index");
        // The envelope: a few rows per bucket, not every sample.
        assert!(a.history.len() < 20_000, "{} rows", a.history.len());
        let (lo, hi) = a
            .history
            .min_max(col::TORQUE, 0.0, f64::from(SECONDS))
            .expect("torque in the overview");
        assert!(lo < 0.0 && (7.99..8.02).contains(&hi), "{lo} … {hi}");
        assert!(index.detail.is_none());
    }
    // Every sample is needed for a CSV: refused on the overview.
    h.get_by_label("Export CSV").click();
    h.run();
    assert!(shows(&h, "the CSV holds every sample: zoom in"));

    // Zoom in to 10 s: every sample of it is read.
    h.state_mut().panels.review.view.x_range = (40.0, 50.0);
    h.step();
    wait_until(
        &mut h,
        Duration::from_secs(20),
        "the range's samples read",
        |a| {
            a.panels
                .review
                .a
                .as_ref()
                .is_some_and(|a| !a.history_for(40.0, 50.0).1)
        },
    );
    h.state_mut().panels.review.view.x_range = (40.0, 50.0);
    h.run();
    assert!(!shows(&h, "overview: minimum and maximum per bucket"));
    {
        let a = h.state().panels.review.a.as_ref().expect("opened");
        let (history, envelope) = a.history_for(40.0, 50.0);
        assert!(!envelope);
        let samples = history.samples(col::TORQUE, 40.0, 50.0);
        assert!(
            (9_990..=10_001).contains(&samples.len()),
            "{} samples in 10 s at 1 kHz",
            samples.len()
        );
        // 4 N·m from 40 s, 5 N·m from 50 s.
        assert!(
            samples
                .iter()
                .all(|&(t, v)| (3.98..4.02).contains(&v) || (t >= 49.999 && v > 4.9)),
        );
        assert!(history.len() < 45_000, "only the range around the view");
    }
    h.state_mut().panels.review.view.x_range = (40.0, 50.0);
    h.get_by_label("Export CSV").click();
    h.run();
    let csv = std::fs::read_dir(dir.path().join("exports"))
        .expect("exports")
        .filter_map(Result::ok)
        .find(|e| e.path().extension().is_some_and(|x| x == "csv"))
        .expect("a CSV written");
    let lines = std::fs::read_to_string(csv.path())
        .expect("read")
        .lines()
        .count();
    assert!((9_990..=10_002).contains(&lines), "{lines} lines");
}
