//! A real run recorded by the recorder process, read back with an MCAP reader nobody here
//! wrote: the `mcap` package for Python (from the registry, in a virtual environment under
//! `target/`, made on first use; `.ci/run` makes it beforehand) with `jsonschema` checking
//! the schemas and the messages against them.
//!
//! Recipe by hand: `target/python-mcap/bin/python tests/recording/check_recording.py RUN.mcap`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use shared_types::Topic;
use system_tests::{binary, root};

const CYCLES: u64 = 1500;

/// The Python packages the check needs, pinned.
const PACKAGES: [&str; 2] = ["mcap==1.6.0", "jsonschema==4.26.0"];

/// A Python with `mcap` and `jsonschema`: the virtual environment `target/python-mcap`, made
/// (once) if it is not there.
fn python() -> PathBuf {
    let venv = root().join("target/python-mcap");
    let py = venv.join("bin/python");
    let ready = venv.join(".packages");
    if std::fs::read_to_string(&ready).ok().as_deref() != Some(&PACKAGES.join(" ")) {
        let made = Command::new("python3")
            .args(["-m", "venv"])
            .arg(&venv)
            .status()
            .expect("python3 runs (the recording's check needs Python 3 with venv)");
        assert!(made.success(), "python3 -m venv {}", venv.display());
        let installed = Command::new(&py)
            .args(["-m", "pip", "install", "--quiet"])
            .args(PACKAGES)
            .status()
            .expect("pip runs");
        assert!(installed.success(), "pip install {PACKAGES:?}");
        std::fs::write(&ready, PACKAGES.join(" ")).unwrap();
    }
    py
}

fn wait_for_file(path: &Path, timeout: Duration) -> bool {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if path.exists() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    false
}

/// The shoulder robot: the quickest run.
const ROBOT: &str = "deploy/robots/anthrob-shoulder.toml";
const MODEL: &str = "deploy/models/anthrob-shoulder.json";

/// The recorder of the system `prefix` into `mcap`, in `mode`.
fn recorder(prefix: &str, mcap: &Path, mode: &str) -> Command {
    let mut cmd = Command::new(binary("recorder"));
    cmd.current_dir(root())
        .args(["--prefix", prefix, "--mode", mode, "--robot", ROBOT])
        .arg("--out")
        .arg(mcap);
    cmd
}

/// A recorder started as `recorder` says, what it says kept, once it has made its file.
fn recording(prefix: &str, mcap: &Path, mode: &str) -> std::process::Child {
    let child = recorder(prefix, mcap, mode)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    assert!(
        wait_for_file(mcap, Duration::from_secs(20)),
        "the recorder made no file"
    );
    child
}

/// A copy of recording `mcap` in folder `dir` with one sample altered by the Python writer
/// (`tests/recording/alter_sample.py` with `args`: topic, key, field, delta[, key field]).
fn altered_copy(py: &Path, mcap: &Path, dir: &Path, args: &[&str]) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let alter = Command::new(py)
        .arg(root().join("tests/recording/alter_sample.py"))
        .arg(mcap)
        .arg(dir.join("run.mcap"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        alter.status.success(),
        "{}",
        String::from_utf8_lossy(&alter.stderr)
    );
    dir.to_owned()
}

/// What an ended recorder said (its lines on stdout, its warnings and errors on stderr).
fn said_by(recorder: &mut std::process::Child) -> String {
    let mut text = String::new();
    if let Some(mut out) = recorder.stdout.take() {
        std::io::Read::read_to_string(&mut out, &mut text).unwrap();
    }
    if let Some(mut err) = recorder.stderr.take() {
        std::io::Read::read_to_string(&mut err, &mut text).unwrap();
    }
    text
}

/// The supervisor of the shoulder system `prefix` for `cycles` in `mode`, its run in `out`.
fn supervisor(prefix: &str, out: &Path, mode: &str, cycles: u64) -> Command {
    let bin_dir = binary("sim").parent().unwrap().to_owned();
    let mut cmd = Command::new(binary("supervisor"));
    cmd.current_dir(root())
        .args(["--deployment", "deploy/anthrob.toml", "--robot", ROBOT])
        .args([
            "--model",
            MODEL,
            "--mode",
            mode,
            "--cycles",
            &cycles.to_string(),
        ])
        .args(["--prefix", prefix, "--no-table"])
        .arg("--bin-dir")
        .arg(&bin_dir)
        .arg("--out")
        .arg(out);
    cmd
}

/// `anthrob replay RUN`, run to its end: its exit code and what it said.
fn replay(run: &Path) -> (Option<i32>, String) {
    replay_with(run, &[])
}

/// `anthrob replay RUN --only NAME`.
fn replay_only(run: &Path, name: &str) -> (Option<i32>, String) {
    replay_with(run, &["--only", name])
}

fn replay_with(run: &Path, args: &[&str]) -> (Option<i32>, String) {
    let o = Command::new(binary("anthrob"))
        .current_dir(root())
        .arg("replay")
        .arg(run)
        .args(args)
        .output()
        .unwrap();
    (
        o.status.code(),
        format!(
            "{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        ),
    )
}

/// A replay that found every output of the sim, the gateway, the planner, the observer, the
/// controller, the eight muscle nodes and the supervisor as recorded, with at least `outputs_per_node` commands
/// compared for each node (and the sim's and the gateway's frames and messages, and the
/// supervisor's statuses, among the outputs).
fn assert_bit_identical(run: &Path, outputs_per_node: u64) {
    let (code, said) = replay(run);
    assert_eq!(code, Some(0), "{said}");
    assert!(
        said.contains("14 processes replayed: every output bit-identical"),
        "{said}"
    );
    for name in [
        "sim",
        "can-gateway",
        "planner",
        "observer",
        "controller",
        "supervisor",
    ]
    .into_iter()
    .map(String::from)
    .chain((0..8).map(|i| format!("muscle-node-{i}")))
    {
        let line = said
            .lines()
            .find(|l| l.starts_with(&format!("{name} (pid")))
            .unwrap_or_else(|| panic!("no line of {name}: {said}"));
        assert!(line.ends_with(": bit-identical"), "{line}");
        let compared = || -> u64 {
            line.split(" outputs equal")
                .next()
                .and_then(|l| l.rsplit(", ").next())
                .and_then(|n| n.parse().ok())
                .unwrap_or_else(|| panic!("no count of outputs: {line}"))
        };
        if name.starts_with("muscle-node") {
            assert!(compared() >= outputs_per_node, "{}: {line}", compared());
        }
        if name == "sim" {
            // each cycle: its sensor frames (two) and its ground truth
            assert!(compared() >= 3 * outputs_per_node, "{}: {line}", compared());
        }
        if name == "can-gateway" {
            // each cycle: its SYNC, its sensors and its command frame
            assert!(compared() >= 3 * outputs_per_node, "{}: {line}", compared());
        }
        if name == "planner" {
            // a reference every cycle
            assert!(compared() >= outputs_per_node, "{}: {line}", compared());
        }
        if name == "supervisor" {
            // a status every 20 ms at least
            assert!(
                compared() >= outputs_per_node / 40,
                "{}: {line}",
                compared()
            );
        }
    }
}

/// `anthrob report OUT`, run to its end.
fn report(out: &Path) -> std::process::Output {
    Command::new(binary("anthrob"))
        .current_dir(root())
        .arg("report")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn a_lockstep_run_is_recorded_whole_and_an_independent_mcap_reader_agrees_with_its_results() {
    let py = python();
    let prefix = format!("r{}", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // the run's folder is not there yet: the recorder makes it (the user's only)
    let mcap = out.join("run.mcap");
    let mut recorder = recording(&prefix, &mcap, "lockstep");
    let mode =
        std::os::unix::fs::PermissionsExt::mode(&std::fs::metadata(&out).unwrap().permissions());
    assert_eq!(mode & 0o777, 0o700);
    let run = supervisor(&prefix, &out, "lockstep", CYCLES)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    // the recorder ends on its own once the run is done
    let end = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(s) = recorder.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < end,
            "the recorder did not end after the run"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let said = said_by(&mut recorder);
    assert!(status.success(), "{said}");
    assert!(said.contains("0 cycles missing"), "{said}");
    assert!(said.contains("the run is done"), "{said}");

    let report = report(&out);
    assert!(
        report.status.success(),
        "{}",
        String::from_utf8_lossy(&report.stderr)
    );
    // every journaled process's latency from its journal, and their distributions plotted
    let said = String::from_utf8_lossy(&report.stdout);
    assert!(said.contains("from the journals"), "{said}");
    for name in ["observer", "controller", "planner", "muscle-node-7"] {
        assert!(
            said.lines()
                .any(|l| l.trim_start().starts_with(name) && l.contains(" outputs  p50 ")),
            "{name}: {said}"
        );
    }
    // and the system's cycle, cycle by cycle, from the gateway
    assert!(
        said.lines()
            .any(|l| l.trim_start().starts_with("complete")
                && l.contains(&format!(" {CYCLES} cycles "))),
        "{said}"
    );
    assert!(out.join("latency.png").exists());
    // the run's files, read as the tools read them (their versioned types)
    let results = experiment::results::ResultsFile::from_json(
        &std::fs::read_to_string(out.join("results.json")).unwrap(),
    )
    .unwrap();
    let processes = cores::supervisor::RunReport::from_json(
        &std::fs::read_to_string(out.join("processes.json")).unwrap(),
    )
    .unwrap();

    let check = Command::new(&py)
        .arg(root().join("tests/recording/check_recording.py"))
        .arg(&mcap)
        .output()
        .unwrap();
    assert!(
        check.status.success(),
        "{}",
        String::from_utf8_lossy(&check.stderr)
    );
    let seen: serde_json::Value = serde_json::from_slice(&check.stdout).unwrap();
    assert_eq!(seen["profile"], "anthrob");
    assert_eq!(
        seen["schema_errors"],
        serde_json::json!([]),
        "every schema is JSON Schema"
    );
    assert_eq!(
        seen["invalid"],
        serde_json::json!([]),
        "every message meets its schema"
    );
    assert!(seen["validated"].as_u64().unwrap() > 500);
    let count = |channel: &str| {
        seen["channels"][channel]["count"]
            .as_u64()
            .unwrap_or_else(|| panic!("no channel {channel}: {}", seen["channels"]))
    };
    for t in Topic::ALL {
        let c = format!("/{}", t.spec().name);
        assert_eq!(seen["channels"][&c]["message_encoding"], "json", "{c}");
        assert_eq!(seen["channels"][&c]["schema_encoding"], "jsonschema", "{c}");
    }
    // the counts the cycle statistics say: every cycle's sensors, reference, estimate and
    // truth, each muscle's command, every fifth cycle's muscle references
    let muscles = 8;
    let gateway = processes
        .processes
        .iter()
        .find(|p| p.name == "can-gateway")
        .unwrap();
    assert_eq!(gateway.cycles_run, CYCLES);
    for c in ["/muscle_sensors", "/reference", "/joint_state", "/truth"] {
        assert_eq!(count(c), CYCLES, "{c}");
    }
    assert_eq!(count("/muscle_commands"), CYCLES * muscles);
    assert_eq!(
        count("/cycle_times"),
        CYCLES.div_ceil(64),
        "64 cycles a batch"
    );
    assert_eq!(count("/muscle_references"), CYCLES / 5);
    assert_eq!(count("/can_bus"), count("/can_bus/decoded"));
    assert!(
        count("/can_bus") >= 3 * CYCLES,
        "SYNC, sensors and command of every cycle"
    );
    assert!(count("/heartbeat") >= 11, "every process beats");
    assert!(count("/supervisor_status") > 0 && count("/supervisor_events") >= 2);
    for (c, v) in seen["channels"].as_object().unwrap() {
        assert_eq!(
            v["read"].as_u64().unwrap_or(0),
            v["count"].as_u64().unwrap(),
            "{c}"
        );
    }
    // the ground truth agrees with what the run's report computed from the sim's trace
    let row = &results.runs[0];
    for (key, b) in [
        ("mean_error_rad", row.mean_error_rad),
        ("max_error_rad", row.max_error_rad),
        ("max_force_n", row.max_force_n),
    ] {
        let a = seen[key].as_f64().unwrap();
        assert!((a - b).abs() <= 1e-12 * b.abs(), "{key}: {a} vs {b}");
    }
    let attached: Vec<&str> = seen["attachments"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| a.as_str().unwrap())
        .collect();
    for f in [
        "deployment.toml",
        "robot.toml",
        "model.json",
        "gains.toml",
        "trajectory.toml",
    ] {
        assert!(attached.contains(&f), "{attached:?}");
    }
    let recorder_meta = &seen["metadata"]["recorder"];
    let total: u64 = seen["channels"]
        .as_object()
        .unwrap()
        .values()
        .map(|v| v["count"].as_u64().unwrap())
        .sum();
    assert_eq!(recorder_meta["messages"], total.to_string());
    assert_eq!(recorder_meta["missing_cycles"], "0");
    assert_eq!(seen["metadata"]["run"]["mode"], "lockstep");
    assert_eq!(seen["log_time_decreasing"], 0);
    // the processes' lines and the supervisor's events as text beside the recording
    let log = std::fs::read_to_string(out.join("run.log")).unwrap();
    for needle in [
        "event supervisor: state running",
        "event supervisor: state done",
    ] {
        assert!(log.contains(needle), "{needle}: {log}");
    }
    assert!(
        log.lines().all(|l| l.starts_with("20") && l.contains('T')),
        "each line with its UTC time: {log}"
    );

    // the replay: the same cores from the recorded command lines and attached files, driven
    // by their journals, give every output bit for bit
    assert_bit_identical(&out, CYCLES);
    // the recording alone, as on another machine: the run's files come from its attachments
    let moved = out.with_extension("moved-files");
    std::fs::rename(out.join("run-files"), &moved).unwrap();
    let elsewhere = out.join("elsewhere");
    std::fs::create_dir_all(&elsewhere).unwrap();
    std::fs::copy(&mcap, elsewhere.join("run.mcap")).unwrap();
    assert_bit_identical(&elsewhere, CYCLES);
    // one recorded sample altered (by the Python writer): the divergence is found at its
    // cycle, in the output of the gateway that published it, and in that of the node that
    // took it
    let altered = altered_copy(
        &py,
        &mcap,
        &out.join("altered"),
        &["/muscle_sensors", "700", "muscles.3.force_n", "5"],
    );
    let (code, said) = replay(&altered);
    assert_eq!(code, Some(1), "{said}");
    assert!(
        said.contains("first divergence: can-gateway at cycle 700, /muscle_sensors muscles[3].force_n: recorded"),
        "{said}"
    );
    let (code, said) = replay_only(&altered, "muscle-node-3");
    assert_eq!(code, Some(1), "{said}");
    assert!(
        said.contains("first divergence: muscle-node-3 at cycle 700, /muscle_commands voltage_v"),
        "{said}"
    );
    // one of the supervisor's events altered: its replay finds it
    let status_altered = altered_copy(
        &py,
        &mcap,
        &out.join("status-altered"),
        &["/supervisor_events", "2", "time_ns", "5", "seq"],
    );
    let (code, said) = replay_only(&status_altered, "supervisor");
    assert_eq!(code, Some(1), "{said}");
    assert!(
        said.contains("first divergence: supervisor at ")
            && said.contains("/supervisor_events time_ns: recorded"),
        "{said}"
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&moved);
}

/// A real-time run (the wall clock, deadlines, nobody waits for the recorder) replays bit for
/// bit: each process is given what it actually received, in its order, at its times. Also
/// across a host that takes CPU 0 away for 150 ms while CPU 1 runs on (as a virtual machine's
/// host does): the high level and half the muscle nodes are held, then handed their backlog in
/// one wake-up and publish it in one burst; neither their journals nor the recorder may lose
/// any of it.
#[test]
fn a_real_time_run_replays_bit_for_bit_on_the_same_cores() {
    let prefix = format!("t{}", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-rt-rec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let mcap = out.join("run.mcap");
    let mut recorder = recording(&prefix, &mcap, "realtime");
    let cycles = 2000;
    let mut run = supervisor(&prefix, &out, "realtime", cycles);
    let run = run
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // 1.2 s in: the system is up (some 0.5 s) and 1.3 s of the run are left
    std::thread::sleep(Duration::from_millis(1200));
    let held = Command::new(binary("anthrob-fault"))
        .args(["freeze", "--cpu", "0", "--for-ms", "150"])
        .output()
        .unwrap();
    if !held.status.success() {
        // not permitted (no real-time priority for this user): the run is tested unheld
        eprintln!(
            "CPU 0 not held: {}",
            String::from_utf8_lossy(&held.stderr).trim()
        );
    }
    let run = run.wait_with_output().unwrap();
    assert!(
        run.status.success(),
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let status = recorder.wait().unwrap();
    let said = said_by(&mut recorder);
    assert!(status.success(), "{said}");
    assert!(
        said.contains("(0 after a full buffer: the recorder's)"),
        "the recorder lost samples: {said}"
    );
    // a node that missed a cycle's sensors in a noisy minute has no command of it
    assert_bit_identical(&out, cycles * 9 / 10);
    let _ = std::fs::remove_dir_all(&out);
}

/// A real-time run killed with kill -9 (the supervisor's whole process group and the
/// recorder): its recording opens, and the report says what it holds.
#[test]
fn a_killed_runs_recording_opens_and_is_reported_up_to_where_it_ends() {
    use std::os::unix::process::CommandExt as _;
    let prefix = format!("k{}", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-rec-kill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out).unwrap();
    let mcap = out.join("run.mcap");
    let mut recorder = recorder(&prefix, &mcap, "realtime")
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    assert!(wait_for_file(&mcap, Duration::from_secs(20)));
    let mut sup = supervisor(&prefix, &out, "realtime", 60_000)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .process_group(0)
        .spawn()
        .unwrap();
    // some seconds of the run: a few chunks written
    std::thread::sleep(Duration::from_secs(4));
    let group = nix::unistd::Pid::from_raw(-sup.id().cast_signed());
    nix::sys::signal::kill(group, nix::sys::signal::Signal::SIGKILL).unwrap();
    recorder.kill().unwrap();
    let _ = (sup.wait(), recorder.wait());
    // the killed run's processes end on their own (they see their supervisor gone)
    std::thread::sleep(Duration::from_secs(2));
    let report = report(&out);
    let stdout = String::from_utf8_lossy(&report.stdout);
    assert!(
        report.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&report.stderr)
    );
    assert!(stdout.contains("cut short"), "{stdout}");
    let cycles: u64 = stdout
        .split(" cycles of ground truth")
        .next()
        .and_then(|s| s.rsplit(", ").next())
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!((500..60_000).contains(&cycles), "{cycles} cycles: {stdout}");
    assert!(stdout.contains("no ending recorded"), "{stdout}");
    assert!(out.join("forces.png").exists());
    let _ = runtime::clean_dead_nodes(&prefix);
    runtime::remove_management_file_if_alone(&prefix);
    let _ = std::fs::remove_dir_all(&out);
}

/// A recording onto a full disk (a 1 MB tmpfs mounted for the test) stops the recorder with
/// the reason, and never the control: the lockstep run, which waits for a recorder it hears,
/// goes on once it is silent and completes. Skipped, with the reason, where the test may not
/// mount a file system.
#[test]
fn a_full_disk_stops_the_recorder_with_its_reason_never_the_run() {
    let base = std::env::temp_dir().join(format!("anthrob-full-{}", std::process::id()));
    let disk = base.join("disk");
    std::fs::create_dir_all(&disk).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=1m", "tmpfs"])
        .arg(&disk)
        .output();
    match mounted {
        Ok(o) if o.status.success() => {}
        other => {
            eprintln!(
                "skipped: cannot mount a tmpfs here ({})",
                other.map_or_else(
                    |e| e.to_string(),
                    |o| String::from_utf8_lossy(&o.stderr).trim().to_owned()
                )
            );
            let _ = std::fs::remove_dir_all(&base);
            return;
        }
    }
    let unmount = || {
        let _ = Command::new("umount").arg(&disk).status();
        let _ = std::fs::remove_dir_all(&base);
    };
    let prefix = format!("d{}", std::process::id());
    let out = base.join("run");
    let mcap = disk.join("run.mcap");
    let mut recorder = recorder(&prefix, &mcap, "lockstep")
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    if !wait_for_file(&mcap, Duration::from_secs(20)) {
        let _ = recorder.kill();
        unmount();
        panic!("the recorder made no file");
    }
    let run = supervisor(&prefix, &out, "lockstep", 3000)
        .output()
        .unwrap();
    let status = recorder.wait().unwrap();
    let said = said_by(&mut recorder);
    let stdout = String::from_utf8_lossy(&run.stdout).into_owned();
    let processes = std::fs::read_to_string(out.join("processes.json")).unwrap_or_default();
    unmount();
    assert!(
        run.status.success(),
        "the run goes on: {stdout}{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let processes: serde_json::Value = serde_json::from_str(&processes).unwrap();
    assert_eq!(processes["ending"], "completed");
    assert_eq!(status.code(), Some(1), "the recorder failed: {said}");
    assert!(said.contains("No space left on device"), "{said}");
}
