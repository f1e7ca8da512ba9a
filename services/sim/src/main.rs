//! `sim`: the simulated Anthrob as a process ([`cores::sim::SimCore`]). Its driver boards sit
//! on the CAN bus (the emulated bus over iceoryx2 by default); its camera system publishes the
//! shoulder's motion capture frames over iceoryx2.

use std::time::Duration;

use anyhow::Context;
use can_bus::{AnyBus, BusChoice, CanTransport};
use clap::Parser;
use cores::sim::{SimConfig, SimCore};
use cores::{Core as _, Exit, Mode, Output};
use exit_status::OrBadInput as _;
use robot_description::Robot;
use runtime::args::{ModeArg, SystemArgs};
use runtime::{Doorbell, Inbox, Shell, monotonic_ns, shell};
use shared_types::{
    DRIVER_STATUS, FAULTS, MOCAP, Message, SUPERVISOR_STATUS, TRUTH, WAKE_GATEWAY, WAKE_SIM,
};

#[derive(Debug, Parser)]
#[command(
    name = "sim",
    version,
    about = "The simulated Anthrob behind the CAN bus"
)]
struct Args {
    /// The system's prefix and the robot description (the simulation applies its
    /// [true_plant] section).
    #[command(flatten)]
    system: SystemArgs,
    /// The CAN bus: `emulated` (over iceoryx2, no kernel CAN needed) or `socketcan:IFACE`
    /// (a kernel CAN FD interface: a real adapter such as can0, or vcan0).
    #[arg(long, default_value = "emulated")]
    bus: BusChoice,
    /// lockstep: the robot advances one step per command frame (reproducible); realtime: also
    /// on the drivers' own clock when command frames stop (1.5 ms after the last step, then
    /// every 1 ms), so that their watchdogs cut the voltage when the gateway is gone.
    #[arg(long, value_enum, default_value = "lockstep")]
    mode: ModeArg,
}

/// Endpoint number of the driver boards on the emulated bus.
const BUS_ENDPOINT: u32 = 2;

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: Args = exit_status::parse();
    let description = Robot::from_file(&args.system.robot).bad_input()?;
    let robot = description.true_plant();
    let mode: Mode = args.mode.into();
    // the ground truth goes out on `truth` every cycle (recorders, the fault suite, tests)
    let mut config = SimConfig::new(mode == Mode::Realtime);
    config.supervision = shell::supervision().bad_input()?;
    let mut core = SimCore::new(&robot, config)
        .with_context(|| args.system.robot.display().to_string())
        .bad_input()?;
    let mut shell =
        Shell::start("sim", &args.system.prefix).map_err(runtime::shell::StartError::into_exit)?;
    let wake = Inbox::open(&shell.rt, WAKE_SIM)?;
    let ring_gateway = Doorbell::open(&shell.rt, WAKE_GATEWAY)?;
    let mut bus = AnyBus::open(&args.bus, &shell.rt, BUS_ENDPOINT)?;
    let mocap = shell.rt.publisher(MOCAP)?;
    let faults = shell.rt.subscriber(FAULTS)?;
    let supervisor = shell.rt.subscriber(SUPERVISOR_STATUS)?;
    let driver_status = shell.rt.publisher(DRIVER_STATUS)?;
    let truth = shell.rt.publisher(TRUTH)?;
    let exit = 'run: loop {
        if !shell.keep_running() {
            break Exit::Done;
        }
        // the drivers' own step is a deadline (their watchdog counts it): a precise wait
        let now = monotonic_ns();
        match core.poll_timeout() {
            Some(due) => {
                wake.wait_precise(Duration::from_nanos(due.saturating_sub(now).min(1_000_000)))
            }
            None => wake.wait(Duration::from_millis(1)),
        };
        let woke = monotonic_ns();
        if shell.supervisor_died() {
            core.handle_supervisor_gone(woke);
        }
        while let Some(r) = faults.receive()? {
            core.handle_fault(&r, woke);
        }
        while let Some(st) = supervisor.receive()? {
            core.handle_supervisor_status(&st, woke);
        }
        // a wake-up takes what the bus holds, at most a few cycles' frames
        for _ in 0..256 {
            match bus.receive() {
                Ok(Some(f)) => core.handle_frame(&f, woke),
                Ok(None) => break,
                Err(e) => {
                    core.handle_receive_error(&e.to_string(), woke);
                    break;
                }
            }
        }
        if core.poll_timeout().is_some_and(|t| t <= woke) {
            core.handle_timeout(woke);
        }
        let mut sent = false;
        while let Some(o) = core.poll_output() {
            match o {
                Output::Send(f) => {
                    if let Err(e) = bus.send(&f) {
                        core.handle_send_error(&f, &e.to_string(), monotonic_ns());
                    }
                    sent = true;
                }
                Output::Publish(Message::Mocap(m)) => {
                    mocap.send_copy(m)?;
                }
                Output::Publish(Message::DriverStatus(d)) => {
                    driver_status.send_copy(d)?;
                }
                Output::Publish(Message::Truth(t)) => {
                    truth.send_copy(*t)?;
                }
                Output::Log(l) => shell.say(&l),
                Output::Exit(e) => break 'run e,
                _ => {}
            }
        }
        if sent {
            ring_gateway.ring();
            shell.beacon.record_latency(monotonic_ns() - woke);
        }
        shell.beacon.tick(&core.status());
    };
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
    exit_status::exit("sim", run())
}
