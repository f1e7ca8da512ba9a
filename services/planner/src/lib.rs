//! The planner process's command line and how its core is built from it: the process
//! (`main.rs`) and a replay (`anthrob replay`) build the same core from the same arguments.

use clap::Parser;
use cores::journal::Started;
use cores::planner::PlannerCore;
use robot_description::Robot;
use trajectory::Trajectory;

/// The planner's name among the processes.
pub const NAME: &str = "planner";

#[derive(Debug, Parser)]
#[command(name = "planner", version, about = "The trajectory planner")]
pub struct Args {
    #[command(flatten)]
    pub system: runtime::args::SystemArgs,
    /// The trajectory file.
    #[arg(long, default_value = "deploy/trajectories/paper.toml")]
    pub trajectory: std::path::PathBuf,
}

/// The core of these arguments, watching the supervisor it `started` under.
///
/// # Errors
/// The robot or the trajectory file cannot be read (the error names the file and field).
pub fn build(args: &Args, started: &Started) -> Result<PlannerCore, config_file::FileError> {
    let robot = Robot::from_file(&args.system.robot)?;
    let trajectory = Trajectory::from_file(&args.trajectory)?;
    Ok(
        PlannerCore::new(trajectory, robot.elbow.is_some(), robot.driver.cycle_s)
            .supervised(started.supervision),
    )
}
