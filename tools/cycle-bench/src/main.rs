//! `cycle-bench`: the 1 kHz cycle against its peers, in one run.
//!
//! The same cycle over eight transports: a gateway publishes the eleven muscles' sensors every
//! millisecond on absolute deadlines, eleven workers each run the shipped `MuscleController`
//! step on their muscle's sensors and answer with a voltage, and the gateway waits for all
//! eleven (at most 0.8 ms: a cycle whose answers are not all in by then is a deadline miss).
//! The figure is the time from the sensors' publication to the last answer in, as the system's
//! cycle latency. The transports, in the order of a round:
//!
//! - (a) the shipped path: iceoryx2 publish-subscribe, woken through the cycle latch;
//! - (b) iceoryx2 publish-subscribe, woken through iceoryx2's own events;
//! - (c) Unix domain datagram sockets, no shared memory;
//! - (d) Zenoh publish-subscribe (peers over a Unix socket, express, its shared memory for
//!   payloads of 64 bytes and more);
//! - (e) the shipped primitives with the workers as threads of the gateway's process;
//! - (f) one thread running the eleven steps in sequence: the work itself;
//! - (g) the cycle latch alone, no data and no step: the floor of the wake-ups;
//! - (h) the latch and one shared page for the data (sensors written before the ring, each
//!   voltage before its bit, read and written in place): the latch without iceoryx2's samples.
//!
//! Rounds are interleaved (a b c ... h, a b c ...), so that the host's noise falls on all of
//! them, with the same placement and priorities for each (the gateway on CPU 1, worker `i` on
//! CPU 1 or 0 in turn, all at SCHED_FIFO 50 where permitted: `deploy/anthrob.toml`'s).
//!
//!   cargo run --release -p cycle-bench -- [--seconds 2] [--rounds 5] [--transports a,b,...]
//!
//! Timings are figures to read, never pass or fail; the smoke test only checks that every
//! transport's cycle runs.

mod on_cpu;
mod system;
mod transports;
mod work;

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use bench_stats::Distribution;
use runtime::{Deadlines, monotonic_ns};

use transports::{
    Floor, Gateway, Iceoryx, Placement, Sequential, Slots, Transport, Uds, WorkerArgs, Zenoh,
};
use work::MUSCLES;

#[derive(Debug, clap::Parser)]
#[command(
    name = "cycle-bench",
    version,
    about = "The 1 kHz cycle over iceoryx2 (latch, events), Unix sockets, Zenoh, threads and one thread, interleaved in one run"
)]
struct Args {
    /// Seconds of cycles per transport per round.
    #[arg(long, default_value_t = 2.0)]
    seconds: f64,
    /// Rounds (each runs every transport once, in turn).
    #[arg(long, default_value_t = 5)]
    rounds: u32,
    /// The transports, comma-separated (default: all, in the order a-h).
    #[arg(long, value_delimiter = ',')]
    transports: Vec<Transport>,
    /// The robot (its first eleven muscles' controllers are the workers' steps).
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: PathBuf,
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: PathBuf,
    /// The cycle's period in microseconds; the answers are waited for 0.8 of it.
    #[arg(long, default_value_t = 1000)]
    period_us: u64,
    /// The whole system too: the supervisor on this deployment (its binaries in --bin-dir)
    /// for --seconds at the start of each round (the transports then default to (a) and
    /// (g)), and an idle thread on each CPU above every process for the whole run: the
    /// host's noise in the same minutes, set against the system's missing commands. Given
    /// more than once, each deployment runs in turn (rows s, t, u, ...): an A/B.
    #[arg(long, value_name = "DEPLOYMENT")]
    system: Vec<PathBuf>,
    /// The host's stalls emulated: on each CPU a thread above everything keeps it busy for
    /// --stall-us (uniform), on average this often (exponential gaps, seeded), the whole run;
    /// a noisy minute on demand. The idle threads run with it too.
    #[arg(long, value_name = "MEAN_MS")]
    stalls_every_ms: Option<f64>,
    /// An emulated stall's length, MIN-MAX in us.
    #[arg(long, default_value = "100-2000", value_parser = system::parse_stall_us)]
    stall_us: std::ops::Range<u64>,
    /// Where the system's binaries are (with --system). Given once, for every --system;
    /// given as often as --system, one for each in turn: two builds of the system A/B in
    /// the same rounds (`--system D --bin-dir A --system D --bin-dir B`).
    #[arg(long, default_value = "target/release")]
    bin_dir: Vec<PathBuf>,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// A worker of the benchmark (started by its gateway).
    #[arg(long, hide = true)]
    worker: Option<Transport>,
    /// One segment's gateway (started by the benchmark): its cycles, its figures to `--out`.
    #[arg(long, hide = true)]
    gateway: Option<Transport>,
    #[arg(long, hide = true, default_value_t = 0)]
    cycles: u64,
    #[arg(long, hide = true)]
    out: Option<PathBuf>,
    #[arg(long, hide = true, default_value = "")]
    prefix: String,
    #[arg(long, hide = true, default_value_t = 0)]
    index: usize,
    #[arg(long, hide = true, default_value_t = 0)]
    cpu: usize,
    #[arg(long, hide = true, default_value_t = 50)]
    priority: u8,
}

/// The rows of the systems (`--system`), in their order.
const SYSTEM_LETTERS: [char; 5] = ['s', 't', 'u', 'v', 'w'];

/// How much of a period a cycle waits for its answers, after its sensors are out.
const LIMIT_OF_PERIOD: f64 = 0.8;

fn limit_ns(period_us: u64) -> u64 {
    (period_us as f64 * 1e3 * LIMIT_OF_PERIOD) as u64
}
/// Cycles of each segment not counted (the transport's caches and the CPUs' frequency).
const WARM_UP: u64 = 50;

/// What one transport did over the run.
#[derive(Debug, Default, serde::Serialize)]
struct Figures {
    transport: String,
    letter: char,
    cycles: u64,
    /// Cycles whose eleven answers were all in by 0.8 ms.
    answered: u64,
    misses: u64,
    /// Deadlines of the gateway's own clock skipped (it woke more than a period late).
    skipped_deadlines: u64,
    #[serde(skip)]
    latencies_ns: Vec<f64>,
    /// Each round's p50.
    round_p50_ns: Vec<f64>,
    cpu_ns: u64,
    /// The workers' time on the CPU and their runs (a run a wake-up).
    worker_on_cpu: on_cpu::OnCpu,
    p50_ns: f64,
    p99_ns: f64,
    p999_ns: f64,
    max_ns: f64,
    /// The answers (commands) due, and those not in by the limit.
    answers: u64,
    missing_answers: u64,
    /// With --system: the idle threads over this row's segments.
    idle: Option<system::IdleTotals>,
    /// The segments' measured windows (monotonic ns), for the idle threads.
    #[serde(skip)]
    windows: Vec<(u64, u64)>,
}

impl Figures {
    fn per_10k(&self, n: u64) -> f64 {
        n as f64 * 1e4 / self.cycles.max(1) as f64
    }

    fn cpu_us_per_cycle(&self) -> f64 {
        self.cpu_ns as f64 / 1e3 / self.cycles.max(1) as f64
    }

    fn missing_per_10k(&self) -> f64 {
        self.missing_answers as f64 * 1e4 / self.answers.max(1) as f64
    }

    /// A round's segment into the run's figures.
    fn add(&mut self, mut seg: Segment) {
        self.cycles += seg.cycles;
        self.answered += seg.answered;
        self.misses += seg.misses;
        self.answers += seg.answers;
        self.missing_answers += seg.missing_answers;
        self.skipped_deadlines += seg.skipped_deadlines;
        self.cpu_ns += seg.cpu_ns;
        self.worker_on_cpu.add(seg.worker_on_cpu);
        self.windows.push(seg.window_ns);
        self.latencies_ns.extend_from_slice(&seg.latencies_ns);
        if let Some(d) = Distribution::from_ns(&mut seg.latencies_ns) {
            self.round_p50_ns.push(d.p50_ns);
        }
    }
}

fn open(
    t: Transport,
    prefix: &str,
    placement: Placement,
    args: &Args,
) -> anyhow::Result<Box<dyn Gateway>> {
    let (robot, gains) = (&args.robot, &args.gains);
    Ok(match t {
        Transport::Latch => Box::new(Iceoryx::with_latch(prefix, placement, robot, gains, false)?),
        Transport::Events => Box::new(Iceoryx::with_events(prefix, placement, robot, gains)?),
        Transport::Uds => Box::new(Uds::new(prefix, placement, robot, gains)?),
        Transport::Zenoh => Box::new(Zenoh::new(prefix, placement, robot, gains)?),
        Transport::Threads => Box::new(Iceoryx::with_latch(prefix, placement, robot, gains, true)?),
        Transport::Sequential => Box::new(Sequential::new(robot, gains)?),
        Transport::Floor => Box::new(Floor::new(prefix, placement, robot, gains)?),
        Transport::Slots => Box::new(Slots::new(prefix, placement, robot, gains)?),
    })
}

/// Cycles until every worker has answered one (they subscribe, bind or connect in their own
/// time).
fn wait_for_workers(t: Transport, g: &mut dyn Gateway, k: &mut u64) -> anyhow::Result<()> {
    let until = Instant::now() + transports::START_TIMEOUT;
    let mut volts = [0.0; MUSCLES];
    loop {
        // up is what counts here, not in time: 0.1 s for the answers
        let now = monotonic_ns();
        if g.cycle(*k, &work::sensors(*k), now + 100_000_000, &mut volts)? {
            return Ok(());
        }
        *k += 1;
        anyhow::ensure!(
            Instant::now() < until,
            "({}) {}: not every worker answered within {} s",
            t.letter(),
            t.describe(),
            transports::START_TIMEOUT.as_secs()
        );
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// What one segment's gateway measured, for the benchmark.
#[derive(Debug, Default, serde::Serialize, serde::Deserialize)]
struct Segment {
    cycles: u64,
    answered: u64,
    misses: u64,
    /// The answers due (a muscle's command a cycle), and those not in by the limit.
    answers: u64,
    missing_answers: u64,
    skipped_deadlines: u64,
    cpu_ns: u64,
    /// The workers' (muscle nodes') time on the CPU and runs over the measured cycles.
    #[serde(default)]
    worker_on_cpu: on_cpu::OnCpu,
    latencies_ns: Vec<f64>,
    /// The measured cycles' first deadline and last answer (monotonic ns).
    window_ns: (u64, u64),
}

/// One segment, in a process of its own (its transport's threads and workers start and end
/// with it, so that nothing of one transport runs beside another): `cycles` cycles on
/// absolute 1 ms deadlines after the workers are up and a warm-up.
fn gateway(t: Transport, args: &Args) -> anyhow::Result<()> {
    let placement = Placement::SHIPPED;
    let mut g = open(t, &args.prefix, placement, args)?;
    // the cycle's thread only: a transport's own threads (Zenoh's) keep the default
    for w in Placement::apply(placement.gateway_cpu, placement.priority) {
        eprintln!("cycle-bench: warning: {w}");
    }
    let mut k = 0;
    wait_for_workers(t, g.as_mut(), &mut k)?;
    let pids = g.worker_pids();
    let own_ns = || on_cpu::OnCpu::of(std::process::id()).unwrap_or_default().ns;
    let workers = || on_cpu::OnCpu::of_all(&pids).unwrap_or_default();
    let mut workers_before = on_cpu::OnCpu::default();
    let mut deadlines = Deadlines::new(Duration::from_micros(args.period_us));
    let limit = limit_ns(args.period_us);
    let mut volts = [0.0; MUSCLES];
    let mut seg = Segment {
        latencies_ns: Vec::with_capacity(args.cycles as usize),
        ..Segment::default()
    };
    let mut cpu_before = 0;
    let mut skipped_before = 0;
    for n in 0..WARM_UP + args.cycles {
        if n == WARM_UP {
            workers_before = workers();
            cpu_before = own_ns() + workers_before.ns;
            skipped_before = deadlines.misses();
            seg.window_ns.0 = monotonic_ns();
        }
        let _ = deadlines.wait();
        let t0 = monotonic_ns();
        let all = g.cycle(k, &work::sensors(k), t0 + limit, &mut volts)?;
        let took = monotonic_ns() - t0;
        k += 1;
        if n < WARM_UP {
            continue;
        }
        seg.cycles += 1;
        if all && volts.iter().all(|v| v.is_finite()) {
            seg.answered += 1;
            seg.latencies_ns.push(took as f64);
        } else {
            seg.misses += 1;
            seg.missing_answers += volts.iter().filter(|v| !v.is_finite()).count() as u64;
        }
    }
    seg.window_ns.1 = monotonic_ns();
    seg.answers = seg.cycles * MUSCLES as u64;
    let workers_after = workers();
    seg.cpu_ns = (own_ns() + workers_after.ns).saturating_sub(cpu_before);
    seg.worker_on_cpu = workers_after.since(workers_before);
    seg.skipped_deadlines = deadlines.misses() - skipped_before;
    drop(g);
    let out = args.out.as_ref().context("--out")?;
    std::fs::write(out, serde_json::to_string(&seg)?)
        .with_context(|| format!("writing {}", out.display()))?;
    Ok(())
}

/// Runs one segment's gateway process and takes what it measured.
fn segment(t: Transport, round: u32, cycles: u64, args: &Args) -> anyhow::Result<Segment> {
    let prefix = format!("cb{}r{round}{}", std::process::id(), t.letter());
    let out = std::env::temp_dir().join(format!("{prefix}.json"));
    let exe = std::env::current_exe().context("the benchmark's own binary")?;
    let status = std::process::Command::new(exe)
        .args(["--gateway", t.name(), "--prefix", &prefix])
        .args(["--cycles", &cycles.to_string()])
        .args(["--period-us", &args.period_us.to_string()])
        .arg("--out")
        .arg(&out)
        .arg("--robot")
        .arg(&args.robot)
        .arg("--gains")
        .arg(&args.gains)
        .status()
        .context("starting a segment's gateway")?;
    anyhow::ensure!(status.success(), "the segment's gateway failed ({status})");
    let text =
        std::fs::read_to_string(&out).with_context(|| format!("reading {}", out.display()))?;
    let _ = std::fs::remove_file(&out);
    Ok(serde_json::from_str(&text)?)
}

fn us(ns: f64) -> String {
    if ns > 0.0 {
        format!("{:.1}", ns / 1e3)
    } else {
        "-".into()
    }
}

fn ratio(a: f64, b: Option<f64>) -> String {
    b.filter(|b| *b > 0.0 && a > 0.0)
        .map_or_else(|| "-".into(), |b| format!("{:.2}x", a / b))
}

fn print(figures: &[Figures]) {
    let by: BTreeMap<char, &Figures> = figures.iter().map(|f| (f.letter, f)).collect();
    let base = |c: char| by.get(&c).map(|f| (f.p50_ns, f.p99_ns));
    let (f, a, g) = (base('f'), base('a'), base('g'));
    println!(
        "| transport | p50 [us] | p99 [us] | p99.9 [us] | max [us] | misses / 10k | CPU / cycle [us] | a worker's CPU / wake-up [us] | p50, p99 / (f) | p50, p99 / (a) | p50, p99 / (g) | round p50s [us] |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for x in figures {
        let rounds: Vec<String> = x.round_p50_ns.iter().map(|p| us(*p)).collect();
        let cpu = if x.cpu_ns > 0 {
            format!("{:.1}", x.cpu_us_per_cycle())
        } else {
            "-".into()
        };
        let per_wake = x
            .worker_on_cpu
            .us_per_run()
            .map_or_else(|| "-".into(), |u| format!("{u:.2}"));
        println!(
            "| ({}) {} | {} | {} | {} | {} | {:.1} | {cpu} | {per_wake} | {}, {} | {}, {} | {}, {} | {} |",
            x.letter,
            x.transport,
            us(x.p50_ns),
            us(x.p99_ns),
            us(x.p999_ns),
            us(x.max_ns),
            x.per_10k(x.misses),
            ratio(x.p50_ns, f.map(|v| v.0)),
            ratio(x.p99_ns, f.map(|v| v.1)),
            ratio(x.p50_ns, a.map(|v| v.0)),
            ratio(x.p99_ns, a.map(|v| v.1)),
            ratio(x.p50_ns, g.map(|v| v.0)),
            ratio(x.p99_ns, g.map(|v| v.1)),
            rounds.join(" ")
        );
    }
    let skipped: Vec<String> = figures
        .iter()
        .map(|x| format!("({}) {:.1}", x.letter, x.per_10k(x.skipped_deadlines)))
        .collect();
    println!(
        "the gateway's own deadlines skipped (woke a period late), per 10,000: {}",
        skipped.join(", ")
    );
    if figures.iter().any(|x| x.idle.is_some()) {
        print_noise(figures);
    }
}

/// The answers missing against the idle threads' skipped deadlines over the same windows.
fn print_noise(figures: &[Figures]) {
    println!();
    println!(
        "| run | commands missing / 10k | idle threads' deadlines skipped / 10k | missing / skipped (gateway's CPU) | idle wake-ups > 0.5 ms late / 10k | idle lateness p99, p99.9, max [us] (gateway's CPU) |"
    );
    println!("|---|---|---|---|---|---|");
    for x in figures {
        let Some(idle) = &x.idle else { continue };
        let missing = x.missing_per_10k();
        let skipped = idle.gateway_cpu_per_10k();
        let ratio = if skipped > 0.0 {
            format!("{:.1}", missing / skipped)
        } else if missing > 0.0 {
            "- (none skipped)".into()
        } else {
            "- (none of either)".into()
        };
        let tail = idle.0.first().map_or_else(
            || "-".into(),
            |t| {
                format!(
                    "{}, {}, {}",
                    us(t.late_p99_ns),
                    us(t.late_p999_ns),
                    us(t.late_max_ns)
                )
            },
        );
        let half: Vec<String> = idle
            .0
            .iter()
            .map(|f| format!("CPU {} {:.1}", f.cpu, f.late_half_period_per_10k()))
            .collect();
        println!(
            "| ({}) {} | {missing:.1} ({} of {}) | {} | {ratio} | {} | {tail} |",
            x.letter,
            x.transport,
            x.missing_answers,
            x.answers,
            idle.describe(),
            half.join(", ")
        );
    }
}

fn check(args: &Args) -> anyhow::Result<()> {
    if !(args.seconds > 0.0 && args.seconds <= 600.0) {
        exit_status::bail_input!(
            "--seconds must be above 0 and at most 600, got {}",
            args.seconds
        );
    }
    if args.rounds == 0 || args.rounds > 1000 {
        exit_status::bail_input!("--rounds must be 1 to 1000, got {}", args.rounds);
    }
    if !(100..=100_000).contains(&args.period_us) {
        exit_status::bail_input!("--period-us must be 100 to 100000, got {}", args.period_us);
    }
    if args.system.len() > SYSTEM_LETTERS.len() {
        exit_status::bail_input!(
            "--system at most {} times, got {}",
            SYSTEM_LETTERS.len(),
            args.system.len()
        );
    }
    if args.bin_dir.len() > 1 && args.bin_dir.len() != args.system.len() {
        exit_status::bail_input!(
            "--bin-dir given {} times: once (for every --system) or once for each of the {} --system",
            args.bin_dir.len(),
            args.system.len()
        );
    }
    if let Some(ms) = args.stalls_every_ms
        && !(1.0..=60_000.0).contains(&ms)
    {
        exit_status::bail_input!("--stalls-every-ms must be 1 to 60000, got {ms}");
    }
    if !args.system.is_empty() && args.period_us != 1000 {
        exit_status::bail_input!(
            "--system runs the system at its deployment's 1 kHz: --period-us must be 1000"
        );
    }
    Ok(())
}

fn run(args: &Args) -> anyhow::Result<()> {
    check(args)?;
    let systems: Vec<system::SystemRun<'_>> = args
        .system
        .iter()
        .zip(args.bin_dir.iter().cycle())
        .map(|(deployment, bin_dir)| system::SystemRun {
            deployment,
            bin_dir,
            named_by_bin_dir: args.bin_dir.len() > 1,
            period_ns: args.period_us * 1000,
        })
        .collect();
    for s in &systems {
        s.check()?;
    }
    let mut kinds = if !args.transports.is_empty() {
        args.transports.clone()
    } else if !systems.is_empty() {
        vec![Transport::Latch, Transport::Floor]
    } else {
        Transport::ALL.to_vec()
    };
    kinds.sort();
    kinds.dedup();
    let placement = Placement::SHIPPED;
    let cycles = (args.seconds * 1e6 / args.period_us as f64)
        .round()
        .max(1.0) as u64;
    let segments = (kinds.len() + systems.len()) as u64;
    let bar = indicatif::ProgressBar::new(u64::from(args.rounds) * cycles * segments);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "cycles {pos}/{len} [{elapsed_precise}] {wide_bar} eta {eta} {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut figures: Vec<Figures> = systems
        .iter()
        .zip(SYSTEM_LETTERS)
        .map(|(s, letter)| Figures {
            transport: s.describe(),
            letter,
            ..Figures::default()
        })
        .chain(kinds.iter().map(|t| Figures {
            transport: t.describe().to_owned(),
            letter: t.letter(),
            ..Figures::default()
        }))
        .collect();
    // the idle threads' room: every segment with its start-up, generously
    let idle = (!systems.is_empty() || args.stalls_every_ms.is_some()).then(|| {
        let seconds = args.seconds + 30.0;
        system::Idle::start((f64::from(args.rounds) * segments as f64 * seconds * 1e3) as usize)
    });
    let stalls = args
        .stalls_every_ms
        .map(|ms| system::Stalls::start(ms, args.stall_us.clone()));
    let started = Instant::now();
    for round in 0..args.rounds {
        let mut rows = figures.iter_mut();
        for (s, letter) in systems.iter().zip(SYSTEM_LETTERS) {
            bar.set_message(format!("round {} ({letter}: the system)", round + 1));
            let prefix = format!("cb{}r{round}{letter}", std::process::id());
            let seg = s
                .segment(&prefix, cycles)
                .with_context(|| format!("({letter}) {}", s.deployment.display()))?;
            if seg.lost_batches > 0 {
                bar.suspend(|| {
                    eprintln!(
                        "cycle-bench: round {}: {} batches of the system's cycle times lost",
                        round + 1,
                        seg.lost_batches
                    );
                });
            }
            if let Some(fig) = rows.next() {
                fig.add(Segment {
                    cycles: seg.cycles,
                    answered: seg.cycles - seg.incomplete,
                    misses: seg.incomplete,
                    answers: seg.commands,
                    missing_answers: seg.missing_commands,
                    skipped_deadlines: seg.skipped_deadlines,
                    // the system's processes are the supervisor's: their CPU is in its report
                    cpu_ns: 0,
                    worker_on_cpu: seg.node_on_cpu,
                    latencies_ns: seg.latencies_ns,
                    window_ns: seg.window_ns,
                });
            }
            bar.inc(cycles);
        }
        for (t, fig) in kinds.iter().zip(rows) {
            bar.set_message(format!("round {} ({})", round + 1, t.letter()));
            let seg = segment(*t, round, cycles, args)
                .with_context(|| format!("({}) {}", t.letter(), t.describe()))?;
            fig.add(seg);
            bar.inc(cycles);
        }
    }
    bar.finish_and_clear();
    let stalled = stalls.map(system::Stalls::finish);
    if let Some(idle) = idle {
        let record = idle.finish();
        for fig in &mut figures {
            let mut totals = system::IdleTotals::default();
            for (from, to) in &fig.windows {
                record.add_window(&mut totals, *from, *to);
            }
            fig.idle = Some(totals);
        }
    }
    for fig in &mut figures {
        if let Some(d) = Distribution::from_ns(&mut fig.latencies_ns) {
            (fig.p50_ns, fig.p99_ns, fig.p999_ns, fig.max_ns) =
                (d.p50_ns, d.p99_ns, d.p999_ns, d.max_ns);
        }
    }
    println!(
        "{} rounds of {cycles} cycles of {} us per transport, interleaved, in {:.0} s; the cycle's threads: the gateway on CPU {}, worker i on CPU {} or {} in turn, SCHED_FIFO {}",
        args.rounds,
        args.period_us,
        started.elapsed().as_secs_f64(),
        placement.gateway_cpu,
        placement.worker_cpus[0],
        placement.worker_cpus[1],
        placement.priority
    );
    for (s, letter) in systems.iter().zip(SYSTEM_LETTERS) {
        println!(
            "({letter}): the supervisor on {}, first in each round",
            s.deployment.display()
        );
    }
    if figures.iter().any(|f| f.idle.is_some()) {
        println!(
            "idle threads at SCHED_FIFO {} on CPUs {:?} the whole run",
            system::IDLE_PRIORITY,
            system::IDLE_CPUS
        );
    }
    if let (Some(ms), Some(counts)) = (args.stalls_every_ms, &stalled) {
        let each: Vec<String> = counts
            .iter()
            .map(|c| {
                format!(
                    "CPU {}: {} stalls, {:.2} % of its time",
                    c.cpu,
                    c.stalls,
                    c.stalled_ns as f64 * 100.0 / (started.elapsed().as_nanos() as f64).max(1.0)
                )
            })
            .collect();
        println!(
            "emulated stalls (SCHED_FIFO {}, {}-{} us, one every {ms} ms on average per CPU): {}",
            system::STALL_PRIORITY,
            args.stall_us.start,
            args.stall_us.end,
            each.join("; ")
        );
    }
    print(&figures);
    // Zenoh's shared memory of killed peers (it cleans up its own at a normal exit)
    zenoh::shm::cleanup_orphaned_shm_segments();
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&figures)?;
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn worker(t: Transport, args: &Args) -> anyhow::Result<()> {
    let a = WorkerArgs {
        transport: t,
        prefix: args.prefix.clone(),
        index: args.index,
        cpu: args.cpu,
        priority: args.priority,
        robot: args.robot.clone(),
        gains: args.gains.clone(),
    };
    anyhow::ensure!(a.index < MUSCLES, "worker index {} of {MUSCLES}", a.index);
    // a worker ends with its gateway, however the gateway ends; asked to (SIGTERM), it
    // leaves its loop and lets its transport clean up
    nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGKILL)?;
    transports::stop_on_sigterm()?;
    anyhow::ensure!(
        nix::unistd::getppid() != nix::unistd::Pid::from_raw(1),
        "the gateway is gone"
    );
    match t {
        Transport::Latch | Transport::Events => transports::iceoryx_worker_process(&a),
        Transport::Uds => transports::uds_worker(&a),
        Transport::Zenoh => transports::zenoh_worker(&a),
        Transport::Floor => transports::floor_worker(&a),
        Transport::Slots => transports::slots_worker(&a),
        Transport::Threads | Transport::Sequential => {
            anyhow::bail!("({}) has no worker processes", t.letter())
        }
    }
}

fn main() -> ExitCode {
    let args: Args = exit_status::parse();
    let result = match (args.worker, args.gateway) {
        (Some(t), _) => worker(t, &args),
        (None, Some(t)) => gateway(t, &args),
        (None, None) => run(&args),
    };
    exit_status::exit("cycle-bench", result.map(|()| ExitCode::SUCCESS))
}
