//! The sim process's command line, how its core is built from it, and how it is woken: the
//! process (`main.rs`) and a replay (`anthrob replay`) build the same core from the same
//! arguments.

use std::time::Duration;

use can_bus::BusChoice;
use clap::Parser;
use cores::journal::Started;
use cores::sim::{SimConfig, SimCore};
use cores::{Mode, Nanos};
use robot_description::{LoadError, Robot};
use runtime::args::{ModeArg, SystemArgs};
use runtime::driver::Wake;
use runtime::{Doorbell, Inbox};

/// The sim's name among the processes.
pub const NAME: &str = "sim";

/// Endpoint number of the driver boards on the emulated bus.
pub const BUS_ENDPOINT: u32 = 2;

#[derive(Debug, Parser)]
#[command(
    name = "sim",
    version,
    about = "The simulated Anthrob behind the CAN bus"
)]
pub struct Args {
    /// The system's prefix and the robot description (the simulation applies its
    /// [true_plant] section).
    #[command(flatten)]
    pub system: SystemArgs,
    /// The CAN bus: `emulated` (over iceoryx2, no kernel CAN needed) or `socketcan:IFACE`
    /// (a kernel CAN FD interface: a real adapter such as can0, or vcan0).
    #[arg(long, default_value = "emulated")]
    pub bus: BusChoice,
    /// lockstep: the robot advances one step per command frame (reproducible); realtime: also
    /// on the drivers' own clock when command frames stop (1.5 ms after the last step, then
    /// every 1 ms), so that their watchdogs cut the voltage when the gateway is gone.
    #[arg(long, value_enum, default_value = "lockstep")]
    pub mode: ModeArg,
    #[command(flatten)]
    pub key: runtime::args::BusKeyArgs,
}

/// Why the sim's core cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    #[error(transparent)]
    File(#[from] LoadError),
    #[error(transparent)]
    BusKey(#[from] runtime::bus_key::BusKeyFileError),
    /// The robot file's true plant is no plant.
    #[error("{file}: {error}")]
    Plant {
        file: String,
        error: plant::PlantError,
    },
}

/// The core of these arguments, started as `started` says (its supervision).
///
/// # Errors
/// The robot file cannot be read, or its true plant cannot be built.
pub fn build(args: &Args, started: &Started) -> Result<SimCore, BuildError> {
    let description = Robot::from_file(&args.system.robot)?;
    let robot = description.true_plant();
    let mode: Mode = args.mode.into();
    // the ground truth goes out on `truth` every cycle (recorders, the fault suite, tests)
    let mut config = SimConfig::new(mode == Mode::Realtime);
    config.supervision = started.supervision;
    config.bus_secret = args.key.secret()?;
    SimCore::new(&robot, config).map_err(|error| BuildError::Plant {
        file: args.system.robot.display().to_string(),
        error,
    })
}

/// The sim's wake: its inbox (the gateway rings it after its frames), a precise wait for the
/// drivers' own step (their watchdog counts it), and a ring for the gateway after the sensor
/// frames.
#[derive(Debug)]
pub struct SimWake {
    pub inbox: Inbox,
    pub gateway: Doorbell,
}

impl<C: ?Sized> Wake<C> for SimWake {
    /// It looks at the bus every millisecond even unrung: a kernel CAN bus rings no inbox.
    fn idle(&self) -> Duration {
        Duration::from_millis(1)
    }

    fn wait(&mut self, _core: &C, until: Nanos, deadline: bool) {
        self.inbox.wait_until(until, deadline);
    }

    fn sent_frames(&mut self) {
        self.gateway.ring();
    }
}
