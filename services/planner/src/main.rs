//! `planner`: publishes the reference of every cycle, on the cycle's sensors
//! ([`cores::planner::PlannerCore`]).

use clap::Parser;
use cores::planner::PlannerCore;
use exit_status::OrBadInput as _;
use robot_description::Robot;
use runtime::args::SystemArgs;
use runtime::{Doorbell, Inbox, Shell, shell};
use shared_types::{WAKE_CONTROLLER, WAKE_OBSERVER, WAKE_PLANNER};
use trajectory::Trajectory;

#[derive(Debug, Parser)]
#[command(name = "planner", version, about = "The trajectory planner")]
struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// The trajectory file.
    #[arg(long, default_value = "deploy/trajectories/paper.toml")]
    trajectory: std::path::PathBuf,
}

fn run() -> anyhow::Result<std::process::ExitCode> {
    let args: Args = exit_status::parse();
    let robot = Robot::from_file(&args.system.robot).bad_input()?;
    let trajectory = Trajectory::from_file(&args.trajectory).bad_input()?;
    let mut core = PlannerCore::new(trajectory, robot.elbow.is_some(), robot.driver.cycle_s)
        .supervised(shell::supervision().bad_input()?);
    let mut shell = Shell::start("planner", &args.system.prefix)
        .map_err(runtime::shell::StartError::into_exit)?;
    let inbox = Inbox::open(&shell.rt, WAKE_PLANNER)?;
    // the observer and the controller need the reference of the cycle
    let ring_observer = Doorbell::open(&shell.rt, WAKE_OBSERVER)?;
    let ring_controller = Doorbell::open(&shell.rt, WAKE_CONTROLLER)?;
    let exit = runtime::driver::serve(&mut shell, &mut core, &inbox, |_| {
        ring_observer.ring();
        ring_controller.ring();
    })?;
    shell.finish(&cores::Core::status(&core), &[]);
    Ok(shell::exit_code(&shell, &exit))
}

fn main() -> std::process::ExitCode {
    exit_status::exit("planner", run())
}
