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
        // `[default: 2]` alone is no help
        if (same_line.is_empty() || same_line.starts_with('[')) && !below {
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
        assert!(
            help.trim_end().ends_with(exit_status::HELP),
            "{name}: its help ends with the exit codes\n{help}"
        );
        let bare = flags_without_help(&help);
        assert!(
            bare.is_empty(),
            "{name}: flags without help {bare:?}\n{help}"
        );
        // and every subcommand's
        for sub in subcommands(&help) {
            let out = Command::new(binary(name))
                .args([sub.as_str(), "--help"])
                .output()
                .unwrap();
            assert!(out.status.success(), "{name} {sub} --help");
            let help = String::from_utf8_lossy(&out.stdout);
            let bare = flags_without_help(&help);
            assert!(
                bare.is_empty(),
                "{name} {sub}: flags without help {bare:?}\n{help}"
            );
            assert!(
                help.trim_end().ends_with(exit_status::HELP),
                "{name} {sub}: its help ends with the exit codes\n{help}"
            );
        }
    }
}

/// The subcommands a `--help` lists (under `Commands:`), but `help`.
fn subcommands(help: &str) -> Vec<String> {
    help.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_owned)
        .collect()
}

#[test]
fn a_flag_without_help_is_found() {
    let help = "Options:\n      --robot <ROBOT>\n      --gains <GAINS>  The gains\n  -h, --help\n          Print help\n      --mode <MODE>\n          How\n          - lockstep: waits\n      --out <OUT>    [default: results]\n";
    assert_eq!(flags_without_help(help), ["--robot <ROBOT>", "--out <OUT>"]);
}

/// Each binary with the least it needs and a robot description that is not there (or a flag
/// out of its range, for those that take no robot).
fn with_bad_input(name: &str) -> Vec<&'static str> {
    const MISSING: &str = "/nonexistent/robot.toml";
    match name {
        "anthrob" => vec!["report", "/nonexistent/run"],
        "anthrob-fault" => vec!["bus", "flip", "--rate", "2"],
        "anthrob-tui" => vec!["--fps", "0"],
        "supervisor" => vec!["--dry-run", "--robot", MISSING],
        "can-gateway" => vec!["--cycles", "1", "--robot", MISSING],
        "muscle-node" => vec!["--muscle", "0", "--robot", MISSING],
        "recorder" => vec!["--out", "/nonexistent/run.mcap", "--robot", MISSING],
        _ => vec!["--robot", MISSING],
    }
}

#[test]
fn bad_input_exits_2_with_what_is_wrong_said_once() {
    for name in BINARIES {
        let args = with_bad_input(name);
        let out = Command::new(binary(name))
            .args(&args)
            .current_dir(system_tests::root())
            .output()
            .unwrap();
        let said = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(exit_status::ExitStatus::BadInput.code().into()),
            "{name} {args:?}: {said}"
        );
        // the wrong value named, the OS's reason once
        let wrong = args.last().unwrap();
        assert!(said.contains(wrong), "{name} {args:?}: {said}");
        assert!(said.matches("os error").count() <= 1, "{name}: {said}");
        assert!(!said.contains("panicked"), "{name}: {said}");
    }
}
