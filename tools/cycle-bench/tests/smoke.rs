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
        // every worker answers in most cycles (all eleven within 4 ms)
        assert!(2 * answered > cycles, "{r}");
        assert!(r["p50_ns"].as_f64().unwrap() > 0.0, "{r}");
        assert!(r["cpu_ns"].as_u64().unwrap() > 0, "{r}");
    }
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
}
