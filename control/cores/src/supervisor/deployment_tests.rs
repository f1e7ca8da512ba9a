use std::path::Path;

use super::*;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn shipped() -> String {
    std::fs::read_to_string(root().join("deploy/anthrob.toml")).unwrap()
}

/// The deployment's text with paths made absolute (the tests run in the crate's folder).
fn text_of(base: &str) -> String {
    base.replace("\"deploy/", &format!("\"{}/deploy/", root().display()))
}

fn load(text: &str, o: &Overrides) -> Result<Deployment, FileError> {
    Deployment::from_text(
        &text_of(text),
        Path::new("anthrob.toml"),
        o,
        Path::new("out"),
    )
}

#[test]
fn the_shipped_deployment_starts_every_process_of_the_full_arm() {
    let d = load(&shipped(), &Overrides::default()).unwrap();
    let names = d.names();
    assert_eq!(names.len(), 5 + 11, "{names:?}");
    assert_eq!(names[0], "sim");
    assert_eq!(names.last().unwrap(), "can-gateway");
    assert!(names.contains(&"muscle-node-10".to_owned()));
    // the paper trajectory is 15 s at 1 kHz
    assert_eq!(d.cycles, 15_000);
    let node = d
        .processes
        .iter()
        .find(|p| p.name == ProcessName::muscle_node(3))
        .unwrap();
    assert_eq!(node.binary(), "muscle-node");
    let muscle = node.args.iter().position(|a| a == "--muscle").unwrap();
    assert_eq!(node.args[muscle + 1], "3");
    assert_eq!(node.args[node.args.len() - 2..], ["--prefix", "anthrob"]);
    assert_eq!(node.realtime.fifo_priority, Some(50));
    assert!(node.realtime.mlock);
    // `cpus = [1, 0]`: the nodes alternate, 6 on CPU 1 with the gateway, 5 on CPU 0
    let cpus: Vec<_> = (0..11)
        .map(|i| {
            let name = format!("muscle-node-{i}");
            d.processes
                .iter()
                .find(|p| p.name.to_string() == name)
                .unwrap()
                .realtime
                .cpu
        })
        .collect();
    let expected: Vec<_> = (0..11).map(|i| Some(usize::from(i % 2 == 0))).collect();
    assert_eq!(cpus, expected);
    assert_eq!(
        d.processes
            .iter()
            .find(|p| p.completes_run)
            .unwrap()
            .realtime
            .cpu,
        Some(1)
    );
    let gw = d.processes.iter().find(|p| p.completes_run).unwrap();
    assert_eq!(gw.name, ProcessName::of(ProcessKind::Gateway));
    assert!(gw.args.contains(&"15000".to_owned()));
}

#[test]
fn overrides_replace_the_file_values() {
    let o = Overrides {
        robot: Some(root().join("deploy/robots/anthrob-shoulder.toml")),
        model: Some(root().join("deploy/models/anthrob-shoulder.json")),
        controller: Some("cfc".into()),
        mode: Some("lockstep".into()),
        cycles: Some(2000),
        prefix: Some("t1".into()),
        ..Overrides::default()
    };
    let d = load(&shipped(), &o).unwrap();
    assert_eq!(d.processes.len(), 5 + 8);
    assert_eq!(d.cycles, 2000);
    let node = &d.processes[4];
    assert_eq!(node.controller, Some(ControllerKind::Cfc));
    assert!(node.argv().contains(&"cfc".to_owned()) && node.args.contains(&"lockstep".to_owned()));
    assert!(node.args.contains(&"t1".to_owned()));
}

#[test]
fn a_process_controller_is_typed_and_a_bad_one_is_refused_with_its_field() {
    let mut args: Vec<String> = ["--muscle", "3", "--controller=dsc", "--prefix", "p"]
        .map(String::from)
        .to_vec();
    assert_eq!(take_controller(&mut args), Ok(Some(ControllerKind::Dsc)));
    assert_eq!(args, ["--muscle", "3", "--prefix", "p"]);
    let mut none: Vec<String> = vec!["--muscle".into(), "3".into()];
    assert_eq!(take_controller(&mut none), Ok(None));
    for bad in [
        vec!["--controller"],
        vec!["--controller", "pid"],
        vec!["--controller", "cfc", "--controller", "dsc"],
    ] {
        let mut a: Vec<String> = bad.iter().map(|s| (*s).to_owned()).collect();
        assert!(take_controller(&mut a).is_err(), "{bad:?}");
    }
}

#[test]
fn a_wrong_file_given_on_the_command_line_is_the_flags_fault_not_the_deployment_files() {
    for (o, flag, file) in [
        (
            Overrides {
                robot: Some("/nonexistent/robot.toml".into()),
                ..Overrides::default()
            },
            "--robot",
            "/nonexistent/robot.toml",
        ),
        (
            Overrides {
                model: Some(root().join("deploy/models/anthrob-shoulder.json")),
                ..Overrides::default()
            },
            "--model",
            "anthrob-shoulder.json",
        ),
    ] {
        let e = load(&shipped(), &o).unwrap_err();
        assert!(matches!(e, FileError::Flag { .. }), "{e:?}");
        let e = e.to_string();
        assert!(
            e.starts_with(&format!("{flag}: ")) && e.contains(file),
            "{e}"
        );
        assert!(
            !e.contains("field `system."),
            "not blamed on the deployment file: {e}"
        );
    }
    // the same file given in the deployment file is that file's field
    let text = shipped().replace(
        "robot = \"deploy/robots/anthrob.toml\"",
        "robot = \"/nonexistent/robot.toml\"",
    );
    let e = load(&text, &Overrides::default()).unwrap_err().to_string();
    assert!(e.starts_with("anthrob.toml: field `system.robot`"), "{e}");
}

/// Each mutation of the shipped file is refused with an error naming the field.
#[test]
fn bad_deployments_name_the_problem() {
    let base = shipped();
    let cases: Vec<(String, &str)> = vec![
        (
            base.replace("mode = \"realtime\"", "mode = \"fast\""),
            "system.mode",
        ),
        (
            base.replace("controller = \"ad-jfmf\"", "controller = \"pid\""),
            "system.controller",
        ),
        (
            base.replace("[system]\n", "[system]\nprefix = \"a/b\"\n"),
            "system.prefix",
        ),
        (
            base.replace("bus = \"emulated\"", "bus = \"can0\""),
            "system.bus",
        ),
        (
            base.replace(
                "priority = 50\ncompletes_run",
                "priority = 0\ncompletes_run",
            ),
            "priority",
        ),
        (base.replace("priority = 40", "priority = 120"), "priority"),
        (base.replace("completes_run = true", ""), "completes_run"),
        (
            base.replace("name = \"planner\"", "name = \"recorder\""),
            "unknown process `recorder`",
        ),
        (
            base.replace("name = \"muscle-node-{muscle}\"", "name = \"muscle-node\""),
            "{muscle}",
        ),
        (
            base.replace("\"{trajectory}\"]", "\"{trajectroy}\"]"),
            "unknown placeholder",
        ),
        (
            base.replace(
                "\"{bus}\", \"--mode\", \"{mode}\"]",
                "\"{bus}\", \"--mode\", \"{muscle}\"]",
            ),
            "per-muscle",
        ),
        (
            base.replace("robots/anthrob.toml", "robots/nothing.toml"),
            "system.robot",
        ),
        (
            base.replace("models/anthrob.json", "models/nothing.json"),
            "system.model",
        ),
        (base.replace("cpu = 0\n", "cpu = 5000\n"), "cpu"),
        (base.replace("cpus = [1, 0]", "cpus = [1, 5000]"), "cpus"),
        (base.replace("cpus = [1, 0]", "cpus = []"), "cpus"),
        (
            base.replace("cpus = [1, 0]", "cpus = [1, 0]\ncpu = 1"),
            "cpus",
        ),
        (
            base.replace("cpu = 0\npriority = 40", "cpus = [0]\npriority = 40"),
            "only a per-muscle process",
        ),
        (
            base.replace("stop_timeout_ms = 3000", "stop_timeout_ms = 0"),
            "timeouts",
        ),
        (
            base.replace("restart_window_s = 60", "restart_window_s = 0"),
            "system.restart_window_s",
        ),
        (
            base.replace("system_restart_budget = 10", "system_restart_budget = 0"),
            "system.system_restart_budget",
        ),
        (
            base.replace("supervisor_timeout_ms = 250", "supervisor_timeout_ms = 20"),
            "system.supervisor_timeout_ms",
        ),
        (
            base.replace("supervisor_priority = 55", "supervisor_priority = 0"),
            "system.supervisor_priority",
        ),
        (
            base.replace("name = \"observer\"", "name = \"sim\""),
            "started twice",
        ),
        (
            base.replace(
                "name = \"observer\"",
                "name = \"observer\"\nbinary = \"planner\"",
            ),
            "`process[2].name`: `observer`: `planner` runs the process named `planner`",
        ),
    ];
    for (text, needle) in cases {
        assert_ne!(text, base, "the mutation for `{needle}` changed nothing");
        let e = load(&text, &Overrides::default()).unwrap_err().to_string();
        assert!(e.contains(needle), "expected `{needle}` in: {e}");
        assert!(e.starts_with("anthrob.toml"), "names the file: {e}");
    }
    // the parser's own errors: unknown keys, wrong types, truncated files
    for (text, needle) in [
        (
            base.replace("mlock = true", "mlock = true\nturbo = 1"),
            "turbo",
        ),
        (
            base.replace(
                "cpu = 1\npriority = 50\ncompletes_run = true",
                "cpu = \"one\"\npriority = 50\ncompletes_run = true",
            ),
            "cpu",
        ),
        (base[..base.len() / 2].to_owned(), "anthrob.toml"),
    ] {
        assert_ne!(text, base);
        let e = load(&text, &Overrides::default()).unwrap_err().to_string();
        assert!(e.contains(needle), "expected `{needle}` in: {e}");
    }
}

#[test]
fn substitution_handles_every_case() {
    let mut v = BTreeMap::new();
    v.insert("robot", "r.toml".to_owned());
    assert_eq!(
        substitute("--robot={robot}!", &v).unwrap(),
        "--robot=r.toml!"
    );
    assert_eq!(substitute("plain", &v).unwrap(), "plain");
    assert!(substitute("{robot", &v).unwrap_err().contains("unclosed"));
    assert!(
        substitute("{x}", &v)
            .unwrap_err()
            .contains("unknown placeholder")
    );
}

#[test]
fn the_streams_supervision_reaches_the_processes_and_bad_thresholds_are_refused() {
    let d = load(&shipped(), &Overrides::default()).unwrap();
    assert_eq!(d.supervision.sensors, E2eConfig::SENSORS);
    assert_eq!(d.supervision.commands, E2eConfig::COMMANDS);
    let arg_after = |name: &str, flag: &str| -> String {
        let p = d
            .processes
            .iter()
            .find(|p| p.name.to_string() == name)
            .unwrap();
        let i = p.args.iter().position(|a| a == flag).unwrap();
        p.args[i + 1].clone()
    };
    assert_eq!(
        arg_after("muscle-node-4", "--sensor-supervision")
            .parse::<E2eConfig>()
            .unwrap(),
        E2eConfig::SENSORS
    );
    assert_eq!(
        arg_after("can-gateway", "--command-supervision")
            .parse::<E2eConfig>()
            .unwrap(),
        E2eConfig::COMMANDS
    );
    // the file's own thresholds
    let tighter = shipped().replace(
        "sensors = { window_cycles = 100, max_errors = 10, recover_max_errors = 2 }",
        "sensors = { window_cycles = 50, max_errors = 4, recover_max_errors = 1 }",
    );
    let t = load(&tighter, &Overrides::default()).unwrap();
    assert_eq!(t.supervision.sensors.window_cycles, 50);
    // refused, with the key and the reason
    for (bad, reason) in [
        ("window_cycles = 100, max_errors = 100", "below the window"),
        ("window_cycles = 5000, max_errors = 10", "1 to 1024"),
        (
            "window_cycles = 100, max_errors = 10, recover_max_errors = 20",
            "still invalid",
        ),
    ] {
        let text = shipped().replace(
            "sensors = { window_cycles = 100, max_errors = 10, recover_max_errors = 2 }",
            &format!(
                "sensors = {{ {bad}{} }}",
                if bad.contains("recover") {
                    ""
                } else {
                    ", recover_max_errors = 2"
                }
            ),
        );
        let e = load(&text, &Overrides::default()).unwrap_err().to_string();
        assert!(
            e.contains("supervision.sensors") && e.contains(reason),
            "{bad}: {e}"
        );
    }
}

#[test]
fn a_runs_files_are_fixed_in_its_folder_and_its_processes_read_the_copies() {
    let tmp = tempfile::tempdir().unwrap();
    // a deployment whose files are the user's own copies, changed after the start
    let user = tmp.path().join("user");
    std::fs::create_dir_all(&user).unwrap();
    let gains = user.join("gains.toml");
    std::fs::copy(root().join("deploy/gains/paper.toml"), &gains).unwrap();
    let o = Overrides {
        gains: Some(gains.clone()),
        ..Overrides::default()
    };
    let d = load(&shipped(), &o).unwrap();
    let out = tmp.path().join("run");
    let pinned = d.pin(&out).unwrap();
    let dir = out.join(PINNED_DIR);
    for name in PINNED_FILES {
        let f = dir.join(name);
        let mode =
            std::os::unix::fs::PermissionsExt::mode(&std::fs::metadata(&f).unwrap().permissions());
        assert_eq!(mode & 0o777, 0o444, "{name} read-only");
    }
    assert_eq!(
        std::fs::read(dir.join("gains.toml")).unwrap(),
        std::fs::read(&gains).unwrap()
    );
    let sums = std::fs::read_to_string(dir.join("SHA256SUMS")).unwrap();
    assert_eq!(sums.lines().count(), 5);
    assert!(
        sums.lines().all(|l| l.len() == 64 + 2 + l[66..].len()),
        "{sums}"
    );
    assert!(sums.contains("  robot.toml"), "{sums}");
    // every process reads the copies, and writes into the run's folder
    let controller = pinned
        .processes
        .iter()
        .find(|p| p.name == ProcessName::of(ProcessKind::Controller))
        .unwrap();
    let after = |flag: &str| {
        let i = controller.args.iter().position(|a| a == flag).unwrap();
        PathBuf::from(&controller.args[i + 1])
    };
    assert_eq!(after("--gains"), dir.join("gains.toml"));
    assert_eq!(after("--robot"), dir.join("robot.toml"));
    assert_eq!(after("--model"), dir.join("model.json"));
    assert_eq!(pinned.file, dir.join("deployment.toml"));
    assert_eq!(pinned.out, out);
    assert_eq!(pinned.names(), d.names());
    // the original changed: the run's copy stays what the run started with
    std::fs::write(&gains, "broken = true").unwrap();
    assert!(
        controllers::Gains::from_file(dir.join("gains.toml")).is_ok(),
        "the copy loads"
    );
}
