//! The machine's own tick jitter: one thread sleeping to absolute 1 ms deadlines and doing
//! nothing else, with the real-time settings of `ANTHROB_RT` if set. What the gateway's tick
//! jitter is compared with in BENCHMARKS.md (the hypervisor's stalls show here too).
//!
//!   cargo run --release -p runtime --example tick_baseline -- [SECONDS]

use std::time::Duration;

use runtime::{Deadlines, LoopStats};

fn main() {
    let seconds: u64 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(60);
    match runtime::realtime::from_env() {
        Ok(s) => {
            for w in runtime::realtime::apply(&s) {
                eprintln!("tick_baseline: warning: {w}");
            }
        }
        Err(e) => eprintln!("tick_baseline: {e}"),
    }
    let mut deadlines = Deadlines::new(Duration::from_millis(1));
    let mut jitter = LoopStats::new();
    for _ in 0..seconds * 1000 {
        jitter.record(deadlines.wait());
    }
    let us = |ns: u64| ns as f64 / 1e3;
    println!(
        "tick baseline, {} cycles: jitter p50 {:.0} us, p99 {:.0} us, p99.9 {:.0} us, max {:.0} us; {} deadlines skipped",
        jitter.count(),
        us(jitter.quantile_ns(0.5)),
        us(jitter.quantile_ns(0.99)),
        us(jitter.quantile_ns(0.999)),
        us(jitter.max_ns()),
        deadlines.misses()
    );
}
