//! The supervisor starting the system from the deployment file: a run completes and leaves
//! nothing in shared memory; a run killed with kill -9 (the whole process group, nothing gets
//! to clean up) leaves stale resources that the next start removes before it starts.

use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use runtime::leftovers;
use system_tests::{binary, root};

fn supervisor(prefix: &str, out: &Path, mode: &str, cycles: u64) -> Command {
    let bin_dir = binary("sim").parent().unwrap().to_owned();
    let mut cmd = Command::new(binary("supervisor"));
    cmd.current_dir(root()).args([
        "--deployment",
        "deploy/anthrob.toml",
        "--robot",
        "deploy/robots/anthrob-shoulder.toml",
        "--model",
        "deploy/models/anthrob-shoulder.json",
        "--mode",
        mode,
        "--cycles",
        &cycles.to_string(),
        "--prefix",
        prefix,
        "--bin-dir",
        &bin_dir.to_string_lossy(),
        "--out",
        &out.to_string_lossy(),
    ]);
    cmd
}

/// `anthrob ctl --prefix PREFIX ARGS...` (the operator's requests), run to its end.
fn ctl(prefix: &str, args: &[&str]) -> std::process::Output {
    Command::new(binary("anthrob"))
        .current_dir(root())
        .args(["ctl", "--prefix", prefix])
        .args(args)
        .output()
        .expect("anthrob ctl runs")
}

/// The cycles the gateway of the run in `out` ran, as its report says.
fn gateway_cycles(out: &Path) -> u64 {
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("processes.json")).unwrap())
            .unwrap();
    report["processes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "can-gateway")
        .and_then(|p| p["cycles_run"].as_u64())
        .unwrap()
}

fn out_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("anthrob-sup-{}-{tag}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

#[test]
fn a_supervised_run_completes_and_leaves_nothing_behind() {
    let prefix = format!("p{}a", std::process::id());
    let out = out_dir("a");
    let result = supervisor(&prefix, &out, "lockstep", 1000)
        .output()
        .expect("supervisor runs");
    let stdout = String::from_utf8_lossy(&result.stdout);
    assert!(
        result.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&result.stderr)
    );
    assert!(stdout.contains("all 13 processes up"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("processes.json")).unwrap())
            .unwrap();
    assert_eq!(report["ending"], "completed");
    let procs = report["processes"].as_array().unwrap();
    assert_eq!(procs.len(), 13);
    for p in procs {
        assert_eq!(p["state"]["exited"], "exit 0", "{p}");
    }
    let gw = procs.iter().find(|p| p["name"] == "can-gateway").unwrap();
    assert_eq!(gw["cycles_run"], 1000, "the gateway's last heartbeat");
    let node = procs.iter().find(|p| p["name"] == "muscle-node-7").unwrap();
    assert_eq!(node["cycles_run"], 1000);
    let sim = procs.iter().find(|p| p["name"] == "sim").unwrap();
    assert_eq!(sim["cycles_run"], 1000, "the robot stepped once per cycle");
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    assert_eq!(report["leftover_files"].as_array().unwrap().len(), 0);
    // the run read the files fixed in its folder, which say what they were
    let files = out.join("run-files");
    for (key, name) in [
        ("robot", "robot.toml"),
        ("model", "model.json"),
        ("gains", "gains.toml"),
        ("trajectory", "trajectory.toml"),
    ] {
        assert_eq!(
            report[key].as_str().map(std::path::PathBuf::from),
            Some(files.join(name)),
            "{key}"
        );
    }
    assert_eq!(
        std::fs::read(files.join("model.json")).unwrap(),
        std::fs::read(root().join("deploy/models/anthrob-shoulder.json")).unwrap()
    );
    let sums = std::fs::read_to_string(files.join("SHA256SUMS")).unwrap();
    let check = Command::new("sha256sum")
        .arg("-c")
        .arg("SHA256SUMS")
        .current_dir(&files)
        .output()
        .expect("sha256sum runs");
    assert!(check.status.success(), "{sums}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_start_over_the_remains_of_a_killed_run_cleans_them_and_works() {
    use nix::sys::signal::{Signal, killpg};
    use nix::unistd::Pid;
    let prefix = format!("p{}k", std::process::id());
    let out = out_dir("k");
    // the first run in its own process group, killed with everything it started
    let mut first = supervisor(&prefix, &out, "realtime", 600_000)
        .process_group(0)
        .stdout(Stdio::null())
        .spawn()
        .expect("supervisor starts");
    let pgid = Pid::from_raw(first.id().cast_signed());
    let start = Instant::now();
    while leftovers(&prefix).len() < 20 && start.elapsed() < Duration::from_mins(1) {
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_secs(2));
    killpg(pgid, Signal::SIGKILL).unwrap();
    let _ = first.wait();
    // every process of the group is gone (the kernel delivers SIGKILL to all of them)
    std::thread::sleep(Duration::from_millis(300));
    let stale = leftovers(&prefix);
    assert!(
        stale.len() >= 20,
        "a killed run leaves its shared memory behind: {stale:?}"
    );

    // the killed run's folder holds it (each run its own folder): refused, nothing lost
    let refused = supervisor(&prefix, &out, "lockstep", 500)
        .output()
        .expect("supervisor runs");
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("holds an earlier run"), "{stderr}");
    assert!(out.join("processes.json").exists());
    let out2 = out_dir("k2");
    let second = supervisor(&prefix, &out2, "lockstep", 500)
        .output()
        .expect("supervisor runs");
    let stdout = String::from_utf8_lossy(&second.stdout);
    assert!(
        second.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&second.stderr)
    );
    assert!(
        stdout.contains("removed the stale resources of 14 dead processes"),
        "the supervisor and its 13 processes were dead: {stdout}"
    );
    assert_eq!(gateway_cycles(&out2), 500);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&out2);
}

/// With `--wait-for-start` every process comes up and the system waits in Ready, the gateway
/// holding cycle 0, until a start request; then the run goes as without it.
#[test]
fn a_run_waits_in_ready_for_a_start_request() {
    let prefix = format!("p{}w", std::process::id());
    let out = out_dir("w");
    let mut sup = supervisor(&prefix, &out, "lockstep", 500)
        .arg("--wait-for-start")
        .stdout(Stdio::piped())
        .spawn()
        .expect("supervisor runs");
    let ctl = |args: &[&str]| ctl(&prefix, args);
    // ready: a resume or a second start is refused, the gateway has not cycled
    let start = Instant::now();
    let answer = loop {
        let o = ctl(&["resume"]);
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        if text.contains("system ready") {
            break text;
        }
        if start.elapsed() > Duration::from_mins(1) || sup.try_wait().is_ok_and(|s| s.is_some()) {
            let _ = sup.kill();
            let _ = sup.wait();
            let mut stdout = String::new();
            let _ = std::io::Read::read_to_string(sup.stdout.as_mut().unwrap(), &mut stdout);
            panic!(
                "never ready: {text}{}\nsupervisor:\n{stdout}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(answer.starts_with("refused"), "{answer}");
    let refused = ctl(&["resume"]);
    assert_eq!(
        refused.status.code(),
        Some(exit_status::ExitStatus::Failed.code().into()),
        "a refused request is a failure"
    );
    // the status says so, and lists every process
    let status = ctl(&["status"]);
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(status.status.success(), "{text}");
    assert!(
        text.starts_with(&format!("system {prefix}: ready")),
        "{text}"
    );
    for name in ["sim", "can-gateway", "controller", "muscle-node-7"] {
        assert!(
            text.lines()
                .any(|l| l.trim_start().starts_with(name) && l.contains("alive")),
            "{name}: {text}"
        );
    }
    std::thread::sleep(Duration::from_millis(500));
    let started = ctl(&["start"]);
    let text = String::from_utf8_lossy(&started.stdout);
    assert!(
        started.status.success() && text.contains("accepted"),
        "{text}"
    );
    let end = Instant::now();
    let status = loop {
        if let Some(s) = sup.try_wait().unwrap() {
            break s;
        }
        assert!(
            end.elapsed() < Duration::from_mins(1),
            "the run did not end"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stdout = String::new();
    std::io::Read::read_to_string(sup.stdout.as_mut().unwrap(), &mut stdout).unwrap();
    assert!(status.success(), "{stdout}");
    assert!(stdout.contains("waiting for a start request"), "{stdout}");
    assert!(
        stdout.contains("state running: started on request"),
        "{stdout}"
    );
    assert_eq!(gateway_cycles(&out), 500, "every cycle after the start");
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    let _ = std::fs::remove_dir_all(&out);
}

/// The processes the supervisor `pid` started, alive (re-parented ones included: by their
/// `ANTHROB_SUPERVISOR`).
fn started_by(pid: u32) -> Vec<(u32, String)> {
    std::fs::read_dir("/proc")
        .unwrap()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&p| {
            runtime::shell::SupervisorLink::of_process(p).is_some_and(|l| l.pid() == pid)
                && runtime::shell::parent_of(p).is_some()
        })
        .map(|p| {
            let comm = std::fs::read_to_string(format!("/proc/{p}/comm")).unwrap_or_default();
            (p, comm.trim().to_owned())
        })
        .collect()
}

/// A real-time run of the shoulder started with its output in `log`, once it is running.
fn start_running(prefix: &str, out: &Path, log_path: &Path) -> std::process::Child {
    std::fs::create_dir_all(out).unwrap();
    let log = std::fs::File::create(log_path).unwrap();
    let mut sup = supervisor(prefix, out, "realtime", 600_000)
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .expect("supervisor starts");
    let start = Instant::now();
    while !std::fs::read_to_string(log_path)
        .unwrap_or_default()
        .contains("state running")
    {
        assert!(
            start.elapsed() < Duration::from_mins(2) && sup.try_wait().unwrap().is_none(),
            "never running:\n{}",
            std::fs::read_to_string(log_path).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    sup
}

/// kill -9 of the supervisor alone (no process of it gets to say anything): its processes see
/// its death at their next wake, the nodes hold their muscles passive and say so (`supervisor
/// lost` in their heartbeats), every process ends within its hold (the drivers' watchdogs cut
/// before the simulated robot ends), and a start right after finds what is left, says so,
/// waits for it and runs.
#[test]
fn a_killed_supervisor_leaves_nothing_running_and_the_next_start_waits_for_its_remains() {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    use shared_types::{Alarm, HEARTBEAT};
    let prefix = format!("p{}d", std::process::id());
    let out = out_dir("d");
    let log_path = out.join("first.log");
    let mut first = start_running(&prefix, &out, &log_path);
    let sup_pid = first.id();
    let start = Instant::now();
    let children = started_by(sup_pid);
    assert_eq!(children.len(), 13, "{children:?}");
    let node_pids: Vec<u32> = children
        .iter()
        .filter(|c| c.1.starts_with("muscle-node"))
        .map(|c| c.0)
        .collect();
    assert_eq!(node_pids.len(), 8, "{children:?}");
    // the run's report is written while it goes on: a killed run leaves its last one
    let report_path = out.join("processes.json");
    while !report_path.exists() {
        assert!(
            start.elapsed() < Duration::from_mins(2),
            "no processes.json while running"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    // a watcher of the heartbeats, attached before the kill
    let rt = runtime::Runtime::new("tool-test-watch", &prefix).unwrap();
    let beats = rt.subscriber(HEARTBEAT).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    while beats.receive().unwrap().is_some() {}

    kill(Pid::from_raw(sup_pid.cast_signed()), Signal::SIGKILL).unwrap();
    let killed = Instant::now();
    first.wait().unwrap();
    // the kernel's teardown of the supervisor (its memory) comes before its children are
    // re-parented: part of what they see
    let reaped = killed.elapsed();
    // the next start, at once: the remains are still there
    let second_log = out.join("second.log");
    let second_file = std::fs::File::create(&second_log).unwrap();
    let mut second = supervisor(&prefix, &out.join("second"), "lockstep", 300)
        .stdout(second_file.try_clone().unwrap())
        .stderr(second_file)
        .spawn()
        .expect("the second supervisor starts");

    let mut passive_after = vec![None; node_pids.len()];
    let mut ended_after = vec![None; children.len()];
    while killed.elapsed() < Duration::from_secs(10)
        && (passive_after.contains(&None) || ended_after.contains(&None))
    {
        while let Some(b) = beats.receive().unwrap() {
            if let Some(i) = node_pids.iter().position(|&p| p == b.pid)
                && b.alarm() == Ok(Alarm::SupervisorLost)
            {
                passive_after[i].get_or_insert(killed.elapsed());
            }
        }
        for (i, c) in children.iter().enumerate() {
            if ended_after[i].is_none() && runtime::shell::parent_of(c.0).is_none() {
                ended_after[i] = Some(killed.elapsed());
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let ms = |d: &Option<Duration>| d.map_or(f64::NAN, |d| d.as_secs_f64() * 1e3);
    let passive: Vec<f64> = passive_after.iter().map(ms).collect();
    let ended: Vec<(String, f64)> = children
        .iter()
        .zip(&ended_after)
        .map(|(c, e)| (c.1.clone(), ms(e)))
        .collect();
    println!(
        "after the supervisor's kill: reaped at {:.1} ms; nodes passive (heard) at {passive:?} ms; ended: {ended:?} ms",
        reaped.as_secs_f64() * 1e3
    );
    let first_log = std::fs::read_to_string(&log_path).unwrap();
    assert!(
        !passive_after.contains(&None),
        "every node says it holds its muscle passive: {passive:?}\n{first_log}"
    );
    assert!(
        !ended_after.contains(&None),
        "every process ends: {ended:?}\n{first_log}"
    );
    assert!(
        first_log.contains("the supervisor died"),
        "the processes say why they end:\n{first_log}"
    );
    assert!(
        first_log.contains("the robot's side ended after the gateway (drivers cut: 8 of 8)"),
        "every driver cut before the robot's side ends:\n{first_log}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report_path).unwrap()).unwrap();
    assert!(
        report["ending"].is_null(),
        "no ending: the run was killed: {}",
        report["ending"]
    );
    assert_eq!(report["processes"].as_array().unwrap().len(), 13);
    // the second start waited for the remains and ran
    let status = second.wait().unwrap();
    let second_text = std::fs::read_to_string(&second_log).unwrap();
    assert!(status.success(), "{second_text}");
    assert!(
        second_text.contains(&format!(
            "processes of a run whose supervisor (pid {sup_pid}) died are still ending"
        )) && second_text.contains("they ended on their own within"),
        "{second_text}"
    );
    assert!(
        second_text.contains("state done: the run completed (300 cycles)"),
        "{second_text}"
    );
    drop(beats);
    drop(rt);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    let _ = std::fs::remove_dir_all(&out);
}

/// SIGTERM to the gateway before its cycles: the run did not complete, and nobody says it did
/// (the gateway exits 1 saying where it was stopped; the supervisor faults and says which
/// process ended the run and how).
#[test]
fn a_gateway_terminated_before_its_cycles_is_no_completed_run() {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    let prefix = format!("p{}t", std::process::id());
    let out = out_dir("t");
    let log_path = out.join("supervisor.log");
    let mut sup = start_running(&prefix, &out, &log_path);
    std::thread::sleep(Duration::from_millis(500));
    let gateway = started_by(sup.id())
        .into_iter()
        .find(|c| c.1 == "can-gateway")
        .expect("the gateway runs")
        .0;
    kill(Pid::from_raw(gateway.cast_signed()), Signal::SIGTERM).unwrap();
    let status = sup.wait().unwrap();
    let text = std::fs::read_to_string(&log_path).unwrap();
    assert_eq!(status.code(), Some(1), "a failed run: {text}");
    assert!(
        text.contains("can-gateway: terminated at cycle")
            && text.contains("the run did not complete"),
        "the gateway says where it was stopped:\n{text}"
    );
    assert!(
        text.contains("can-gateway exited unexpectedly (exit 1)"),
        "the supervisor says which process ended the run and how:\n{text}"
    );
    assert!(!text.contains("the run completed"), "{text}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("processes.json")).unwrap())
            .unwrap();
    assert!(
        report["ending"]["failed"]
            .as_str()
            .is_some_and(|w| w.contains("can-gateway")),
        "{}",
        report["ending"]
    );
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    let _ = std::fs::remove_dir_all(&out);
}

/// Who may command the arm: a second process of an identity the system runs (a muscle node
/// started by hand beside the supervisor's) is refused with the holder's pid, and no number of
/// watchers keeps the operator's safe stop from going out (its request port is its own).
#[test]
fn a_second_process_of_an_identity_is_refused_and_watchers_cannot_block_a_safe_stop() {
    let prefix = format!("p{}t", std::process::id());
    let out = out_dir("t");
    let mut sup = supervisor(&prefix, &out, "lockstep", 500)
        .arg("--wait-for-start")
        .stdout(Stdio::piped())
        .spawn()
        .expect("supervisor runs");
    let ctl = |args: &[&str]| ctl(&prefix, args);
    let start = Instant::now();
    while !String::from_utf8_lossy(&ctl(&["resume"]).stdout).contains("system ready") {
        assert!(start.elapsed() < Duration::from_mins(1), "never ready");
        std::thread::sleep(Duration::from_millis(200));
    }
    let second = Command::new(binary("muscle-node"))
        .current_dir(root())
        .args([
            "--robot",
            "deploy/robots/anthrob-shoulder.toml",
            "--muscle",
            "3",
            "--prefix",
            &prefix,
        ])
        .output()
        .expect("muscle-node runs");
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert!(!second.status.success(), "{stderr}");
    assert!(
        stderr.contains("`muscle-node-3` already runs") && stderr.contains("(pid "),
        "{stderr}"
    );
    // a second supervisor of the system: refused before it touches anything, the run's
    // folder it was given not made
    let second_out = out_dir("t2");
    let second = supervisor(&prefix, &second_out, "lockstep", 500)
        .output()
        .expect("supervisor runs");
    let stderr = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(1), "{stderr}");
    assert!(
        stderr.contains(&format!(
            "`supervisor` already runs on system `{prefix}` (pid {})",
            sup.id()
        )),
        "{stderr}"
    );
    assert!(!second_out.exists(), "{}", second_out.display());
    // watchers: more than any service's spare subscribers
    let watchers: Vec<std::process::Child> = (0..6)
        .map(|_| {
            Command::new(binary("anthrob-fault"))
                .current_dir(root())
                .args(["--prefix", &prefix, "watch", "--for-ms", "20000"])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .expect("a watcher starts")
        })
        .collect();
    std::thread::sleep(Duration::from_secs(2));
    let stop = ctl(&["safe-stop"]);
    let text = String::from_utf8_lossy(&stop.stdout);
    assert!(
        stop.status.success() && text.contains("accepted"),
        "{text}{}",
        String::from_utf8_lossy(&stop.stderr)
    );
    let end = ctl(&["stop"]);
    assert!(
        end.status.success(),
        "{}",
        String::from_utf8_lossy(&end.stdout)
    );
    for mut w in watchers {
        let _ = w.kill();
        let _ = w.wait();
    }
    let status = sup.wait().unwrap();
    assert!(status.success());
    let _ = std::fs::remove_dir_all(&out);
}

/// A trajectory the robot cannot follow is refused before anything starts, with where and
/// why; `--allow-infeasible` runs it anyway, saying so.
#[test]
fn a_trajectory_the_robot_cannot_follow_is_refused_unless_allowed() {
    let prefix = format!("p{}f", std::process::id());
    let out = out_dir("f");
    let rushed = root().join("tests/trajectories/rushed-abduction.toml");
    let refused = supervisor(&prefix, &out.join("run"), "lockstep", 100)
        .args(["--dry-run", "--trajectory"])
        .arg(&rushed)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(
        refused.status.code(),
        Some(exit_status::ExitStatus::BadInput.code().into()),
        "{said}"
    );
    assert!(
        said.contains("cannot be followed: from 0.5")
            && said.contains("(moving to `abduction`)")
            && said.contains("--allow-infeasible"),
        "{said}"
    );
    let allowed = supervisor(&prefix, &out.join("run"), "lockstep", 100)
        .args(["--dry-run", "--allow-infeasible", "--trajectory"])
        .arg(&rushed)
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&allowed.stderr);
    assert!(allowed.status.success(), "{said}");
    assert!(said.contains("run anyway (--allow-infeasible)"), "{said}");
    // the paper's trajectory passes, with its margin said
    let paper = supervisor(&prefix, &out.join("run"), "lockstep", 100)
        .arg("--dry-run")
        .output()
        .unwrap();
    let said = String::from_utf8_lossy(&paper.stdout);
    assert!(paper.status.success(), "{said}");
    assert!(said.contains("feasible: smallest margin"), "{said}");
    let _ = std::fs::remove_dir_all(&out);
}
