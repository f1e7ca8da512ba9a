//! The robot description: what the Anthrob (or a user's own musculoskeletal arm) is.
//!
//! A robot file is TOML (`deploy/robots/anthrob.toml`). [`Robot::from_file`] and
//! [`Robot::from_toml_str`] parse it, check every value, and return a [`Robot`] or a
//! [`LoadError`] that names the file, the field and what was expected. Nothing panics on input.
//!
//! Frames (all right-handed, metres): the scapula frame is fixed with x anterior, y lateral
//! and z up, its origin at the centre of the shoulder. The humerus frame coincides with it at
//! rest; the humerus points along -z. The forearm frame sits at the elbow and, at zero elbow
//! angle, is parallel to the humerus frame.
//!
//! The description is the *nominal* robot, the one the controllers model. The optional
//! `[true_plant]` section says how the simulated robot differs from it; only the simulation
//! applies it ([`Robot::true_plant`]).

mod model;
pub mod schema;
mod validate;

use std::path::Path;

pub use model::*;
pub use validate::Invalid;

/// Most muscles a robot may have (`shared_types::MAX_MUSCLES`).
pub use shared_types::MAX_MUSCLES;

/// Why a robot file could not be loaded.
pub type LoadError = config_file::FileError;

impl Robot {
    /// Reads and validates a robot file.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Robot, LoadError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| LoadError::Read {
            file: path.to_owned(),
            error: source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates robot TOML; `file` is only used to name the source in errors.
    pub fn from_toml_str(text: &str, file: impl AsRef<Path>) -> Result<Robot, LoadError> {
        let raw: schema::RobotFile = config_file::parse(text, &file)?;
        validate::robot(&raw)
            .map_err(|Invalid { field, reason }| LoadError::invalid(&file, field, reason))
    }
}
