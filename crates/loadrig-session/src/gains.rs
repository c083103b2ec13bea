//! The tuned gain sets in `configs/gains/`, one per controller, and how the
//! torque experiments compose them.

use std::path::Path;

use loadrig_control::{ChainConfig, ConfigFileError, PositionFeedback};
use loadrig_proto::ServoGains;

/// The gain files the station ships (`configs/gains/*.toml`), embedded so
/// that the binary works from any directory.
pub const PD_TOML: &str = include_str!("../../../configs/gains/pd.toml");
/// `vs_pid.toml`: the velocity-sensitive PID (position loading).
pub const VS_PID_TOML: &str = include_str!("../../../configs/gains/vs_pid.toml");
/// `fc.toml`: the friction-compensated position loop (beyond the paper).
pub const FC_TOML: &str = include_str!("../../../configs/gains/fc.toml");
/// `arc.toml`: the ARC and observer over the device's servo (torque loading).
pub const ARC_TOML: &str = include_str!("../../../configs/gains/arc.toml");
/// `device.toml`: the device's own servo loops ([`DeviceGainsFile`]).
pub const DEVICE_TOML: &str = include_str!("../../../configs/gains/device.toml");
/// `arc_pd.toml`: the ARC over the PD as its lower loop.
pub const ARC_PD_TOML: &str = include_str!("../../../configs/gains/arc_pd.toml");
/// `arc_vs_pid.toml`: the ARC over the VS-PID as its lower loop.
pub const ARC_VS_PID_TOML: &str = include_str!("../../../configs/gains/arc_vs_pid.toml");

/// `validated.toml`: the rig range the shipped gains were validated on.
pub const VALIDATED_TOML: &str = include_str!("../../../configs/gains/validated.toml");

/// The rig range a gain set was validated on (`validated.toml` beside the
/// gain files): a rig outside it runs on gains nobody has checked there.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ValidatedRange {
    /// Lightest clutch rotor validated, kg·m².
    pub clutch_rotor_inertia_min_kg_m2: f64,
    /// Heaviest clutch rotor validated, kg·m².
    pub clutch_rotor_inertia_max_kg_m2: f64,
    /// Softest torsional stiffness (transducer and coupling) validated, N·m/rad.
    pub stiffness_min_nm_per_rad: f64,
    /// Stiffest torsional stiffness validated, N·m/rad.
    pub stiffness_max_nm_per_rad: f64,
}

impl ValidatedRange {
    /// One line per way a rig with this clutch rotor and stiffness lies
    /// outside the range (none: inside), saying what to do.
    pub fn warnings(
        &self,
        clutch_rotor_inertia_kg_m2: f64,
        stiffness_nm_per_rad: f64,
    ) -> Vec<String> {
        let mut out = Vec::new();
        let (j_min, j_max) = (
            self.clutch_rotor_inertia_min_kg_m2,
            self.clutch_rotor_inertia_max_kg_m2,
        );
        if !(j_min..=j_max).contains(&clutch_rotor_inertia_kg_m2) {
            out.push(format!(
                "the rig file's clutch-rotor inertia {clutch_rotor_inertia_kg_m2:.3e} kg·m² lies outside                  {j_min:.1e} .. {j_max:.1e} kg·m², the range the gains were validated on:                  check the position loops hold quietly, or retune them with `loadrig tune` on this rig"
            ));
        }
        let (k_min, k_max) = (self.stiffness_min_nm_per_rad, self.stiffness_max_nm_per_rad);
        if !(k_min..=k_max).contains(&stiffness_nm_per_rad) {
            out.push(format!(
                "the rig file's torsional stiffness {stiffness_nm_per_rad:.0} N·m/rad lies outside                  {k_min:.0} .. {k_max:.0} N·m/rad, the range the gains were validated on:                  retune them with `loadrig tune` on this rig"
            ));
        }
        out
    }
}

/// The device's lower-loop strategy, which has gains of its own
/// ([`GainSets::device`], [`GainSets::device_cascade`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceLoop {
    /// The HT04's own PD on its rotor encoder (the default).
    MotorPd,
    /// The device's velocity and current cascade.
    Cascade,
}

/// The device servo's gains as written in `configs/gains/device.toml`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceGainsFile {
    /// For the device's default lower loop, the HT04's own PD
    /// (`lower_loop = "motor_pd"` in the rig file).
    pub servo: ServoGainsToml,
    /// For the cascade on the STM32 (`lower_loop = "cascade"`); absent:
    /// `servo`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub servo_cascade: Option<ServoGainsToml>,
}

/// [`ServoGains`] with serde (the wire type has no TOML shape of its own).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoGainsToml {
    /// Position loop gain: velocity command per angle error, 1/s.
    pub pos_kp_per_s: f64,
    /// Velocity loop proportional gain, N·m·s/rad (the motor PD's kd).
    pub vel_kp_nm_s_per_rad: f64,
    /// Velocity loop integral gain, N·m/rad.
    pub vel_ki_nm_per_rad: f64,
    /// Inertia of the acceleration feed-forward, kg·m².
    pub inertia_ff_kg_m2: f64,
    /// Amplitude of the position loops' dither, N·m: its sign flips every
    /// servo tick, keeping the motor sliding through its dry friction (0,
    /// the default: off). See `configs/gains/device.toml`.
    #[serde(default)]
    pub dither_nm: f64,
}

impl ServoGainsToml {
    /// From the wire form.
    pub fn from_wire(g: &ServoGains) -> Self {
        ServoGainsToml {
            pos_kp_per_s: f64::from(g.pos_kp_per_s),
            vel_kp_nm_s_per_rad: f64::from(g.vel_kp_nm_s_per_rad),
            vel_ki_nm_per_rad: f64::from(g.vel_ki_nm_per_rad),
            inertia_ff_kg_m2: f64::from(g.inertia_ff_kg_m2),
            dither_nm: f64::from(g.dither_nm),
        }
    }

    /// The wire form.
    pub fn to_wire(&self) -> ServoGains {
        ServoGains {
            pos_kp_per_s: self.pos_kp_per_s as f32,
            vel_kp_nm_s_per_rad: self.vel_kp_nm_s_per_rad as f32,
            vel_ki_nm_per_rad: self.vel_ki_nm_per_rad as f32,
            inertia_ff_kg_m2: self.inertia_ff_kg_m2 as f32,
            dither_nm: self.dither_nm as f32,
        }
    }
}

/// One gain set per controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainSets {
    /// Conventional PD (position loading).
    pub pd: ChainConfig,
    /// Velocity-sensitive PID (position loading).
    pub vs_pid: ChainConfig,
    /// Friction-compensated position loop (position loading, beyond the paper).
    pub fc: ChainConfig,
    /// ARC + observer over the device's own servo loop (torque loading).
    pub arc: ChainConfig,
    /// The device's own servo loops with the motor's PD as lower loop.
    pub device: ServoGainsToml,
    /// The device's own servo loops as a cascade on the STM32.
    pub device_cascade: ServoGainsToml,
    /// PD as the ARC's lower loop (torque loading, figure 15).
    pub arc_pd: ChainConfig,
    /// VS-PID as the ARC's lower loop (torque loading, figure 15).
    pub arc_vs_pid: ChainConfig,
    /// The rig range these gains were validated on (None: not known, a
    /// gain folder without `validated.toml`).
    pub validated: Option<ValidatedRange>,
}

/// Why a gain set could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum GainsError {
    /// A chain's gain file cannot be read or parsed.
    #[error("gain file {file}: {source}")]
    File {
        /// The file, e.g. "pd.toml" or its path.
        file: String,
        /// What is wrong with it.
        source: ConfigFileError,
    },
    /// The device's gain file cannot be read or parsed.
    #[error("gain file {file}: {message}")]
    Device {
        /// The file, e.g. "device.toml" or its path.
        file: String,
        /// What is wrong with it.
        message: String,
    },
    /// The ARC's gain file has no upper loop.
    #[error("gain file {file} has no [upper] table: the ARC set needs one")]
    NoUpper {
        /// The file, e.g. "arc.toml" or its path.
        file: String,
    },
}

impl GainSets {
    /// Every controller slot holding `chain`, the device servo loops
    /// `servo`: the gains of a session that runs one chain and never
    /// changes its mode (the lockstep harness).
    pub fn one_chain(chain: ChainConfig, servo: ServoGainsToml) -> Self {
        GainSets {
            pd: chain,
            vs_pid: chain,
            fc: chain,
            arc: chain,
            device: servo,
            device_cascade: servo,
            arc_pd: chain,
            arc_vs_pid: chain,
            validated: None,
        }
    }

    /// The shipped gain sets.
    pub fn shipped() -> Result<Self, GainsError> {
        Self::from_texts(
            [
                ("configs/gains/pd.toml", PD_TOML),
                ("configs/gains/vs_pid.toml", VS_PID_TOML),
                ("configs/gains/fc.toml", FC_TOML),
                ("configs/gains/arc.toml", ARC_TOML),
                ("configs/gains/device.toml", DEVICE_TOML),
                ("configs/gains/arc_pd.toml", ARC_PD_TOML),
                ("configs/gains/arc_vs_pid.toml", ARC_VS_PID_TOML),
            ],
            Some(("configs/gains/validated.toml", VALIDATED_TOML)),
        )
    }

    /// Warnings for a rig of this clutch rotor and stiffness outside the
    /// range these gains were validated on, or for gains whose range is not
    /// known.
    pub fn rig_warnings(
        &self,
        clutch_rotor_inertia_kg_m2: f64,
        stiffness_nm_per_rad: f64,
    ) -> Vec<String> {
        match &self.validated {
            Some(v) => v.warnings(clutch_rotor_inertia_kg_m2, stiffness_nm_per_rad),
            None => vec![
                "the gain folder has no validated.toml: the rig range these gains hold on is not known"
                    .to_string(),
            ],
        }
    }

    /// Gain sets from a folder holding pd.toml, vs_pid.toml, fc.toml,
    /// arc.toml, device.toml, arc_pd.toml and arc_vs_pid.toml.
    pub fn load_dir(dir: &Path) -> Result<Self, GainsError> {
        let read = |name: &str| {
            let path = dir.join(name);
            std::fs::read_to_string(&path).map_err(|e| GainsError::File {
                file: path.display().to_string(),
                source: ConfigFileError::Io {
                    path: path.display().to_string(),
                    message: e.to_string(),
                },
            })
        };
        let (pd, vs, arc) = (read("pd.toml")?, read("vs_pid.toml")?, read("arc.toml")?);
        let fc = read("fc.toml")?;
        let dev = read("device.toml")?;
        let (apd, avs) = (read("arc_pd.toml")?, read("arc_vs_pid.toml")?);
        let validated = dir.join("validated.toml");
        let validated = if validated.exists() {
            Some(read("validated.toml")?)
        } else {
            None
        };
        Self::from_texts(
            [
                ("pd.toml", &pd),
                ("vs_pid.toml", &vs),
                ("fc.toml", &fc),
                ("arc.toml", &arc),
                ("device.toml", &dev),
                ("arc_pd.toml", &apd),
                ("arc_vs_pid.toml", &avs),
            ],
            validated.as_deref().map(|t| ("validated.toml", t)),
        )
    }

    /// Each gain file's name and text, in the order pd, vs_pid, fc, arc,
    /// device, arc_pd, arc_vs_pid; and the optional validated range's.
    fn from_texts(
        [pd, vs, fc, arc, dev, arc_pd, arc_vs_pid]: [(&str, &str); 7],
        validated: Option<(&str, &str)>,
    ) -> Result<Self, GainsError> {
        let parse = |(file, text): (&str, &str)| {
            ChainConfig::from_toml_str(text).map_err(|source| GainsError::File {
                file: file.to_string(),
                source,
            })
        };
        let device = toml::from_str::<DeviceGainsFile>(dev.1).map_err(|e| GainsError::Device {
            file: dev.0.to_string(),
            message: e.to_string(),
        })?;
        let sets = Self {
            pd: parse(pd)?,
            vs_pid: parse(vs)?,
            fc: parse(fc)?,
            arc: parse(arc)?,
            device: device.servo,
            device_cascade: device.servo_cascade.unwrap_or(device.servo),
            arc_pd: parse(arc_pd)?,
            arc_vs_pid: parse(arc_vs_pid)?,
            validated: validated
                .map(|(file, text)| {
                    toml::from_str::<ValidatedRange>(text).map_err(|e| GainsError::Device {
                        file: file.to_string(),
                        message: e.to_string(),
                    })
                })
                .transpose()?,
        };
        if sets.arc.upper.is_none() {
            return Err(GainsError::NoUpper {
                file: arc.0.to_string(),
            });
        }
        Ok(sets)
    }

    /// Write the seven gain files into `dir` (created if missing), in the
    /// form [`GainSets::load_dir`] reads; `header` goes on top of each as
    /// comment lines (where the gains came from).
    pub fn write_dir(&self, dir: &Path, header: &str) -> Result<(), GainsError> {
        let io = |file: &Path, e: std::io::Error| GainsError::File {
            file: file.display().to_string(),
            source: ConfigFileError::Io {
                path: file.display().to_string(),
                message: e.to_string(),
            },
        };
        std::fs::create_dir_all(dir).map_err(|e| io(dir, e))?;
        let comment: String = header.lines().map(|l| format!("# {l}\n")).collect();
        let device = DeviceGainsFile {
            servo: self.device,
            servo_cascade: Some(self.device_cascade),
        };
        let files: [(&str, Result<String, toml::ser::Error>); 7] = [
            ("pd.toml", toml::to_string(&self.pd)),
            ("vs_pid.toml", toml::to_string(&self.vs_pid)),
            ("fc.toml", toml::to_string(&self.fc)),
            ("arc.toml", toml::to_string(&self.arc)),
            ("device.toml", toml::to_string(&device)),
            ("arc_pd.toml", toml::to_string(&self.arc_pd)),
            ("arc_vs_pid.toml", toml::to_string(&self.arc_vs_pid)),
        ];
        let validated = self
            .validated
            .map(|v| ("validated.toml", toml::to_string(&v)));
        for (name, text) in files.into_iter().chain(validated) {
            let path = dir.join(name);
            let text = text.map_err(|e| GainsError::Device {
                file: path.display().to_string(),
                message: e.to_string(),
            })?;
            std::fs::write(&path, format!("{comment}{text}")).map_err(|e| io(&path, e))?;
        }
        Ok(())
    }

    /// The device servo's gains for a lower-loop strategy.
    pub fn device_for(&self, strategy: DeviceLoop) -> ServoGainsToml {
        match strategy {
            DeviceLoop::MotorPd => self.device,
            DeviceLoop::Cascade => self.device_cascade,
        }
    }

    /// With the device gains of `strategy` in [`GainSets::device`] (the
    /// sweep tunes that field), and back.
    pub fn swap_device(mut self, strategy: DeviceLoop) -> Self {
        if strategy == DeviceLoop::Cascade {
            core::mem::swap(&mut self.device, &mut self.device_cascade);
        }
        self
    }

    /// ARC and its observer over a PC lower loop (the paper's figure 15):
    /// `lower` is `arc_pd` or `arc_vs_pid`, tracking the reducer output angle.
    pub fn arc_over(&self, lower: &ChainConfig) -> ChainConfig {
        ChainConfig {
            upper: self.arc.upper,
            observer: self.arc.observer,
            lower: lower.lower,
            position_feedback: PositionFeedback::Motor,
            max_dt_s: self.arc.max_dt_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rig_outside_the_validated_range_is_named_and_the_shipped_rig_is_inside() {
        let g = GainSets::shipped().expect("shipped gains");
        let v = g.validated.expect("the shipped gains carry their range");
        // The shipped rig file: 2e-3 kg·m², 1500 N·m/rad.
        assert!(g.rig_warnings(2.0e-3, 1500.0).is_empty());
        // The ends are inside.
        assert!(
            g.rig_warnings(v.clutch_rotor_inertia_min_kg_m2, v.stiffness_max_nm_per_rad)
                .is_empty()
        );
        let light = g.rig_warnings(1.0e-4, 1500.0);
        assert_eq!(light.len(), 1, "{light:?}");
        assert!(
            light[0].contains("clutch-rotor inertia 1.000e-4 kg·m²"),
            "{light:?}"
        );
        let both = g.rig_warnings(2.0e-2, 5000.0);
        assert_eq!(both.len(), 2, "{both:?}");
        assert!(both[1].contains("stiffness 5000 N·m/rad"), "{both:?}");
        // Gains of unknown range say so.
        let unknown = GainSets {
            validated: None,
            ..g
        };
        assert_eq!(unknown.rig_warnings(2.0e-3, 1500.0).len(), 1);
    }

    #[test]
    fn written_gain_files_load_back_as_the_same_sets() {
        let mut g = GainSets::shipped().expect("shipped gains");
        g.device_cascade.pos_kp_per_s *= 1.5;
        let dir = std::env::temp_dir().join(format!("loadrig-gains-{}", std::process::id()));
        g.write_dir(&dir, "a test\nof two lines").expect("written");
        let back = GainSets::load_dir(&dir).expect("loads");
        assert_eq!(back, g);
        let pd = std::fs::read_to_string(dir.join("pd.toml")).expect("read");
        assert!(pd.starts_with("# a test\n# of two lines\n"), "{pd}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
