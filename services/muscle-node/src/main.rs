//! `muscle-node --muscle N`: one muscle's low-level controller
//! ([`cores::muscle_node::MuscleNodeCore`]). Each cycle it takes its own sensors and the
//! references the schedule makes active and publishes its voltage. Its loop is the 1 kHz
//! path's: woken by the cycle latch, it receives only what the latch says is there
//! ([`muscle_node::wake::NodeWake`]), under the one driver.

use cores::Core as _;
use exit_status::OrBadInput as _;
use muscle_node::wake::NodeWake;
use runtime::{CycleLatch, Shell, shell};

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: muscle_node::Args = exit_status::parse();
    let i = args.muscle;
    let mut shell = Shell::start(&muscle_node::name(i), &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let started = shell.started();
    let (mut core, count) = muscle_node::build(&args, &started).bad_input()?;
    let latch = CycleLatch::for_process(&args.system.prefix, started.supervision.is_some())?;
    let mut wake = NodeWake::open(&shell.rt, latch, args.wake, i, count)?;
    let exit = runtime::driver::drive(&mut shell, &mut core, &mut wake)?;
    shell.finish(&core.status(), &core.summary());
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit("muscle-node", run())
}
