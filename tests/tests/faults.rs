//! Faults against the real processes in real time: a muscle node killed with kill -9 mid-run is
//! restarted (the supervisor's restart policy), its muscle covered by the gateway's
//! missing-command rule meanwhile, and the run completes with the arm tracking; a controller
//! stalled for 50 ms (SIGSTOP, SIGCONT) is ridden through: the muscle nodes go on with the
//! references they have, nothing is restarted, the run completes.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use system_tests::{binary, root};

/// The pid of the process whose command line has all of `words`.
fn find_process(words: &[&str]) -> Option<i32> {
    for e in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(e.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if words.iter().all(|w| args.iter().any(|a| a == w)) {
            return Some(pid);
        }
    }
    None
}

/// The supervisor on the shoulder robot in real time for 6 s, its output piped.
fn start(prefix: &str, out: &std::path::Path) -> std::process::Child {
    let bin_dir = binary("sim").parent().unwrap().to_owned();
    Command::new(binary("supervisor"))
        .current_dir(root())
        .args([
            "--robot",
            "deploy/robots/anthrob-shoulder.toml",
            "--model",
            "deploy/models/anthrob-shoulder.json",
            "--mode",
            "realtime",
            "--cycles",
            "6000",
            "--prefix",
            prefix,
            "--bin-dir",
            &bin_dir.to_string_lossy(),
            "--out",
            &out.to_string_lossy(),
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("supervisor starts")
}

/// Waits for the process whose command line has all of `words`.
fn wait_for_process(words: &[&str]) -> i32 {
    let start = Instant::now();
    loop {
        if let Some(pid) = find_process(words) {
            return pid;
        }
        assert!(
            start.elapsed() < Duration::from_mins(1),
            "{words:?} never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn a_controller_stalled_for_50_ms_is_ridden_through() {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    let prefix = format!("f{}s", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-fault-{prefix}"));
    let _ = std::fs::remove_dir_all(&out);
    let sup = start(&prefix, &out);
    let pid = wait_for_process(&["--model", &prefix]);
    std::thread::sleep(Duration::from_secs(3));
    kill(Pid::from_raw(pid), Signal::SIGSTOP).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    kill(Pid::from_raw(pid), Signal::SIGCONT).unwrap();
    let output = sup.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stdout}\n{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("processes.json")).unwrap())
            .unwrap();
    assert_eq!(report["ending"], "Completed", "no safe stop, no fault");
    let procs = report["processes"].as_array().unwrap();
    for p in procs {
        assert_eq!(p["restarts"], 0, "nothing restarted: {p}");
        assert_eq!(p["state"]["exited"], "exit 0", "{p}");
    }
    let late: u64 = procs
        .iter()
        .filter(|p| {
            p["name"]
                .as_str()
                .is_some_and(|n| n.starts_with("muscle-node-"))
        })
        .map(|p| p["late_inputs"].as_u64().unwrap_or(0))
        .sum();
    let (mean, max) =
        system_tests::shoulder_tracking(&system_tests::read_trace(&out.join("trace.txt")));
    println!(
        "controller stalled 50 ms: muscle nodes ran {late} cycles on older references; tracking mean {mean:.4} rad, max {max:.4} rad"
    );
    assert!(mean < 0.03 && max < 0.15, "mean {mean}, max {max}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_muscle_node_killed_mid_run_is_restarted_and_the_run_completes() {
    use nix::sys::signal::{Signal, kill};
    use nix::unistd::Pid;
    let prefix = format!("f{}m", std::process::id());
    let out = std::env::temp_dir().join(format!("anthrob-fault-{prefix}"));
    let _ = std::fs::remove_dir_all(&out);
    let sup = start(&prefix, &out);
    // the node, once the run is going
    let start = Instant::now();
    let victim = loop {
        if let Some(pid) = find_process(&["--muscle", "3", &prefix]) {
            break pid;
        }
        assert!(
            start.elapsed() < Duration::from_mins(1),
            "muscle node 3 never started"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    std::thread::sleep(Duration::from_secs(3));
    kill(Pid::from_raw(victim), Signal::SIGKILL).unwrap();
    let killed = Instant::now();
    let mut restarted_after = None;
    while killed.elapsed() < Duration::from_secs(5) {
        if let Some(pid) = find_process(&["--muscle", "3", &prefix])
            && pid != victim
        {
            restarted_after = Some(killed.elapsed());
            break;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let output = sup.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(output.status.success(), "{stdout}\n{stderr}");
    let restarted_after = restarted_after.expect("a new muscle node 3 within 5 s");
    println!("muscle node 3 running again {restarted_after:?} after the kill");
    assert!(stderr.contains("muscle-node-3 died (SIGKILL)"), "{stderr}");
    assert!(stdout.contains("muscle-node-3 restarted"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("processes.json")).unwrap())
            .unwrap();
    assert_eq!(report["ending"], "Completed");
    assert_eq!(report["leftover_files"].as_array().unwrap().len(), 0);
    let procs = report["processes"].as_array().unwrap();
    let node = procs.iter().find(|p| p["name"] == "muscle-node-3").unwrap();
    assert_eq!(node["restarts"], 1, "{node}");
    for p in procs {
        assert_eq!(p["state"]["exited"], "exit 0", "{p}");
    }
    // the arm kept tracking through the fault
    let (mean, max) =
        system_tests::shoulder_tracking(&system_tests::read_trace(&out.join("trace.txt")));
    println!("tracking error with the fault: mean {mean:.4} rad, max {max:.4} rad");
    assert!(mean < 0.03 && max < 0.15, "mean {mean}, max {max}");
    let _ = std::fs::remove_dir_all(&out);
}
