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
}
