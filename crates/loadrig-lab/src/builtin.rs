//! The built-in simulated rig as a port the live session opens
//! ([`loadrig_session::Port::BuiltIn`]): the rig on a pty of its own, its
//! ground truth and its motor bus handed over as records. The session
//! itself knows nothing of the simulator.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc::Receiver;

use loadrig_record as rec;
use loadrig_session::gains::DeviceLoop;
use loadrig_session::{BuiltInRig, Port, RigRecord, RunningRig};
use loadrig_sim::{
    BusFrame, LowerLoopSetting, SimConfig, SimulatedPty, Truth, TruthSample, start_simulated_pty,
};

/// The built-in simulated rig with `config` and noise seed `seed`, as a
/// port for `Command::Connect`.
pub fn simulated_port(config: SimConfig, seed: u64) -> Port {
    Port::BuiltIn(Box::new(SimulatedRig { config, seed }))
}

/// The simulated rig before it is started.
struct SimulatedRig {
    config: SimConfig,
    seed: u64,
}

/// How the built-in simulated rig with noise seed `seed` is named in
/// messages.
pub fn describe(seed: u64) -> String {
    format!("the built-in simulated rig (seed {seed})")
}

impl BuiltInRig for SimulatedRig {
    fn describe(&self) -> String {
        describe(self.seed)
    }

    fn config_toml(&self) -> String {
        self.config.rig.to_toml_string()
    }

    fn start(self: Box<Self>) -> Result<Box<dyn RunningRig>, String> {
        let mut pty = start_simulated_pty(self.config, self.seed).map_err(|e| e.to_string())?;
        let truth = pty.take_truth_feed();
        let can = pty.take_can_feed();
        Ok(Box::new(Running {
            pty,
            truth,
            can,
            seed: self.seed,
        }))
    }
}

/// The simulated rig serving its pty.
struct Running {
    pty: SimulatedPty,
    truth: Option<Receiver<TruthSample>>,
    can: Option<Receiver<BusFrame>>,
    seed: u64,
}

impl RunningRig for Running {
    fn describe(&self) -> String {
        describe(self.seed)
    }

    fn path(&self) -> &Path {
        self.pty.path()
    }

    fn drain(&mut self, sink: &mut dyn FnMut(RigRecord)) {
        if let Some(rx) = &self.truth {
            while let Ok(s) = rx.try_recv() {
                let t_s = s.device_time_us as f64 * 1e-6;
                sink(RigRecord::Truth(truth_record(
                    t_s,
                    s.device_time_us,
                    &s.truth,
                )));
            }
        }
        if let Some(rx) = &self.can {
            while let Ok(f) = rx.try_recv() {
                sink(RigRecord::Can(can_record(f.t_s, &f)));
            }
        }
    }

    fn close(self: Box<Self>) -> Result<BTreeMap<String, String>, String> {
        let path = self.pty.path().display().to_string();
        let truth_dropped = self.pty.truth_dropped();
        let stats = self.pty.close().map_err(|e| e.to_string())?;
        Ok([
            ("pty".to_string(), path),
            ("bytes_in".to_string(), stats.bytes_in.to_string()),
            ("bytes_out".to_string(), stats.bytes_out.to_string()),
            (
                "frames_dropped".to_string(),
                stats.frames_dropped.to_string(),
            ),
            ("clock_slips".to_string(), stats.slips.to_string()),
            ("slipped_us".to_string(), stats.slipped_us.to_string()),
            ("truth_dropped".to_string(), truth_dropped.to_string()),
        ]
        .into())
    }
}

/// One frame of the simulated rig's motor bus, as the `/sim/can` record at
/// time `t_s`.
pub fn can_record(t_s: f64, f: &BusFrame) -> rec::SimCan {
    rec::SimCan {
        t_s,
        id: f.frame.id,
        dir: f.direction.as_str().to_string(),
        data_hex: f.data_hex(),
    }
}

/// The `/sim/truth` record of `t`, the truth at device time
/// `device_time_us`, stamped `t_s`.
pub fn truth_record(t_s: f64, device_time_us: u64, t: &Truth) -> rec::SimTruth {
    rec::SimTruth {
        t_s,
        device_time_us,
        shaft_angle_rad: t.shaft_angle_rad,
        motor_angle_rad: t.motor_angle_rad,
        shaft_velocity_rad_s: t.shaft_velocity_rad_s,
        motor_velocity_rad_s: t.motor_velocity_rad_s,
        transducer_torque_nm: t.transducer_torque_nm,
        current_a: t.current_a,
        clutch_torque_nm: t.clutch_torque_nm,
    }
}

/// The gain sets' name for the simulated device's lower-loop strategy.
pub fn device_loop(s: LowerLoopSetting) -> DeviceLoop {
    match s {
        LowerLoopSetting::MotorPd => DeviceLoop::MotorPd,
        LowerLoopSetting::Cascade => DeviceLoop::Cascade,
    }
}
