//! Every binary a user runs answers `--version` with its name and the workspace's version,
//! and `--help` with a line of help for every flag.

use std::process::Command;

use system_tests::binary;

/// Every binary of the workspace.
const BINARIES: [&str; 11] = [
    "anthrob",
    "anthrob-fault",
    "anthrob-tui",
    "supervisor",
    "sim",
    "can-gateway",
    "planner",
    "observer",
    "controller",
    "muscle-node",
    "recorder",
];

/// The flags of a `--help` text that have no help: a flag line with nothing after the flag
/// and its value, and no indented line under it.
fn flags_without_help(help: &str) -> Vec<String> {
    let lines: Vec<&str> = help.lines().collect();
    let mut bare = Vec::new();
    for (i, line) in lines.iter().enumerate() {
        let t = line.trim_start();
        // a flag (`--robot`, `-h, --help`), not a possible value's line (`- lockstep: ...`)
        let is_flag = t.starts_with("--")
            || (t.starts_with('-') && t[1..].starts_with(|c: char| c.is_ascii_alphanumeric()));
        if !is_flag || line.len() == t.len() {
            continue;
        }
        let indent = line.len() - t.len();
        // `-h, --help  Print help` or `--robot <ROBOT>  Robot description`
        let spec_end = t.find("  ").unwrap_or(t.len());
        let same_line = t[spec_end..].trim();
        let next = lines.get(i + 1).copied().unwrap_or("");
        let below = next.len() - next.trim_start().len() > indent && !next.trim().is_empty();
        if same_line.is_empty() && !below {
            bare.push(t[..spec_end].to_owned());
        }
    }
    bare
}

#[test]
fn every_binary_says_its_version_and_helps_with_every_flag() {
    let version = env!("CARGO_PKG_VERSION");
    for name in BINARIES {
        let out = Command::new(binary(name))
            .arg("--version")
            .output()
            .unwrap();
        assert!(out.status.success(), "{name} --version");
        let said = String::from_utf8_lossy(&out.stdout);
        assert_eq!(said.trim(), format!("{name} {version}"), "{name} --version");
        let out = Command::new(binary(name)).arg("--help").output().unwrap();
        assert!(out.status.success(), "{name} --help");
        let help = String::from_utf8_lossy(&out.stdout);
        assert!(help.contains("Usage:"), "{name}: {help}");
        let bare = flags_without_help(&help);
        assert!(
            bare.is_empty(),
            "{name}: flags without help {bare:?}\n{help}"
        );
    }
}

#[test]
fn a_flag_without_help_is_found() {
    let help = "Options:\n      --robot <ROBOT>\n      --gains <GAINS>  The gains\n  -h, --help\n          Print help\n      --mode <MODE>\n          How\n          - lockstep: waits\n";
    assert_eq!(flags_without_help(help), ["--robot <ROBOT>"]);
}
