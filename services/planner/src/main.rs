//! `planner`: publishes the reference of every cycle, on the cycle's sensors
//! ([`cores::planner::PlannerCore`]).

use exit_status::OrBadInput as _;
use runtime::{Doorbell, Inbox, Shell, shell};
use shared_types::{WAKE_CONTROLLER, WAKE_OBSERVER, WAKE_PLANNER};

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: planner::Args = exit_status::parse();
    let mut shell = Shell::start(planner::NAME, &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let mut core = planner::build(&args, &shell.started()).bad_input()?;
    let inbox = Inbox::open(&shell.rt, WAKE_PLANNER)?;
    // the observer and the controller need the reference of the cycle
    let ring_observer = Doorbell::open(&shell.rt, WAKE_OBSERVER)?;
    let ring_controller = Doorbell::open(&shell.rt, WAKE_CONTROLLER)?;
    let exit = runtime::driver::serve(&mut shell, &mut core, &inbox, |_| {
        ring_observer.ring();
        ring_controller.ring();
    })?;
    shell.finish(&cores::Core::status(&core), &[]);
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit(planner::NAME, run())
}
