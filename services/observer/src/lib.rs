//! The observer process's command line and how its core is built from it: the process
//! (`main.rs`) and a replay (`anthrob replay`) build the same core from the same arguments.

use clap::Parser;
use controllers::Gains;
use cores::journal::Started;
use cores::observer::{ObserverConfig, ObserverCore};
use robot_description::{LoadError, Robot};

/// The observer's name among the processes.
pub const NAME: &str = "observer";

#[derive(Debug, Parser)]
#[command(name = "observer", version, about = "The high-gain observer")]
pub struct Args {
    #[command(flatten)]
    pub system: runtime::args::SystemArgs,
    /// The gains file (the observer's gains).
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    pub gains: std::path::PathBuf,
    /// Without a valid camera frame for this long the observer raises an alarm (the
    /// supervisor then safe-stops the system): the estimate would drift.
    #[arg(long, default_value_t = cores::observer::MOCAP_TIMEOUT_MS)]
    pub mocap_timeout_ms: u64,
}

/// Why the observer's core cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum BuildError {
    /// The robot or the gains file.
    #[error(transparent)]
    File(#[from] LoadError),
}

/// The core of these arguments, and the gains' schedule (every how many cycles the high
/// level runs).
///
/// # Errors
/// The robot or the gains file cannot be read.
pub fn build(args: &Args, started: &Started) -> Result<(ObserverCore, u64), BuildError> {
    let robot = Robot::from_file(&args.system.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let every = u64::from(gains.schedule.high_level_every_cycles);
    let core = ObserverCore::new(
        ObserverConfig::new(
            &robot,
            &gains,
            args.mocap_timeout_ms as f64 / 1e3,
            started.supervision,
        ),
        &gains,
    );
    Ok((core, every.max(1)))
}
