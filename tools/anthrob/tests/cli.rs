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

#[test]
fn experiment_writes_the_table_results_and_plots_deterministically() {
    let base = std::env::temp_dir().join(format!("anthrob-exp-{}", std::process::id()));
    let mut outputs = Vec::new();
    for run in ["a", "b"] {
        let dir = base.join(run);
        let out = anthrob()
            .args([
                "experiment",
                "--robot",
                "deploy/robots/anthrob-shoulder.toml",
                "--controllers",
                "dsc,ad-jfmf",
                "--cycles",
                "2",
                "--out",
            ])
            .arg(&dir)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        assert!(
            out.status.success(),
            "{stdout}{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            stdout.contains("ad-jfmf") && stdout.contains("x real time"),
            "{stdout}"
        );
        let json = std::fs::read(dir.join("results.json")).unwrap();
        assert_eq!(
            &std::fs::read(dir.join("fig4-anthrob-shoulder.png")).unwrap()[..4],
            b"\x89PNG"
        );
        outputs.push(json);
    }
    assert_eq!(
        outputs[0], outputs[1],
        "results.json differs between identical runs"
    );
    let v: serde_json::Value = serde_json::from_slice(&outputs[0]).unwrap();
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3, "dsc once, ad-jfmf twice");
    for r in runs {
        for key in [
            "controller",
            "cycle",
            "mean_error_rad",
            "max_error_rad",
            "steady_state_error_rad",
            "stable",
        ] {
            assert!(r.get(key).is_some(), "missing {key} in {r}");
        }
        assert_eq!(r["steady_state_error_rad"].as_array().unwrap().len(), 4);
    }
    std::fs::remove_dir_all(&base).unwrap();
}

#[test]
fn experiment_without_a_model_says_how_to_make_one() {
    let dir = std::env::temp_dir().join(format!("anthrob-exp-nomodel-{}", std::process::id()));
    let out = anthrob()
        .args([
            "experiment",
            "--robot",
            "deploy/robots/anthrob.toml",
            "--model",
            "/nonexistent/model.json",
            "--out",
        ])
        .arg(&dir)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("anthrob learn") && stderr.contains("/nonexistent/model.json"),
        "{stderr}"
    );
    let out = anthrob()
        .args(["experiment", "--controllers", "pid"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown controller `pid`"));
}

#[test]
fn learn_samples_trains_and_saves_a_model() {
    let dir = std::env::temp_dir().join(format!("anthrob-learn-{}", std::process::id()));
    let model = dir.join("m.json");
    let out = anthrob()
        .args([
            "learn",
            "--robot",
            "deploy/robots/anthrob-shoulder.toml",
            "--samples",
            "600",
            "--iterations",
            "30",
            "--out",
        ])
        .arg(&model)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("validation RMSE") && stdout.contains("600 kept"),
        "{stdout}"
    );
    let text = std::fs::read_to_string(&model).unwrap();
    assert!(text.contains("\"validation_rmse_m\""));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn validate_checks_trajectories_and_gains_too() {
    let out = anthrob()
        .args([
            "validate",
            "deploy/trajectories/paper.toml",
            "deploy/gains/paper.toml",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = std::env::temp_dir().join(format!("anthrob-val-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bad = dir.join("gains.toml");
    let good = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../deploy/gains/paper.toml"
    ))
    .unwrap();
    std::fs::write(&bad, good.replace("mu2_s = 0.005", "mu2_s = 0.0")).unwrap();
    let out = anthrob().arg("validate").arg(&bad).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("dsc.mu2_s"));
    std::fs::write(&bad, "hello = 1\n").unwrap();
    let out = anthrob().arg("validate").arg(&bad).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_missing_file_is_named_with_its_reason_once() {
    let out = anthrob()
        .args(["simulate", "--robot", "/nonexistent/robot.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/robot.toml"), "{stderr}");
    assert_eq!(stderr.matches("os error 2").count(), 1, "{stderr}");
}

#[test]
fn validate_takes_deployments_and_models_too() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/../..");
    let out = anthrob()
        .current_dir(root)
        .args([
            "validate",
            "deploy/anthrob.toml",
            "deploy/models/anthrob.json",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("deploy/anthrob.toml: ok: deployment of 16 processes"),
        "{stdout}"
    );
    assert!(
        stdout.contains("deploy/models/anthrob.json: ok: muscle model"),
        "{stdout}"
    );
    // a model that is not one, and a deployment naming a robot that is not there
    let dir = std::env::temp_dir().join(format!("anthrob-val-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("m.json"), "{\"x\": 1}").unwrap();
    let text = std::fs::read_to_string(format!("{root}/deploy/anthrob.toml")).unwrap();
    std::fs::write(
        dir.join("d.toml"),
        text.replace("deploy/robots/anthrob.toml", "deploy/robots/nothing.toml"),
    )
    .unwrap();
    let out = anthrob()
        .current_dir(root)
        .arg("validate")
        .arg(dir.join("m.json"))
        .arg(dir.join("d.toml"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("m.json: not a muscle model"), "{stderr}");
    assert!(
        stderr.contains("d.toml: field `system.robot`") && stderr.contains("nothing.toml"),
        "{stderr}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn validate_says_whether_the_robot_can_follow_a_trajectory() {
    let dir = std::env::temp_dir().join(format!("anthrob-feasible-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let plots = dir.join("plots");
    let out = anthrob()
        .args([
            "validate",
            "deploy/trajectories/paper.toml",
            "--robot",
            "deploy/robots/anthrob.toml",
            "--plot-dir",
        ])
        .arg(&plots)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{said}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(said.contains("feasible: smallest margin "), "{said}");
    assert!(plots.join("paper-anthrob-margin.png").exists());
    let rushed = "tests/trajectories/rushed-abduction.toml";
    let out = anthrob()
        .args([
            "validate",
            "--robot",
            "deploy/robots/anthrob.toml",
            "--plot-dir",
        ])
        .arg(&plots)
        .arg(rushed)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("cannot be followed: from 0.5") && err.contains("(moving to `abduction`)"),
        "{err}"
    );
    assert!(plots.join("rushed-abduction-anthrob-margin.png").exists());
    // a model that is not the robot's is bad input, named
    let out = anthrob()
        .args([
            "validate",
            "deploy/trajectories/paper.toml",
            "--robot",
            "deploy/robots/anthrob.toml",
            "--model",
            "deploy/models/anthrob-shoulder.json",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("anthrob-shoulder.json"));
    std::fs::remove_dir_all(&dir).unwrap();
}
