//! `controller`: the high level (200 Hz: every 5th cycle) on the observer's estimate and the
//! planner's reference ([`cores::controller::ControllerCore`]); its muscle references are
//! active from the next cycle.

use clap::Parser;
use controllers::{ControllerKind, Gains, HighLevel};
use cores::Core as _;
use cores::controller::{ControllerConfig, ControllerCore};
use muscle_model::MuscleModel;
use robot_description::Robot;
use runtime::args::SystemArgs;
use runtime::{CycleLatch, Doorbell, Inbox, Shell, monotonic_ns, shell};
use shared_types::{Message, WAKE_CONTROLLER, WAKE_MUSCLES};

#[derive(Debug, Parser)]
#[command(name = "controller", version, about = "The high-level controller")]
struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// The gains file.
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: std::path::PathBuf,
    /// The learned muscle model (`anthrob learn`).
    #[arg(long, default_value = "deploy/models/anthrob.json")]
    model: std::path::PathBuf,
    /// The controller: cfc, dsc, ad-jf, ad-mf or ad-jfmf.
    #[arg(long, default_value = "ad-jfmf", value_parser = runtime::args::controller)]
    controller: ControllerKind,
}

fn main() -> anyhow::Result<std::process::ExitCode> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.system.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let model = MuscleModel::load(&args.model)?;
    let high = HighLevel::new(args.controller, &robot, model, &gains)?;
    let mut shell = Shell::start("controller", &args.system.prefix)?;
    let mut config = ControllerConfig::new(
        robot.muscle_count(),
        gains.schedule.high_level_every_cycles,
        robot.driver.cycle_s,
        std::process::id(),
    );
    config.supervision = shell::supervision()?;
    config.max_joint_error_rad = gains.safety.max_joint_error_rad;
    let mut core = ControllerCore::new(high, config, monotonic_ns());
    let inbox = Inbox::open(&shell.rt, WAKE_CONTROLLER)?;
    // the muscle nodes wait on one of the two (their --wake); a ring nobody waits for costs a
    // syscall and wakes nobody
    let ring_muscles = Doorbell::open(&shell.rt, WAKE_MUSCLES)?;
    let latch = CycleLatch::for_process(
        &args.system.prefix,
        runtime::shell::supervision()?.is_some(),
    )?;
    let exit = shell::serve(&mut shell, &mut core, &inbox, |m| {
        if let Message::MuscleReferences(_) = m {
            ring_muscles.ring();
            latch.ring_muscles_if_wanted();
        }
    })?;
    shell.finish(&core.status(), &[]);
    Ok(shell::exit_code(&shell, &exit))
}
