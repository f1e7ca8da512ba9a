//! `anthrob dst`: the deterministic simulation of the whole system under faults. Runs a range
//! of seeds (each a scenario of one to three faults) on all CPUs, prints the rate and every
//! failing seed with the command that replays it; `--seed` runs one and writes its trace.

use exit_status::OrBadInput as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use std::fmt::Write as _;
use std::io::Write as _;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use system_sim::{Blueprint, Options, Outcome, replay_command, run_seed};

/// A line on stdout; a closed pipe (`| head`) loses the rest, never the process.
macro_rules! out {
    ($($t:tt)*) => {{
        let _ = writeln!(std::io::stdout().lock(), $($t)*);
    }};
}

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The folder that holds `deploy/` (the deployment, robot, gains, trajectory and model
    /// the simulation runs).
    #[arg(long, default_value = ".")]
    root: PathBuf,
    /// Run this one seed (and print what happened).
    #[arg(long)]
    seed: Option<u64>,
    /// With --seed: write the scenario's trace here.
    #[arg(long)]
    trace: Option<PathBuf>,
    /// How many seeds to run, from --first.
    #[arg(long, default_value_t = 1000)]
    seeds: u64,
    /// The first seed of the range.
    #[arg(long, default_value_t = 0)]
    first: u64,
    /// Threads (default: one per CPU).
    #[arg(long)]
    jobs: Option<usize>,
}

fn describe(o: &Outcome) -> String {
    let mut s = format!("seed {}: {}", o.seed, o.faults.join("; "));
    for v in &o.violations {
        let _ = write!(
            s,
            "\n  at {:.1} ms: {}: {}",
            v.at_ns as f64 / 1e6,
            v.invariant,
            v.detail
        );
    }
    s
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let bp = Blueprint::load(&args.root)
        .context("loading the deployment the simulation runs")
        .bad_input()?;
    if let Some(seed) = args.seed {
        let options = Options {
            trace: args.trace.is_some(),
            ..Options::default()
        };
        let started = Instant::now();
        let o = run_seed(&bp, seed, &options);
        let wall = started.elapsed().as_secs_f64();
        out!("{}", describe(&o));
        out!(
            "simulated {:.2} s in {:.2} s; {} frames forged or corrupted, {} rejected; largest force {:.1} N; {} resumes tried; last state {}",
            o.simulated_ns as f64 / 1e9,
            wall,
            o.frames_injected,
            o.frames_rejected,
            o.max_force_n,
            o.resumes_tried,
            o.last_state.map_or("?", |s| s.name())
        );
        if let Some(path) = &args.trace {
            std::fs::write(path, o.trace.join("\n") + "\n")
                .with_context(|| path.display().to_string())?;
            out!("wrote {}", path.display());
        }
        return Ok(if o.passed() {
            ExitCode::SUCCESS
        } else {
            ExitCode::FAILURE
        });
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from))
        .max(1);
    let next = Arc::new(AtomicU64::new(args.first));
    let end = args.first.saturating_add(args.seeds);
    let failures = Arc::new(Mutex::new(Vec::new()));
    let simulated = Arc::new(AtomicU64::new(0));
    let finished = AtomicU64::new(0);
    let pb = ProgressBar::new(args.seeds);
    pb.set_style(
        ProgressStyle::with_template(
            "scenarios [{elapsed_precise}] {wide_bar} {pos}/{len} {per_sec} eta {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    std::thread::scope(|s| {
        for _ in 0..jobs {
            let (next, failures, simulated, finished, pb, bp) =
                (&next, &failures, &simulated, &finished, &pb, &bp);
            s.spawn(move || {
                loop {
                    let seed = next.fetch_add(1, Ordering::Relaxed);
                    if seed >= end {
                        break;
                    }
                    let o = run_seed(bp, seed, &Options::default());
                    simulated.fetch_add(o.simulated_ns, Ordering::Relaxed);
                    if !o.passed()
                        && let Ok(mut f) = failures.lock()
                    {
                        // said as found: a long exploration loses nothing to an interruption
                        pb.suspend(|| eprintln!("{}", describe(&o)));
                        f.push(o);
                        pb.set_message(format!("{} failing", f.len()));
                    }
                    pb.inc(1);
                    // without a terminal (a log file), a line every 5000 scenarios (counted
                    // apart: the bar's position read after its increment may be past another
                    // thread's too)
                    let done = finished.fetch_add(1, Ordering::Relaxed) + 1;
                    if pb.is_hidden() && done % 5000 == 0 {
                        eprintln!(
                            "{done} of {} scenarios in {:.0} s",
                            args.seeds,
                            started.elapsed().as_secs_f64()
                        );
                    }
                }
            });
        }
    });
    pb.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let sim_s = simulated.load(Ordering::Relaxed) as f64 / 1e9;
    let mut failures = failures.lock().map(|f| f.clone()).unwrap_or_default();
    failures.sort_by_key(|o| o.seed);
    out!(
        "{} scenarios of {:.0} s in {wall:.1} s on {jobs} threads: {:.0} scenarios per minute, {:.1} s simulated per s of wall time; {} failing",
        args.seeds,
        system_sim::SCENARIO_NS as f64 / 1e9,
        args.seeds as f64 / wall * 60.0,
        sim_s / wall,
        failures.len()
    );
    for o in &failures {
        out!("{}", describe(o));
        out!("  replay: {}", replay_command(o.seed));
    }
    Ok(if failures.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}
