//! `recorder`: every message of a running system into one MCAP file
//! ([`recording::RecorderCore`]). A visitor of the system (`tool-recorder`), not one of its
//! processes: it takes no part in the cycle and nothing waits for it. It opens its
//! subscriptions before it creates the file, so a launcher that waits for the file knows it
//! is listening; it drains them every millisecond at the priority it was given (the launcher
//! runs it niced), counts the drains that found a buffer full, and ends when the run has
//! ended, the supervisor is gone, or on SIGINT/SIGTERM, with the run's files attached. The
//! processes' log lines and the supervisor's events also go, as text, into `run.log` beside
//! the recording.

use std::collections::BTreeMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use clap::Parser;
use cores::{Core, Exit, Output};
use exit_status::OrBadInput as _;
use recording::{RecorderCore, Recording, RunInfo};
use robot_description::Robot;
use runtime::args::{ModeArg, SystemArgs};
use runtime::{Ports, Runtime, monotonic_ns};
use shared_types::{CAN_BUS, RECORDER_PROGRESS, RecorderProgress, Topic};

#[derive(Debug, Parser)]
#[command(
    name = "recorder",
    version,
    about = "Records every message of a running system into an MCAP file"
)]
struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// The recording to write (refused if it exists).
    #[arg(long)]
    out: PathBuf,
    /// The run's mode, for the recording's metadata.
    #[arg(long, value_enum, default_value = "realtime")]
    mode: ModeArg,
    /// The folder of the run's files, attached at the end (default: `run-files/` beside
    /// the recording).
    #[arg(long)]
    run_files: Option<PathBuf>,
}

/// How often it drains its subscriptions (their buffers hold 64 samples: 64 ms of a 1 kHz
/// topic).
const DRAIN_EVERY: Duration = Duration::from_millis(1);

fn wall_ns() -> i128 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i128::try_from(d.as_nanos()).unwrap_or(0))
}

/// The run's files, sorted by name (none if the folder is not there).
fn run_files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.path().is_file())
        .filter_map(|e| {
            let data = std::fs::read(e.path()).ok()?;
            Some((e.file_name().to_string_lossy().into_owned(), data))
        })
        .collect();
    files.sort();
    files
}

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: Args = exit_status::parse();
    let robot = Robot::from_file(&args.system.robot).bad_input()?;
    let _claim = runtime::claim::Claim::take(&args.system.prefix, "tool-recorder")?;
    let rt = Runtime::new("tool-recorder", &args.system.prefix)?;
    let mut ports = Ports::subscribing(&rt, &recording::RECORDED_TOPICS, runtime::Depth::Recorder)?;
    let can = rt.subscriber_of_depth(CAN_BUS, runtime::Depth::Recorder)?;
    let progress = rt.publisher(RECORDER_PROGRESS)?;
    let pid = std::process::id();
    // the run's folder may not be there yet (the supervisor makes it too): the user's only
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::os::unix::fs::DirBuilderExt::mode(std::fs::DirBuilder::new().recursive(true), 0o700)
            .create(dir)
            .with_context(|| format!("{}: the recording's folder", dir.display()))?;
    }
    let file = std::fs::File::create_new(&args.out)
        .with_context(|| format!("{}: the recording", args.out.display()))?;
    let run = RunInfo {
        prefix: args.system.prefix.clone(),
        mode: match args.mode {
            ModeArg::Lockstep => "lockstep",
            ModeArg::Realtime => "realtime",
        }
        .to_owned(),
        cycle_ns: robot.driver.cycle_ns(),
        version: env!("CARGO_PKG_VERSION").to_owned(),
        extra: BTreeMap::from([
            ("robot".to_owned(), robot.name.clone()),
            (
                "robot_file".to_owned(),
                args.system.robot.display().to_string(),
            ),
        ]),
    };
    let recording = Recording::new(std::io::BufWriter::new(file), &run)?;
    let wall_offset_ns = wall_ns() - i128::from(monotonic_ns());
    let mut core = RecorderCore::new(recording, wall_offset_ns);
    let log_path = args.out.with_file_name("run.log");
    let mut run_log = std::io::BufWriter::new(
        std::fs::File::create(&log_path).with_context(|| log_path.display().to_string())?,
    );
    eprintln!("recorder: recording to {}", args.out.display());
    let mut per_topic = [0usize; Topic::ALL.len()];
    // run.log is flushed every 100 ms: a killed run keeps its lines but the last ones
    let mut flush_at = monotonic_ns();
    let exit = 'run: loop {
        if !rt.keep_running() {
            break Exit::Done;
        }
        std::thread::sleep(DRAIN_EVERY);
        let now = monotonic_ns();
        per_topic.fill(0);
        ports.receive(|m, _| {
            per_topic[m.topic() as usize] += 1;
            if let Some(line) = recording::run_log_line(&m, wall_offset_ns) {
                // a line that cannot be written is lost, never the recording
                let _ = writeln!(run_log, "{line}");
            }
            core.handle_message(&m, now);
        })?;
        for t in Topic::ALL {
            core.handle_drained(t, per_topic[t as usize]);
        }
        if now >= flush_at {
            let _ = std::io::Write::flush(&mut run_log);
            flush_at = now + 100_000_000;
        }
        let mut frames = 0;
        while let Some(f) = can.receive()? {
            frames += 1;
            core.handle_can_frame(&f, now);
        }
        core.handle_drained(Topic::CanBus, frames);
        // how far it has recorded: a lockstep gateway does not run ahead of it
        progress.send_copy(RecorderProgress {
            cycle: cores::Core::status(&core).cycle,
            pid,
        })?;
        if core.poll_timeout().is_some_and(|t| t <= now) {
            core.handle_timeout(now);
        }
        while let Some(o) = core.poll_output() {
            match o {
                Output::Log(l) => eprintln!("recorder: {}", l.text),
                Output::Exit(e) => break 'run e,
                _ => {}
            }
        }
    };
    let dir = args.run_files.clone().unwrap_or_else(|| {
        args.out
            .parent()
            .unwrap_or(Path::new("."))
            .join("run-files")
    });
    let _ = std::io::Write::flush(&mut run_log);
    let files = run_files(&dir);
    let end = core.end().cloned();
    match core.finish(&files, &BTreeMap::new()) {
        Some(Ok(stats)) => {
            let bytes = std::fs::metadata(&args.out).map_or(0, |m| m.len());
            let (missing, own) = stats.missing();
            eprintln!(
                "recorder: {}: {} messages, {:.1} MB ({:.1} MB of JSON), {} files attached; {missing} cycles missing from the cycled streams ({own} after a full buffer: the recorder's); {}",
                args.out.display(),
                stats.total(),
                bytes as f64 / 1e6,
                stats.json_bytes as f64 / 1e6,
                files.len(),
                recording::ended_text(end.as_ref())
            );
        }
        Some(Err(e)) => {
            eprintln!("recorder: {}: {e}", args.out.display());
            return Ok(std::process::ExitCode::from(1));
        }
        None => {}
    }
    Ok(match exit {
        Exit::Done => std::process::ExitCode::SUCCESS,
        Exit::Failed(_) => std::process::ExitCode::from(1),
    })
}

fn main() -> std::process::ExitCode {
    exit_status::exit("recorder", run())
}
