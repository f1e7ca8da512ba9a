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
//! [`LinkMonitor`] is that rule as a pure state machine over timestamps; [`Link`] is the glue
//! that drives a transport and a [`GatewayCore`] with it.

use std::fmt;
use std::time::Duration;

use can_bus::CanTransport;
use can_codec::Frame;

use crate::GatewayCore;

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

    /// A command frame was withheld.
    pub fn command_withheld(&mut self) {
        self.stats.withheld_commands += 1;
    }
}

/// A transport driven by the link rule, reporting on stderr.
#[derive(Debug)]
pub struct Link<B> {
    bus: B,
    monitor: LinkMonitor,
    retry: Duration,
    /// Frames put on the bus and taken from it (for the bus status).
    sent: u64,
    received: u64,
}

fn report(event: Option<LinkEvent>) {
    if let Some(e) = event {
        eprintln!("{e}");
    }
}

impl<B: CanTransport> Link<B> {
    /// `silence`: how long a silent bus is taken for a lost link.
    pub fn new(bus: B, silence: Duration) -> Self {
        Self {
            bus,
            monitor: LinkMonitor::new(silence, runtime::monotonic_ns()),
            retry: (silence / 10).max(Duration::from_millis(1)),
            sent: 0,
            received: 0,
        }
    }

    #[must_use]
    pub fn monitor(&self) -> &LinkMonitor {
        &self.monitor
    }

    /// Frames sent and received so far.
    #[must_use]
    pub fn frames(&self) -> (u64, u64) {
        (self.sent, self.received)
    }

    /// What the transport counted (foreign frames, kernel drops).
    #[must_use]
    pub fn transport_stats(&self) -> can_bus::TransportStats {
        self.bus.stats()
    }

    fn send(&mut self, frame: &Frame, cycle: u64) -> bool {
        match self.bus.send(frame) {
            Ok(()) => {
                self.sent += 1;
                true
            }
            Err(e) => {
                report(
                    self.monitor
                        .send_failed(cycle, &e.to_string(), runtime::monotonic_ns()),
                );
                false
            }
        }
    }

    /// Starts cycle `cycle` on the core and puts its SYNC on the bus (a failed send is
    /// reported; lockstep repeats the SYNC, real time sends the next one).
    pub fn send_sync(&mut self, core: &mut GatewayCore, cycle: u64) {
        let frame = core.begin_cycle(cycle);
        self.send(&frame, cycle);
        self.monitor.sync_sent(false, runtime::monotonic_ns());
    }

    /// Hands every waiting frame to the core. `lockstep`: repeats the cycle's SYNC when its
    /// sensors are overdue; real time: checks the silence timeout.
    pub fn pump(&mut self, core: &mut GatewayCore, lockstep: bool) {
        let cycle = core.cycle();
        loop {
            match self.bus.receive() {
                Ok(Some(f)) => {
                    self.received += 1;
                    report(self.monitor.frame_received(cycle, runtime::monotonic_ns()));
                    core.on_bus_frame(&f);
                }
                Ok(None) => break,
                Err(e) => {
                    report(self.monitor.receive_failed(
                        cycle,
                        &e.to_string(),
                        runtime::monotonic_ns(),
                    ));
                    break;
                }
            }
        }
        if core.sensors_complete() {
            return;
        }
        let now = runtime::monotonic_ns();
        if lockstep {
            let (repeat, event) = self.monitor.sync_overdue(cycle, now);
            report(event);
            if repeat {
                let frame = core.repeat_sync();
                self.send(&frame, cycle);
                self.monitor.sync_sent(true, now);
            }
        } else {
            report(self.monitor.check_silence(cycle, now));
        }
    }

    /// Puts the cycle's command frame on the bus. Real time: withheld while the link is lost.
    /// Lockstep: retried until it is sent; `false` if `keep_running` said stop first.
    pub fn send_command(
        &mut self,
        core: &mut GatewayCore,
        lockstep: bool,
        keep_running: impl Fn() -> bool,
    ) -> bool {
        let frame = core.command_frame();
        let cycle = core.cycle();
        if !lockstep {
            if self.monitor.commanding() {
                self.send(&frame, cycle);
            } else {
                self.monitor.command_withheld();
            }
            return true;
        }
        while !self.send(&frame, cycle) {
            if !keep_running() {
                return false;
            }
            std::thread::sleep(self.retry);
        }
        true
    }

    /// One machine-readable line: the codec's rejections by reason, the transport's and the
    /// link's counts.
    #[must_use]
    pub fn report(&self, core: &GatewayCore) -> String {
        let c = core.bus_counters();
        let t = self.bus.stats();
        let l = self.monitor.stats();
        format!(
            "gateway-bus: accepted={} length={} crc={} unknown={} repeated={} stale={} malformed={} lost={} foreign={} kernel_drops={} receive_buffer_bytes={} send_errors={} receive_errors={} outages={} sync_repeats={} withheld_commands={}",
            c.accepted,
            c.length,
            c.crc,
            c.unknown,
            c.repeated,
            c.stale,
            c.malformed,
            c.lost,
            t.foreign,
            t.kernel_drops,
            t.receive_buffer_bytes,
            l.send_errors,
            l.receive_errors,
            l.outages,
            l.sync_repeats,
            l.withheld_commands
        )
    }
}

#[cfg(test)]
mod tests;
