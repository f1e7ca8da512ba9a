//! The command-line arguments every process shell shares, and the typed values of the
//! others (`--mode`, `--controller`, `--wake`): a wrong value is refused by the parser with
//! the values it takes.

use std::path::PathBuf;

use shared_types::ControllerKind;

/// `--prefix` and `--robot`: which system, which robot.
#[derive(Debug, Clone, clap::Args)]
pub struct SystemArgs {
    /// System prefix (every process of one system uses the same; the default is the user's:
    /// `anthrob` for root, `anthrob-<uid>` for anyone else).
    #[arg(long, default_value_t = crate::user::default_prefix(), value_parser = prefix)]
    pub prefix: String,
    /// Robot description.
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    pub robot: PathBuf,
}

/// `--bus-key`: the two ends of the bus (the gateway, the drivers).
#[derive(Debug, Clone, clap::Args)]
pub struct BusKeyArgs {
    /// The bus's key: a file of 64 hexadecimal digits, its owner's only (the supervisor makes
    /// one for each run, `OUT/run-files/bus.key`). Every frame is sealed under it and only
    /// frames sealed under it are taken. Without it, the public key, which authenticates
    /// nothing.
    #[arg(long, value_name = "FILE")]
    pub bus_key: Option<PathBuf>,
}

impl BusKeyArgs {
    /// The key the file names, or the public one.
    ///
    /// # Errors
    /// The file is not a key of this user's only ([`crate::bus_key::read`]).
    pub fn secret(&self) -> Result<can_codec::BusSecret, crate::bus_key::BusKeyFileError> {
        self.bus_key
            .as_deref()
            .map_or(Ok(can_codec::BusSecret::PUBLIC), crate::bus_key::read)
    }
}

/// `--mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ModeArg {
    /// Each cycle waits for every input (reproducible whatever the load).
    Lockstep,
    /// The wall clock at 1 kHz with deadlines; late inputs are counted, never waited for.
    Realtime,
}

impl From<ModeArg> for cores::Mode {
    fn from(m: ModeArg) -> Self {
        match m {
            ModeArg::Lockstep => Self::Lockstep,
            ModeArg::Realtime => Self::Realtime,
        }
    }
}

/// `--wake`: how the 1 kHz path wakes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WakeArg {
    /// The system's cycle latch (futexes): one wake-up for all nodes, one from the last node.
    Futex,
    /// iceoryx2 events: a notification per listener (for comparison).
    Event,
}

/// `--prefix`: 1 to 32 letters, digits, `_` or `-` (it names the system's shared memory).
///
/// # Errors
/// Any other text, with the rule.
pub fn prefix(s: &str) -> Result<String, String> {
    if shared_types::valid_prefix(s) {
        Ok(s.to_owned())
    } else {
        Err("1 to 32 letters, digits, `_` or `-`".to_owned())
    }
}

/// `--controller`: one of the controllers' names.
pub fn controller(s: &str) -> Result<ControllerKind, String> {
    ControllerKind::from_name(s).map_err(|e| e.to_string())
}
