//! The muscle node's command line and how its core is built from it: the process
//! (`main.rs`) and a replay (`anthrob replay`) build the same core from the same arguments.

use clap::Parser;
use controllers::{ControllerKind, Gains};
use cores::e2e::E2eConfig;
use cores::journal::Started;
use cores::muscle_node::{MuscleNodeConfig, MuscleNodeCore};
use robot_description::{LoadError, Robot};
use runtime::args::{ModeArg, SystemArgs, WakeArg};

pub mod wake;

/// The name of the node of muscle `i` among the processes.
#[must_use]
pub fn name(i: usize) -> String {
    format!("{NAME_PREFIX}{i}")
}

/// What every muscle node's name starts with.
pub const NAME_PREFIX: &str = "muscle-node-";

#[derive(Debug, Parser)]
#[command(
    name = "muscle-node",
    version,
    about = "One muscle's low-level controller"
)]
pub struct Args {
    #[command(flatten)]
    pub system: SystemArgs,
    /// The gains file.
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    pub gains: std::path::PathBuf,
    /// Which muscle (index in the robot file).
    #[arg(long)]
    pub muscle: usize,
    /// The controller the system runs (CFC uses its force controller, the others DSC's).
    #[arg(long, default_value = "ad-jfmf", value_parser = runtime::args::controller)]
    pub controller: ControllerKind,
    /// lockstep: wait for the references each cycle needs; realtime: use the newest that has
    /// arrived (a late high level is then counted, never waited for).
    #[arg(long, value_enum, default_value = "lockstep")]
    pub mode: ModeArg,
    /// Real time: references older than this are not tracked; the muscle goes to its
    /// pretension and the node raises an alarm (the supervisor then safe-stops the system).
    /// It covers a restart of the high level (the goal: within 500 ms).
    #[arg(long, default_value_t = cores::muscle_node::REFERENCE_TIMEOUT_MS)]
    pub reference_timeout_ms: u64,
    /// Real time: the supervision of its sensor samples over a window (lost and rejected ones
    /// are errors); beyond `max_errors` an alarm, until the window holds at most
    /// `recover_max_errors` (the deployment's `[supervision] sensors`).
    #[arg(long, default_value_t = E2eConfig::SENSORS)]
    pub sensor_supervision: E2eConfig,
    /// How this node and the gateway wake each other: futex (the system's cycle latch) or
    /// event (iceoryx2 events); the gateway must use the same.
    #[arg(long, value_enum, default_value = "futex")]
    pub wake: WakeArg,
}

/// Why a muscle node's core cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The robot or the gains file.
    #[error(transparent)]
    File(#[from] LoadError),
    #[error("--muscle {muscle}: the robot `{robot}` has muscles 0 to {last}")]
    NoSuchMuscle {
        muscle: usize,
        robot: String,
        last: usize,
    },
}

/// The core of these arguments, and the robot's muscle count.
///
/// # Errors
/// A file cannot be read, or the robot has no such muscle.
pub fn build(args: &Args, started: &Started) -> Result<(MuscleNodeCore, usize), BuildError> {
    let robot = Robot::from_file(&args.system.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let count = robot.muscle_count();
    if args.muscle >= count {
        return Err(BuildError::NoSuchMuscle {
            muscle: args.muscle,
            robot: robot.name.clone(),
            last: count.saturating_sub(1),
        });
    }
    let mut config = MuscleNodeConfig::new(
        &robot,
        &gains,
        args.muscle,
        args.mode.into(),
        args.reference_timeout_ms,
    );
    config.supervision = started.supervision;
    config.guard.sensors = args.sensor_supervision;
    Ok((
        MuscleNodeCore::new(config, &robot, &gains, args.controller),
        count,
    ))
}
