//! The least a cycle of the 1 kHz path can cost on this machine: the gateway's wake-up of the
//! muscle nodes through the cycle latch and their answers, with no work at all in between (no
//! iceoryx2, no controller). A parent (the gateway's part) sleeps to 1 ms deadlines, rings the
//! latch and waits until every child (a muscle node's part, a process of its own) has set its
//! bit; the figure is the time from the ring to the last bit, which is what the system's cycle
//! latency measures minus the nodes' work.
//!
//! Each layout runs in turn in the same process: 1 node beside the parent (the baseline every
//! figure is divided by), 11 nodes on the parent's CPU, 11 nodes on the other CPU, 11 nodes on
//! both CPUs as `deploy/anthrob.toml` places them (`cpus = [1, 0]`), and for comparison 11
//! nodes as threads of one process on the parent's CPU (a switch between threads keeps the
//! address space: what separate processes cost on top). Everything at SCHED_FIFO 50 where
//! permitted (a warning says so where not), as the system's 1 kHz path.
//!
//!   cargo run --release -p runtime --example wake_floor -- [SECONDS PER LAYOUT]

use std::process::{Child, Command};
use std::time::Duration;

use runtime::{CycleLatch, Deadlines, LoopStats, RealtimeSettings};

/// The parent's CPU (the gateway's in the deployment).
const GATEWAY_CPU: usize = 1;

fn settings(cpu: usize) -> RealtimeSettings {
    // the format of ANTHROB_RT; a failure to parse is a bug here
    RealtimeSettings::parse(&format!("cpu={cpu} priority=50")).unwrap_or_default()
}

fn warn_all(who: &str, s: &RealtimeSettings) {
    for w in runtime::realtime::apply(s) {
        eprintln!("wake_floor {who}: warning: {w}");
    }
}

/// A node: waits for each ring and sets its bit of the cycle the ring stands for (ring n is
/// cycle n - 1: the latch is fresh). Runs until the parent kills it.
fn node(prefix: &str, muscle: usize, count: usize, cpu: usize) -> Result<(), String> {
    warn_all(&format!("node {muscle}"), &settings(cpu));
    let latch = CycleLatch::open(prefix).map_err(|e| e.to_string())?;
    let mut seen = latch.muscles_generation();
    loop {
        if latch.wait_muscles(&mut seen, Duration::from_millis(20)) > 0 {
            latch.command_in(u64::from(seen.wrapping_sub(1)), muscle, count);
        }
    }
}

struct Layout {
    name: &'static str,
    /// The CPU of each node.
    cpus: Vec<usize>,
    /// All nodes as threads of one process (on the first node's CPU).
    threads: bool,
}

/// Threads of one process as the nodes: `count` of them, all on `cpu`.
fn node_threads(prefix: &str, count: usize, cpu: usize) -> Result<(), String> {
    let threads: Vec<_> = (0..count)
        .map(|i| {
            let prefix = prefix.to_owned();
            std::thread::spawn(move || node(&prefix, i, count, cpu))
        })
        .collect();
    for t in threads {
        t.join()
            .map_err(|_| "a node thread panicked".to_owned())??;
    }
    Ok(())
}

/// Runs `cycles` cycles of one layout; the latency of each, and the cycles whose answers were
/// not all in within 0.8 ms.
fn run(
    layout: &Layout,
    tag: usize,
    cycles: u64,
    progress: &indicatif::ProgressBar,
) -> Result<(LoopStats, u64), String> {
    let prefix = format!("floor{}x{tag}", std::process::id());
    CycleLatch::remove(&prefix);
    let latch = CycleLatch::open(&prefix).map_err(|e| e.to_string())?;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let count = layout.cpus.len();
    let mut children: Vec<Child> = Vec::with_capacity(count);
    if layout.threads {
        let child = Command::new(&exe)
            .args(["--threads", &prefix, &count.to_string()])
            .arg(
                layout
                    .cpus
                    .first()
                    .copied()
                    .unwrap_or(GATEWAY_CPU)
                    .to_string(),
            )
            .spawn()
            .map_err(|e| format!("cannot start the node threads: {e}"))?;
        children.push(child);
    }
    for (i, cpu) in layout.cpus.iter().enumerate().filter(|_| !layout.threads) {
        let child = Command::new(&exe)
            .args(["--node", &prefix, &i.to_string(), &count.to_string()])
            .arg(cpu.to_string())
            .spawn()
            .map_err(|e| format!("cannot start node {i}: {e}"))?;
        children.push(child);
    }
    // the nodes open the latch and wait; a few hundred cycles of warm-up follow anyway
    std::thread::sleep(Duration::from_millis(300));
    let warm_up = 500;
    let mut stats = LoopStats::new();
    let mut missed = 0;
    let mut deadlines = Deadlines::new(Duration::from_millis(1));
    for k in 0..warm_up + cycles {
        let _ = deadlines.wait();
        latch.open_commands(k);
        let rung = runtime::monotonic_ns();
        latch.ring_muscles();
        let limit = rung + 800_000;
        let all = latch.wait_commands_until(k, count, limit);
        let took = runtime::monotonic_ns() - rung;
        if k >= warm_up {
            if k % 100 == 0 {
                progress.inc(100);
            }
            if all {
                stats.record(took);
            } else {
                missed += 1;
            }
        }
    }
    for c in &mut children {
        let _ = c.kill();
        let _ = c.wait();
    }
    CycleLatch::remove(&prefix);
    Ok((stats, missed))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.first().is_some_and(|a| a == "--node") {
        let parsed = (
            args.get(1),
            args.get(2).and_then(|s| s.parse().ok()),
            args.get(3).and_then(|s| s.parse().ok()),
            args.get(4).and_then(|s| s.parse().ok()),
        );
        let (Some(prefix), Some(muscle), Some(count), Some(cpu)) = parsed else {
            eprintln!("wake_floor: usage of a node: --node PREFIX MUSCLE COUNT CPU");
            std::process::exit(2);
        };
        if let Err(e) = node(prefix, muscle, count, cpu) {
            eprintln!("wake_floor node {muscle}: {e}");
            std::process::exit(1);
        }
        return;
    }
    if args.first().is_some_and(|a| a == "--threads") {
        let parsed = (
            args.get(1),
            args.get(2).and_then(|s| s.parse().ok()),
            args.get(3).and_then(|s| s.parse().ok()),
        );
        let (Some(prefix), Some(count), Some(cpu)) = parsed else {
            eprintln!("wake_floor: usage of the node threads: --threads PREFIX COUNT CPU");
            std::process::exit(2);
        };
        if let Err(e) = node_threads(prefix, count, cpu) {
            eprintln!("wake_floor node threads: {e}");
            std::process::exit(1);
        }
        return;
    }
    let seconds: u64 = match args.first().map(|s| s.parse()) {
        None => 10,
        Some(Ok(s)) if s > 0 => s,
        Some(_) => {
            eprintln!("wake_floor: usage: wake_floor [SECONDS PER LAYOUT, at least 1]");
            std::process::exit(2);
        }
    };
    warn_all("gateway", &settings(GATEWAY_CPU));
    let layouts = [
        Layout {
            name: "1 node beside the gateway (baseline)",
            cpus: vec![GATEWAY_CPU],
            threads: false,
        },
        Layout {
            name: "11 nodes on the gateway's CPU",
            cpus: vec![GATEWAY_CPU; 11],
            threads: false,
        },
        Layout {
            name: "11 nodes on the other CPU",
            cpus: vec![1 - GATEWAY_CPU; 11],
            threads: false,
        },
        Layout {
            name: "11 nodes on both CPUs (cpus = [1, 0])",
            cpus: (0..11).map(|i| [1, 0][i % 2]).collect(),
            threads: false,
        },
        Layout {
            name: "11 threads of one process, gateway's CPU",
            cpus: vec![GATEWAY_CPU; 11],
            threads: true,
        },
    ];
    let us = |ns: u64| ns as f64 / 1e3;
    let mut baseline = None;
    println!(
        "wake_floor: ring -> every node's bit, {seconds} s per layout at 1 kHz, no work in the nodes"
    );
    let progress = indicatif::ProgressBar::new(seconds * 1000 * layouts.len() as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} cycles, {elapsed} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    for (tag, layout) in layouts.iter().enumerate() {
        progress.set_message(layout.name);
        let (stats, missed) = match run(layout, tag, seconds * 1000, &progress) {
            Ok(r) => r,
            Err(e) => {
                progress.abandon();
                eprintln!("wake_floor: {}: {e}", layout.name);
                std::process::exit(1);
            }
        };
        let p50 = stats.quantile_ns(0.5);
        let base = *baseline.get_or_insert(p50.max(1));
        let line = format!(
            "{:<40} p50 {:>5.0} us, p99 {:>5.0} us, p99.9 {:>5.0} us, max {:>6.0} us; {} of {} cycles not all in by 0.8 ms; p50 {:.1}x the baseline",
            layout.name,
            us(p50),
            us(stats.quantile_ns(0.99)),
            us(stats.quantile_ns(0.999)),
            us(stats.max_ns()),
            missed,
            seconds * 1000,
            p50 as f64 / base as f64
        );
        // printed when the output is not a terminal too (the bar is hidden then)
        progress.suspend(|| println!("{line}"));
    }
    progress.finish_and_clear();
}
