//! `can-gateway`: owns the 1 kHz cycle. Lockstep mode: each cycle waits for every sensor
//! frame and every muscle command, so a run computes the same numbers whatever the machine's
//! load.

use std::time::Duration;

use anyhow::{Context, bail};
use can_bus::{CanTransport, EmulatedBus};
use can_gateway::{GatewayConfig, GatewayCore};
use clap::Parser;
use robot_description::Robot;
use runtime::{Runtime, Wake};
use shared_types::{Heartbeat, MuscleCommand, MuscleSensors, spec};

#[derive(Debug, Parser)]
#[command(
    name = "can-gateway",
    about = "The CAN gateway: SYNC, sensors to MuscleSensors, commands to the bus"
)]
struct Args {
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: std::path::PathBuf,
    /// Cycles to run (then exit).
    #[arg(long)]
    cycles: u64,
}

const BUS_ENDPOINT: u32 = 1;

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.robot)?;
    let rt = Runtime::new("can-gateway", &args.prefix)?;
    let wake = Wake::new(&rt)?;
    let mut bus = EmulatedBus::join(&rt, BUS_ENDPOINT)?;
    let sensors = rt.publisher::<MuscleSensors>(spec("muscle_sensors").context("spec")?)?;
    let commands = rt.subscriber::<MuscleCommand>(spec("muscle_commands").context("spec")?)?;
    let mut core = GatewayCore::new(GatewayConfig {
        muscle_count: robot.muscle_count(),
        has_elbow: robot.elbow.is_some(),
        encoder_step_rad: sim::DriverBoards::encoder_step_of(&robot),
        hold_cycles: 3,
    });
    // lockstep: start when every process of the system has its ports up (its first heartbeat)
    let beats = rt.subscriber::<Heartbeat>(spec("heartbeat").context("spec")?)?;
    let mut expected: Vec<String> = ["sim", "planner", "observer", "controller"]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
    expected.extend((0..robot.muscle_count()).map(|i| format!("muscle-node-{i}")));
    let started = std::time::Instant::now();
    while !expected.is_empty() {
        if !rt.keep_running() {
            return Ok(());
        }
        if started.elapsed() > Duration::from_mins(1) {
            bail!("no heartbeat within 60 s from: {}", expected.join(", "));
        }
        while let Some(b) = beats.receive()? {
            expected.retain(|n| n != b.name());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    for k in 0..args.cycles {
        bus.send(&core.begin_cycle(k))?;
        wake.notify();
        while !core.sensors_complete() {
            if !rt.keep_running() {
                return Ok(());
            }
            wake.wait(Duration::from_millis(1));
            while let Some(f) = bus.receive()? {
                core.on_bus_frame(&f);
            }
        }
        sensors.send_copy(*core.sensors())?;
        wake.notify();
        while !core.commands_complete() {
            if !rt.keep_running() {
                return Ok(());
            }
            wake.wait(Duration::from_millis(1));
            while let Some(c) = commands.receive()? {
                core.on_command(&c);
            }
        }
        bus.send(&core.command_frame())?;
        wake.notify();
    }
    // the last command frame must reach the sim before the system is stopped
    std::thread::sleep(Duration::from_millis(50));
    let s = core.stats();
    println!(
        "gateway: {} cycles, {} missing commands, {} rejected frames",
        s.cycles,
        s.missing_commands,
        core.bus_counters().rejected()
    );
    Ok(())
}
