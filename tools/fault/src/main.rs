//! `anthrob-fault`: breaks a running Anthrob system on purpose, and drives its supervisor.
//!
//! Process faults (kill -9, a stall) go to the process found by its heartbeat; faults of the
//! physical world (the CAN wire, the sensors, the cameras) go to the simulated robot over the
//! `faults` service; `command` sends the supervisor a request; `suite` runs every fault against
//! fresh systems and writes the table of docs/FAULTS.md.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anthrob_fault::{Probe, suite};
use anyhow::Context;
use clap::{Parser, Subcommand, ValueEnum};
use nix::sys::signal::Signal;
use shared_types::{FaultKind, FaultRequest};

#[derive(Debug, Parser)]
#[command(
    name = "anthrob-fault",
    version,
    about = "Fault injection for a running Anthrob system"
)]
struct Args {
    /// The system's prefix (as given to the supervisor).
    #[arg(long, default_value_t = runtime::user::default_prefix(), global = true, value_parser = runtime::args::prefix)]
    prefix: String,
    #[command(subcommand)]
    what: What,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum BusFault {
    /// Bits of a hit frame changed (`--bits`): its CRC no longer holds.
    Flip,
    /// A hit frame lost.
    Drop,
    /// A hit frame late by `--delay-ms`.
    Delay,
    /// A hit frame twice.
    Duplicate,
    /// An earlier frame of the same id again instead.
    Replay,
    /// Besides the frame, a well-formed copy (valid CRC) with its counter beyond the delta.
    Insert,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SensorFault {
    /// Every reading NaN.
    Nan,
    /// The readings stop moving.
    Stuck,
    /// The force sensor reads `--force-n`.
    Range,
}

#[derive(Debug, Subcommand)]
enum What {
    /// kill -9 of a process (by its name: sim, can-gateway, muscle-node-3, ...).
    Kill {
        /// The process.
        name: String,
    },
    /// Stops a process for a while (SIGSTOP, then SIGCONT).
    Stall {
        /// The process.
        name: String,
        /// How long it stays stopped.
        #[arg(long, default_value_t = 50)]
        ms: u64,
    },
    /// A fault on the CAN wire, both directions, at a rate per frame.
    Bus {
        /// What happens to a hit frame.
        kind: BusFault,
        /// The share of frames hit (0 to 1).
        #[arg(long, default_value_t = 0.01)]
        rate: f64,
        /// For `delay`: how late.
        #[arg(long, default_value_t = 3.0)]
        delay_ms: f64,
        /// For `flip`: the bits changed in each hit frame (1 to 32).
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=32))]
        bits: u8,
        /// How long the fault lasts.
        #[arg(long, default_value_t = 1000)]
        for_ms: u32,
        /// The seed of the frames hit (the same seed, the same frames).
        #[arg(long, default_value_t = 1)]
        seed: u64,
    },
    /// A sensor fault of one muscle.
    Sensor {
        /// What the sensor does.
        kind: SensorFault,
        /// The muscle (0 to the robot's last).
        #[arg(long)]
        muscle: u8,
        /// For `range`: what the force sensor reads.
        #[arg(long, default_value_t = 900.0)]
        force_n: f64,
        /// How long the fault lasts.
        #[arg(long, default_value_t = 1000)]
        for_ms: u32,
    },
    /// No motion-capture frames for a while.
    MocapDropout {
        /// How long.
        #[arg(long, default_value_t = 1000)]
        for_ms: u32,
    },
    /// Ends every injected fault of the physical world.
    Clear,
    /// An impostor of a process for a while: heartbeats in its name with its pid and, for a
    /// muscle node, commands for its muscle at `--voltage-v` every cycle (the gateway and the
    /// supervisor must take none of them: the transport says who sent them).
    Impersonate {
        /// The process impersonated.
        name: String,
        /// A muscle node's impostor: the voltage it commands.
        #[arg(long, default_value_t = 24.0)]
        voltage_v: f64,
        /// How long.
        #[arg(long, default_value_t = 1000)]
        for_ms: u64,
    },
    /// Holds every client slot of the supervisor's request port for a while (an operator's
    /// `anthrob ctl` then cannot have one; its safe stop goes by signal).
    SlotHog {
        /// How long.
        #[arg(long, default_value_t = 5000)]
        for_ms: u64,
    },
    /// Busy threads (a CPU hog); with `--fifo P` one thread at SCHED_FIFO P pinned to `--cpu`.
    Hog {
        /// Busy threads at normal priority.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// How long.
        #[arg(long, default_value_t = 3000)]
        for_ms: u64,
        /// A real-time hog: one thread at this SCHED_FIFO priority (1 to 99).
        #[arg(long, value_parser = clap::value_parser!(u8).range(1..=99))]
        fifo: Option<u8>,
        /// The real-time hog's CPU.
        #[arg(long, default_value_t = 0)]
        cpu: usize,
    },
    /// Prints what the system reports for a while: supervisor events, the drivers' status
    /// when it changes, the bus's rejections (times in ms from the start of the watch).
    Watch {
        /// How long.
        #[arg(long, default_value_t = 5000)]
        for_ms: u64,
    },
    /// Every fault against fresh systems (real time, the paper trajectory); writes the table.
    Suite {
        /// The deployment each system starts from.
        #[arg(long, default_value = "deploy/anthrob.toml")]
        deployment: PathBuf,
        /// The robot description (the rows are scored on it).
        #[arg(long, default_value = "deploy/robots/anthrob.toml")]
        robot: PathBuf,
        /// The trajectory.
        #[arg(long, default_value = "deploy/trajectories/paper.toml")]
        trajectory: PathBuf,
        /// Directory of the process binaries.
        #[arg(long, default_value = "target/release")]
        bin_dir: PathBuf,
        /// Results folder (one subfolder per system start).
        #[arg(long, default_value = "results/faults")]
        out: PathBuf,
        /// Write the document with the table (Markdown) here: docs/FAULTS.md.
        #[arg(long)]
        table: Option<PathBuf>,
        /// Write the rows as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Emulate a host that freezes under load: 1 s into the CPU hog's row, hold every CPU
        /// this long at the highest real-time priority (the row is then judged against it).
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..=900))]
        freeze_in_hog_ms: Option<u64>,
    },
    /// Emulate a host that holds the machine still: a busy thread on every CPU at the highest
    /// SCHED_FIFO priority for the time given (below 1 s: the kernel's real-time throttling
    /// takes over after 950 ms).
    Freeze {
        /// How long.
        #[arg(long, default_value_t = 120, value_parser = clap::value_parser!(u64).range(1..=900))]
        for_ms: u64,
        /// Hold this CPU only (a host that takes one virtual CPU away while the others run):
        /// what runs on it is held, and its publishers' subscribers elsewhere get its
        /// backlog in one burst when it is back.
        #[arg(long)]
        cpu: Option<usize>,
    },
}

fn main() -> ExitCode {
    exit_status::exit("anthrob-fault", run())
}

fn probe(prefix: &str) -> anyhow::Result<Probe> {
    Probe::new(prefix, &format!("tool-fault-{}", std::process::id()))
}

fn world(prefix: &str, r: FaultRequest) -> anyhow::Result<()> {
    let mut p = probe(prefix)?;
    // the simulated robot must be there to hear it
    p.pid_of("sim", Duration::from_millis(500))?;
    p.inject(r)?;
    // the request lives in this process's memory until the sim has taken it
    p.watch(Duration::from_millis(100));
    println!(
        "{} for {} ms on system `{prefix}`",
        r.kind().map_or("?", |k| k.name()),
        r.duration_ms
    );
    Ok(())
}

fn run() -> anyhow::Result<ExitCode> {
    let args: Args = exit_status::parse();
    let prefix = &args.prefix;
    match args.what {
        What::Kill { name } => {
            let (pid, _) = probe(prefix)?.signal(&name, Signal::SIGKILL)?;
            println!("killed {name} (pid {pid})");
        }
        What::Stall { name, ms } => {
            probe(prefix)?.stall(&name, Duration::from_millis(ms))?;
            println!("{name} stopped for {ms} ms");
        }
        What::Bus {
            kind,
            rate,
            delay_ms,
            bits,
            for_ms,
            seed,
        } => {
            if !(0.0..=1.0).contains(&rate) {
                exit_status::bail_input!("--rate {rate}: a rate per frame is between 0 and 1");
            }
            let kind = match kind {
                BusFault::Flip => FaultKind::BusFlip.code(),
                BusFault::Drop => FaultKind::BusDrop.code(),
                BusFault::Delay => FaultKind::BusDelay.code(),
                BusFault::Duplicate => FaultKind::BusDuplicate.code(),
                BusFault::Replay => FaultKind::BusReplay.code(),
                BusFault::Insert => FaultKind::BusInsert.code(),
            };
            world(
                prefix,
                FaultRequest {
                    kind,
                    muscle: 0,
                    rate,
                    param: if kind == FaultKind::BusFlip.code() {
                        f64::from(bits)
                    } else {
                        delay_ms
                    },
                    duration_ms: for_ms,
                    seed,
                },
            )?;
        }
        What::Sensor {
            kind,
            muscle,
            force_n,
            for_ms,
        } => {
            let kind = match kind {
                SensorFault::Nan => FaultKind::SensorNan.code(),
                SensorFault::Stuck => FaultKind::SensorStuck.code(),
                SensorFault::Range => FaultKind::SensorRange.code(),
            };
            world(
                prefix,
                FaultRequest {
                    kind,
                    muscle,
                    rate: 0.0,
                    param: force_n,
                    duration_ms: for_ms,
                    seed: 0,
                },
            )?;
        }
        What::MocapDropout { for_ms } => world(
            prefix,
            FaultRequest {
                kind: FaultKind::MocapDropout.code(),
                duration_ms: for_ms,
                ..FaultRequest::default()
            },
        )?,
        What::Clear => world(prefix, FaultRequest::default())?,
        What::Impersonate {
            name,
            voltage_v,
            for_ms,
        } => {
            if !voltage_v.is_finite() {
                exit_status::bail_input!("--voltage-v {voltage_v}: a voltage is a finite number");
            }
            let pid = probe(prefix)?.pid_of(&name, Duration::from_millis(500))?;
            let sent = anthrob_fault::impersonate(
                prefix,
                &name,
                pid,
                voltage_v,
                Duration::from_millis(for_ms),
            )?;
            println!(
                "impersonated {name} (pid {pid}) for {for_ms} ms: {} heartbeats, {} commands sent",
                sent.heartbeats, sent.commands
            );
        }
        What::Hog {
            threads,
            for_ms,
            fifo: Some(priority),
            cpu,
        } => {
            let _ = threads;
            let h = anthrob_fault::hog_fifo(cpu, priority, Duration::from_millis(for_ms))?;
            println!("a SCHED_FIFO {priority} busy thread on CPU {cpu} for {for_ms} ms");
            let _ = h.join();
        }
        What::Hog {
            threads, for_ms, ..
        } => {
            println!("{threads} busy threads for {for_ms} ms");
            anthrob_fault::hog(threads, Duration::from_millis(for_ms));
        }
        What::Freeze { for_ms, cpu: None } => {
            println!("every CPU held at SCHED_FIFO 99 for {for_ms} ms");
            anthrob_fault::freeze(Duration::from_millis(for_ms))?;
        }
        What::Freeze {
            for_ms,
            cpu: Some(cpu),
        } => {
            let cpus = std::thread::available_parallelism().map_or(1, usize::from);
            if cpu >= cpus {
                exit_status::bail_input!("--cpu {cpu}: this machine has CPUs 0 to {}", cpus - 1);
            }
            println!("CPU {cpu} held at SCHED_FIFO 99 for {for_ms} ms");
            let held = anthrob_fault::hog_fifo(
                cpu,
                runtime::host_watch::HIGHEST_PRIORITY,
                Duration::from_millis(for_ms),
            )?;
            let _ = held.join();
        }
        What::SlotHog { for_ms } => {
            let rt =
                runtime::Runtime::new(&format!("tool-slot-hog-{}", std::process::id()), prefix)?;
            let mut held = Vec::new();
            let refused = loop {
                match rt.client(shared_types::SUPERVISOR_CONTROL) {
                    Ok(c) => held.push(c),
                    Err(e) => break e,
                }
                if held.len() > 1024 {
                    anyhow::bail!("the request port gave more than 1024 client slots");
                }
            };
            println!(
                "holding {} client slots of supervisor_control for {for_ms} ms (the next was refused: {refused})",
                held.len()
            );
            std::thread::sleep(Duration::from_millis(for_ms));
            drop(held);
        }
        What::Watch { for_ms } => {
            let mut p = probe(prefix)?;
            let t0 = runtime::monotonic_ns();
            let end = std::time::Instant::now() + Duration::from_millis(for_ms);
            let (mut events, mut drivers) = (0, 0);
            let mut last_cut = u8::MAX;
            let t = |ns: u64| ns.saturating_sub(t0) as f64 / 1e6;
            while std::time::Instant::now() < end {
                p.watch(Duration::from_millis(1));
                for e in &p.log[events..] {
                    println!("{:9.1} ms  event: {}", t(e.time_ns), e.text);
                }
                events = p.log.len();
                for d in &p.driver_status[drivers..] {
                    if d.cut != last_cut {
                        last_cut = d.cut;
                        println!(
                            "{:9.1} ms  drivers: {} of {} cut, {} steps ({} on their own clock), last command {:.1} ms, max |u| {:.2} V",
                            t(d.time_ns),
                            d.cut,
                            d.muscle_count,
                            d.steps,
                            d.steps_without_commands,
                            t(d.last_command_ns),
                            d.max_abs_voltage_v
                        );
                    }
                }
                drivers = p.driver_status.len();
            }
        }
        What::Suite {
            deployment,
            robot,
            trajectory,
            bin_dir,
            out,
            table,
            json,
            freeze_in_hog_ms,
        } => {
            let cfg = suite::SuiteConfig {
                bin_dir,
                deployment,
                robot,
                trajectory,
                out,
                freeze_in_hog: freeze_in_hog_ms.map(Duration::from_millis),
            };
            let bar = indicatif::ProgressBar::new(suite::FAULTS);
            bar.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} faults, {elapsed} {msg}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let rows = suite::run(&cfg, &bar)?;
            bar.finish_and_clear();
            let md = suite::markdown(&rows);
            print!("{md}");
            if let Some(path) = table {
                std::fs::write(&path, suite::document(&rows))
                    .with_context(|| path.display().to_string())?;
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&rows)?)
                    .with_context(|| path.display().to_string())?;
            }
            let failed = rows.iter().filter(|r| !r.ok).count();
            if failed > 0 {
                eprintln!("anthrob-fault: {failed} faults without their stated reaction");
                return Ok(ExitCode::from(1));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
