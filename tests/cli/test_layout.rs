//! The test layout itself (issue 22): a test file that is not a module of
//! its crate's test binary still builds and runs, as a binary of its own,
//! linking the crate's whole dependency tree once more. Nothing in cargo
//! says so, so this does: every `tests/<binary>/*.rs` is a `mod` of that
//! binary's `main.rs`, every shared folder (`tests/common/`) is used, and
//! the test files that are binaries of their own are the ones named here.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

/// The test files that are binaries of their own, each for a reason
/// `ARCHITECTURE.md` gives (its own real-time lock, its own process
/// scheduling, a feature of its own).
const OWN_BINARIES: [&str; 4] = [
    "crates/loadrig-foxglove/tests/foxglove.rs",
    "crates/loadrig-lab/tests/characterize_live.rs",
    "crates/loadrig-plan/tests/plan.rs",
    "crates/loadrig-record/tests/scheduling.rs",
];

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The `tests/` folders of the root package and of every crate.
fn test_folders(root: &Path) -> Vec<PathBuf> {
    let mut folders = vec![root.join("tests")];
    let crates = std::fs::read_dir(root.join("crates")).expect("crates/ is readable");
    let mut crates: Vec<PathBuf> = crates
        .map(|e| e.expect("a crates/ entry").path().join("tests"))
        .filter(|p| p.is_dir())
        .collect();
    crates.sort();
    folders.extend(crates);
    folders
}

fn rust_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("a tests folder is readable")
        .map(|e| e.expect("an entry").path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "rs"))
        .collect();
    files.sort();
    files
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .expect("a file name")
        .to_string_lossy()
        .into_owned()
}

fn relative(root: &Path, p: &Path) -> String {
    p.strip_prefix(root).unwrap_or(p).display().to_string()
}

#[test]
fn every_test_file_is_a_module_of_its_crates_test_binary() {
    let root = workspace();
    let mut own = BTreeSet::new();
    let mut problems = Vec::new();
    // The sources of every test binary, to find the shared folders' users.
    let mut binary_sources = String::new();
    let mut shared = Vec::new();
    for tests in test_folders(&root) {
        for file in rust_files(&tests) {
            own.insert(relative(&root, &file));
            binary_sources += &std::fs::read_to_string(&file).expect("readable");
        }
        let mut dirs: Vec<PathBuf> = std::fs::read_dir(&tests)
            .expect("readable")
            .map(|e| e.expect("an entry").path())
            .filter(|p| p.is_dir())
            .collect();
        dirs.sort();
        for dir in dirs {
            let main = dir.join("main.rs");
            if !main.exists() {
                if dir.join("mod.rs").exists() {
                    shared.push(dir);
                }
                continue;
            }
            let text = std::fs::read_to_string(&main).expect("main.rs is readable");
            binary_sources += &text;
            let declared: BTreeSet<String> = text
                .lines()
                .filter_map(|l| {
                    let l = l.trim();
                    let name = l.strip_prefix("pub ").unwrap_or(l).strip_prefix("mod ")?;
                    Some(name.trim_end_matches(';').trim().to_string())
                })
                .collect();
            for file in rust_files(&dir) {
                let name = stem(&file);
                if name != "main" && !declared.contains(&name) {
                    problems.push(format!(
                        "{} is not a module of {}: add `mod {name};` there",
                        relative(&root, &file),
                        relative(&root, &main)
                    ));
                }
            }
        }
    }
    for dir in shared {
        let name = dir
            .file_name()
            .expect("a name")
            .to_string_lossy()
            .into_owned();
        if !binary_sources.contains(&format!("../{name}/mod.rs")) {
            problems.push(format!(
                "{} is used by no test binary (`#[path = \"../{name}/mod.rs\"]`)",
                relative(&root, &dir)
            ));
        }
    }
    let expected: BTreeSet<String> = OWN_BINARIES.iter().map(|s| s.to_string()).collect();
    for extra in own.difference(&expected) {
        problems.push(format!(
            "{extra} is a test binary of its own: make it a module of its crate's \
             tests/<crate>/main.rs (tests/realtime/main.rs if it runs in real time), \
             or add it to OWN_BINARIES here with the reason in ARCHITECTURE.md"
        ));
    }
    for gone in expected.difference(&own) {
        problems.push(format!(
            "{gone} is listed in OWN_BINARIES but does not exist"
        ));
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}
