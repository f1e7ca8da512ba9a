//! Real-time settings a process applies to itself at start: CPU affinity, SCHED_FIFO priority,
//! locked memory. The supervisor passes them in the environment (`ANTHROB_RT`) so every
//! process shell gets them without flags of its own (the runtime applies them).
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

    /// These settings without what the user may not apply, and what was left out. A process
    /// started with them has nothing to warn about: the supervisor says once what it left out.
    #[must_use]
    pub fn within(&self, permitted: &Permitted) -> (Self, LeftOut) {
        let priority_denied = self
            .fifo_priority
            .is_some_and(|p| p > permitted.fifo_priority_max);
        let mlock_denied = self.mlock && !permitted.mlock;
        (
            Self {
                cpu: self.cpu,
                fifo_priority: self.fifo_priority.filter(|_| !priority_denied),
                mlock: self.mlock && !mlock_denied,
            },
            LeftOut {
                priority: priority_denied,
                mlock: mlock_denied,
            },
        )
    }
}

/// What a user may apply of the real-time settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Permitted {
    /// The highest SCHED_FIFO priority (0: none).
    pub fifo_priority_max: u8,
    /// Whether all of a process's memory may be locked.
    pub mlock: bool,
}

impl Permitted {
    /// Everything (root, or a user with the capabilities).
    pub const ALL: Self = Self {
        fifo_priority_max: 99,
        mlock: true,
    };
}

/// The settings left out of some process's because the user may not apply them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LeftOut {
    pub priority: bool,
    pub mlock: bool,
}

impl LeftOut {
    /// Both together (over several processes).
    #[must_use]
    pub fn or(self, other: Self) -> Self {
        Self {
            priority: self.priority || other.priority,
            mlock: self.mlock || other.mlock,
        }
    }

    /// What was left out for the supervisor and its `processes` processes, said once, with how to permit it; none
    /// when nothing was.
    #[must_use]
    pub fn describe(self, processes: usize) -> Option<String> {
        let mut what = Vec::new();
        if self.priority {
            what.push("SCHED_FIFO priorities (they need root, CAP_SYS_NICE or an rtprio limit in /etc/security/limits.conf)");
        }
        if self.mlock {
            what.push("locked memory (it needs CAP_IPC_LOCK or memlock unlimited in /etc/security/limits.conf)");
        }
        (!what.is_empty()).then(|| {
            format!(
                "warning: this user may not apply every real-time setting: left out for the supervisor and its {processes} processes: {}; the system runs with normal scheduling where they are missing, and its timing is not guaranteed (README: as an ordinary user)",
                what.join("; ")
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn what_is_not_permitted_is_left_out_and_said_once() {
        let asked = RealtimeSettings::parse("cpu=1 priority=50 mlock").unwrap();
        assert_eq!(asked.within(&Permitted::ALL), (asked, LeftOut::default()));
        assert_eq!(LeftOut::default().describe(16), None);
        let none = Permitted {
            fifo_priority_max: 0,
            mlock: false,
        };
        let (kept, left) = asked.within(&none);
        assert_eq!(kept.to_env(), "cpu=1", "the CPU needs no permission");
        assert_eq!(
            left,
            LeftOut {
                priority: true,
                mlock: true
            }
        );
        let said = left.describe(16).unwrap();
        assert!(
            said.contains("the supervisor and its 16 processes")
                && said.contains("CAP_SYS_NICE")
                && said.contains("CAP_IPC_LOCK"),
            "{said}"
        );
        // an rtprio limit of 40 permits 40, not 50
        let limited = Permitted {
            fifo_priority_max: 40,
            mlock: true,
        };
        let low = RealtimeSettings::parse("priority=40").unwrap();
        assert_eq!(low.within(&limited).1, LeftOut::default());
        assert_eq!(asked.within(&limited).0.to_env(), "cpu=1 mlock");
        assert_eq!(
            LeftOut {
                priority: true,
                mlock: false
            }
            .or(LeftOut {
                priority: false,
                mlock: true
            }),
            LeftOut {
                priority: true,
                mlock: true
            }
        );
    }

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
}
