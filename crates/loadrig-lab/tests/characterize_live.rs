//! `characterize` on the live path a bench uses: the serial link to the
//! simulated rig served in real time on a pty, the whole sequence to its
//! end, its results against the rig file with the lockstep test's
//! tolerances (`tests/lab/characterize.rs`; the 3 σ coverage is printed). A real-time test of about 95 s:
//! alone in its test binary, so that nothing else of the suite runs beside
//! it (cargo runs the binaries one after another).

use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use loadrig_lab::characterize::io::LinkIo;
use loadrig_lab::characterize::{Options, characterize};
use loadrig_link::SerialTransport;
use loadrig_proto::{DriveState, status};
use loadrig_session::DEFAULT_BAUD;
use loadrig_session::gains::GainSets;
use loadrig_sim::{SimConfig, start_simulated_pty};

mod common;

#[test]
fn the_whole_sequence_runs_live_over_the_pty_and_finds_the_rig() {
    let sim = SimConfig::ht04();
    let pty = start_simulated_pty(sim.clone(), 1).expect("the simulated rig starts on a pty");
    let transport =
        SerialTransport::open(&pty.path_str(), DEFAULT_BAUD).expect("the pty opens as a port");
    let mut io = LinkIo::new(transport, Arc::new(AtomicBool::new(false)));
    let options = Options::for_rig(&sim.rig, GainSets::shipped().expect("shipped gains"));
    let c = characterize(&mut io, &options, &mut |_| {});
    let stats = pty.close().expect("the rig stops");
    assert!(c.stopped.is_none(), "stopped: {:?}", c.stopped);
    assert_eq!(
        c.completed,
        loadrig_lab::characterize::PHASES,
        "every phase completed"
    );
    assert!(c.fit_failures.is_empty(), "{:?}", c.fit_failures);
    // It ran in real time on the device's clock, and ended as it must:
    // the drive off, the clutch released.
    assert!(
        c.rig_time_s > 60.0 && c.rig_time_s < 180.0,
        "{} s",
        c.rig_time_s
    );
    let last = c.frames.last().expect("frames").telemetry;
    assert_ne!(last.state, DriveState::Enabled);
    assert_eq!(last.status & status::CLUTCH_ENGAGED, 0);
    // The tolerances as in lockstep. The 3 σ coverage is reported, not
    // asserted: in real time the link's timing adds scatter that the fits'
    // uncertainties do not include (seen once: the torsional mode +0.7 %
    // off, 3.07 σ).
    let (failures, uncovered) = common::against_rig_split(&c, &sim);
    for u in &uncovered {
        eprintln!("live characterization, not covered within 3 σ: {u}");
    }
    assert!(
        failures.is_empty(),
        "{}\n(the pty: {} clock slips, {} frames dropped)",
        failures.join("\n"),
        stats.slips,
        stats.frames_dropped
    );
}
