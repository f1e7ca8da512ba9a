//! Every transport's cycle runs, for a second each, and leaves nothing behind. Timings are not
//! judged here: the benchmark prints them (BENCHMARKS.md).

use std::process::Command;

#[test]
fn every_transport_runs_its_cycle_and_leaves_nothing_behind() {
    let root = format!("{}/../..", env!("CARGO_MANIFEST_DIR"));
    let json = std::env::temp_dir().join(format!("cycle-bench-smoke-{}.json", std::process::id()));
    // a 5 ms period: Zenoh's eleven peers do not make 0.8 ms on a 2-CPU host (BENCHMARKS.md)
    let child = Command::new(env!("CARGO_BIN_EXE_cycle-bench"))
        .current_dir(&root)
        .args([
            "--seconds",
            "1",
            "--rounds",
            "1",
            "--period-us",
            "5000",
            "--json",
        ])
        .arg(&json)
        .spawn()
        .expect("the benchmark starts");
    let prefix = format!("anthrob_cb{}r", child.id());
    let out = child.wait_with_output().expect("the benchmark ends");
    assert!(out.status.success(), "{:?}", out.status);
    let figures: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let _ = std::fs::remove_file(&json);
    let rows = figures.as_array().unwrap();
    let letters: Vec<&str> = rows.iter().map(|r| r["letter"].as_str().unwrap()).collect();
    assert_eq!(letters, ["a", "b", "c", "d", "e", "f", "g", "h"]);
    for r in rows {
        let (cycles, answered) = (
            r["cycles"].as_u64().unwrap(),
            r["answered"].as_u64().unwrap(),
        );
        assert_eq!(cycles, 200, "{r}");
        // the cycle runs: the eleven answered in some cycles (how many in time is the
        // benchmark's figure, and the host's: a host that stands still 100 ms misses 20 here)
        assert!(answered > 0, "{r}");
        assert!(r["p50_ns"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["cpu_ns"].as_u64().unwrap() > 0, "{r}");
        // the workers' own accounting: each of the eleven ran at least once in every cycle
        // they all answered (a late worker answers two cycles in one run), and (e) and (f)
        // have no worker processes to read
        let runs = r["worker_on_cpu"]["runs"].as_u64().unwrap();
        match r["letter"].as_str().unwrap() {
            "e" | "f" => assert_eq!(runs, 0, "{r}"),
            _ => {
                assert!(runs >= 11 * answered, "{r}");
                assert!(r["worker_on_cpu"]["ns"].as_u64().unwrap() > 0, "{r}");
            }
        }
    }
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}

/// Builds A/B pair a --bin-dir with each --system: a count that fits neither way is refused
/// with the reason, before anything runs.
#[test]
fn bin_dirs_that_do_not_pair_with_the_systems_are_refused() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_cycle-bench"))
        .args(["--system", "deploy/anthrob.toml"])
        .args(["--bin-dir", "a", "--bin-dir", "b"])
        .output()
        .expect("the benchmark runs");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--bin-dir given 2 times"), "{err}");
}
