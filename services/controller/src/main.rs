//! `controller`: the high level (200 Hz: every 5th cycle) on the observer's estimate and the
//! planner's reference ([`cores::controller::ControllerCore`]); its muscle references are
//! active from the next cycle.

use cores::Core as _;
use exit_status::OrBadInput as _;
use runtime::{CycleLatch, Doorbell, Inbox, Shell, shell};
use shared_types::{Message, WAKE_CONTROLLER, WAKE_MUSCLES};

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: controller::Args = exit_status::parse();
    let mut shell = Shell::start(controller::NAME, &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let started = shell.started();
    let mut core = controller::build(&args, &started).bad_input()?;
    let inbox = Inbox::open(&shell.rt, WAKE_CONTROLLER)?;
    // the muscle nodes wait on one of the two (their --wake); a ring nobody waits for costs a
    // syscall and wakes nobody
    let ring_muscles = Doorbell::open(&shell.rt, WAKE_MUSCLES)?;
    let latch = CycleLatch::for_process(&args.system.prefix, started.supervision.is_some())?;
    let exit = runtime::driver::serve(&mut shell, &mut core, &inbox, |m| {
        if let Message::MuscleReferences(_) = m {
            ring_muscles.ring();
            latch.ring_muscles_if_wanted();
        }
    })?;
    shell.finish(&core.status(), &core.summary());
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit(controller::NAME, run())
}
