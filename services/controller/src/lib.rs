//! The controller process's command line and how its core is built from it: the process
//! (`main.rs`) and a replay (`anthrob replay`) build the same core from the same arguments.

use clap::Parser;
use controllers::{ControllerError, ControllerKind, Gains, HighLevel};
use cores::controller::{ControllerConfig, ControllerCore};
use cores::journal::Started;
use muscle_model::{ModelError, MuscleModel};
use robot_description::{LoadError, Robot};

/// The controller's name among the processes.
pub const NAME: &str = "controller";

#[derive(Debug, Parser)]
#[command(name = "controller", version, about = "The high-level controller")]
pub struct Args {
    #[command(flatten)]
    pub system: runtime::args::SystemArgs,
    /// The gains file.
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    pub gains: std::path::PathBuf,
    /// The learned muscle model (`anthrob learn`).
    #[arg(long, default_value = "deploy/models/anthrob.json")]
    pub model: std::path::PathBuf,
    /// The controller: cfc, dsc, ad-jf, ad-mf or ad-jfmf.
    #[arg(long, default_value = "ad-jfmf", value_parser = runtime::args::controller)]
    pub controller: ControllerKind,
}

/// Why the controller's core cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The robot or the gains file.
    #[error(transparent)]
    File(#[from] LoadError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(transparent)]
    Controller(#[from] ControllerError),
}

/// The core of these arguments, made at the process's start.
///
/// # Errors
/// A file cannot be read, or the model is not the robot's.
pub fn build(args: &Args, started: &Started) -> Result<ControllerCore, BuildError> {
    let robot = Robot::from_file(&args.system.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let model = MuscleModel::load(&args.model)?;
    let high = HighLevel::new(args.controller, &robot, model, &gains)?;
    let mut config = ControllerConfig::new(
        robot.muscle_count(),
        gains.schedule.high_level_every_cycles,
        robot.driver.cycle_s,
        started.pid,
    );
    config.supervision = started.supervision;
    config.max_joint_error_rad = gains.safety.max_joint_error_rad;
    Ok(ControllerCore::new(high, config, started.time_ns))
}
