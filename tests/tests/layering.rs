//! The layering of ARCHITECTURE.md, checked over the Cargo manifests: every crate depends only
//! on crates of its own floor or below (its tests and benchmarks too), and nothing below
//! `services/` depends on what does IO (its tests may).
//!
//! | floor | folders | may not depend on |
//! |---|---|---|
//! | 1 | `shared-types/` | any crate of the workspace but `shared-types/`; iceoryx2's runtime, sockets |
//! | 2 | `control/` | `services/`, `tools/`, `tui/`, `tests/`; iceoryx2, socketcan, nix, rustix |
//! | 3 | `services/` | `tools/`, `tui/`, `tests/` |
//! | 4 | `tools/`, `tui/`, `tests/` | |

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Crates that do IO (shared memory, sockets, system calls): only the services' floor and up.
const IO_CRATES: [&str; 7] = [
    "iceoryx2",
    "iceoryx2-bb-posix",
    "socketcan",
    "nix",
    "rustix",
    "thread-priority",
    "crossterm",
];

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn floor(member: &str) -> u8 {
    match member.split('/').next() {
        Some("shared-types") => 1,
        Some("control") => 2,
        Some("services") => 3,
        _ => 4,
    }
}

fn manifest(path: &Path) -> toml::Table {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.parse()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn every_crate_depends_only_on_its_floor_or_below_and_no_io_below_the_services() {
    let workspace = manifest(&root().join("Cargo.toml"));
    let members: Vec<String> = workspace["workspace"]["members"]
        .as_array()
        .expect("members")
        .iter()
        .map(|m| m.as_str().expect("a path").to_owned())
        .collect();
    // crate name -> its folder
    let mut folder: BTreeMap<String, String> = BTreeMap::new();
    for m in &members {
        let t = manifest(&root().join(m).join("Cargo.toml"));
        let name = t["package"]["name"].as_str().expect("a name").to_owned();
        folder.insert(name, m.clone());
    }
    let mut wrong = Vec::new();
    for m in &members {
        let t = manifest(&root().join(m).join("Cargo.toml"));
        for section in ["dependencies", "dev-dependencies"] {
            let Some(deps) = t.get(section).and_then(|d| d.as_table()) else {
                continue;
            };
            for dep in deps.keys() {
                if let Some(theirs) = folder.get(dep) {
                    if floor(theirs) > floor(m) {
                        wrong.push(format!(
                            "{m} depends on {theirs}, a floor above it ({section})"
                        ));
                    }
                // the tests of a crate may do what its floor may not: IO
                } else if section == "dependencies"
                    && floor(m) <= 2
                    && IO_CRATES.contains(&dep.as_str())
                {
                    wrong.push(format!("{m} depends on {dep}, which does IO"));
                }
            }
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
    // and the rule is not empty: the floors are all there
    for f in 1..=4 {
        assert!(
            members.iter().any(|m| floor(m) == f),
            "no crate on floor {f}"
        );
    }
}

/// A crate on floor 2 that reached iceoryx2 through another dependency would pass the check
/// of its own manifest: its whole graph of normal dependencies is checked too (`cargo tree`).
#[test]
fn nothing_below_the_services_pulls_in_io_through_another_crate() {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    for start in [
        "cores",
        "experiment",
        "system-sim",
        "shared-types",
        "can-codec",
    ] {
        let out = std::process::Command::new(&cargo)
            .current_dir(root())
            .args([
                "tree",
                "--offline",
                "-e",
                "normal",
                "--prefix",
                "none",
                "-p",
                start,
            ])
            .output()
            .expect("cargo tree runs");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let text = String::from_utf8_lossy(&out.stdout);
        let io: Vec<&str> = text
            .lines()
            .filter_map(|l| l.split_whitespace().next())
            .filter(|n| IO_CRATES.contains(n))
            .collect();
        assert!(io.is_empty(), "{start} pulls in {io:?}, which do IO");
        assert!(text.lines().count() > 1, "{start}: {text}");
    }
}
