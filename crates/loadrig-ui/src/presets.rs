//! Gain presets on disk: the `*.toml` files in the presets folder (a
//! chain file, with the device servo's gains in a `<name>.servo.toml`
//! beside it), and the shipped gain files, compiled in and read-only.

use std::path::{Path, PathBuf};

use loadrig_control::{ChainConfig, LowerConfig};
use loadrig_session::gains::DeviceGainsFile;

use crate::panels::gains::{Gains, describe};

/// The presets in `dir`: its `*.toml` gain files, one per preset: a
/// `<name>.servo.toml` beside `<name>.toml` is that preset's device servo
/// (loaded with it), not a preset of its own.
pub fn list_presets(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(Result::ok)
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "toml"))
                .collect()
        })
        .unwrap_or_default();
    let companion_of = |p: &Path| -> Option<PathBuf> {
        let name = p.file_name()?.to_str()?;
        let stem = name.strip_suffix(".servo.toml")?;
        Some(p.with_file_name(format!("{stem}.toml")))
    };
    let all = v.clone();
    v.retain(|p| companion_of(p).is_none_or(|chain| !all.contains(&chain)));
    v.sort();
    v
}

/// A preset's name as the menu shows it: the file's stem, and whether it
/// brings device servo gains.
pub fn preset_label(path: &Path) -> String {
    let name = path
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let stem = name.strip_suffix(".toml").unwrap_or(&name);
    if path.with_extension("servo.toml").exists() {
        format!("{stem} (with the device servo's gains)")
    } else {
        stem.to_string()
    }
}

/// The names of the shipped gain files: a preset may not take one (it
/// would read as the shipped set).
pub const SHIPPED_NAMES: [&str; 8] = [
    "pd",
    "vs_pid",
    "fc",
    "arc",
    "device",
    "arc_pd",
    "arc_vs_pid",
    "validated",
];

/// The shipped gain files, compiled in (read-only: the same the CLI uses).
pub fn shipped_files() -> [(&'static str, &'static str); 7] {
    use loadrig_session::gains as g;
    [
        ("pd.toml", g::PD_TOML),
        ("vs_pid.toml", g::VS_PID_TOML),
        ("fc.toml", g::FC_TOML),
        ("arc.toml", g::ARC_TOML),
        ("device.toml", g::DEVICE_TOML),
        ("arc_pd.toml", g::ARC_PD_TOML),
        ("arc_vs_pid.toml", g::ARC_VS_PID_TOML),
    ]
}

/// Save the chain (and for the device servo its gains, in `<name>.servo.toml`)
/// into the presets folder `dir`.
pub fn save_preset(dir: &Path, name: &str, g: &Gains) -> Result<PathBuf, String> {
    let name = name.trim();
    if name.is_empty() || name.contains(['/', '\\']) || name.starts_with('.') {
        return Err(format!(
            "{name:?} is not a usable preset name: use letters, digits, - and _"
        ));
    }
    if SHIPPED_NAMES.contains(&name) {
        return Err(format!(
            "{name:?} is the name of a shipped gain file: choose another name (the shipped sets stay as they are)"
        ));
    }
    g.chain.validate().map_err(|e| e.to_string())?;
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    let text = toml::to_string(&g.chain).map_err(|e| e.to_string())?;
    let path = dir.join(format!("{name}.toml"));
    let header = "# Gain preset saved from the loadrig station (Gains panel).\n";
    std::fs::write(&path, format!("{header}{text}"))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    if matches!(g.chain.lower, LowerConfig::Device(_)) {
        let servo = toml::to_string(&DeviceGainsFile {
            servo: g.servo,
            servo_cascade: None,
        })
        .map_err(|e| e.to_string())?;
        let sp = dir.join(format!("{name}.servo.toml"));
        std::fs::write(&sp, format!("{header}{servo}"))
            .map_err(|e| format!("cannot write {}: {e}", sp.display()))?;
    }
    Ok(path)
}

/// Load a preset into `g`: a chain file (its lower loop must be the kind
/// the mode runs) or a device-servo file (`[servo]`).
pub fn load_preset(path: &Path, g: &mut Gains) -> Result<String, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read {}: {e}", path.display()))?;
    // A chain preset with a servo companion brings it along.
    let companion = std::fs::read_to_string(path.with_extension("servo.toml")).ok();
    load_preset_text(&path.display().to_string(), &text, companion.as_deref(), g)
}

/// [`load_preset`] from a file's text (`name` for messages).
pub fn load_preset_text(
    name: &str,
    text: &str,
    companion: Option<&str>,
    g: &mut Gains,
) -> Result<String, String> {
    if let Ok(dev) = toml::from_str::<DeviceGainsFile>(text) {
        g.servo = dev.servo;
        return Ok(format!("device servo gains from {name}"));
    }
    let chain = ChainConfig::from_toml_str(text).map_err(|e| format!("{name}: {e}"))?;
    let kind = |l: &LowerConfig| std::mem::discriminant(l);
    if kind(&chain.lower) != kind(&g.chain.lower)
        || chain.upper.is_some() != g.chain.upper.is_some()
    {
        return Err(format!(
            "{name} is for another controller ({}): pick a preset of the running one, or change the mode first",
            describe(&chain)
        ));
    }
    g.chain = chain;
    if let Some(t) = companion
        && let Ok(dev) = toml::from_str::<DeviceGainsFile>(t)
    {
        g.servo = dev.servo;
    }
    Ok(format!("gains from {name}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::panels::gains::{FIELDS, GainsPanel};
    use loadrig_session::ControlMode;
    use loadrig_session::gains::GainSets;

    #[test]
    fn a_preset_with_its_servo_file_is_listed_once() {
        let dir = tempfile::tempdir().expect("dir");
        for f in [
            "mine.toml",
            "mine.servo.toml",
            "other.toml",
            "lone.servo.toml",
        ] {
            std::fs::write(dir.path().join(f), "").expect("write");
        }
        let names: Vec<String> = list_presets(dir.path())
            .iter()
            .map(|p| preset_label(p))
            .collect();
        assert_eq!(
            names,
            [
                "lone.servo",
                "mine (with the device servo's gains)",
                "other"
            ],
            "{names:?}"
        );
    }

    #[test]
    fn every_mode_shows_its_gains_and_presets_round_trip() {
        let sets = GainSets::shipped().expect("gains");
        let dir = tempfile::tempdir().expect("dir");
        for (mode, _) in crate::app::MODES {
            let st = GainsPanel::new(mode, &sets);
            let shown = FIELDS.iter().filter(|f| f.get(&st.gains).is_some()).count();
            assert!(shown >= 4, "{mode}: {shown}");
            let mut g = st.gains;
            let f = FIELDS
                .iter()
                .find(|f| f.get(&g).is_some())
                .expect("a field");
            let v = f.get(&g).expect("v") * 1.1 + 0.01;
            f.set(&mut g, v);
            let p = save_preset(dir.path(), "t", &g).expect("save");
            let mut back = st.gains;
            load_preset(&p, &mut back).expect("load");
            assert_eq!(f.get(&back), Some(v), "{mode}");
        }
        assert!(
            save_preset(
                dir.path(),
                "../x",
                &GainsPanel::new(ControlMode::PositionPd, &sets).gains
            )
            .is_err()
        );
        // A shipped file's name is refused; the shipped texts load.
        let pd = GainsPanel::new(ControlMode::PositionPd, &sets).gains;
        let e = save_preset(dir.path(), "pd", &pd).expect_err("refused");
        assert!(e.contains("shipped"), "{e}");
        assert!(!dir.path().join("pd.toml").exists());
        let mut g = pd;
        load_preset_text("the shipped pd.toml", shipped_files()[0].1, None, &mut g)
            .expect("the shipped PD loads into the PD mode");
        assert_eq!(g.chain, sets.pd);
    }
}
