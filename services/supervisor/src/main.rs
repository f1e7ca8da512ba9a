//! `supervisor`: starts every process of a deployment file (`deploy/anthrob.toml`) with its
//! real-time settings, watches their heartbeats, reaps them, and shuts the system down when
//! the run completes, a process fails, or on SIGINT/SIGTERM ([`cores::supervisor`] decides
//! all of it, under the one driver). Before starting, it removes what dead processes of an
//! earlier run of the same prefix left in shared memory; after stopping, it checks that
//! nothing is left. The run's per-process figures go to `OUT/processes.json`.

use cores::Level;
use cores::supervisor::{Ending, SupervisorConfig, SupervisorCore};
use runtime::shell::{Beats, Shell};
use supervisor::{Args, Host, NAME, say};

fn main() -> std::process::ExitCode {
    match run() {
        Ok(Ending::Completed | Ending::Stopped) => std::process::ExitCode::SUCCESS,
        Ok(Ending::Interrupted) => exit_status::ExitStatus::Interrupted.into(),
        Ok(Ending::Failed(why)) => {
            say(Level::Error, why);
            std::process::ExitCode::FAILURE
        }
        Err(e) => {
            say(Level::Error, format!("error: {e:#}"));
            exit_status::status_of(&e).into()
        }
    }
}

fn run() -> anyhow::Result<Ending> {
    let args: Args = exit_status::parse();
    // results and shared memory are the owner's only
    runtime::owner_only();
    let Some(supervisor::Plan { dep, bins, claim }) = supervisor::plan(&args)? else {
        return Ok(Ending::Completed);
    };
    let prefix = dep.system.prefix.clone();
    // what dead processes of an earlier run left behind; a live system is not touched
    supervisor::start_over_remains(&prefix)?;
    // the wake-up words of an earlier run (harmless, but the new system starts from zero)
    runtime::CycleLatch::remove(&prefix);
    let mut shell = Shell::start_claimed(claim, NAME, &prefix, Beats::None)
        .map_err(runtime::shell::StartError::into_exit)?;
    // the supervisor's status is what every process watches: it runs above the high level,
    // so a loaded machine does not make it look gone
    for w in runtime::realtime::apply(&dep.system.supervisor_realtime()) {
        say(Level::Warn, format!("warning: {w}"));
    }
    say(
        Level::Info,
        format!(
            "{} processes, prefix {prefix}, {} on {}, {} cycles, {} mode, bus {}",
            dep.processes.len(),
            dep.controller,
            dep.system.robot.display(),
            dep.cycles,
            dep.system.mode,
            dep.system.bus
        ),
    );
    let config = SupervisorConfig::of(&dep);
    let mut host = Host::open(&shell, dep, bins)?;
    // made at the shell's start, the time a replay makes it at (`ProcessStart`)
    let mut core = SupervisorCore::new(config, shell.started().time_ns);
    runtime::driver::drive(&mut shell, &mut core, &mut host)?;
    supervisor::finish(shell, host, &core, args.no_table)
}
