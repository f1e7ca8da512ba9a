//! Every fault of the fault list against the real processes in real time during the paper
//! trajectory (`anthrob-fault suite`: six system starts, 35 rows), each judged here by its
//! stated reaction and by bounds on detection, recovery, tracking error and muscle force. The
//! bounds are loose on purpose (this machine stalls for tens of milliseconds): they separate
//! "reacted" from "did not", while the measured figures go to docs/FAULTS.md. A row the host
//! explains (it stood still beyond the muscle nodes' stall bound, the system stopped safely and
//! was resumed: `anthrob_fault::host`) is judged on its forces and its resume, not on the arm's
//! error through the safe stop.

use std::process::Command;

use system_tests::{binary, root};

#[test]
fn every_fault_gets_its_stated_reaction() {
    let out = std::env::temp_dir().join(format!("anthrob-faults-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let json = out.join("rows.json");
    std::fs::create_dir_all(&out).unwrap();
    let bin_dir = binary("supervisor").parent().unwrap().to_owned();
    let run = Command::new(binary("anthrob-fault"))
        .current_dir(root())
        .arg("suite")
        .arg("--bin-dir")
        .arg(&bin_dir)
        .arg("--out")
        .arg(&out)
        .arg("--json")
        .arg(&json)
        .output()
        .expect("the fault suite runs");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    println!("{stdout}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(
        &std::fs::read_to_string(&json).unwrap_or_else(|e| panic!("{e}: {stdout}\n{stderr}")),
    )
    .unwrap();
    assert_eq!(rows.len(), 35, "{stdout}");
    let row = |needle: &str| -> &serde_json::Value {
        rows.iter()
            .find(|r| r["fault"].as_str().is_some_and(|f| f.contains(needle)))
            .unwrap_or_else(|| panic!("no row `{needle}`"))
    };
    let ms = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or(f64::INFINITY);
    let tracked = |r: &serde_json::Value| r["host_explained"] != true;
    for r in &rows {
        assert_eq!(r["ok"], true, "not as stated: {r}");
    }
    // every row of a start that goes on measured its host
    for needle in [
        "kill -9 muscle-node-3",
        "CPU hog",
        "NaN",
        "controller switch",
    ] {
        let r = row(needle);
        assert!(r["host"]["largest_gap_ms"].as_f64().is_some(), "{r}");
    }
    assert!(run.status.success(), "{stderr}");
    // the supervisor killed: its nodes passive at their next wake, everything ended within
    // its hold
    let r = row("kill -9 supervisor");
    assert!(ms(r, "detection_ms") < 1000.0, "{r}");
    assert!(ms(r, "recovery_ms") < 5000.0, "{r}");
    // stalls beyond the heartbeat's timeout: a safe stop (a node), a fault (the gateway)
    let r = row("muscle-node-3 stalled 2 s");
    assert!(ms(r, "detection_ms") < 1500.0, "{r}");
    let r = row("can-gateway stalled 1 s");
    assert!(ms(r, "detection_ms") < 1500.0, "{r}");
    // kill -9: seen at once, restarted well within the goal's order of magnitude
    for name in ["muscle-node-3", "controller", "observer", "planner"] {
        let r = row(&format!("kill -9 {name}"));
        assert!(ms(r, "detection_ms") < 1000.0, "{r}");
        assert!(ms(r, "recovery_ms") < 3000.0, "{r}");
        if tracked(r) {
            assert!(r["worst_error_rad"].as_f64().unwrap() < 0.3, "{r}");
        }
    }
    // ridden through: the arm keeps tracking, no muscle beyond its safety bound (the camera
    // dropout on the observer's prediction alone)
    for needle in [
        "stalled 50 ms",
        "dropout 300 ms",
        "bit flips",
        "5 bits flipped",
        "lost, 1 %",
        "late",
        "doubled",
        "replayed",
        "CPU hog",
    ] {
        let r = row(needle);
        if tracked(r) {
            assert!(r["worst_error_rad"].as_f64().unwrap() < 0.3, "{r}");
        }
        assert!(r["worst_force_n"].as_f64().unwrap() < 180.0, "{r}");
    }
    // safe stops: seen within a bound, then resumed
    for needle in [
        "NaN",
        "900 N",
        "lost, 50 %",
        "stuck",
        "dropout 1 s",
        "stalled 800",
        "silent",
    ] {
        let r = row(needle);
        assert!(ms(r, "detection_ms") < 2000.0, "{r}");
        assert!(r["recovery_ms"].as_f64().is_some(), "resumed: {r}");
    }
    // the gateway gone: every driver at 0 V by its watchdog
    let gw = row("kill -9 can-gateway");
    assert!(ms(gw, "recovery_ms") < 1000.0, "{gw}");
    // every system start ended with nothing left in shared memory (the one whose supervisor
    // was killed aside: the next start removes what it left)
    assert_eq!(
        rows.iter()
            .filter(|r| r["fault"].as_str().is_some_and(|f| f.ends_with("shutdown")))
            .count(),
        4
    );
    let _ = std::fs::remove_dir_all(&out);
}
