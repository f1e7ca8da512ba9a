//! The user a system belongs to. Each user's systems live apart by default: the default
//! prefix carries the user (`anthrob` for root, `anthrob-<uid>` for anyone else, so their
//! files in /dev/shm and their claims never meet), and iceoryx2's folder of node and service
//! files is the user's own (`/tmp/anthrob-iceoryx2-<uid>`, made owner-only). What of another
//! user's stands in the way (a folder, a latch, a claim) is refused naming its owner, never
//! misread as a system that is starting.

use std::os::unix::fs::{MetadataExt as _, PermissionsExt as _};
use std::path::{Path, PathBuf};

/// The user running (the effective uid, which files and sockets are checked against).
#[must_use]
pub fn uid() -> u32 {
    nix::unistd::geteuid().as_raw()
}

/// A user as people read it: `alice (uid 1001)`, or `uid 1001` where the name is unknown.
#[must_use]
pub fn describe(uid: u32) -> String {
    match nix::unistd::User::from_uid(nix::unistd::Uid::from_raw(uid)) {
        Ok(Some(u)) => format!("{} (uid {uid})", u.name),
        _ => format!("uid {uid}"),
    }
}

/// The system prefix a process takes without `--prefix`: `anthrob` for root, `anthrob-<uid>`
/// for any other user.
#[must_use]
pub fn default_prefix() -> String {
    default_prefix_of(uid())
}

fn default_prefix_of(uid: u32) -> String {
    if uid == 0 {
        "anthrob".to_owned()
    } else {
        format!("anthrob-{uid}")
    }
}

/// iceoryx2's folder of node and service files for the user running.
#[must_use]
pub fn iceoryx2_root() -> PathBuf {
    PathBuf::from(format!("/tmp/anthrob-iceoryx2-{}/", uid()))
}

/// Something of another user's in the way.
#[derive(Debug, thiserror::Error)]
pub enum ForeignError {
    #[error(
        "{what} `{path}` belongs to {owner}, not to {you}: another user's, refused (remove it, or ask its owner to)"
    )]
    Owner {
        what: &'static str,
        path: String,
        owner: String,
        you: String,
    },
    #[error(
        "{what} `{path}` has mode {mode:o}: other users may read or write it, refused (`chmod 700 {path}`)"
    )]
    Exposed {
        what: &'static str,
        path: String,
        mode: u32,
    },
    #[error("{what} `{path}` is not a folder (a link, or a file), refused")]
    NotAFolder { what: &'static str, path: String },
    #[error("{what} `{path}`: {error}")]
    Io {
        what: &'static str,
        path: String,
        error: std::io::Error,
    },
}

/// Makes sure the folder at `path` is the user's own, owner-only: made (mode 700) where it is
/// missing; refused, naming its owner, where another user's is there (made first, or made
/// between the look and the make), or where it is open to others.
///
/// # Errors
/// As said, or the system's refusal to make it.
pub fn own_folder(what: &'static str, path: &Path) -> Result<(), ForeignError> {
    let shown = path.display().to_string();
    let io = |error| ForeignError::Io {
        what,
        path: shown.clone(),
        error,
    };
    match std::fs::symlink_metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            use std::os::unix::fs::DirBuilderExt as _;
            match std::fs::DirBuilder::new().mode(0o700).create(path) {
                Ok(()) => {}
                // another process (of this user, or another's) made it first: look at it
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
                Err(e) => return Err(io(e)),
            }
        }
        Err(e) => return Err(io(e)),
        Ok(_) => {}
    }
    let m = std::fs::symlink_metadata(path).map_err(io)?;
    check_folder(what, &shown, m.is_dir(), m.uid(), m.permissions().mode())
}

/// The rule of [`own_folder`] on what a look at the folder found.
fn check_folder(
    what: &'static str,
    path: &str,
    is_dir: bool,
    owner: u32,
    mode: u32,
) -> Result<(), ForeignError> {
    if !is_dir {
        return Err(ForeignError::NotAFolder {
            what,
            path: path.to_owned(),
        });
    }
    if owner != uid() {
        return Err(ForeignError::Owner {
            what,
            path: path.to_owned(),
            owner: describe(owner),
            you: describe(uid()),
        });
    }
    if mode & 0o077 != 0 {
        return Err(ForeignError::Exposed {
            what,
            path: path.to_owned(),
            mode: mode & 0o7777,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn root_keeps_the_plain_prefix_and_every_other_user_has_their_own() {
        assert_eq!(default_prefix_of(0), "anthrob");
        assert_eq!(default_prefix_of(1001), "anthrob-1001");
        assert!(crate::valid_prefix(&default_prefix_of(u32::MAX)));
        assert_ne!(default_prefix_of(1001), default_prefix_of(1002));
    }

    #[test]
    fn a_folder_of_another_user_or_open_to_others_is_refused_naming_why() {
        let me = uid();
        assert!(check_folder("f", "/x", true, me, 0o40700).is_ok());
        let other = check_folder("iceoryx2's folder", "/x", true, me + 1, 0o40700).unwrap_err();
        let text = other.to_string();
        assert!(text.contains(&format!("uid {}", me + 1)), "{text}");
        assert!(text.contains("another user's"), "{text}");
        let open = check_folder("f", "/x", true, me, 0o40777).unwrap_err();
        assert!(open.to_string().contains("mode 777"), "{open}");
        assert!(matches!(
            check_folder("f", "/x", false, me, 0o120_777),
            Err(ForeignError::NotAFolder { .. })
        ));
    }

    #[test]
    fn an_own_folder_is_made_owner_only_and_taken_again() {
        let dir = std::env::temp_dir().join(format!("anthrob-own-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        own_folder("a test folder", &dir).unwrap();
        let mode = std::fs::metadata(&dir).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o700);
        own_folder("a test folder", &dir).unwrap();
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o755)).unwrap();
        assert!(own_folder("a test folder", &dir).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
