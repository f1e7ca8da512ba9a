//! The `anthrob` binary as a user runs it.

use std::process::Command;

fn anthrob() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_anthrob"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    c
}

#[test]
fn validate_accepts_the_shipped_robots() {
    let out = anthrob()
        .args([
            "validate",
            "deploy/robots/anthrob.toml",
            "deploy/robots/anthrob-shoulder.toml",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("11 muscles, 4 degrees of freedom"),
        "{stdout}"
    );
    assert!(
        stdout.contains("8 muscles, 3 degrees of freedom"),
        "{stdout}"
    );
}

#[test]
fn validate_names_file_field_and_reason_with_exit_2() {
    let dir = std::env::temp_dir().join(format!("anthrob-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("bad.toml");
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/robots/anthrob.toml"
    ))
    .unwrap();
    std::fs::write(&bad, text.replace("mass_kg = 0.9 ", "mass_kg = -1.0 ")).unwrap();
    let out = anthrob().arg("validate").arg(&bad).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("bad.toml")
            && stderr.contains("segments.humerus.mass_kg")
            && stderr.contains("positive"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn simulate_prints_the_motion_and_writes_a_plot() {
    let dir = std::env::temp_dir().join(format!("anthrob-sim-{}", std::process::id()));
    let out = anthrob()
        .args(["simulate", "--duration-s", "4", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("abd [deg]") && stdout.contains("x real time"),
        "{stdout}"
    );
    let png = std::fs::read(dir.join("simulate.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let csv = std::fs::read_to_string(dir.join("simulate.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        4002,
        "header plus one row per cycle and the start"
    );
    // the step abducts the arm: the abduction column rises
    let abd: Vec<f64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(
        abd[3000] > abd[900] + 0.03,
        "abduction {} -> {}",
        abd[900],
        abd[3000]
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn simulate_rejects_bad_arguments_clearly() {
    let out = anthrob()
        .args(["simulate", "--step", "deltoid=1"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("no muscle `deltoid`") && stderr.contains("middle_deltoid"),
        "{stderr}"
    );
    let out = anthrob()
        .args(["simulate", "--duration-s", "nan"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = anthrob()
        .args(["simulate", "--robot", "/nonexistent.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent.toml: cannot read"));
}
