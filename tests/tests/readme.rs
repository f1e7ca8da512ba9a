//! The README's first commands, walked as a new user walks them: on a fresh clone of the
//! repository (only what is committed), each `$ command` of the README's `console` blocks run
//! from the clone's root, its exit code as documented (`# exit N` after it; 0 without) and the
//! output lines shown under it found in its output, in order (a line ending in `...` by what
//! comes before it). The binaries are the test's (`binary()`): the launcher gets `--bin-dir`
//! and builds nothing, so its "building" line is the one the test cannot see, and says which
//! binaries it used instead.

use std::path::{Path, PathBuf};
use std::process::Command;

use system_tests::{binary, root};

/// One `$ command` of a transcript.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Step {
    command: String,
    exit_code: i32,
    /// The output lines shown, in order.
    output: Vec<String>,
}

/// The steps of every ```console block of `markdown`.
fn transcript(markdown: &str) -> Vec<Step> {
    let mut steps: Vec<Step> = Vec::new();
    let mut inside = false;
    for line in markdown.lines() {
        if line.starts_with("```") {
            inside = line.trim() == "```console";
            continue;
        }
        if !inside {
            continue;
        }
        if let Some(cmd) = line.strip_prefix("$ ") {
            let (command, comment) = cmd.split_once(" #").unwrap_or((cmd, ""));
            let exit_code = comment
                .trim()
                .strip_prefix("exit ")
                .and_then(|c| c.split(|ch: char| !ch.is_ascii_digit()).next())
                .and_then(|c| c.parse().ok())
                .unwrap_or(0);
            steps.push(Step {
                command: command.trim().to_owned(),
                exit_code,
                output: Vec::new(),
            });
        } else if let Some(step) = steps.last_mut() {
            step.output.push(line.to_owned());
        }
    }
    steps
}

/// Whether output line `line` is the shown line `shown`, where each `...` stands for any
/// text (a timestamp, a figure, a folder's name).
fn alike(shown: &str, line: &str) -> bool {
    let mut pieces = shown.split("...");
    let first = pieces.next().unwrap_or("");
    let Some(mut rest) = line.strip_prefix(first) else {
        return false;
    };
    let pieces: Vec<&str> = pieces.collect();
    if pieces.is_empty() {
        return rest.is_empty();
    }
    for (i, p) in pieces.iter().enumerate() {
        if i + 1 == pieces.len() {
            return rest.ends_with(p);
        }
        match rest.find(p) {
            Some(at) => rest = &rest[at + p.len()..],
            None => return false,
        }
    }
    true
}

/// The shown lines that `output` lacks, in order: each shown line is looked for after the
/// one before it (a line of `...` alone stands for lines left out).
fn missing_lines(shown: &[String], output: &str) -> Vec<String> {
    let lines: Vec<&str> = output.lines().map(str::trim_end).collect();
    let mut at = 0;
    let mut missing = Vec::new();
    for s in shown
        .iter()
        .map(|s| s.trim_end())
        .filter(|s| s.trim() != "...")
    {
        match lines[at..].iter().position(|l| alike(s, l)) {
            Some(i) => at += i + 1,
            None => missing.push(s.to_owned()),
        }
    }
    missing
}

#[test]
fn a_transcript_is_read_and_matched_in_order() {
    let md = "text\n```console\n$ a --x   # exit 2: why\nfirst\nsecond ...\n$ b\n```\n```sh\n$ not this\n```\n";
    let steps = transcript(md);
    assert_eq!(
        steps,
        [
            Step {
                command: "a --x".into(),
                exit_code: 2,
                output: vec!["first".into(), "second ...".into()],
            },
            Step {
                command: "b".into(),
                exit_code: 0,
                output: vec![],
            },
        ]
    );
    assert!(alike("a ... b", "a x y b") && alike("a ... b", "a  b"));
    assert!(!alike("a ... b", "a x y c") && !alike("a ... b", "x a b"));
    assert!(alike(
        "... INFO x: up after ... ms",
        "2026-12-17T12:55:19Z  INFO x: up after 211 ms"
    ));
    assert!(alike("exact", "exact") && !alike("exact", "exact!") && alike("p50 ...", "p50 1"));
    let shown = &steps[0].output;
    assert!(missing_lines(shown, "zero\nfirst\nsecond half\n").is_empty());
    // out of order, or a line that is only alike
    assert_eq!(missing_lines(shown, "second x\nfirst\n"), ["second ..."]);
    assert_eq!(missing_lines(shown, "first!\nsecond x\n"), ["first"]);
}

/// A fresh clone of the repository's committed state.
fn fresh_clone() -> PathBuf {
    let dir = std::env::temp_dir().join(format!("anthrob-readme-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let status = Command::new("git")
        .args(["clone", "--quiet", "--no-local"])
        .arg(root())
        .arg(&dir)
        .status()
        .expect("git runs");
    assert!(status.success(), "git clone of {}", root().display());
    dir
}

/// The command as the test runs it: the test's binaries for `target/release/`, and
/// `--bin-dir` for the launcher.
fn as_run(command: &str, bins: &Path) -> String {
    let bins = bins.display().to_string();
    let c = command.replace("target/release/", &format!("{bins}/"));
    if c.starts_with("deploy/launch.sh") {
        format!("{c} --bin-dir {bins}")
    } else {
        c
    }
}

#[test]
fn the_readme_commands_do_what_it_says_on_a_fresh_clone() {
    let bins = binary("anthrob").parent().unwrap().to_owned();
    let clone = fresh_clone();
    // the clone's README: what is committed
    let readme = std::fs::read_to_string(clone.join("README.md")).unwrap();
    let steps = transcript(&readme);
    assert!(
        steps
            .iter()
            .any(|s| s.command.starts_with("deploy/launch.sh")),
        "the README shows the launcher: {steps:?}"
    );
    for step in &steps {
        let command = as_run(&step.command, &bins);
        let out = Command::new("bash")
            .arg("-c")
            .arg(format!("{command} 2>&1"))
            .current_dir(&clone)
            .output()
            .expect("bash runs");
        let said = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            out.status.code(),
            Some(step.exit_code),
            "`{}` (as `{command}`):\n{said}",
            step.command
        );
        let shown: Vec<String> = step
            .output
            .iter()
            .map(|l| {
                if l.starts_with("launch.sh: building") {
                    format!(
                        "launch.sh: the binaries of {} (nothing built)",
                        bins.display()
                    )
                } else {
                    l.replace("target/release/", &format!("{}/", bins.display()))
                }
            })
            .collect();
        let missing = missing_lines(&shown, &said);
        assert!(
            missing.is_empty(),
            "`{}`: not in its output: {missing:#?}\n{said}",
            step.command
        );
    }
    std::fs::remove_dir_all(&clone).unwrap();
}
