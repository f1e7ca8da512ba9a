//! `recorder`: every message of a running system into one MCAP file
//! ([`recording::RecorderCore`], on the runtime's driver). A visitor of the system
//! (`tool-recorder`), not one of its processes: it takes no part in the cycle and nothing
//! waits for it. It opens its subscriptions before it creates the file, so a launcher that
//! waits for the file knows it is listening; its core drains them on its own period at the
//! priority the recorder was given (the launcher runs it niced) and ends when the run has
//! ended, the supervisor is gone, or on SIGINT/SIGTERM, with the run's files attached. The
//! processes' log lines and the supervisor's events also go, as text, into `run.log` beside
//! the recording.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Context;
use clap::Parser;
use cores::{Exit, Level, Log};
use exit_status::OrBadInput as _;
use recording::{RecorderCore, Recording, RunInfo};
use robot_description::Robot;
use runtime::args::{ModeArg, SystemArgs};
use runtime::driver::{TimerWake, drive_opened};
use runtime::shell::Beats;
use runtime::{Depth, Ports, Shell};
use shared_types::Topic;

/// Its identity on the system: a visitor, not one of its processes.
const NAME: &str = "tool-recorder";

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

fn info(text: String) -> Log {
    Log {
        level: Level::Info,
        text,
    }
}

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: Args = exit_status::parse();
    let robot = Robot::from_file(&args.system.robot).bad_input()?;
    let claim = runtime::claim::Claim::take(&args.system.prefix, NAME)?;
    let mut shell = Shell::visit(claim, NAME, &args.system.prefix, Beats::None)
        .map_err(runtime::shell::StartError::into_exit)?;
    let ports = Ports::open(
        &shell.rt,
        &recording::RECORDER_INPUTS,
        &[Topic::RecorderProgress],
        Depth::Recorder,
    )?;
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
        mode: cores::Mode::from(args.mode).name().to_owned(),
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
    let log_path = args.out.with_file_name("run.log");
    let run_log =
        std::fs::File::create(&log_path).with_context(|| log_path.display().to_string())?;
    let wall_offset_ns = runtime::wall_offset_ns();
    let mut core = RecorderCore::new(recording, wall_offset_ns)
        .with_run_log(Box::new(std::io::BufWriter::new(run_log)))
        .publishing_progress(std::process::id());
    shell.say(&info(format!("recording to {}", args.out.display())));
    let exit = drive_opened(&mut shell, ports, &mut core, &mut TimerWake)?;
    let dir = args.run_files.clone().unwrap_or_else(|| {
        args.out
            .parent()
            .unwrap_or(Path::new("."))
            .join("run-files")
    });
    let files = runtime::run_folder::files(&dir);
    let end = core.end().cloned();
    match core.finish(&files, &BTreeMap::new()) {
        Some(Ok(stats)) => {
            let bytes = std::fs::metadata(&args.out).map_or(0, |m| m.len());
            let (missing, own) = stats.missing();
            shell.say(&info(format!(
                "{}: {} messages, {:.1} MB ({:.1} MB of JSON), {} files attached; {missing} cycles missing from the cycled streams ({own} after a full buffer: the recorder's); {}",
                args.out.display(),
                stats.total(),
                bytes as f64 / 1e6,
                stats.json_bytes as f64 / 1e6,
                files.len(),
                recording::ended_text(end.as_ref())
            )));
        }
        Some(Err(e)) => {
            shell.say(&Log {
                level: Level::Error,
                text: format!("{}: {e}", args.out.display()),
            });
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
