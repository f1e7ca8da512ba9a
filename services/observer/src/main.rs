//! `observer`: the high-gain observer on the cycle's sensors, the camera frames and the
//! reference acceleration ([`cores::observer::ObserverCore`]); the estimate of every cycle.

use clap::Parser;
use controllers::Gains;
use cores::Core as _;
use cores::observer::{ObserverConfig, ObserverCore};
use robot_description::Robot;
use runtime::args::SystemArgs;
use runtime::{Doorbell, Inbox, Shell, shell};
use shared_types::{Message, WAKE_CONTROLLER, WAKE_OBSERVER};

#[derive(Debug, Parser)]
#[command(name = "observer", version, about = "The high-gain observer")]
struct Args {
    #[command(flatten)]
    system: SystemArgs,
    /// The gains file (the observer's gains).
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: std::path::PathBuf,
    /// Without a valid camera frame for this long the observer raises an alarm (the
    /// supervisor then safe-stops the system): the estimate would drift.
    #[arg(long, default_value_t = 500)]
    mocap_timeout_ms: u64,
}

fn main() -> anyhow::Result<std::process::ExitCode> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.system.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let mut core = ObserverCore::new(
        ObserverConfig {
            cycle_s: robot.driver.cycle_s,
            has_elbow: robot.elbow.is_some(),
            high_level_every_cycles: u64::from(gains.schedule.high_level_every_cycles),
            mocap_timeout_s: args.mocap_timeout_ms as f64 / 1e3,
            supervision: shell::supervision()?,
        },
        &gains,
    );
    let mut shell = Shell::start("observer", &args.system.prefix)?;
    let inbox = Inbox::open(&shell.rt, WAKE_OBSERVER)?;
    let ring_controller = Doorbell::open(&shell.rt, WAKE_CONTROLLER)?;
    let every = u64::from(gains.schedule.high_level_every_cycles).max(1);
    // the controller runs on every fifth estimate only: it is woken for those
    let exit = shell::serve(&mut shell, &mut core, &inbox, |m| {
        if let Message::JointState(j) = m
            && j.cycle % every == 0
        {
            ring_controller.ring();
        }
    })?;
    shell.finish(&core.status(), &[]);
    Ok(shell::exit_code(&shell, &exit))
}
