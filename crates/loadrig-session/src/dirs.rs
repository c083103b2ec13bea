//! Where the station keeps its files, so that a user finds them whatever
//! folder the program was started from (a desktop entry starts it in `~`):
//!
//! | what | where (Linux; other platforms by the `directories` crate) | override |
//! |---|---|---|
//! | recordings | `~/.local/share/loadrig/recordings` | `--log-dir DIR`, or `LOADRIG_LOG_DIR` |
//! | exports (CSV, PNG) | `<recordings>/exports` | as the recordings |
//! | gain presets | `~/.config/loadrig/presets` | |
//! | the window's log file | `~/.local/state/loadrig/loadrig.log` | |
//!
//! A flag wins over the environment variable, which wins over the platform's
//! folder. Where the platform names none (no home folder), recordings go to
//! `logs` in the working folder, as they did before.

use std::path::{Path, PathBuf};

/// The environment variable that moves the recordings' folder.
pub const LOG_DIR_ENV: &str = "LOADRIG_LOG_DIR";

fn project() -> Option<directories::ProjectDirs> {
    directories::ProjectDirs::from("", "", "loadrig")
}

/// The recordings' folder: `flag` if given, else `$LOADRIG_LOG_DIR` if set
/// and not empty, else the platform's data folder's `recordings`.
pub fn recordings_dir(flag: Option<&Path>) -> PathBuf {
    resolve(
        flag,
        std::env::var_os(LOG_DIR_ENV).as_deref().map(Path::new),
        project().map(|d| d.data_dir().join("recordings")),
    )
}

/// Where exports go for a recordings' folder.
pub fn exports_dir(recordings: &Path) -> PathBuf {
    recordings.join("exports")
}

/// The gain presets' folder: `<config>/presets`, `presets` in the working
/// folder where the platform has none.
pub fn presets_dir() -> PathBuf {
    project().map_or_else(
        || PathBuf::from("presets"),
        |d| d.config_dir().join("presets"),
    )
}

/// The platform's state folder (the window's log file, its remembered
/// settings), if it has one.
pub fn state_dir() -> Option<PathBuf> {
    let dirs = project()?;
    Some(
        dirs.state_dir()
            .map_or_else(|| dirs.data_local_dir().to_path_buf(), Path::to_path_buf),
    )
}

fn resolve(flag: Option<&Path>, env: Option<&Path>, platform: Option<PathBuf>) -> PathBuf {
    if let Some(f) = flag {
        return f.to_path_buf();
    }
    if let Some(e) = env.filter(|e| !e.as_os_str().is_empty()) {
        return e.to_path_buf();
    }
    platform.unwrap_or_else(|| PathBuf::from("logs"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_flag_wins_over_the_environment_which_wins_over_the_platform() {
        let platform = || Some(PathBuf::from("/home/u/.local/share/loadrig/recordings"));
        let flag = Path::new("here");
        let env = Path::new("/data/runs");
        assert_eq!(resolve(Some(flag), Some(env), platform()), flag);
        assert_eq!(resolve(None, Some(env), platform()), env);
        // An empty variable counts as unset.
        assert_eq!(
            resolve(None, Some(Path::new("")), platform()),
            platform().unwrap()
        );
        assert_eq!(resolve(None, None, platform()), platform().unwrap());
        assert_eq!(resolve(None, None, None), Path::new("logs"));
    }
}
