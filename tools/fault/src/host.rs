//! A row of the suite judged against the host it ran on.
//!
//! A virtual machine whose host holds it still (about 100 ms when the guest uses both of its
//! CPUs flat out, seen on machines of CI's kind) stops every process of the system at once,
//! whatever their priority. A muscle node that missed its cycles for longer than its stall
//! bound holds its muscle passive and the supervisor stops the system safely: that is the
//! reaction the architecture states for a stall of that length, not a failure of the row's
//! fault. So a row that did not go as stated is charged to the host only when the host itself
//! stood still for at least that bound during the row (the watch's threads at the highest
//! priority saw it), the system answered with a safe stop and it was resumed. Anything else a
//! row did not do as stated (a process not restarted, a fault instead of a safe stop, a resume
//! refused, a force beyond its ceiling) still fails it.

use runtime::host_watch::HostSeen;

pub use runtime::host_watch::FREEZE_BOUND_MS;

/// How long after a freeze of the host its stop can still come: a node's stall shows at its
/// first cycle after the freeze, a stream's invalid samples within its 100-cycle window, and
/// the supervisor hears either at the node's next heartbeat; a second is well beyond all of
/// them. A row is judged on the host from this long before it began, so that a freeze
/// between two rows explains a stop in the second.
pub const FREEZE_SURFACES_WITHIN_MS: u64 = 1000;

/// What followed a row, up to the suite's settling before the next one.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct AfterRow {
    /// The supervisor's first safe-stop event during the row or its settling.
    pub safe_stop: Option<String>,
    /// The system was running again before the next row (it was never stopped, or a resume
    /// was accepted and it rejoined the trajectory).
    pub running_again: bool,
}

/// A row's verdict on its host.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// The row went as stated.
    AsStated,
    /// The row did not go as stated, and the host explains it: it stood still beyond the
    /// freeze bound, the system stopped safely and was resumed.
    HostExplained,
    /// The row did not go as stated, and the host does not explain it.
    NotAsStated,
}

/// The row's verdict: `as_stated` is the row's own check, `host` what the watch saw over the
/// row, `after` what followed it.
#[must_use]
pub fn judge(as_stated: bool, host: &HostSeen, after: &AfterRow) -> Verdict {
    if as_stated {
        Verdict::AsStated
    } else if host.stood_still_for(FREEZE_BOUND_MS)
        && after.safe_stop.is_some()
        && after.running_again
    {
        Verdict::HostExplained
    } else {
        Verdict::NotAsStated
    }
}

/// The reaction a freeze of `host` states, said after the row's own.
#[must_use]
pub fn stated_for_freeze(host: &HostSeen) -> String {
    format!(
        "on this host, which stood still {:.0} ms (beyond the muscle nodes' {FREEZE_BOUND_MS:.0} ms stall bound): a safe stop, the forces within their ceiling, then a resume",
        host.largest_gap_ms
    )
}

/// How the host is said in a row's outcome.
#[must_use]
pub fn describe(host: &HostSeen) -> String {
    format!(
        "the host's largest gap {:.1} ms (CPU {}), {} steal ticks{}",
        host.largest_gap_ms,
        host.gap_cpu,
        host.steal_ticks,
        if host.realtime {
            ""
        } else {
            " (the watch at normal priority: its gaps hold the guest's scheduling too)"
        }
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn host(gap_ms: f64) -> HostSeen {
        HostSeen {
            largest_gap_ms: gap_ms,
            gap_cpu: 0,
            steal_ticks: 0,
            realtime: true,
        }
    }

    fn stopped_and_resumed() -> AfterRow {
        AfterRow {
            safe_stop: Some("state safe-stop: muscle-node-3: stalled (no heartbeat)".into()),
            running_again: true,
        }
    }

    #[test]
    fn a_row_as_stated_stays_so_whatever_the_host() {
        assert_eq!(
            judge(true, &host(1.2), &AfterRow::default()),
            Verdict::AsStated
        );
        assert_eq!(
            judge(true, &host(250.0), &stopped_and_resumed()),
            Verdict::AsStated
        );
    }

    #[test]
    fn a_freeze_beyond_the_stall_bound_explains_a_safe_stop_that_was_resumed() {
        assert_eq!(
            judge(false, &host(100.6), &stopped_and_resumed()),
            Verdict::HostExplained
        );
        assert_eq!(
            judge(false, &host(FREEZE_BOUND_MS), &stopped_and_resumed()),
            Verdict::HostExplained
        );
    }

    /// A reaction broken on purpose: on a quiet host, or a host that stood still for less than
    /// the bound, a safe stop in a ride-through row is the system's failure.
    #[test]
    fn a_failure_the_host_does_not_explain_still_fails() {
        for gap in [1.0, 24.0, 60.0, FREEZE_BOUND_MS - 0.5] {
            assert_eq!(
                judge(false, &host(gap), &stopped_and_resumed()),
                Verdict::NotAsStated,
                "{gap} ms"
            );
        }
    }

    #[test]
    fn a_freeze_explains_no_failure_but_a_safe_stop_and_not_one_that_could_not_be_resumed() {
        // no safe stop: the row failed otherwise (a process not restarted, a fault)
        let no_stop = AfterRow {
            safe_stop: None,
            running_again: true,
        };
        assert_eq!(judge(false, &host(150.0), &no_stop), Verdict::NotAsStated);
        // stopped and not running again: a resume refused, a fault after it
        let stuck = AfterRow {
            safe_stop: Some("state safe-stop: muscle-node-3: inputs invalid".into()),
            running_again: false,
        };
        assert_eq!(judge(false, &host(150.0), &stuck), Verdict::NotAsStated);
    }

    #[test]
    fn the_words_say_the_gap_and_the_bound() {
        let h = host(101.2);
        assert!(stated_for_freeze(&h).contains("101 ms"));
        assert!(stated_for_freeze(&h).contains("100 ms stall bound"));
        assert!(describe(&h).contains("101.2 ms (CPU 0)"));
    }
}
