//! The bus's key on disk: made for each run by the supervisor (owner-only, in the run's
//! folder) and read by the gateway and the simulated drivers (`--bus-key FILE`). A file of 64
//! hexadecimal digits; one open to others, or another user's, is refused, naming it.

use std::io::{Read as _, Write as _};
use std::os::unix::fs::{MetadataExt as _, OpenOptionsExt as _};
use std::path::{Path, PathBuf};

use can_codec::{BUS_KEY_BYTES, BusKeyError, BusSecret};

pub use cores::supervisor::deployment::BUS_KEY_FILE as FILE_NAME;

/// Why a bus key file cannot be had.
#[derive(Debug, thiserror::Error)]
pub enum BusKeyFileError {
    #[error("bus key `{path}`: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(
        "bus key `{path}` is open to others (mode {mode:03o}): a key must be its owner's only (chmod 600)"
    )]
    Open { path: PathBuf, mode: u32 },
    #[error("bus key `{path}` belongs to uid {owner}, not to this user (uid {uid})")]
    Foreign { path: PathBuf, owner: u32, uid: u32 },
    #[error("bus key `{path}`: {error}")]
    Text { path: PathBuf, error: BusKeyError },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> BusKeyFileError + '_ {
    move |source| BusKeyFileError::Io {
        path: path.to_owned(),
        source,
    }
}

/// The key in `path`: the user's own file, open to nobody else, of 64 hexadecimal digits.
///
/// # Errors
/// It cannot be read, is open to others or another user's, or is no key.
pub fn read(path: &Path) -> Result<BusSecret, BusKeyFileError> {
    let file = std::fs::File::open(path).map_err(io(path))?;
    let meta = file.metadata().map_err(io(path))?;
    let uid = nix::unistd::geteuid().as_raw();
    if meta.uid() != uid {
        return Err(BusKeyFileError::Foreign {
            path: path.to_owned(),
            owner: meta.uid(),
            uid,
        });
    }
    let mode = meta.mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(BusKeyFileError::Open {
            path: path.to_owned(),
            mode,
        });
    }
    // a key and a line end; anything longer is no key, and is not read whole
    let mut text = String::new();
    file.take(4 * BUS_KEY_BYTES as u64)
        .read_to_string(&mut text)
        .map_err(io(path))?;
    BusSecret::from_hex(&text).map_err(|error| BusKeyFileError::Text {
        path: path.to_owned(),
        error,
    })
}

/// A new key from the kernel's random source, written to `path` (made here, owner-only; an
/// existing file is not overwritten).
///
/// # Errors
/// The random source or the file cannot be had.
pub fn make(path: &Path) -> Result<BusSecret, BusKeyFileError> {
    let mut bytes = [0; BUS_KEY_BYTES];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut r| r.read_exact(&mut bytes))
        .map_err(io(Path::new("/dev/urandom")))?;
    let secret = BusSecret(bytes);
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(io(path))?;
    writeln!(file, "{}", secret.to_hex()).map_err(io(path))?;
    file.sync_all().map_err(io(path))?;
    Ok(secret)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt as _;

    #[test]
    fn a_made_key_reads_back_and_bad_files_are_refused_naming_them() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join(FILE_NAME);
        let made = make(&path).unwrap();
        assert_ne!(made, BusSecret::PUBLIC);
        assert_eq!(read(&path).unwrap(), made);
        assert_eq!(
            std::fs::metadata(&path).unwrap().permissions().mode() & 0o777,
            0o600
        );
        // never overwritten
        assert!(matches!(make(&path), Err(BusKeyFileError::Io { .. })));
        // two runs, two keys
        assert_ne!(make(&dir.path().join("other.key")).unwrap(), made);
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o640)).unwrap();
        let e = read(&path).unwrap_err();
        assert!(
            matches!(e, BusKeyFileError::Open { mode: 0o640, .. }),
            "{e}"
        );
        assert!(e.to_string().contains(&path.display().to_string()));
        let bad = dir.path().join("bad.key");
        for (text, says) in [
            ("abc\n", "not 3 characters"),
            (&"0".repeat(1000) as &str, "64 hexadecimal digits"),
            (&format!("{}x", "0".repeat(63)), "character 64"),
        ] {
            std::fs::write(&bad, text).unwrap();
            std::fs::set_permissions(&bad, std::fs::Permissions::from_mode(0o600)).unwrap();
            let e = read(&bad).unwrap_err().to_string();
            assert!(e.contains(says) && e.contains("bad.key"), "{e}");
        }
        assert!(matches!(
            read(&dir.path().join("none")),
            Err(BusKeyFileError::Io { .. })
        ));
    }
}
