//! `can-gateway`: owns the 1 kHz cycle ([`cores::gateway::GatewayCore`]), under the one
//! driver with its bus, woken as its phase says ([`can_gateway::GatewayWake`]).

use can_bus::AnyBus;
use cores::{Core as _, Mode};
use exit_status::OrBadInput as _;
use runtime::{CycleLatch, Shell, driver, shell};

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: can_gateway::Args = exit_status::parse();
    let mut shell = Shell::start(can_gateway::NAME, &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let started = shell.started();
    let mut core = can_gateway::build(&args, &started).bad_input()?;
    let latch = CycleLatch::for_process(&args.system.prefix, started.supervision.is_some())?;
    let mut wake = can_gateway::GatewayWake::open(&shell.rt, latch, &args)?;
    let mut bus = AnyBus::open(&args.bus, &shell.rt, can_gateway::BUS_ENDPOINT)?;
    let exit = driver::drive_on_bus(&mut shell, &mut core, &mut wake, &mut bus)?;
    if Mode::from(args.mode) == Mode::Realtime {
        let line =
            can_gateway::realtime_summary(&core, shell.beacon.latency(), shell.beacon.jitter());
        shell.print(&line);
    }
    // the journal's last batch taken by recorders while its publisher is still there
    shell.flush_journal();
    std::thread::sleep(can_gateway::END_LINGER);
    shell.finish(&core.status(), &core.summary());
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit(can_gateway::NAME, run())
}
