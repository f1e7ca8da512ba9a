//! The files the commands find by their names.

use std::path::{Path, PathBuf};

/// A file's name without its extension (`paper` of `deploy/trajectories/paper.toml`).
pub fn stem(p: &Path) -> String {
    p.file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned())
}

/// The model `anthrob learn` makes for a robot file: deploy/models/<its name>.json.
pub fn default_model(robot: &Path) -> PathBuf {
    let name = Some(stem(robot))
        .filter(|s| !s.is_empty())
        .unwrap_or_else(|| "robot".into());
    PathBuf::from("deploy/models").join(format!("{name}.json"))
}
