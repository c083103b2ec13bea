//! What a recording holds: one plain serde struct per channel.
//!
//! Units are SI unless the field's suffix says otherwise (`_ms`, `_us`).
//! Every record carries `t_s`, the session time in seconds (0 at the start
//! time in [`SessionMetadata`](crate::SessionMetadata)); the MCAP log time of
//! its message is that start time plus `t_s`, so a lockstep (virtual-time)
//! session plays back at its own pace in MCAP tools.
//!
//! Plain `f64` fields that were NaN or infinite are written as JSON `null`
//! and read back as NaN; `Option` fields that are `None` are left out.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::nan::f64_or_nan;

/// Numbers beside the string fields, for tools that plot only numbers.
/// A name not in a list is −1.
pub mod codes {
    /// The code of a name not known (and of files written before codes).
    pub fn unknown() -> i8 {
        -1
    }

    fn position(names: &[&str], name: &str) -> i8 {
        names
            .iter()
            .position(|n| *n == name)
            .map_or(-1, |i| i as i8)
    }

    /// Drive state: 0 Disabled, 1 Enabled, 2 Fault, 3 EStop.
    pub fn drive_state(name: &str) -> i8 {
        position(&["Disabled", "Enabled", "Fault", "EStop"], name)
    }

    /// Drive mode: 0 Torque, 1 Velocity, 2 Position.
    pub fn drive_mode(name: &str) -> i8 {
        position(&["Torque", "Velocity", "Position"], name)
    }

    /// Lower loop: 0 pd, 1 vs_pid, 2 device, 3 friction_comp.
    pub fn lower_loop(name: &str) -> i8 {
        position(&["pd", "vs_pid", "device", "friction_comp"], name)
    }
}

/// One telemetry frame from the device (`/telemetry`), widened to `f64`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct TelemetrySample {
    /// Session time when the station received the frame, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Device clock, µs since power-up.
    pub device_time_us: u64,
    /// Telemetry sequence number (+1 per frame, wrapping).
    pub seq: u32,
    /// Reducer output angle from the motor encoder, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub motor_angle_rad: f64,
    /// Loaded-shaft angle from the shaft encoder, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub shaft_angle_rad: f64,
    /// Reducer output velocity, rad/s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub motor_velocity_rad_s: f64,
    /// Loaded-shaft velocity, rad/s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub shaft_velocity_rad_s: f64,
    /// Torque transducer reading (tared), N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub torque_nm: f64,
    /// Motor q-axis current, A.
    #[serde(deserialize_with = "f64_or_nan")]
    pub current_a: f64,
    /// Drive state as the device reported it (e.g. "Disabled", "Enabled", "Fault").
    pub state: String,
    /// `state` as a number, for plotters that drop strings (PlotJuggler):
    /// see [`codes::drive_state`]. −1 in files written before it existed.
    #[serde(default = "codes::unknown")]
    pub state_code: i8,
    /// Drive mode as the device reported it (e.g. "Torque", "Velocity", "Position").
    pub mode: String,
    /// `mode` as a number: see [`codes::drive_mode`].
    #[serde(default = "codes::unknown")]
    pub mode_code: i8,
    /// Fault bits (see the protocol's `fault` flags).
    pub faults: u16,
    /// Status bits (see the protocol's `status` flags).
    pub status: u16,
    /// `seq` of the last set point the device applied.
    pub last_setpoint_seq: u32,
}

/// One set point the station sent (`/setpoint`), with the reference the
/// controller was tracking when it computed it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct SetPointSample {
    /// Session time when the set point was sent, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Set point sequence number.
    pub seq: u32,
    /// What the set point commands: "torque", "velocity" or "position".
    pub kind: String,
    /// Torque command (torque set points) or torque feed-forward (position
    /// set points), N·m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub torque_nm: Option<f64>,
    /// Angle command, rad (position set points).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_rad: Option<f64>,
    /// Velocity command or feed-forward, rad/s.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub velocity_rad_s: Option<f64>,
    /// Acceleration feed-forward, rad/s².
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub accel_rad_s2: Option<f64>,
    /// The angle reference the controller was tracking, rad.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_angle_rad: Option<f64>,
    /// The torque reference the controller was tracking, N·m.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub target_torque_nm: Option<f64>,
}

/// The adaptive robust torque controller's internals after one step (`/arc`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct ArcInternals {
    /// Session time of the control step, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Parameter estimate θ̂1, N·m/rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub theta1_hat_nm_per_rad: f64,
    /// Parameter estimate θ̂2, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub theta2_hat_nm: f64,
    /// e1 = ∫(T − T_d) dt, N·m·s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub e1_nm_s: f64,
    /// Measured torque T used in the step, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub torque_nm: f64,
    /// Target torque T_d, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub torque_target_nm: f64,
    /// T − T_d, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub torque_error_nm: f64,
    /// Model compensation q_ca, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub q_ca_rad: f64,
    /// Robust feedback q_cs (includes q_csn), rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub q_cs_rad: f64,
    /// Nonlinear robust part q_csn, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub q_csn_rad: f64,
    /// h = ‖φ‖·‖θmax − θmin‖ + δ, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub h_nm: f64,
    /// Total feedback gain (q_cs = −K·e1), rad/(N·m·s).
    #[serde(deserialize_with = "f64_or_nan")]
    pub feedback_gain_rad_per_nm_s: f64,
    /// The angle reference q_c handed to the observer (after any clamp), rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub q_c_rad: f64,
    /// q_c was clamped to its configured range.
    pub saturated: bool,
}

/// The output differential observer's state after one step (`/observer`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct ObserverState {
    /// Session time of the control step, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// ζ1: the smoothed reference angle, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub zeta1_rad: f64,
    /// ζ2: its first derivative, rad/s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub zeta2_rad_s: f64,
    /// ζ3: its second derivative, rad/s².
    #[serde(deserialize_with = "f64_or_nan")]
    pub zeta3_rad_s2: f64,
    /// The observer's input (the raw reference, e.g. the ARC's q_c), rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub input_rad: f64,
}

/// The lower position loop's terms after one step (`/lower_loop`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct LowerLoop {
    /// Session time of the control step, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Which lower controller ran: "pd", "vs_pid" or "device".
    pub controller: String,
    /// `controller` as a number: see [`codes::lower_loop`].
    #[serde(default = "codes::unknown")]
    pub controller_code: i8,
    /// Position error e_p = reference − measured, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub error_rad: f64,
    /// Proportional term of the output, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub p_term_nm: f64,
    /// Integral term of the output, N·m (0 for a PD).
    #[serde(deserialize_with = "f64_or_nan")]
    pub i_term_nm: f64,
    /// Derivative term of the output, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub d_term_nm: f64,
    /// Torque command sent to the drive, N·m (torque-mode loops).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_nm: Option<f64>,
    /// Angle command sent to the drive, rad (when the device's own servo loop closes the position loop).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub command_angle_rad: Option<f64>,
    /// The output limit was active.
    pub saturated: bool,
}

/// Link and timing statistics over the last reporting period (`/link`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct LinkStats {
    /// Session time at the end of the period, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Valid frames received per second.
    #[serde(deserialize_with = "f64_or_nan")]
    pub frames_rx_per_s: f64,
    /// Frames sent per second.
    #[serde(deserialize_with = "f64_or_nan")]
    pub frames_tx_per_s: f64,
    /// Bytes received since the link opened.
    pub bytes_rx: u64,
    /// Bytes sent since the link opened.
    pub bytes_tx: u64,
    /// Frames rejected for a bad CRC since the link opened.
    pub crc_errors: u64,
    /// Frames rejected for bad COBS since the link opened.
    pub cobs_errors: u64,
    /// Other rejected frames (postcard decode, oversize) since the link opened.
    pub other_errors: u64,
    /// Telemetry frames missing by sequence number since the link opened.
    pub seq_gaps: u64,
    /// Heartbeat round trip, median, ms.
    #[serde(deserialize_with = "f64_or_nan")]
    pub rtt_ms_p50: f64,
    /// Heartbeat round trip, 99th percentile, ms.
    #[serde(deserialize_with = "f64_or_nan")]
    pub rtt_ms_p99: f64,
    /// Host control step duration, median, µs.
    #[serde(deserialize_with = "f64_or_nan")]
    pub control_step_us_p50: f64,
    /// Host control step duration, 99th percentile, µs.
    #[serde(deserialize_with = "f64_or_nan")]
    pub control_step_us_p99: f64,
    /// Jitter of the telemetry period (standard deviation), µs.
    #[serde(deserialize_with = "f64_or_nan")]
    pub period_jitter_us: f64,
    /// Records the recorder had to drop so far (`RecorderHandle::dropped`).
    pub dropped_records: u64,
}

/// Something that happened (`/events`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct Event {
    /// Session time of the event, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// "connect", "arm", "disarm", "estop", "fault", "link_loss",
    /// "profile_start", "profile_stop", "mode", "note", ...
    pub kind: String,
    /// Free text for people.
    pub detail: String,
}

/// A command the operator gave (`/commands`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct OperatorCommand {
    /// Session time of the command, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// The command's name, e.g. "set_target_angle", "start_profile".
    pub command: String,
    /// Its arguments, normally a JSON object.
    pub args: serde_json::Value,
}

/// New gains for one controller (`/gains`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct GainChange {
    /// Session time when the gains took effect, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Which controller: "pd", "vs_pid", "arc", "observer", "device_servo".
    pub controller: String,
    /// The complete new gain set, normally a JSON object of name to value.
    pub gains: serde_json::Value,
}

/// The simulated rig's true state at the instant of one telemetry frame
/// (`/sim/truth`): recorded only when the device is the built-in simulated
/// rig, to compare what the station measured with what really happened.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct SimTruth {
    /// Session time of the telemetry frame, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Device clock of the telemetry frame (`TelemetrySample::device_time_us`), µs.
    pub device_time_us: u64,
    /// True loaded-shaft angle, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub shaft_angle_rad: f64,
    /// True reducer output angle, rad.
    #[serde(deserialize_with = "f64_or_nan")]
    pub motor_angle_rad: f64,
    /// True loaded-shaft velocity, rad/s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub shaft_velocity_rad_s: f64,
    /// True reducer output velocity, rad/s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub motor_velocity_rad_s: f64,
    /// True torque through the transducer, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub transducer_torque_nm: f64,
    /// True motor current, A.
    #[serde(deserialize_with = "f64_or_nan")]
    pub current_a: f64,
    /// Torque the clutch applies to the shaft, N·m.
    #[serde(deserialize_with = "f64_or_nan")]
    pub clutch_torque_nm: f64,
}

/// One frame on the simulated rig's CAN bus between the STM32 and the HT04
/// (`/sim/can`): recorded only with the built-in simulated rig, so that a
/// recording can be checked against the motor's protocol on its own.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct SimCan {
    /// Device clock at the end of the frame's transmission, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Standard 11-bit identifier.
    pub id: u16,
    /// "to_motor" or "from_motor".
    pub dir: String,
    /// The 6 or 8 data bytes as lowercase hex.
    pub data_hex: String,
}

/// One mark of a test plan's run (`/test`): the plan's start and end, and
/// each step's start and end with its verdict and figures. Written by
/// `loadrig test` (the `loadrig-plan` crate) beside the session's channels.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct TestMark {
    /// Session time of the mark, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// "plan_start", "step_start", "step_end" or "plan_end".
    pub kind: String,
    /// The step's position in the run, from 0 (0 for the plan's marks).
    pub index: u32,
    /// The step's name (the plan's name for the plan's marks).
    pub name: String,
    /// "pass", "fail" or "aborted" at an end; empty at a start.
    pub verdict: String,
    /// Everything else, a JSON object: the step's figures and limits at its
    /// end, the plan's description at its start.
    pub detail: serde_json::Value,
}

/// The recorder's own health (`/recorder`), written by the writer thread at
/// most once a second and once more at finish. Not a [`Record`]: the
/// station does not write these.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct RecorderStats {
    /// The latest session time recorded so far (0 before the first record), s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub t_s: f64,
    /// Wall-clock time since the recorder was created, s.
    #[serde(deserialize_with = "f64_or_nan")]
    pub wall_elapsed_s: f64,
    /// Messages written so far on all channels (this one excluded).
    pub messages_written: u64,
    /// Records dropped so far: queue full, recorder closed, or a write failure.
    pub dropped_records: u64,
    /// Capacity of the queue in front of the writer, records.
    pub queue_capacity: u64,
    /// Bytes on disk at the last flush.
    pub file_bytes: u64,
    /// True on the last stats message, written by a clean finish.
    pub is_final: bool,
}

/// A time in Foxglove's form: whole seconds and nanoseconds since the Unix
/// epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
pub struct FoxgloveTime {
    /// Whole seconds since the Unix epoch.
    pub sec: u32,
    /// Nanoseconds past `sec`, below 1e9.
    pub nsec: u32,
}

/// One line of `/log`, in Foxglove's `foxglove.Log` schema (JSON
/// encoding): an event of the session with its level.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, JsonSchema)]
pub struct LogMessage {
    /// When it happened (the event's log time).
    pub timestamp: FoxgloveTime,
    /// 1 debug, 2 info, 3 warning, 4 error, 5 fatal (Foxglove's levels).
    pub level: u8,
    /// `<kind>: <detail>`, e.g. "estop: E-STOP pressed".
    pub message: String,
    /// Who logged it: "loadrig".
    pub name: String,
    /// Source file, empty: an event has none.
    pub file: String,
    /// Source line, 0: an event has none.
    pub line: u32,
}

impl LogMessage {
    /// The `/log` line of an event logged at `log_time_ns`.
    pub fn of_event(event: &Event, log_time_ns: u64) -> LogMessage {
        LogMessage {
            timestamp: FoxgloveTime {
                sec: u32::try_from(log_time_ns / 1_000_000_000).unwrap_or(u32::MAX),
                nsec: (log_time_ns % 1_000_000_000) as u32,
            },
            level: log_level(&event.kind),
            message: format!("{}: {}", event.kind, event.detail),
            name: "loadrig".into(),
            file: String::new(),
            line: 0,
        }
    }
}

/// Foxglove's log level of an event kind: errors and faults 4, e-stops,
/// link losses, clamps and reconnects 3, the rest 2.
pub fn log_level(kind: &str) -> u8 {
    match kind {
        "error" | "fault" => 4,
        "estop" | "link_loss" | "clamp" | "reconnecting" | "warning" => 3,
        _ => 2,
    }
}

/// Declares the record channels once; everything that lists them (the
/// [`Record`] enum, [`ChannelKind`], the reader's vectors) is generated from
/// this table, so a new record type is one struct plus one line here.
macro_rules! channels {
    ($( $(#[$doc:meta])* $variant:ident($ty:ident) => $field:ident, $topic:literal; )*) => {
        /// Anything the station records: one variant per channel.
        ///
        /// `#[non_exhaustive]`: more channels may come.
        #[derive(Debug, Clone, PartialEq)]
        #[non_exhaustive]
        pub enum Record {
            $( $(#[$doc])* $variant($ty), )*
        }

        $(
            impl From<$ty> for Record {
                fn from(value: $ty) -> Self {
                    Record::$variant(value)
                }
            }
        )*

        impl Record {
            /// The channel this record goes to.
            pub fn channel(&self) -> ChannelKind {
                match self {
                    $( Record::$variant(_) => ChannelKind::$variant, )*
                }
            }

            /// Its session time, s.
            pub fn t_s(&self) -> f64 {
                match self {
                    $( Record::$variant(r) => r.t_s, )*
                }
            }

            /// Appends its JSON payload to `out`.
            pub fn write_json(&self, out: &mut Vec<u8>) -> serde_json::Result<()> {
                match self {
                    $( Record::$variant(r) => serde_json::to_writer(out, r), )*
                }
            }
        }

        /// One MCAP channel of a recording: its topic, schema name and JSON Schema.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        #[non_exhaustive]
        pub enum ChannelKind {
            $( $(#[$doc])* $variant, )*
            /// The recorder's own statistics ([`RecorderStats`]).
            Recorder,
            /// `/log`: every event again as a [`LogMessage`] in Foxglove's
            /// `foxglove.Log` schema, for Foxglove's Log panel (written by
            /// the recorder itself).
            Log,
        }

        impl ChannelKind {
            /// Every channel, in the order the writer registers them.
            pub const ALL: &'static [ChannelKind] = &[ $( ChannelKind::$variant, )* ChannelKind::Recorder, ChannelKind::Log ];

            /// The MCAP topic, e.g. "/telemetry".
            pub fn topic(self) -> &'static str {
                match self {
                    $( ChannelKind::$variant => $topic, )*
                    ChannelKind::Recorder => "/recorder",
                    ChannelKind::Log => "/log",
                }
            }

            /// The MCAP schema name, e.g. "loadrig.TelemetrySample".
            pub fn schema_name(self) -> &'static str {
                match self {
                    $( ChannelKind::$variant => concat!("loadrig.", stringify!($ty)), )*
                    ChannelKind::Recorder => "loadrig.RecorderStats",
                    ChannelKind::Log => "foxglove.Log",
                }
            }

            /// The channel whose topic this is.
            pub fn from_topic(topic: &str) -> Option<ChannelKind> {
                ChannelKind::ALL.iter().copied().find(|c| c.topic() == topic)
            }

            /// The JSON Schema of its messages (schema encoding "jsonschema").
            pub fn json_schema(self) -> serde_json::Value {
                match self {
                    $( ChannelKind::$variant => crate::schema::schema_for::<$ty>(), )*
                    ChannelKind::Recorder => crate::schema::schema_for::<RecorderStats>(),
                    ChannelKind::Log => crate::schema::schema_for::<LogMessage>(),
                }
            }

            /// Its position in [`ChannelKind::ALL`].
            pub fn index(self) -> usize {
                self as usize
            }
        }

        /// A recording read back with [`Recording::open`]: one vector per
        /// channel in file order, each value with its MCAP log time, plus the
        /// metadata, the channel list and how complete the file was.
        #[derive(Debug, Clone, Default)]
        #[non_exhaustive]
        pub struct Recording {
            /// The file read.
            pub path: std::path::PathBuf,
            $( $(#[$doc])* pub $field: Vec<crate::Stamped<$ty>>, )*
            /// `/recorder`: the recorder's own statistics.
            pub recorder: Vec<crate::Stamped<RecorderStats>>,
            /// `/log`: the events as Foxglove log lines.
            pub log: Vec<crate::Stamped<LogMessage>>,
            /// The files attached (the rig and gain files, profiles run),
            /// in file order.
            pub attachments: Vec<crate::AttachedFile>,
            /// The MCAP Metadata records, by name (a later record of the same
            /// name replaces an earlier one).
            pub metadata: std::collections::BTreeMap<String, std::collections::BTreeMap<String, String>>,
            /// Every channel in the file, in order of appearance.
            pub channels: Vec<crate::ChannelInfo>,
            /// Whether the file was complete, and what could not be read.
            pub status: crate::ReadStatus,
        }

        impl Recording {
            /// Decodes one JSON payload of `channel` and appends it.
            pub(crate) fn push_json(
                &mut self,
                channel: ChannelKind,
                log_time_ns: u64,
                data: &[u8],
            ) -> serde_json::Result<()> {
                match channel {
                    $( ChannelKind::$variant => self.$field.push(crate::Stamped {
                        log_time_ns,
                        value: serde_json::from_slice(data)?,
                    }), )*
                    ChannelKind::Recorder => self.recorder.push(crate::Stamped {
                        log_time_ns,
                        value: serde_json::from_slice(data)?,
                    }),
                    ChannelKind::Log => self.log.push(crate::Stamped {
                        log_time_ns,
                        value: serde_json::from_slice(data)?,
                    }),
                }
                Ok(())
            }
        }
    };
}

channels! {
    /// `/telemetry`: every telemetry frame.
    Telemetry(TelemetrySample) => telemetry, "/telemetry";
    /// `/setpoint`: every set point sent.
    SetPoint(SetPointSample) => setpoints, "/setpoint";
    /// `/arc`: ARC internals, one per control step while the ARC runs.
    Arc(ArcInternals) => arc, "/arc";
    /// `/observer`: differential observer state, one per control step while it runs.
    Observer(ObserverState) => observer, "/observer";
    /// `/lower_loop`: lower position loop terms, one per control step.
    LowerLoop(LowerLoop) => lower_loop, "/lower_loop";
    /// `/link`: link and timing statistics, periodically.
    Link(LinkStats) => link, "/link";
    /// `/events`: events (connect, arm, e-stop, faults, notes, ...).
    Event(Event) => events, "/events";
    /// `/commands`: operator commands.
    Command(OperatorCommand) => commands, "/commands";
    /// `/gains`: gain changes.
    Gains(GainChange) => gains, "/gains";
    /// `/sim/truth`: the simulated rig's ground truth at telemetry instants.
    SimTruth(SimTruth) => sim_truth, "/sim/truth";
    /// `/sim/can`: every frame on the simulated rig's motor bus.
    SimCan(SimCan) => sim_can, "/sim/can";
    /// `/test`: a test plan's marks (plan and step starts and ends).
    Test(TestMark) => test, "/test";
}

/// Number of channels, the recorder's included.
pub(crate) const CHANNEL_COUNT: usize = ChannelKind::ALL.len();
