//! A characterization run written as a session recording: every frame's
//! `/telemetry`, the `/setpoint` sent after it (with the controller's
//! target in the closed-loop phases), `/sim/truth` on the simulated rig,
//! an event at each phase, and the results as JSON in the metadata record
//! `characterization` (`loadrig report` and MCAP viewers read it like any
//! session).

use std::collections::BTreeMap;
use std::path::Path;

use loadrig_record::{
    Event, RecordError, Recorder, RecorderOptions, RecordingSummary, SessionMetadata,
};

use super::Characterization;
use loadrig_session::records;

/// Write `c` to a new recording at `path`; `rig_toml` is the rig file the
/// run used (recorded with it).
pub fn record_run(
    c: &Characterization,
    path: &Path,
    rig_toml: &str,
    results_json: &str,
) -> Result<RecordingSummary, RecordError> {
    let mut metadata = SessionMetadata::new("characterize");
    metadata.software_version = concat!("loadrig ", env!("CARGO_PKG_VERSION")).into();
    metadata.rig_config_toml = rig_toml.to_string();
    metadata.extra.insert(
        "characterization".into(),
        BTreeMap::from([("json".to_string(), results_json.to_string())]),
    );
    let rec = Recorder::create(path, RecorderOptions::default(), metadata)?;
    let t0_us = c.frames.first().map_or(0, |f| f.telemetry.time_us);
    let t_s = |us: u64| us.saturating_sub(t0_us) as f64 * 1e-6;
    let mut phase = "";
    let mut seq = 0u32;
    for f in &c.frames {
        let t = t_s(f.telemetry.time_us);
        if f.phase != phase {
            phase = f.phase;
            rec.record_blocking(Event {
                t_s: t,
                kind: "note".into(),
                detail: format!("characterize: {phase}"),
            })?;
        }
        rec.record_blocking(records::telemetry(t, &f.telemetry))?;
        if let Some(sp) = &f.setpoint {
            seq = seq.wrapping_add(1);
            let mut s = records::bare_setpoint(t, seq, sp);
            if let Some(target) = &f.target {
                records::with_target(&mut s, target);
            }
            rec.record_blocking(s)?;
        }
        if let Some(truth) = &f.truth {
            rec.record_blocking(crate::builtin::truth_record(t, f.telemetry.time_us, truth))?;
        }
    }
    let end = c.frames.last().map_or(0.0, |f| t_s(f.telemetry.time_us));
    rec.record_blocking(Event {
        t_s: end,
        kind: "note".into(),
        detail: match &c.stopped {
            None => "characterize: finished".into(),
            Some(why) => format!("characterize: stopped: {why}"),
        },
    })?;
    rec.finish()
}
