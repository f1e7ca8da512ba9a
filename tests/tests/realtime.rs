//! The system in real time: the gateway on the wall clock at 1 kHz, misses counted, not waited
//! for. Checks what must hold whatever the machine's load (every process alive to the end, the
//! arm tracks its trajectory); the timing figures are printed, not asserted (BENCHMARKS.md).

use std::time::Duration;

use system_tests::{System, shoulder_tracking};

const CYCLES: u64 = 10_000;

#[test]
fn ten_seconds_in_real_time_with_every_process_alive_and_the_arm_tracking() {
    let mut sys = System::new("rt");
    let trace = sys.start_shoulder("realtime", CYCLES);
    let Some(status) = sys.wait_for("gateway", Duration::from_mins(2)) else {
        let exited = sys.exited();
        panic!("the gateway did not finish within 120 s; processes that had exited: {exited:?}");
    };
    assert!(status.success());
    assert_eq!(
        sys.exited(),
        vec!["gateway".to_owned()],
        "every other process is still alive at the end"
    );
    let rows = trace.rows();
    sys.stop();
    assert!(
        sys.leftovers().is_empty(),
        "stale shared memory: {:?}",
        sys.leftovers()
    );
    sys.remove_management_file();

    let n = rows.len() as f64;
    let (mean, worst) = shoulder_tracking(&rows);
    println!("real time, {n} cycles: tracking error mean {mean:.4} rad, max {worst:.4} rad");
    assert!(n as u64 >= CYCLES - 5, "the sim stepped {n} times");
    // the in-process experiment reaches 0.009 mean / 0.053 max over the whole trajectory;
    // late high-level references in real time cost some of that
    assert!(mean < 0.03 && worst < 0.15, "mean {mean}, max {worst}");
}

/// `cycle-bench --system`: the whole system (the supervisor on the shipped deployment) in a
/// round beside the benchmark's shipped path and its floor, with the idle threads: every row
/// has run and measured, the system's missing commands are counted against its commands, the
/// idle threads saw each window, and nothing is left in /dev/shm. Figures are not judged.
#[test]
fn the_cycle_benchmark_runs_the_system_beside_its_floor_and_the_idle_threads() {
    let root = system_tests::root();
    let bench = system_tests::binary("cycle-bench");
    let bin_dir = bench.parent().expect("the binaries' folder").to_owned();
    let json = std::env::temp_dir().join(format!("cycle-bench-system-{}.json", std::process::id()));
    let child = std::process::Command::new(&bench)
        .current_dir(&root)
        .args(["--system", "deploy/anthrob.toml", "--bin-dir"])
        .arg(&bin_dir)
        .args(["--seconds", "1", "--rounds", "1", "--json"])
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
    assert_eq!(letters, ["s", "a", "g"]);
    for r in rows {
        let cycles = r["cycles"].as_u64().unwrap();
        // the system's cycle times come in batches of 64 (its last one at its end)
        assert!((900..=1100).contains(&cycles), "{r}");
        // the full arm's eleven muscles, every cycle from the first status to the last
        let answers = r["answers"].as_u64().unwrap();
        assert!(answers >= 800 * 11 && answers % 11 == 0, "{r}");
        assert!(r["missing_answers"].as_u64().unwrap() <= answers, "{r}");
        assert!(r["p50_ns"].as_f64().unwrap() > 0.0, "{r}");
        // the workers (the system's muscle nodes) ran at least once a cycle
        let runs = r["worker_on_cpu"]["runs"].as_u64().unwrap();
        assert!(runs >= 11 * 800, "{r}");
        let idle = r["idle"].as_array().expect("the idle threads' figures");
        assert_eq!(idle.len(), 2, "{r}");
        for cpu in idle {
            // one wake-up a millisecond over the row's window, give or take the host
            let wakes = cpu["wakes"].as_u64().unwrap();
            assert!((500..=1200).contains(&wakes), "{r}");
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
