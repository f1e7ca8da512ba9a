//! `observer`: the high-gain observer on the cycle's sensors, the camera frames and the
//! reference acceleration ([`cores::observer::ObserverCore`]); the estimate of every cycle.

use cores::Core as _;
use exit_status::OrBadInput as _;
use runtime::{Doorbell, Inbox, Shell, shell};
use shared_types::{Message, WAKE_CONTROLLER, WAKE_OBSERVER};

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: observer::Args = exit_status::parse();
    let mut shell = Shell::start(observer::NAME, &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let (mut core, every) = observer::build(&args, &shell.started()).bad_input()?;
    let inbox = Inbox::open(&shell.rt, WAKE_OBSERVER)?;
    let ring_controller = Doorbell::open(&shell.rt, WAKE_CONTROLLER)?;
    // the controller runs on every fifth estimate only: it is woken for those
    let exit = runtime::driver::serve(&mut shell, &mut core, &inbox, |m| {
        if let Message::JointState(j) = m
            && j.cycle % every == 0
        {
            ring_controller.ring();
        }
    })?;
    shell.finish(&core.status(), &[]);
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit(observer::NAME, run())
}
