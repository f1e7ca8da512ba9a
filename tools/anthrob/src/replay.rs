//! `anthrob replay RUN`: a recorded run's sim, gateway, planner, observer, controller, muscle
//! nodes and supervisor again, each core built from the command line its process started with (the run's files
//! from the recording's attachments, so that a run replays on another machine) and driven by
//! its journal; every output compared with the recorded one (`recording::replay`).

use exit_status::OrBadInput as _;
use std::os::unix::fs::OpenOptionsExt as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use clap::Parser as _;
use cores::Core;
use cores::journal::Started;
use indicatif::{ProgressBar, ProgressStyle};
use recording::Reading;
use recording::replay::{Divergence, End, ProcessRun, Recorded, Verdict, replay};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The results folder of a run (its `run.mcap`), or the recording itself.
    run: PathBuf,
    /// Only the processes whose name starts with this (`muscle-node-3`, `controller`).
    #[arg(long)]
    only: Option<String>,
}

/// The recording of `run`: the file itself or the folder's `run.mcap`.
fn recording_path(run: &Path) -> PathBuf {
    if run.is_dir() {
        run.join("run.mcap")
    } else {
        run.to_owned()
    }
}

/// What the replay makes of a process of the run.
enum Replayable {
    /// Its core, built as the process built its own.
    Core(Box<dyn Core>),
    /// A kind the replay rebuilds, not replayable from this recording: why.
    Cannot(String),
    /// A kind it does not rebuild.
    Other,
}

/// The core of a process of the run, if the replay knows how to build it.
fn build(p: &ProcessRun, files: &Path, recorded: &Recorded) -> anyhow::Result<Replayable> {
    let name = p.name();
    let kind = if name == sim::NAME {
        Kind::Sim
    } else if name == can_gateway::NAME {
        Kind::Gateway
    } else if name == observer::NAME {
        Kind::Observer
    } else if name == controller::NAME {
        Kind::Controller
    } else if name.starts_with(muscle_node::NAME_PREFIX) {
        Kind::MuscleNode
    } else if name == supervisor::NAME {
        Kind::Supervisor
    } else if name == planner::NAME {
        Kind::Planner
    } else {
        return Ok(Replayable::Other);
    };
    let Some(args) = p.start.args() else {
        exit_status::bail_input!(
            "{name} (pid {}): its command line was not recorded whole",
            p.start.pid
        );
    };
    let argv = std::iter::once(name.to_owned()).chain(args.iter().map(|a| on_files(a, files)));
    let started = Started::from(&p.start);
    let context = || format!("{name} (pid {}): {args:?}", p.start.pid);
    Ok(Replayable::Core(match kind {
        Kind::Sim => {
            let a = sim::Args::try_parse_from(argv).with_context(context)?;
            if !matches!(a.bus, can_bus::BusChoice::Emulated) || !recorded.has_frames() {
                return Ok(Replayable::Cannot(format!(
                    "its bus was {}: the recording holds no frames of it (only the emulated bus's are recorded)",
                    a.bus
                )));
            }
            Box::new(sim::build(&a, &started).with_context(context)?)
        }
        Kind::Gateway => {
            let a = can_gateway::Args::try_parse_from(argv).with_context(context)?;
            if !matches!(a.bus, can_bus::BusChoice::Emulated) || !recorded.has_frames() {
                return Ok(Replayable::Cannot(format!(
                    "its bus was {}: the recording holds no frames of it (only the emulated bus's are recorded)",
                    a.bus
                )));
            }
            Box::new(can_gateway::build(&a, &started).with_context(context)?)
        }
        Kind::Observer => {
            let a = observer::Args::try_parse_from(argv).with_context(context)?;
            Box::new(observer::build(&a, &started).with_context(context)?.0)
        }
        Kind::Controller => {
            let a = controller::Args::try_parse_from(argv).with_context(context)?;
            Box::new(controller::build(&a, &started).with_context(context)?)
        }
        Kind::MuscleNode => {
            let a = muscle_node::Args::try_parse_from(argv).with_context(context)?;
            Box::new(muscle_node::build(&a, &started).with_context(context)?.0)
        }
        Kind::Planner => {
            let a = planner::Args::try_parse_from(argv).with_context(context)?;
            Box::new(planner::build(&a, &started).with_context(context)?)
        }
        Kind::Supervisor => {
            let a = supervisor::Args::try_parse_from(argv).with_context(context)?;
            Box::new(supervisor::build(&a, files, &started).with_context(context)?)
        }
    }))
}

enum Kind {
    Sim,
    Gateway,
    Observer,
    Controller,
    MuscleNode,
    Planner,
    Supervisor,
}

/// An argument that names a file of the run's pinned files (`.../run-files/robot.toml`, alone
/// or after `--flag=`) names the same file in `files` instead.
fn on_files(arg: &str, files: &Path) -> String {
    let (flag, value) = match arg.split_once('=') {
        Some((f, v)) if f.starts_with("--") => (Some(f), v),
        _ => (None, arg),
    };
    let path = Path::new(value);
    let pinned = path
        .parent()
        .and_then(Path::file_name)
        .is_some_and(|d| d == cores::supervisor::deployment::PINNED_DIR);
    match (pinned, path.file_name()) {
        (true, Some(file)) => {
            let moved = files.join(file).display().to_string();
            flag.map_or(moved.clone(), |f| format!("{f}={moved}"))
        }
        _ => arg.to_owned(),
    }
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let path = recording_path(&args.run);
    let bytes = std::fs::read(&path)
        .with_context(|| format!("reading {}", path.display()))
        .bad_input()?;
    let reading = Reading::open(&bytes)
        .with_context(|| path.display().to_string())
        .bad_input()?;
    if let Some(why) = &reading.truncated {
        println!(
            "{}: truncated ({why}); replaying what it holds",
            path.display()
        );
    }
    // the run's files: the recording's attachments (a run recorded elsewhere), else the
    // folder's own pinned copies (a run killed before the recorder attached them)
    let unpacked = tempfile::tempdir().context("a folder for the run's files")?;
    let files = if reading.attachments.is_empty() {
        let dir = path
            .parent()
            .unwrap_or(Path::new("."))
            .join(cores::supervisor::deployment::PINNED_DIR);
        println!(
            "the recording has no files attached: using {}",
            dir.display()
        );
        dir
    } else {
        for (name, data) in &reading.attachments {
            let name = Path::new(name)
                .file_name()
                .with_context(|| format!("an attachment named {name:?}"))?;
            // owner-only, as the run had them (the bus key among them is checked so)
            let mut file = std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .mode(0o600)
                .open(unpacked.path().join(name))
                .with_context(|| format!("unpacking the attachment {}", name.display()))?;
            std::io::Write::write_all(&mut file, data)?;
        }
        unpacked.path().to_owned()
    };
    let recorded = Recorded::read(&reading).with_context(|| path.display().to_string())?;
    let chosen: Vec<&ProcessRun> = recorded
        .processes
        .iter()
        .filter(|p| {
            args.only
                .as_ref()
                .is_none_or(|o| p.name().starts_with(o.as_str()))
        })
        .collect();
    let total: u64 = chosen
        .iter()
        .map(|p| p.batches.iter().map(|b| u64::from(b.count)).sum::<u64>())
        .sum();
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template(
            "replay [{elapsed_precise}] {wide_bar} {pos}/{len} steps {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut ends = Vec::new();
    let mut first = None;
    for p in chosen {
        let mut core = match build(p, &files, &recorded)? {
            Replayable::Core(c) => c,
            Replayable::Cannot(why) => {
                bar.suspend(|| println!("{} (pid {}): not replayed: {why}", p.name(), p.start.pid));
                continue;
            }
            Replayable::Other => continue,
        };
        bar.set_message(p.name().to_owned());
        let base = bar.position();
        let o = replay(core.as_mut(), p, &recorded, |steps| {
            bar.set_position(base + steps);
        });
        let line = format!(
            "{} (pid {}): {} journal steps, {} inputs, {} outputs equal{}: {}",
            p.name(),
            p.start.pid,
            o.steps,
            o.inputs,
            o.equal,
            if o.unrecorded > 0 {
                format!(", {} not recorded (not compared)", o.unrecorded)
            } else {
                String::new()
            },
            o.end
        );
        bar.suspend(|| println!("{line}"));
        if let End::Diverged(d) = &o.end {
            // the one that came first in the run's time: where the others' began
            if first
                .as_ref()
                .is_none_or(|(_, f): &(String, Divergence)| d.time_ns < f.time_ns)
            {
                first = Some((p.name().to_owned(), d.clone()));
            }
        }
        ends.push(o.end);
    }
    bar.finish_and_clear();
    if let Some((name, d)) = first {
        println!("first divergence: {name} at {d}");
        return Ok(ExitCode::FAILURE);
    }
    let replayed = ends.len();
    if replayed == 0 {
        exit_status::bail_input!(
            "{}: no journal of a process the replay rebuilds (sim, gateway, planner, observer, controller, muscle node, supervisor){}",
            path.display(),
            args.only
                .as_ref()
                .map_or(String::new(), |o| format!(" named {o}*"))
        );
    }
    if recorded.orphan_batches > 0 {
        println!(
            "{} journal batches of processes whose start is not in the recording",
            recorded.orphan_batches
        );
    }
    let loss = recording::replay::declared_loss(&reading);
    match recording::replay::verdict(&ends.iter().collect::<Vec<_>>(), loss.as_deref()) {
        Verdict::Whole => {
            println!("{replayed} processes replayed: every output bit-identical to the recording");
        }
        // the recording's own gap: everything it holds up to there was compared, and equal
        Verdict::EqualUpToDeclaredLoss { stopped, loss } => println!(
            "{replayed} processes replayed: every output bit-identical to the recording, {stopped} of them up to a gap it declares ({loss})"
        ),
        Verdict::Incomplete(failed) => {
            println!("{failed} of {replayed} processes could not be replayed to their end");
            return Ok(ExitCode::FAILURE);
        }
        Verdict::Diverged => return Ok(ExitCode::FAILURE),
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_pinned_file_is_looked_for_among_the_unpacked_files() {
        let files = Path::new("/tmp/x");
        assert_eq!(
            on_files("/home/a/results/r1/run-files/robot.toml", files),
            "/tmp/x/robot.toml"
        );
        assert_eq!(
            on_files("--gains=/r/run-files/gains.toml", files),
            "--gains=/tmp/x/gains.toml"
        );
        assert_eq!(
            on_files("deploy/robots/anthrob.toml", files),
            "deploy/robots/anthrob.toml"
        );
        assert_eq!(on_files("--muscle", files), "--muscle");
    }
}
