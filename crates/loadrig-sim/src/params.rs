//! Rig parameters: what the simulated bench is made of.
//!
//! The default bench lives in `configs/rig/ht04.toml`, with the source or the
//! reason of every value; [`RigParams::ht04`] embeds and parses that file so
//! it stays the single source. All quantities are SI and every field name
//! carries its unit. Values are referred to the reducer output unless a name
//! says otherwise (the motor's torque constant, rotor inertia and encoder are
//! motor-side, as on their datasheets).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The default rig file, embedded at build time.
const HT04_TOML: &str = include_str!("../../../configs/rig/ht04.toml");

/// Upper bound on `omega_max * step` accepted by [`RigParams::validate`]
/// (at least 12.6 steps per period of the stiffest torsional mode). Event-free
/// steps are exact at any step; this keeps the Verlet substeps of event steps
/// (`omega·step/8 <= 0.0625`) accurate to ~0.02 % in frequency.
pub const MAX_OMEGA_STEP: f64 = 0.5;

/// The largest physics step accepted: 10 kHz.
pub const MAX_STEP_S: f64 = 1.0e-4;

/// Everything the physics needs to know about the bench.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigParams {
    /// Integration settings.
    pub simulation: SimulationParams,
    /// Loading motor and its driver.
    pub motor: MotorParams,
    /// Reducer between motor and transducer.
    pub reducer: ReducerParams,
    /// Transducer plus coupling: the torsional spring between the bodies.
    pub coupling: CouplingParams,
    /// Loaded shaft and its encoder.
    pub shaft: ShaftParams,
    /// Friction on both bodies.
    pub friction: FrictionParams,
    /// Magnetic powder clutch on the loaded shaft.
    pub clutch: ClutchParams,
    /// Torque transducer and the STM32's ADC channel for it.
    pub torque_sensor: TorqueSensorParams,
    /// Motor current measurement.
    pub current_sensor: CurrentSensorParams,
}

/// Integration settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimulationParams {
    /// Fixed physics step, s (at most 1e-4, i.e. at least 10 kHz).
    pub step_s: f64,
}

/// Loading motor (motor-side values, as on a datasheet) and its driver.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorParams {
    /// Motor-side torque constant, N·m per A of q-axis current.
    pub torque_constant_nm_per_a: f64,
    /// Rotor inertia, kg·m² (motor side).
    pub rotor_inertia_kg_m2: f64,
    /// Driver current limit, A; commands are clamped to ±this.
    pub current_limit_a: f64,
    /// Current loop modelled as a first-order lag with this time constant, s
    /// (0 = ideal current source).
    pub current_loop_time_constant_s: f64,
    /// Counts per rotor revolution of the motor's own encoder.
    pub encoder_counts_per_rev: u32,
    /// Phase resistance, Ω (for the back-EMF voltage limit).
    pub phase_resistance_ohm: f64,
    /// DC bus voltage of the driver, V.
    pub bus_voltage_v: f64,
}

/// Reducer between motor and transducer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReducerParams {
    /// Reduction ratio N (motor turns per output turn), > 0.
    pub ratio: f64,
    /// Inertia of the reducer's own parts, referred to the output, kg·m².
    pub inertia_kg_m2: f64,
    /// Total backlash (full play), rad; the dead band is ±backlash/2.
    pub backlash_rad: f64,
}

/// Transducer plus coupling: the spring and damper between the two bodies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CouplingParams {
    /// Torsional stiffness of the torque transducer, N·m/rad.
    pub transducer_stiffness_nm_per_rad: f64,
    /// Torsional stiffness of the coupling, N·m/rad (in series).
    pub coupling_stiffness_nm_per_rad: f64,
    /// Torsional damping across transducer and coupling, N·m·s/rad.
    pub damping_nm_s_per_rad: f64,
}

/// Loaded shaft (without the clutch rotor) and its encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShaftParams {
    /// Inertia of shaft, transducer half, coupling hub, encoder disc, kg·m².
    pub inertia_kg_m2: f64,
    /// Counts per revolution of the shaft encoder.
    pub encoder_counts_per_rev: u32,
}

/// Stiction, Coulomb and viscous friction of one body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodyFriction {
    /// Breakaway torque: a body at rest stays at rest while the torque on it
    /// is at most this, N·m.
    pub stiction_nm: f64,
    /// Kinetic (Coulomb) friction while sliding, N·m (at most `stiction_nm`).
    pub coulomb_nm: f64,
    /// Viscous friction, N·m·s/rad.
    pub viscous_nm_s_per_rad: f64,
}

/// Friction on both bodies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionParams {
    /// Multiplies the motor side's stiction *and* Coulomb torque (their ratio
    /// is kept): the size of the paper's friction dead zone, for sweeps.
    pub stiction_scale: f64,
    /// Motor + reducer, referred to the output (body 1).
    pub motor: BodyFriction,
    /// Bearings of the loaded shaft (body 2).
    pub shaft: BodyFriction,
}

/// Magnetic powder clutch on the loaded shaft, used as a brake.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClutchParams {
    /// Whether the clutch is mounted: its rotor inertia joins the shaft and it
    /// can brake. `false` = the paper's position tests (load side free).
    pub mounted: bool,
    /// Largest settable torque, N·m.
    pub max_torque_nm: f64,
    /// Inertia of the clutch rotor turning with the shaft, kg·m².
    pub rotor_inertia_kg_m2: f64,
    /// First-order lag from set torque to available torque, s (0 = none).
    pub excitation_time_constant_s: f64,
}

/// Torque transducer and its ADC channel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TorqueSensorParams {
    /// Full scale ±range, N·m; the ADC spans -range..+range.
    pub range_nm: f64,
    /// ADC resolution, bits (1..=24).
    pub adc_bits: u32,
    /// Gaussian noise standard deviation before the ADC, N·m.
    pub noise_std_nm: f64,
    /// Zero offset added to the reading, N·m (not tared).
    pub offset_nm: f64,
    /// First-order lag of transducer + amplifier, s (0 = none).
    pub time_constant_s: f64,
}

/// Motor current measurement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurrentSensorParams {
    /// Full scale ±range, A.
    pub range_a: f64,
    /// Quantization, bits over the ±range (1..=24).
    pub adc_bits: u32,
    /// Gaussian noise standard deviation, A.
    pub noise_std_a: f64,
}

/// Why rig parameters could not be loaded. Each message says what was wrong
/// and what to do.
#[derive(Debug, thiserror::Error)]
pub enum ParamError {
    /// The file could not be read.
    #[error(
        "could not read rig parameters from {}: {source}; check the path (the default rig is configs/rig/ht04.toml)",
        path.display()
    )]
    Io {
        /// The file asked for.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// The text is not TOML of the expected shape.
    #[error(
        "rig parameters are not valid: {source}; compare with configs/rig/ht04.toml, which lists every field with its unit"
    )]
    Parse {
        /// The parser's account, with line and field.
        #[source]
        source: toml::de::Error,
    },
    /// A value is out of its physical or numerical range.
    #[error("rig parameter `{field}` = {value} is invalid: {requirement}")]
    Invalid {
        /// Dotted TOML path of the field.
        field: &'static str,
        /// The value found.
        value: f64,
        /// What it must satisfy, and how to fix it.
        requirement: String,
    },
}

/// Torsional mode frequencies of the two-inertia model (linear, in contact,
/// backlash taken up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TorsionalModes {
    /// Both bodies free (clutch slipping or released): the anti-phase mode
    /// of the two inertias on the spring, Hz.
    pub free_hz: f64,
    /// Shaft held (clutch holding): body 1 on the spring against ground, Hz.
    pub shaft_held_hz: f64,
}

impl RigParams {
    /// The HT04 bench of the paper, from the embedded `configs/rig/ht04.toml`.
    ///
    /// # Panics
    /// Never in a released build: the embedded file is parsed and validated
    /// by this crate's tests, so a broken file fails `cargo test` first.
    pub fn ht04() -> Self {
        match Self::from_toml_str(HT04_TOML) {
            Ok(p) => p,
            // The file is compiled in and covered by tests; reaching this is a
            // build of an edited, untested config.
            Err(e) => panic!("embedded configs/rig/ht04.toml is invalid: {e}"),
        }
    }

    /// The embedded default rig file's text (for recording with a session).
    pub fn ht04_toml() -> &'static str {
        HT04_TOML
    }

    /// Parse and validate rig parameters from TOML text.
    pub fn from_toml_str(text: &str) -> Result<Self, ParamError> {
        // The `[device]`, `[can]` and `[motor_driver]` tables hold the
        // simulated firmware's, bus's and motor driver's settings (read by
        // `SimConfig`); the physics ignores them.
        let mut table: toml::Table =
            toml::from_str(text).map_err(|source| ParamError::Parse { source })?;
        for name in ["device", "can", "motor_driver"] {
            table.remove(name);
        }
        let params: RigParams = table
            .try_into()
            .map_err(|source| ParamError::Parse { source })?;
        params.validate()?;
        Ok(params)
    }

    /// Read, parse and validate a rig file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ParamError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ParamError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text)
    }

    /// Serialize back to TOML (for recording the rig with a session).
    pub fn to_toml_string(&self) -> String {
        // Serializing plain structs of numbers and bools cannot fail; fall back
        // to the debug form rather than panic if it ever did.
        toml::to_string(self).unwrap_or_else(|e| format!("# could not serialize: {e}\n# {self:?}"))
    }

    /// The same rig with the motor-side dry friction (stiction and Coulomb)
    /// scaled by `scale` (sets `friction.stiction_scale`).
    pub fn with_stiction_scale(mut self, scale: f64) -> Self {
        self.friction.stiction_scale = scale;
        self
    }

    /// Body 1 inertia at the reducer output: rotor · N² + reducer, kg·m².
    pub fn motor_side_inertia_kg_m2(&self) -> f64 {
        self.motor.rotor_inertia_kg_m2 * self.reducer.ratio * self.reducer.ratio
            + self.reducer.inertia_kg_m2
    }

    /// Body 2 inertia: shaft, plus the clutch rotor when mounted, kg·m².
    pub fn shaft_side_inertia_kg_m2(&self) -> f64 {
        self.shaft.inertia_kg_m2
            + if self.clutch.mounted {
                self.clutch.rotor_inertia_kg_m2
            } else {
                0.0
            }
    }

    /// Transducer and coupling in series, N·m/rad.
    pub fn stiffness_nm_per_rad(&self) -> f64 {
        let kt = self.coupling.transducer_stiffness_nm_per_rad;
        let kc = self.coupling.coupling_stiffness_nm_per_rad;
        kt * kc / (kt + kc)
    }

    /// Output-side torque per ampere: Kt · N, N·m/A.
    pub fn output_torque_constant_nm_per_a(&self) -> f64 {
        self.motor.torque_constant_nm_per_a * self.reducer.ratio
    }

    /// Back-EMF constant, motor side: phase-voltage amplitude per rad/s of
    /// rotor speed, `Kt / 1.5` (amplitude-invariant dq: `T = 1.5·p·λ·i_q`,
    /// `V_q = R·i_q + p·λ·ω`), V·s/rad.
    pub fn back_emf_constant_v_s_per_rad(&self) -> f64 {
        self.motor.torque_constant_nm_per_a / 1.5
    }

    /// Largest phase-voltage amplitude the driver can apply: `V_bus / √3`
    /// (space-vector modulation, linear range), V. The current loop cannot
    /// drive more than `(V_max ∓ Ke·ω) / R`: at speed, the back-EMF limits the
    /// current and so the torque (the motor's torque-speed curve).
    pub fn phase_voltage_max_v(&self) -> f64 {
        self.motor.bus_voltage_v / 3f64.sqrt()
    }

    /// No-load speed at the reducer output, `V_max / Ke / N`, rad/s.
    pub fn no_load_speed_rad_s(&self) -> f64 {
        self.phase_voltage_max_v() / self.back_emf_constant_v_s_per_rad() / self.reducer.ratio
    }

    /// Motor-side friction with `stiction_scale` applied.
    pub fn effective_motor_friction(&self) -> BodyFriction {
        let s = self.friction.stiction_scale;
        BodyFriction {
            stiction_nm: self.friction.motor.stiction_nm * s,
            coulomb_nm: self.friction.motor.coulomb_nm * s,
            viscous_nm_s_per_rad: self.friction.motor.viscous_nm_s_per_rad,
        }
    }

    /// Undamped torsional mode frequencies (in contact).
    pub fn torsional_modes(&self) -> TorsionalModes {
        let k = self.stiffness_nm_per_rad();
        let j1 = self.motor_side_inertia_kg_m2();
        let j2 = self.shaft_side_inertia_kg_m2();
        let tau = std::f64::consts::TAU;
        TorsionalModes {
            free_hz: (k * (1.0 / j1 + 1.0 / j2)).sqrt() / tau,
            shaft_held_hz: (k / j1).sqrt() / tau,
        }
    }

    /// Check every value; the first problem found is returned.
    pub fn validate(&self) -> Result<(), ParamError> {
        fn positive(field: &'static str, value: f64) -> Result<(), ParamError> {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(ParamError::Invalid {
                    field,
                    value,
                    requirement: "must be a finite number greater than zero".into(),
                })
            }
        }
        fn non_negative(field: &'static str, value: f64) -> Result<(), ParamError> {
            if value.is_finite() && value >= 0.0 {
                Ok(())
            } else {
                Err(ParamError::Invalid {
                    field,
                    value,
                    requirement: "must be a finite number, zero or greater".into(),
                })
            }
        }
        fn finite(field: &'static str, value: f64) -> Result<(), ParamError> {
            if value.is_finite() {
                Ok(())
            } else {
                Err(ParamError::Invalid {
                    field,
                    value,
                    requirement: "must be a finite number".into(),
                })
            }
        }
        fn counts(field: &'static str, value: u32) -> Result<(), ParamError> {
            if value > 0 {
                Ok(())
            } else {
                Err(ParamError::Invalid {
                    field,
                    value: f64::from(value),
                    requirement: "must be at least 1 count per revolution".into(),
                })
            }
        }
        fn bits(field: &'static str, value: u32) -> Result<(), ParamError> {
            if (1..=24).contains(&value) {
                Ok(())
            } else {
                Err(ParamError::Invalid {
                    field,
                    value: f64::from(value),
                    requirement: "must be between 1 and 24 bits".into(),
                })
            }
        }
        fn friction(
            stiction_field: &'static str,
            coulomb_field: &'static str,
            viscous_field: &'static str,
            f: &BodyFriction,
        ) -> Result<(), ParamError> {
            non_negative(stiction_field, f.stiction_nm)?;
            non_negative(coulomb_field, f.coulomb_nm)?;
            non_negative(viscous_field, f.viscous_nm_s_per_rad)?;
            if f.coulomb_nm > f.stiction_nm {
                return Err(ParamError::Invalid {
                    field: coulomb_field,
                    value: f.coulomb_nm,
                    requirement: format!(
                        "Coulomb friction must not exceed the breakaway torque ({} N·m): raise stiction_nm or lower coulomb_nm",
                        f.stiction_nm
                    ),
                });
            }
            Ok(())
        }

        let step = self.simulation.step_s;
        positive("simulation.step_s", step)?;
        if step > MAX_STEP_S {
            return Err(ParamError::Invalid {
                field: "simulation.step_s",
                value: step,
                requirement: format!(
                    "the physics must run at 10 kHz or faster: use a step of at most {MAX_STEP_S} s"
                ),
            });
        }
        if step < 1.0e-8 {
            return Err(ParamError::Invalid {
                field: "simulation.step_s",
                value: step,
                requirement: "a step below 10 ns (100 MHz) is not useful: use 1e-4 s or a divisor of it down to 1e-7 s".into(),
            });
        }

        positive(
            "motor.torque_constant_nm_per_a",
            self.motor.torque_constant_nm_per_a,
        )?;
        positive("motor.rotor_inertia_kg_m2", self.motor.rotor_inertia_kg_m2)?;
        positive("motor.current_limit_a", self.motor.current_limit_a)?;
        non_negative(
            "motor.current_loop_time_constant_s",
            self.motor.current_loop_time_constant_s,
        )?;
        counts(
            "motor.encoder_counts_per_rev",
            self.motor.encoder_counts_per_rev,
        )?;
        positive(
            "motor.phase_resistance_ohm",
            self.motor.phase_resistance_ohm,
        )?;
        positive("motor.bus_voltage_v", self.motor.bus_voltage_v)?;

        positive("reducer.ratio", self.reducer.ratio)?;
        non_negative("reducer.inertia_kg_m2", self.reducer.inertia_kg_m2)?;
        non_negative("reducer.backlash_rad", self.reducer.backlash_rad)?;
        if self.reducer.backlash_rad > 0.5 {
            return Err(ParamError::Invalid {
                field: "reducer.backlash_rad",
                value: self.reducer.backlash_rad,
                requirement: "is the full play in radians (20 arcmin = 0.0058 rad); more than 0.5 rad looks like degrees or arcmin".into(),
            });
        }

        positive(
            "coupling.transducer_stiffness_nm_per_rad",
            self.coupling.transducer_stiffness_nm_per_rad,
        )?;
        positive(
            "coupling.coupling_stiffness_nm_per_rad",
            self.coupling.coupling_stiffness_nm_per_rad,
        )?;
        non_negative(
            "coupling.damping_nm_s_per_rad",
            self.coupling.damping_nm_s_per_rad,
        )?;

        positive("shaft.inertia_kg_m2", self.shaft.inertia_kg_m2)?;
        counts(
            "shaft.encoder_counts_per_rev",
            self.shaft.encoder_counts_per_rev,
        )?;

        non_negative("friction.stiction_scale", self.friction.stiction_scale)?;
        friction(
            "friction.motor.stiction_nm",
            "friction.motor.coulomb_nm",
            "friction.motor.viscous_nm_s_per_rad",
            &self.friction.motor,
        )?;
        friction(
            "friction.shaft.stiction_nm",
            "friction.shaft.coulomb_nm",
            "friction.shaft.viscous_nm_s_per_rad",
            &self.friction.shaft,
        )?;

        positive("clutch.max_torque_nm", self.clutch.max_torque_nm)?;
        non_negative(
            "clutch.rotor_inertia_kg_m2",
            self.clutch.rotor_inertia_kg_m2,
        )?;
        non_negative(
            "clutch.excitation_time_constant_s",
            self.clutch.excitation_time_constant_s,
        )?;

        positive("torque_sensor.range_nm", self.torque_sensor.range_nm)?;
        bits("torque_sensor.adc_bits", self.torque_sensor.adc_bits)?;
        non_negative(
            "torque_sensor.noise_std_nm",
            self.torque_sensor.noise_std_nm,
        )?;
        finite("torque_sensor.offset_nm", self.torque_sensor.offset_nm)?;
        non_negative(
            "torque_sensor.time_constant_s",
            self.torque_sensor.time_constant_s,
        )?;

        positive("current_sensor.range_a", self.current_sensor.range_a)?;
        bits("current_sensor.adc_bits", self.current_sensor.adc_bits)?;
        non_negative(
            "current_sensor.noise_std_a",
            self.current_sensor.noise_std_a,
        )?;

        // Stability and accuracy of the integrator at the stiffest mode.
        let k = self.stiffness_nm_per_rad();
        let j1 = self.motor_side_inertia_kg_m2();
        let j2 = self.shaft_side_inertia_kg_m2();
        let omega_max = (k * (1.0 / j1 + 1.0 / j2)).sqrt();
        if omega_max * step > MAX_OMEGA_STEP {
            return Err(ParamError::Invalid {
                field: "simulation.step_s",
                value: step,
                requirement: format!(
                    "too coarse for the stiffest torsional mode ({:.0} Hz): omega*step = {:.3} > {MAX_OMEGA_STEP}; use step_s <= {:.3e} s",
                    omega_max / std::f64::consts::TAU,
                    omega_max * step,
                    MAX_OMEGA_STEP / omega_max
                ),
            });
        }
        // Explicitly treated damping terms must stay well inside stability.
        let c = self.coupling.damping_nm_s_per_rad;
        let b1 = self.friction.motor.viscous_nm_s_per_rad;
        let b2 = self.friction.shaft.viscous_nm_s_per_rad;
        let damping_rate = (c + b1) / j1 + (c + b2) / j2;
        if damping_rate * step > 0.5 {
            return Err(ParamError::Invalid {
                field: "simulation.step_s",
                value: step,
                requirement: format!(
                    "too coarse for the damping (rate {damping_rate:.0} 1/s): use step_s <= {:.3e} s or less damping",
                    0.5 / damping_rate
                ),
            });
        }
        Ok(())
    }
}
