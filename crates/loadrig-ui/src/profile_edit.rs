//! The profile editor's model: a table of segments typed in display units
//! (degrees or N·m), parsed without panicking, previewed against the
//! rig's limits, saved and loaded as TOML or CSV (the formats of
//! `loadrig_control::profile_file`).

use std::path::Path;

use loadrig_control::profile_file::{parse_profile_csv, parse_profile_toml};
use loadrig_control::{
    MotionLimits, Profile, ProfileDefinition, ProfileLimits, Quantity, Reference, Segment,
};

/// Segment kinds in the editor's menu.
pub const KINDS: [&str; 5] = ["hold", "step", "ramp", "sine", "chirp"];

/// One row of the table, as typed.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentRow {
    /// Segment kind, one of [`KINDS`].
    pub kind: &'static str,
    /// Segment length, seconds, as typed.
    pub duration_s: String,
    /// `to` of a step or ramp, amplitude of a sine or chirp (display unit).
    pub value: String,
    /// Sine frequency, chirp start frequency (Hz).
    pub freq_hz: String,
    /// Chirp end frequency (Hz).
    pub freq2_hz: String,
    /// Step rate limit (display unit per s; empty: a jump).
    pub max_rate: String,
    /// Step acceleration limit (display unit per s²; empty: none).
    pub max_accel: String,
}

impl SegmentRow {
    /// A row of `kind` with its defaults (1 s; 0, 1 Hz, 5 Hz where the kind uses them).
    pub fn new(kind: &'static str) -> Self {
        SegmentRow {
            kind,
            duration_s: "1".into(),
            value: if kind == "hold" {
                String::new()
            } else {
                "0".into()
            },
            freq_hz: if matches!(kind, "sine" | "chirp") {
                "1".into()
            } else {
                String::new()
            },
            freq2_hz: if kind == "chirp" {
                "5".into()
            } else {
                String::new()
            },
            max_rate: String::new(),
            max_accel: String::new(),
        }
    }

    /// Which fields the kind uses: (value, freq, freq2, limits).
    pub fn uses(&self) -> (bool, bool, bool, bool) {
        match self.kind {
            "hold" => (false, false, false, false),
            "step" => (true, false, false, true),
            "ramp" => (true, false, false, false),
            "sine" => (true, true, false, false),
            _ => (true, true, true, false),
        }
    }
}

fn fmt(v: f64) -> String {
    let s = format!("{v:.6}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s.is_empty() || s == "-" {
        "0".into()
    } else {
        s.into()
    }
}

/// The profiles in `configs/profiles`, compiled in: (file name, text).
pub const SHIPPED_PROFILES: [(&str, &str); 3] = [
    (
        "constant_10nm.toml",
        include_str!("../../../configs/profiles/constant_10nm.toml"),
    ),
    (
        "staircase_0_10_0.toml",
        include_str!("../../../configs/profiles/staircase_0_10_0.toml"),
    ),
    (
        "angle_steps_100_200_300.toml",
        include_str!("../../../configs/profiles/angle_steps_100_200_300.toml"),
    ),
];

/// The whole editor.
#[derive(Debug, Clone, PartialEq)]
pub struct ProfileEditor {
    /// Profile name (saved in the file; loading a file takes its stem).
    pub name: String,
    /// Whether the profile commands angles or torques.
    pub quantity: Quantity,
    /// The segments, in order.
    pub rows: Vec<SegmentRow>,
    /// The file path for load and save (`.toml` or `.csv`).
    pub path: String,
    /// The editor's latest status line: `Ok` for news, `Err` for a failure; `None`
    /// before any.
    pub message: Option<Result<String, String>>,
}

/// Display unit of a quantity and its SI scale.
pub fn unit(q: Quantity) -> (&'static str, f64) {
    match q {
        Quantity::Angle => ("°", std::f64::consts::PI / 180.0),
        Quantity::Torque => ("N·m", 1.0),
    }
}

/// Why a row does not parse: (0-based row, message).
#[derive(Debug, Clone, PartialEq)]
pub struct RowError {
    /// 0-based index of the row in the table.
    pub row: usize,
    /// What is wrong with it, for the operator.
    pub message: String,
}

fn number(row: usize, field: &str, text: &str) -> Result<f64, RowError> {
    let t = text.trim();
    t.parse::<f64>()
        .ok()
        .filter(|v| v.is_finite())
        .ok_or_else(|| RowError {
            row,
            message: if t.is_empty() {
                format!("segment {}: `{field}` is empty: type a number", row + 1)
            } else {
                format!("segment {}: `{field}` = {t:?} is not a number", row + 1)
            },
        })
}

fn optional(row: usize, field: &str, text: &str) -> Result<Option<f64>, RowError> {
    if text.trim().is_empty() {
        Ok(None)
    } else {
        number(row, field, text).map(Some)
    }
}

impl Default for ProfileEditor {
    fn default() -> Self {
        Self::staircase()
    }
}

impl ProfileEditor {
    /// One of the profiles shipped in `configs/profiles` (compiled in, so
    /// that the presets are the files `loadrig run --profile` takes, from
    /// any folder). A file that does not parse (a bug: the tests parse
    /// them all) gives an empty table that says so.
    pub fn shipped(file_name: &str) -> Self {
        let text = SHIPPED_PROFILES
            .iter()
            .find(|(n, _)| *n == file_name)
            .map(|(_, t)| *t);
        let mut ed = ProfileEditor {
            name: file_name.trim_end_matches(".toml").into(),
            quantity: Quantity::Torque,
            rows: Vec::new(),
            path: format!("configs/profiles/{file_name}"),
            message: None,
        };
        let parsed = text
            .ok_or_else(|| format!("no shipped profile {file_name}"))
            .and_then(|t| parse_profile_toml(t).map_err(|e| e.to_string()))
            .and_then(|d| ed.set_definition(&d));
        if let Err(e) = parsed {
            ed.message = Some(Err(format!("the shipped profile {file_name}: {e}")));
        }
        ed
    }

    /// The paper's constant torque: 10 N·m reached at 50 N·m/s, held 4 s
    /// (`configs/profiles/constant_10nm.toml`).
    pub fn constant_10nm() -> Self {
        Self::shipped("constant_10nm.toml")
    }

    /// The paper's load adding and shedding: 0, 2.5, 5, 7.5, 10, 7.5, 5,
    /// 2.5, 0 N·m, 1.5 s each, stepped at 50 N·m/s
    /// (`configs/profiles/staircase_0_10_0.toml`).
    pub fn staircase() -> Self {
        Self::shipped("staircase_0_10_0.toml")
    }

    /// Steps of the shaft to 100°, 200°, 300° (6 rad/s, 60 rad/s², 4 s
    /// each; `configs/profiles/angle_steps_100_200_300.toml`).
    pub fn angle_steps() -> Self {
        Self::shipped("angle_steps_100_200_300.toml")
    }

    /// The segments in SI units, or the first bad field.
    pub fn segments(&self) -> Result<Vec<Segment>, RowError> {
        let scale = unit(self.quantity).1;
        self.rows
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let duration_s = number(i, "duration (s)", &r.duration_s)?;
                Ok(match r.kind {
                    "hold" => Segment::Hold { duration_s },
                    "step" => Segment::Step {
                        to: number(i, "value", &r.value)? * scale,
                        duration_s,
                        limits: MotionLimits {
                            max_rate_per_s: optional(i, "max rate", &r.max_rate)?
                                .map(|v| v * scale),
                            max_accel_per_s2: optional(i, "max accel", &r.max_accel)?
                                .map(|v| v * scale),
                            max_jerk_per_s3: None,
                        },
                    },
                    "ramp" => Segment::Ramp {
                        to: number(i, "value", &r.value)? * scale,
                        duration_s,
                    },
                    "sine" => Segment::Sine {
                        amplitude: number(i, "value", &r.value)? * scale,
                        frequency_hz: number(i, "frequency (Hz)", &r.freq_hz)?,
                        duration_s,
                    },
                    _ => Segment::Chirp {
                        amplitude: number(i, "value", &r.value)? * scale,
                        start_frequency_hz: number(i, "frequency (Hz)", &r.freq_hz)?,
                        end_frequency_hz: number(i, "end frequency (Hz)", &r.freq2_hz)?,
                        duration_s,
                    },
                })
            })
            .collect()
    }

    /// What `CoreCommand::StartProfile` carries (start: the present target).
    pub fn definition(&self) -> Result<ProfileDefinition, RowError> {
        let segments = self.segments()?;
        Ok(ProfileDefinition {
            quantity: Some(self.quantity),
            start_value: None,
            segment_lines: (1..=segments.len()).collect(),
            segments,
        })
    }

    /// Replace the table with a parsed file's segments.
    pub fn set_definition(&mut self, d: &ProfileDefinition) -> Result<(), String> {
        if let Some(q) = d.quantity {
            self.quantity = q;
        }
        let scale = unit(self.quantity).1;
        let v = |x: f64| fmt(x / scale);
        self.rows = d
            .segments
            .iter()
            .map(|s| match *s {
                Segment::Hold { duration_s } => SegmentRow {
                    duration_s: fmt(duration_s),
                    ..SegmentRow::new("hold")
                },
                Segment::Step {
                    to,
                    duration_s,
                    limits,
                } => SegmentRow {
                    value: v(to),
                    duration_s: fmt(duration_s),
                    max_rate: limits.max_rate_per_s.map(v).unwrap_or_default(),
                    max_accel: limits.max_accel_per_s2.map(v).unwrap_or_default(),
                    ..SegmentRow::new("step")
                },
                Segment::Ramp { to, duration_s } => SegmentRow {
                    value: v(to),
                    duration_s: fmt(duration_s),
                    ..SegmentRow::new("ramp")
                },
                Segment::Sine {
                    amplitude,
                    frequency_hz,
                    duration_s,
                } => SegmentRow {
                    value: v(amplitude),
                    freq_hz: fmt(frequency_hz),
                    duration_s: fmt(duration_s),
                    ..SegmentRow::new("sine")
                },
                Segment::Chirp {
                    amplitude,
                    start_frequency_hz,
                    end_frequency_hz,
                    duration_s,
                } => SegmentRow {
                    value: v(amplitude),
                    freq_hz: fmt(start_frequency_hz),
                    freq2_hz: fmt(end_frequency_hz),
                    duration_s: fmt(duration_s),
                    ..SegmentRow::new("chirp")
                },
            })
            .collect();
        Ok(())
    }

    /// The table as a TOML profile file (values in the display unit).
    pub fn to_toml(&self) -> Result<String, RowError> {
        self.segments()?;
        let unit = match self.quantity {
            Quantity::Angle => "deg",
            Quantity::Torque => "N·m",
        };
        let mut s = format!(
            "# loadrig profile `{}`, written by the station's profile editor.\nquantity = \"{}\"\nunit = \"{unit}\"\n",
            self.name,
            self.quantity.name()
        );
        for r in &self.rows {
            let (value, freq, freq2, limits) = r.uses();
            s.push_str(&format!("\n[[segment]]\nkind = \"{}\"\n", r.kind));
            let key = if matches!(r.kind, "sine" | "chirp") {
                "amplitude"
            } else {
                "to"
            };
            if value {
                s.push_str(&format!("{key} = {}\n", r.value.trim()));
            }
            if freq {
                let k = if r.kind == "chirp" {
                    "start_frequency_hz"
                } else {
                    "frequency_hz"
                };
                s.push_str(&format!("{k} = {}\n", r.freq_hz.trim()));
            }
            if freq2 {
                s.push_str(&format!("end_frequency_hz = {}\n", r.freq2_hz.trim()));
            }
            if limits {
                if !r.max_rate.trim().is_empty() {
                    s.push_str(&format!("max_rate = {}\n", r.max_rate.trim()));
                }
                if !r.max_accel.trim().is_empty() {
                    s.push_str(&format!("max_accel = {}\n", r.max_accel.trim()));
                }
            }
            s.push_str(&format!("duration_s = {}\n", r.duration_s.trim()));
        }
        Ok(s)
    }

    /// The table as a CSV profile file.
    pub fn to_csv(&self) -> Result<String, RowError> {
        self.segments()?;
        let value_col = match self.quantity {
            Quantity::Angle => "value_deg",
            Quantity::Torque => "value_nm",
        };
        let mut s = format!(
            "# loadrig profile `{}`, written by the station's profile editor.\nkind,duration_s,{value_col},frequency_hz,end_frequency_hz,max_rate,max_accel\n",
            self.name
        );
        for r in &self.rows {
            let (value, freq, freq2, limits) = r.uses();
            let f = |used: bool, t: &str| {
                if used {
                    t.trim().to_string()
                } else {
                    String::new()
                }
            };
            s.push_str(&format!(
                "{},{},{},{},{},{},{}\n",
                r.kind,
                r.duration_s.trim(),
                f(value, &r.value),
                f(freq, &r.freq_hz),
                f(freq2, &r.freq2_hz),
                f(limits, &r.max_rate),
                f(limits, &r.max_accel)
            ));
        }
        Ok(s)
    }

    /// Write the table to `path` (`.toml` or `.csv`).
    pub fn save(&self, path: &Path) -> Result<(), String> {
        let text = match path.extension().and_then(|e| e.to_str()) {
            Some("toml") => self.to_toml(),
            Some("csv") => self.to_csv(),
            _ => return Err(format!("{}: name the file *.toml or *.csv", path.display())),
        }
        .map_err(|e| e.message)?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        }
        std::fs::write(path, text).map_err(|e| format!("cannot write {}: {e}", path.display()))
    }

    /// Read `path` (`.toml` or `.csv`) into the table.
    pub fn load(&mut self, path: &Path) -> Result<(), String> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let def = match path.extension().and_then(|e| e.to_str()) {
            Some("toml") => parse_profile_toml(&text),
            Some("csv") => parse_profile_csv(&text),
            _ => return Err(format!("{}: name the file *.toml or *.csv", path.display())),
        }
        .map_err(|e| format!("{}: {e}", path.display()))?;
        self.set_definition(&def)?;
        if let Some(stem) = path.file_stem() {
            self.name = stem.to_string_lossy().into_owned();
        }
        Ok(())
    }
}

/// The preview: the profile's curve (display units) and whether and where
/// it breaks the limits.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Preview {
    /// (time s, value) along the profile, display units.
    pub points: Vec<[f64; 2]>,
    /// Points beyond the value limits.
    pub violations: Vec<[f64; 2]>,
    /// Total length, seconds.
    pub duration_s: f64,
    /// (min, max) in display units, when limits are known.
    pub limits: Option<(f64, f64)>,
    /// Why the profile may not start (None: it may).
    pub error: Option<String>,
}

/// Sample the profile from `start` (SI) over its duration. With `limits`,
/// check it as the session will (and mark where it leaves the range).
pub fn preview(editor: &ProfileEditor, start: f64, limits: Option<&ProfileLimits>) -> Preview {
    let mut out = Preview::default();
    let segments = match editor.segments() {
        Ok(s) => s,
        Err(e) => {
            out.error = Some(e.message);
            return out;
        }
    };
    let scale = unit(editor.quantity).1;
    // The curve itself, planned without range or rate limits.
    let open = ProfileLimits {
        quantity: editor.quantity,
        min_value: -1e9,
        max_value: 1e9,
        max_rate_per_s: None,
        max_frequency_hz: None,
        max_duration_s: None,
        allow_jumps: true,
    };
    let curve: Profile = match Profile::new(start, &segments, &open) {
        Ok(p) => p,
        Err(e) => {
            out.error = Some(e.to_string());
            return out;
        }
    };
    out.duration_s = curve.duration_s();
    let n = 2000usize;
    let (lo, hi) = limits.map_or((f64::NEG_INFINITY, f64::INFINITY), |l| {
        (l.min_value, l.max_value)
    });
    out.limits = limits.map(|l| (l.min_value / scale, l.max_value / scale));
    for i in 0..=n {
        let t = out.duration_s * i as f64 / n as f64;
        let v = curve.sample(t).value;
        let p = [t, v / scale];
        out.points.push(p);
        if v < lo || v > hi {
            out.violations.push(p);
        }
    }
    match limits {
        Some(l) => {
            if let Err(e) = Profile::<128>::new(start, &segments, l) {
                out.error = Some(e.to_string());
            }
        }
        None => {
            out.error = Some("connect to a rig to check the profile against its limits".into());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_and_round_trip_through_both_formats() {
        let dir = tempfile::tempdir().expect("tempdir");
        for ed in [
            ProfileEditor::staircase(),
            ProfileEditor::constant_10nm(),
            ProfileEditor::angle_steps(),
        ] {
            // The presets are the shipped files, whole.
            assert_eq!(ed.message, None, "{}", ed.name);
            assert!(!ed.rows.is_empty(), "{}", ed.name);
            let segs = ed.segments().expect("parses");
            for ext in ["toml", "csv"] {
                let path = dir.path().join(format!("p.{ext}"));
                ed.save(&path).expect("save");
                let mut back = ProfileEditor::default();
                back.load(&path).expect("load");
                assert_eq!(back.quantity, ed.quantity);
                let b = back.segments().expect("parses");
                assert_eq!(b.len(), segs.len(), "{ext}");
                for (x, y) in b.iter().zip(&segs) {
                    assert_eq!(x.kind(), y.kind());
                    assert!((x.duration_s() - y.duration_s()).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn bad_numbers_are_errors_not_panics() {
        let mut ed = ProfileEditor::staircase();
        ed.rows[3].value = "7,5".into();
        let e = ed.segments().unwrap_err();
        assert_eq!(e.row, 3);
        assert!(e.message.contains("not a number"), "{}", e.message);
        ed.rows[3].value = "nan".into();
        assert!(ed.segments().is_err());
        let p = preview(&ed, 0.0, None);
        assert!(p.error.is_some());
    }

    #[test]
    fn preview_marks_and_refuses_what_exceeds_the_limits() {
        let mut ed = ProfileEditor::staircase();
        ed.rows[4].value = "25".into();
        let limits = ProfileLimits::torque(-18.0, 18.0);
        let p = preview(&ed, 0.0, Some(&limits));
        assert!(!p.violations.is_empty());
        assert!(
            p.error.as_deref().is_some_and(|e| e.contains("limits")),
            "{:?}",
            p.error
        );
        let ok = preview(&ProfileEditor::staircase(), 0.0, Some(&limits));
        assert!(
            ok.violations.is_empty() && ok.error.is_none(),
            "{:?}",
            ok.error
        );
        assert!((ok.duration_s - 13.5).abs() < 1e-9);
    }
}
