//! Reading the project's TOML files (robots, trajectories, gains, deployments): one error type
//! that always names the file, and the field and reason where a value is wrong.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;

/// Why a configuration file could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("{file}: cannot read: {error}{}", from_where(file, error))]
    Read {
        file: PathBuf,
        error: std::io::Error,
    },
    /// Not TOML, or a key or type the schema does not have (toml names line, column and key).
    #[error("{file}: {message}")]
    Parse { file: PathBuf, message: String },
    #[error("{file}: field `{field}`: {reason}")]
    Invalid {
        file: PathBuf,
        field: String,
        reason: String,
    },
    /// A value given on the command line in place of the file's (`--robot FILE`): the flag is
    /// what is wrong, not the file it overrides.
    #[error("{flag}: {reason}")]
    Flag { flag: String, reason: String },
}

/// For a relative path that is not there: where it was looked for (a binary started away from
/// the repository finds none of its default files).
fn from_where(file: &Path, error: &std::io::Error) -> String {
    if file.is_relative() && error.kind() == std::io::ErrorKind::NotFound {
        std::env::current_dir().map_or_else(
            |_| String::new(),
            |d| format!(" (looked for from {})", d.display()),
        )
    } else {
        String::new()
    }
}

impl FileError {
    /// The offending field, where the error is about one.
    #[must_use]
    pub fn field(&self) -> Option<&str> {
        match self {
            FileError::Invalid { field, .. } => Some(field),
            _ => None,
        }
    }

    /// An invalid field of `file`.
    pub fn invalid(
        file: impl AsRef<Path>,
        field: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        FileError::Invalid {
            file: file.as_ref().to_owned(),
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// The text of a file.
pub fn read(path: impl AsRef<Path>) -> Result<String, FileError> {
    let path = path.as_ref();
    std::fs::read_to_string(path).map_err(|source| FileError::Read {
        file: path.to_owned(),
        error: source,
    })
}

/// TOML text parsed into `T`; `file` names the source in errors.
pub fn parse<T: DeserializeOwned>(text: &str, file: impl AsRef<Path>) -> Result<T, FileError> {
    toml::from_str(text).map_err(|e| FileError::Parse {
        file: file.as_ref().to_owned(),
        message: e.to_string().trim_end().to_owned(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    struct T {
        #[allow(dead_code, reason = "only parsed")]
        a: f64,
    }

    #[test]
    fn errors_name_the_file() {
        assert!(
            read("/nonexistent/x.toml")
                .unwrap_err()
                .to_string()
                .starts_with("/nonexistent/x.toml: cannot read")
        );
        let e = parse::<T>("b = 1", "f.toml").unwrap_err();
        assert!(
            e.to_string().starts_with("f.toml: ") && e.to_string().contains("unknown field `b`"),
            "{e}"
        );
        assert_eq!(
            FileError::invalid("f.toml", "a", "negative").field(),
            Some("a")
        );
    }
}
