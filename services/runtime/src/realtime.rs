//! Real-time settings a process applies to itself at start: CPU affinity, SCHED_FIFO priority,
//! locked memory. The supervisor passes them in the environment (`ANTHROB_RT`) so every
//! process shell gets them without flags of its own; what cannot be applied (no permission, no
//! such CPU) is a warning, and the process runs with normal scheduling.
//!
//! `ANTHROB_RT` holds space-separated settings: `cpu=N` (pin to CPU N), `priority=P`
//! (SCHED_FIFO priority 1 to 99), `mlock` (lock all current and future pages).

/// The settings, parsed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RealtimeSettings {
    pub cpu: Option<usize>,
    pub fifo_priority: Option<u8>,
    pub mlock: bool,
}

/// The environment variable the settings come in.
pub const ENV: &str = "ANTHROB_RT";

impl RealtimeSettings {
    /// Parses `cpu=N priority=P mlock` (any subset, any order).
    pub fn parse(text: &str) -> Result<Self, String> {
        let mut s = Self::default();
        for word in text.split_whitespace() {
            match word.split_once('=') {
                Some(("cpu", v)) => {
                    s.cpu = Some(
                        v.parse()
                            .map_err(|_| format!("{ENV}: `cpu={v}` is not a CPU number"))?,
                    );
                }
                Some(("priority", v)) => {
                    let p: u8 =
                        v.parse()
                            .ok()
                            .filter(|p| (1..=99).contains(p))
                            .ok_or_else(|| {
                                format!(
                                    "{ENV}: `priority={v}` is not a SCHED_FIFO priority (1 to 99)"
                                )
                            })?;
                    s.fifo_priority = Some(p);
                }
                None if word == "mlock" => s.mlock = true,
                _ => {
                    return Err(format!(
                        "{ENV}: unknown setting `{word}` (use cpu=N, priority=P, mlock)"
                    ));
                }
            }
        }
        Ok(s)
    }

    /// The text form (what [`parse`](Self::parse) reads).
    #[must_use]
    pub fn to_env(&self) -> String {
        let mut words = Vec::new();
        if let Some(c) = self.cpu {
            words.push(format!("cpu={c}"));
        }
        if let Some(p) = self.fifo_priority {
            words.push(format!("priority={p}"));
        }
        if self.mlock {
            words.push("mlock".to_owned());
        }
        words.join(" ")
    }

    /// Applies the settings to the calling process (its main thread). Returns one warning per
    /// setting that could not be applied.
    #[must_use]
    pub fn apply(&self) -> Vec<String> {
        let mut warnings = Vec::new();
        if let Some(cpu) = self.cpu {
            let mut set = nix::sched::CpuSet::new();
            let r = set
                .set(cpu)
                .and_then(|()| nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &set));
            if let Err(e) = r {
                warnings.push(format!("cannot pin to CPU {cpu} ({e}): running unpinned"));
            }
        }
        if let Some(p) = self.fifo_priority {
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
        if self.mlock {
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
    pub fn from_env() -> Result<Self, String> {
        match std::env::var(ENV) {
            Ok(v) => Self::parse(&v),
            Err(std::env::VarError::NotPresent) => Ok(Self::default()),
            Err(std::env::VarError::NotUnicode(_)) => Err(format!("{ENV} is not UTF-8")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settings_round_trip_and_bad_ones_are_named() {
        let s = RealtimeSettings::parse("cpu=1 priority=80 mlock").unwrap();
        assert_eq!(
            s,
            RealtimeSettings {
                cpu: Some(1),
                fifo_priority: Some(80),
                mlock: true
            }
        );
        assert_eq!(RealtimeSettings::parse(&s.to_env()).unwrap(), s);
        assert_eq!(
            RealtimeSettings::parse("").unwrap(),
            RealtimeSettings::default()
        );
        for (bad, word) in [
            ("cpu=x", "cpu=x"),
            ("priority=0", "priority=0"),
            ("priority=100", "priority=100"),
            ("fast", "fast"),
        ] {
            let e = RealtimeSettings::parse(bad).unwrap_err();
            assert!(e.contains(word), "{bad}: {e}");
        }
    }

    #[test]
    fn an_impossible_cpu_is_a_warning_not_a_failure() {
        let w = RealtimeSettings {
            cpu: Some(100_000),
            ..RealtimeSettings::default()
        }
        .apply();
        assert_eq!(w.len(), 1);
        assert!(w[0].contains("CPU 100000"), "{}", w[0]);
    }
}
