//! Applying the real-time settings (`shared_types::realtime`) a process gets from the
//! supervisor in `ANTHROB_RT`: CPU affinity, SCHED_FIFO priority, locked memory. What cannot be
//! applied (no permission, no such CPU) is a warning, and the process runs with normal
//! scheduling.

pub use shared_types::realtime::{ENV, LeftOut, Permitted, RealtimeSettings};

/// The locked memory a process may need: a memlock limit at least this large (or none) lets
/// the settings keep `mlock`.
const MLOCK_ENOUGH_BYTES: u64 = 1 << 30;

/// What this process's user may apply (its effective capabilities and its limits), for the
/// supervisor to leave out of its children's settings what they could not apply.
#[must_use]
pub fn permitted() -> Permitted {
    use nix::sys::resource::{Resource, getrlimit};
    // CapEff in /proc/self/status: CAP_IPC_LOCK is bit 14, CAP_SYS_NICE bit 23
    let caps = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("CapEff:"))
                .and_then(|v| u64::from_str_radix(v.trim(), 16).ok())
        })
        .unwrap_or(0);
    let (nice, ipc_lock) = (caps & (1 << 23) != 0, caps & (1 << 14) != 0);
    let rtprio = getrlimit(Resource::RLIMIT_RTPRIO).map_or(0, |(soft, _)| soft);
    let memlock = getrlimit(Resource::RLIMIT_MEMLOCK).map_or(0, |(soft, _)| soft);
    Permitted {
        fifo_priority_max: if nice { 99 } else { rtprio.min(99) as u8 },
        mlock: ipc_lock || memlock >= MLOCK_ENOUGH_BYTES,
    }
}

/// Applies the settings to the calling process (its main thread). Returns one warning per
/// setting that could not be applied.
#[must_use]
pub fn apply(settings: &RealtimeSettings) -> Vec<String> {
    let s = settings;
    let mut warnings = Vec::new();
    if let Some(cpu) = s.cpu {
        let mut set = nix::sched::CpuSet::new();
        let r = set
            .set(cpu)
            .and_then(|()| nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set));
        if let Err(e) = r {
            warnings.push(format!("cannot pin to CPU {cpu} ({e}): running unpinned"));
        }
    }
    if let Some(p) = s.fifo_priority {
        use thread_priority::{
            RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue,
            ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
        };
        let r = ThreadPriorityValue::try_from(p)
            .map_err(|e| format!("{e:?}"))
            .and_then(|v| {
                set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(v),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                )
                .map_err(|e| format!("{e:?}"))
            });
        if let Err(e) = r {
            warnings.push(format!(
                "SCHED_FIFO priority {p} not permitted ({e}): running with normal scheduling \
                 (needs root or CAP_SYS_NICE, or an rtprio limit in /etc/security/limits.conf)"
            ));
        }
    }
    if s.fifo_priority.is_none() {
        // a process started by a real-time one inherits its policy: without a priority of
        // its own it runs with normal scheduling, not its parent's
        use thread_priority::{
            NormalThreadSchedulePolicy, ThreadPriority, ThreadPriorityOsValue,
            ThreadSchedulePolicy, set_thread_priority_and_policy, thread_native_id,
            thread_schedule_policy,
        };
        if matches!(
            thread_schedule_policy(),
            Ok(ThreadSchedulePolicy::Realtime(_))
        ) && let Err(e) = set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Os(ThreadPriorityOsValue::default()),
            ThreadSchedulePolicy::Normal(NormalThreadSchedulePolicy::Other),
        ) {
            warnings.push(format!(
                "cannot leave the real-time scheduling inherited from the parent ({e:?})"
            ));
        }
    }
    if s.mlock {
        use nix::sys::mman::{MlockAllFlags, mlockall};
        if let Err(e) = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            warnings.push(format!(
                "cannot lock memory ({e}): pages may be swapped or faulted in late \
                 (needs CAP_IPC_LOCK or a memlock limit)"
            ));
        }
    }
    warnings
}

/// The settings of `ANTHROB_RT`, none if it is unset.
pub fn from_env() -> Result<RealtimeSettings, String> {
    match std::env::var(ENV) {
        Ok(v) => RealtimeSettings::parse(&v),
        Err(std::env::VarError::NotPresent) => Ok(RealtimeSettings::default()),
        Err(std::env::VarError::NotUnicode(_)) => Err(format!("{ENV} is not UTF-8")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_impossible_cpu_is_a_warning_not_a_failure() {
        let w = apply(&RealtimeSettings {
            cpu: Some(100_000),
            ..RealtimeSettings::default()
        });
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("CPU 100000"), "{}", w[0]);
    }
}
