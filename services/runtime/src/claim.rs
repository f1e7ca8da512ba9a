//! One claim per process identity: a process of the system takes the abstract Unix socket
//! `anthrob/<prefix>/<name>` for as long as it lives (the kernel lets one socket bind a name
//! and frees it when its holder dies, however it dies). A second process of the same name on
//! the same system (a `muscle-node --muscle 3` started by hand beside the supervisor's) finds
//! the name taken and is refused, with the holder's pid.

use std::os::fd::AsFd as _;
use std::os::linux::net::SocketAddrExt as _;
use std::os::unix::net::{SocketAddr, UnixListener, UnixStream};

/// A process's claim on its identity (held while it lives).
#[derive(Debug)]
pub struct Claim {
    _socket: UnixListener,
}

/// Why a process cannot claim its identity.
#[derive(Debug, thiserror::Error)]
pub enum ClaimError {
    #[error(
        "`{name}` already runs on system `{prefix}`{}: a second one is refused (one process per identity)",
        holder.map_or_else(String::new, |p| format!(" (pid {p})"))
    )]
    Taken {
        name: String,
        prefix: String,
        holder: Option<i32>,
    },
    #[error(
        "`{name}` on system `{prefix}` is held by pid {pid} of another user, {owner}: refused (choose another --prefix)"
    )]
    OtherUser {
        name: String,
        prefix: String,
        pid: i32,
        owner: String,
    },
    #[error("claiming `{name}` on system `{prefix}`: {error}")]
    Io {
        name: String,
        prefix: String,
        error: std::io::Error,
    },
}

fn address(prefix: &str, name: &str) -> std::io::Result<SocketAddr> {
    SocketAddr::from_abstract_name(format!("anthrob/{prefix}/{name}").as_bytes())
}

impl Claim {
    /// Claims `name` on the system `prefix`.
    ///
    /// # Errors
    /// [`ClaimError::Taken`] when a live process holds it.
    pub fn take(prefix: &str, name: &str) -> Result<Self, ClaimError> {
        let io = |source| ClaimError::Io {
            name: name.to_owned(),
            prefix: prefix.to_owned(),
            error: source,
        };
        let addr = address(prefix, name).map_err(io)?;
        match UnixListener::bind_addr(&addr) {
            Ok(socket) => Ok(Self { _socket: socket }),
            Err(e) if e.kind() == std::io::ErrorKind::AddrInUse => match holder(&addr) {
                Some((pid, uid)) if uid != crate::user::uid() => Err(ClaimError::OtherUser {
                    name: name.to_owned(),
                    prefix: prefix.to_owned(),
                    pid,
                    owner: crate::user::describe(uid),
                }),
                h => Err(ClaimError::Taken {
                    name: name.to_owned(),
                    prefix: prefix.to_owned(),
                    holder: h.map(|h| h.0),
                }),
            },
            Err(e) => Err(io(e)),
        }
    }
}

/// The pid and the user of the process that holds `addr` (its credentials, as the kernel
/// says them).
fn holder(addr: &SocketAddr) -> Option<(i32, u32)> {
    let s = UnixStream::connect_addr(addr).ok()?;
    nix::sys::socket::getsockopt(&s.as_fd(), nix::sys::socket::sockopt::PeerCredentials)
        .ok()
        .map(|c| (c.pid(), c.uid()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_identity_is_claimed_once_and_freed_with_its_holder() {
        let prefix = format!("claim{}", std::process::id());
        let first = Claim::take(&prefix, "muscle-node-3").unwrap();
        let e = Claim::take(&prefix, "muscle-node-3").unwrap_err();
        let text = e.to_string();
        assert!(text.contains("already runs"), "{text}");
        assert!(
            text.contains(&format!("pid {}", std::process::id())),
            "the holder named: {text}"
        );
        // another name, another system: their own
        let _other = Claim::take(&prefix, "muscle-node-4").unwrap();
        let _elsewhere = Claim::take(&format!("{prefix}b"), "muscle-node-3").unwrap();
        drop(first);
        assert!(Claim::take(&prefix, "muscle-node-3").is_ok(), "freed");
    }
}
