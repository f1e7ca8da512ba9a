//! The operator's second path to a safe stop: `SIGUSR1` to the supervisor. The request port
//! (`supervisor_control`) has a fixed number of client slots, and a process of the user can
//! hold them all; a signal needs no slot, so nothing a watcher opens can keep a safe stop from
//! the supervisor. It asks for a safe stop only (the safe direction): a resume, a stop or a
//! switch still go through the port, with their answer.
//!
//! The supervisor installs [`SafeStopSignal`] and takes what came once per loop; `anthrob
//! ctl safe-stop` sends it ([`send`]) to the supervisor the cycle latch names
//! (`CycleLatch::supervisor_pid`) when the port cannot be had.

use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};

use nix::libc;
use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, kill, sigaction};
use nix::unistd::Pid;

/// The signal that asks the supervisor for a safe stop.
pub const SIGNAL: Signal = Signal::SIGUSR1;

static REQUESTED: AtomicBool = AtomicBool::new(false);
static FROM: AtomicU32 = AtomicU32::new(0);

extern "C" fn on_signal(_: libc::c_int, info: *mut libc::siginfo_t, _: *mut libc::c_void) {
    // SAFETY: the kernel hands a handler installed with SA_SIGINFO a valid siginfo; only
    // async-signal-safe atomics are touched
    let pid = if info.is_null() {
        0
    } else {
        #[allow(unsafe_code)]
        unsafe {
            (*info).si_pid()
        }
    };
    FROM.store(u32::try_from(pid).unwrap_or(0), Ordering::Relaxed);
    REQUESTED.store(true, Ordering::Release);
}

/// The supervisor's end of the path: safe stops asked for by signal, taken once each.
#[derive(Debug)]
pub struct SafeStopSignal(());

impl SafeStopSignal {
    /// Installs the handler of [`SIGNAL`] for this process, once iceoryx2 has taken the
    /// signals it captures (every non-fatal one, `SIGUSR1` among them, on its first look for
    /// a termination request: `rt`'s is made here first), so that it stays this one's.
    ///
    /// # Errors
    /// The system refused the handler.
    pub fn install(rt: &crate::Runtime) -> Result<Self, nix::Error> {
        let _ = rt.keep_running();
        let action = SigAction::new(
            SigHandler::SigAction(on_signal),
            SaFlags::SA_RESTART | SaFlags::SA_SIGINFO,
            SigSet::empty(),
        );
        // SAFETY: the handler only stores to atomics (async-signal-safe)
        #[allow(unsafe_code)]
        unsafe { sigaction(SIGNAL, &action) }?;
        Ok(Self(()))
    }

    /// A safe stop asked for since the last look, with the pid of the process that sent the
    /// last signal (0: the kernel could not say).
    #[must_use]
    pub fn take(&self) -> Option<u32> {
        REQUESTED
            .swap(false, Ordering::AcqRel)
            .then(|| FROM.load(Ordering::Relaxed))
    }
}

/// Asks the supervisor `pid` for a safe stop by [`SIGNAL`].
///
/// # Errors
/// No such process, or not this user's.
pub fn send(pid: u32) -> Result<(), nix::Error> {
    let pid = i32::try_from(pid).map_err(|_| nix::Error::ESRCH)?;
    if pid <= 1 {
        return Err(nix::Error::ESRCH);
    }
    kill(Pid::from_raw(pid), SIGNAL)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_signal_to_this_process_is_one_safe_stop_with_its_sender() {
        let rt =
            crate::Runtime::new("safe-stop-test", &format!("ss{}", std::process::id())).unwrap();
        let s = SafeStopSignal::install(&rt).unwrap();
        assert_eq!(s.take(), None);
        send(std::process::id()).unwrap();
        // the signal is handled before kill returns to a process that sends itself one
        let t = std::time::Instant::now();
        let mut got = None;
        while got.is_none() && t.elapsed().as_secs() < 2 {
            got = s.take();
        }
        assert_eq!(got, Some(std::process::id()));
        assert_eq!(s.take(), None, "taken once");
        assert!(send(1).is_err(), "never init");
        assert!(send(u32::MAX).is_err());
    }
}
