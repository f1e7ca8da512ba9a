//! The gateway's bus link: what it does when the bus fails.
//!
//! A kernel CAN interface can go down under a running gateway (`ip link set can0 down`, a
//! cable pulled, a bus-off adapter): sends fail (`ENETDOWN`, `ENOBUFS`), reads report the
//! error once, and then the bus is silent. The gateway must neither die nor go on commanding
//! muscles it no longer hears. The rule:
//!
//! - The link is **lost** when a send or a read fails, or when no frame has arrived for the
//!   silence timeout (real time: since the last frame; lockstep: since the SYNC of the cycle,
//!   while its sensors are incomplete). The gateway reports it on stderr once per outage.
//! - While the link is lost the gateway **stops commanding**: in real time it withholds the
//!   command frames (the drivers' watchdog then cuts the voltages) and goes on sending one SYNC
//!   per cycle; in lockstep it repeats the SYNC of the waiting cycle every silence timeout, and
//!   retries a command frame it could not send, so no cycle is skipped.
//! - The link is **back** at the first frame received after the outage; the gateway reports
//!   how long it lasted and resumes commanding.
//!
//! [`LinkMonitor`] is that rule as a pure state machine over timestamps; the gateway core
//! drives it.

use std::fmt;
use std::time::Duration;

/// Counts of the link's failures, printed at exit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub send_errors: u64,
    pub receive_errors: u64,
    /// Times the link was lost.
    pub outages: u64,
    /// SYNC frames repeated for a cycle whose sensors did not come (lockstep).
    pub sync_repeats: u64,
    /// Command frames not sent because the link was lost (real time).
    pub withheld_commands: u64,
}

/// A change of the link's state, to report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    Lost { cycle: u64, cause: String },
    Back { cycle: u64, after_ms: u64 },
}

impl fmt::Display for LinkEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Lost { cycle, cause } => write!(
                f,
                "gateway: CAN bus lost at cycle {cycle} ({cause}): commanding stopped"
            ),
            Self::Back { cycle, after_ms } => write!(
                f,
                "gateway: CAN bus back at cycle {cycle} after {after_ms} ms: commanding resumed"
            ),
        }
    }
}

/// The link rule over timestamps (ns on any monotonic clock).
#[derive(Debug, Clone)]
pub struct LinkMonitor {
    silence_ns: u64,
    lost_since_ns: Option<u64>,
    last_frame_ns: u64,
    last_sync_ns: u64,
    /// Whether a SYNC went out yet (the silence is counted from the first one: before it, the
    /// gateway waits for the system's heartbeats and nobody talks on the bus).
    synced: bool,
    stats: LinkStats,
}

impl LinkMonitor {
    /// A monitor that starts healthy at `now_ns`.
    #[must_use]
    pub fn new(silence: Duration, now_ns: u64) -> Self {
        Self {
            silence_ns: u64::try_from(silence.as_nanos()).unwrap_or(u64::MAX),
            lost_since_ns: None,
            last_frame_ns: now_ns,
            last_sync_ns: now_ns,
            synced: false,
            stats: LinkStats::default(),
        }
    }

    #[must_use]
    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    /// Whether command frames go out (the link is not lost).
    #[must_use]
    pub fn commanding(&self) -> bool {
        self.lost_since_ns.is_none()
    }

    fn lose(&mut self, cycle: u64, cause: String, now_ns: u64) -> Option<LinkEvent> {
        if self.lost_since_ns.is_some() {
            return None;
        }
        self.lost_since_ns = Some(now_ns);
        self.stats.outages += 1;
        Some(LinkEvent::Lost { cycle, cause })
    }

    /// A send failed.
    pub fn send_failed(&mut self, cycle: u64, error: &str, now_ns: u64) -> Option<LinkEvent> {
        self.stats.send_errors += 1;
        self.lose(cycle, format!("send failed: {error}"), now_ns)
    }

    /// A read failed.
    pub fn receive_failed(&mut self, cycle: u64, error: &str, now_ns: u64) -> Option<LinkEvent> {
        self.stats.receive_errors += 1;
        self.lose(cycle, format!("receive failed: {error}"), now_ns)
    }

    /// A SYNC went out (`repeat`: again for the same cycle).
    pub fn sync_sent(&mut self, repeat: bool, now_ns: u64) {
        self.last_sync_ns = now_ns;
        if !self.synced {
            self.synced = true;
            self.last_frame_ns = now_ns;
        }
        if repeat {
            self.stats.sync_repeats += 1;
        }
    }

    /// A frame came from the bus (valid or not: the bus is alive).
    pub fn frame_received(&mut self, cycle: u64, now_ns: u64) -> Option<LinkEvent> {
        self.last_frame_ns = now_ns;
        let since = self.lost_since_ns.take()?;
        Some(LinkEvent::Back {
            cycle,
            after_ms: now_ns.saturating_sub(since) / 1_000_000,
        })
    }

    /// Real time: the link is lost when no frame came for the silence timeout.
    pub fn check_silence(&mut self, cycle: u64, now_ns: u64) -> Option<LinkEvent> {
        let quiet = now_ns.saturating_sub(self.last_frame_ns);
        if quiet < self.silence_ns {
            return None;
        }
        self.lose(
            cycle,
            format!("no frame for {} ms", quiet / 1_000_000),
            now_ns,
        )
    }

    /// Lockstep, waiting for a cycle's sensors: whether the SYNC is to be repeated (nothing
    /// came for the silence timeout since it or the last frame), and the event if the link is
    /// lost by that.
    pub fn sync_overdue(&mut self, cycle: u64, now_ns: u64) -> (bool, Option<LinkEvent>) {
        let quiet = now_ns.saturating_sub(self.last_frame_ns.max(self.last_sync_ns));
        if quiet < self.silence_ns {
            return (false, None);
        }
        let event = self.lose(
            cycle,
            format!("no sensor frame {} ms after the SYNC", quiet / 1_000_000),
            now_ns,
        );
        (true, event)
    }

    /// Lockstep: when a cycle whose sensors do not come has its SYNC repeated
    /// ([`sync_overdue`](Self::sync_overdue) says so from then on).
    #[must_use]
    pub fn silence_deadline(&self) -> u64 {
        self.last_frame_ns
            .max(self.last_sync_ns)
            .saturating_add(self.silence_ns)
    }

    /// A command frame was withheld.
    pub fn command_withheld(&mut self) {
        self.stats.withheld_commands += 1;
    }
}

#[cfg(test)]
#[path = "link_tests.rs"]
mod tests;
