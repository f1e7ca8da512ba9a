//! `sim`: the simulated Anthrob as a process ([`cores::sim::SimCore`]). Its driver boards sit
//! on the CAN bus (the emulated bus over iceoryx2 by default); its camera system publishes the
//! shoulder's motion capture frames over iceoryx2.

use can_bus::{AnyBus, CanTransport as _};
use cores::Core as _;
use exit_status::OrBadInput as _;
use runtime::{Doorbell, Inbox, Shell, driver, shell};
use shared_types::{WAKE_GATEWAY, WAKE_SIM};

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: sim::Args = exit_status::parse();
    let mut shell = Shell::start(sim::NAME, &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let mut core = sim::build(&args, &shell.started()).bad_input()?;
    let mut wake = sim::SimWake {
        inbox: Inbox::open(&shell.rt, WAKE_SIM)?,
        gateway: Doorbell::open(&shell.rt, WAKE_GATEWAY)?,
    };
    let mut bus = AnyBus::open(&args.bus, &shell.rt, sim::BUS_ENDPOINT)?;
    let exit = driver::drive_on_bus(&mut shell, &mut core, &mut wake, &mut bus)?;
    let t = bus.stats();
    if t.kernel_drops > 0 || t.foreign > 0 {
        shell.print(&format!(
            "sim: {} frames dropped by the kernel (receive queue full), {} foreign frames skipped",
            t.kernel_drops, t.foreign
        ));
    }
    shell.finish(&core.status(), &[]);
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit(sim::NAME, run())
}
