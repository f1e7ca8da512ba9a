//! The restart policy: a process that dies is restarted after a backoff that doubles with each
//! restart (up to a maximum), within a budget of restarts per time window; beyond the budget
//! the supervisor escalates (the system goes to Fault and stops). Pure: times are arguments.

/// The policy's numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RestartPolicy {
    pub backoff_ns: u64,
    pub backoff_max_ns: u64,
    /// Restarts of one process allowed within `window_ns`.
    pub budget: usize,
    /// Restarts of all the processes together allowed within `window_ns` (a system whose
    /// processes take turns dying is no better than one that dies again and again).
    pub system_budget: usize,
    pub window_ns: u64,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self {
            backoff_ns: 20_000_000,
            backoff_max_ns: 1_000_000_000,
            budget: 5,
            system_budget: 10,
            window_ns: 60_000_000_000,
        }
    }
}

/// What to do about a process that died.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Restart it at this time.
    RestartAt(u64),
    /// The budget is spent: escalate.
    Escalate,
}

/// One process's restart history.
#[derive(Debug, Clone, Default)]
pub struct RestartTracker {
    restarts_ns: Vec<u64>,
}

impl RestartTracker {
    /// The process died at `now_ns`.
    pub fn on_death(&mut self, policy: &RestartPolicy, now_ns: u64) -> Decision {
        self.restarts_ns
            .retain(|&t| now_ns.saturating_sub(t) < policy.window_ns);
        if self.restarts_ns.len() >= policy.budget {
            return Decision::Escalate;
        }
        let n = self.restarts_ns.len() as u32;
        let backoff = policy
            .backoff_ns
            .saturating_mul(1u64 << n.min(20))
            .min(policy.backoff_max_ns);
        self.restarts_ns.push(now_ns);
        Decision::RestartAt(now_ns + backoff)
    }

    /// The system's restarts: `process` died at `now_ns` and is to be restarted; whether the
    /// system's budget allows it.
    pub fn on_system_restart(&mut self, policy: &RestartPolicy, now_ns: u64) -> Decision {
        self.restarts_ns
            .retain(|&t| now_ns.saturating_sub(t) < policy.window_ns);
        if self.restarts_ns.len() >= policy.system_budget {
            return Decision::Escalate;
        }
        self.restarts_ns.push(now_ns);
        Decision::RestartAt(now_ns)
    }

    /// Restarts within the current window.
    #[must_use]
    pub fn recent(&self) -> usize {
        self.restarts_ns.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_and_the_budget_escalates() {
        let p = RestartPolicy {
            backoff_ns: 10,
            backoff_max_ns: 35,
            system_budget: 100,
            budget: 3,
            window_ns: 1000,
        };
        let mut t = RestartTracker::default();
        assert_eq!(t.on_death(&p, 0), Decision::RestartAt(10));
        assert_eq!(t.on_death(&p, 100), Decision::RestartAt(120));
        assert_eq!(
            t.on_death(&p, 200),
            Decision::RestartAt(235),
            "capped at 35"
        );
        assert_eq!(t.on_death(&p, 300), Decision::Escalate, "budget of 3 spent");
        // restarts older than the window no longer count: at 1150 only the one at 200 does,
        // so this is the second restart of the window (backoff 20)
        assert_eq!(t.on_death(&p, 1150), Decision::RestartAt(1170));
        assert_eq!(t.recent(), 2);
    }
}
