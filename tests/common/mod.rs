//! Shared set-up of the end-to-end tests: temporary folders under Cargo's
//! target directory, and a lockstep ARC staircase to record.

#![allow(dead_code)]

use std::path::PathBuf;

use loadrig_lab::experiments::Trace;
use loadrig_lab::experiments::paper::{self, TargetSpec};
use loadrig_session::gains::GainSets;
use loadrig_sim::SimConfig;

/// A fresh, empty folder `<target tmp>/<suite>/<pid>-<name>`.
pub fn tmp_dir(suite: &str, name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join(suite)
        .join(format!("{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("a temporary folder");
    dir
}

/// The ARC over the device servo with the shipped gains on the built-in
/// rig (seed 1) through `levels_nm`, each held 1.5 s.
pub fn arc_staircase(levels_nm: &[f64]) -> Trace {
    let g = GainSets::shipped().expect("the shipped gains load");
    let job = paper::torque_job(
        &SimConfig::ht04(),
        &g,
        &g.arc,
        1,
        TargetSpec::TorqueLevels {
            levels_nm: levels_nm.to_vec(),
            step_s: 1.5,
        },
        1.5 * levels_nm.len() as f64,
    );
    paper::run_jobs(std::slice::from_ref(&job), 1)
        .pop()
        .expect("one result")
        .expect("the staircase runs")
}
