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
