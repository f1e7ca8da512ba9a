//! How late an [`Inbox`] wait that nobody rings returns after its timeout (`wait`, the socket's
//! timeout, and `wait_precise`, a high-resolution timer), against a sleep of the same length in
//! the same process. The late part is what a process
//! that waits for a message "or its deadline" loses when the message does not come.
//!
//!   cargo run --release -p runtime --example inbox_timeout -- [ROUNDS]

use std::time::{Duration, Instant};

use runtime::{Inbox, LoopStats, Runtime};

fn report(what: &str, timeout: Duration, stats: &LoopStats) {
    let us = |ns: u64| ns as f64 / 1e3;
    println!(
        "{what:>14} {:>6} us: late p50 {:>7.0} us, p99 {:>7.0} us, p99.9 {:>7.0} us, max {:>7.0} us",
        timeout.as_micros(),
        us(stats.quantile_ns(0.5)),
        us(stats.quantile_ns(0.99)),
        us(stats.quantile_ns(0.999)),
        us(stats.max_ns()),
    );
}

fn main() -> Result<(), runtime::RuntimeError> {
    let rounds: u32 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(500);
    let prefix = format!("inboxtimeout{}", std::process::id());
    let rt = Runtime::new("inbox-timeout", &prefix)?;
    let inbox = Inbox::open(&rt, shared_types::WAKE_SIM)?;
    for timeout_us in [50, 200, 500, 1000, 1500] {
        let timeout = Duration::from_micros(timeout_us);
        let mut coarse = LoopStats::new();
        let mut precise = LoopStats::new();
        let mut sleep = LoopStats::new();
        let late = |t: Instant| t.elapsed().saturating_sub(timeout).as_nanos() as u64;
        for _ in 0..rounds {
            let t = Instant::now();
            let _ = inbox.wait(timeout);
            coarse.record(late(t));
            let t = Instant::now();
            let _ = inbox.wait_precise(timeout);
            precise.record(late(t));
            let t = Instant::now();
            std::thread::sleep(timeout);
            sleep.record(late(t));
        }
        report("wait", timeout, &coarse);
        report("wait_precise", timeout, &precise);
        report("sleep", timeout, &sleep);
    }
    drop((inbox, rt));
    runtime::remove_management_file_if_alone(&prefix);
    Ok(())
}
