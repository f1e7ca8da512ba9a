//! The one loop every core runs under ([`drive`]): it waits as the process's [`Wake`] says
//! (an inbox, the cycle latch), hands the core what came and its timer, carries out what it
//! returns, and writes the journal itself: every input, every timer and every poll goes
//! through here, so no shell writes one beside its core. A process on the CAN bus hands the
//! driver its bus too ([`drive_on_bus`]): its frames are inputs and outputs like messages.

use std::time::Duration;

use can_codec::Frame;
use cores::{Core, Exit, HostEvent, Measured, Nanos, Output, TransportCounts};
use shared_types::{Message, Topic};

use crate::shell::{IDLE, Ports, Shell};
use crate::{Inbox, RuntimeError, monotonic_ns};

/// How a process is woken, whom it wakes, and what its host does beyond its ports and its bus
/// (the supervisor's children): the one thing its loop does its own way. It sees its core `C`
/// (what the core waits for decides how it waits: the gateway's phase).
pub trait Wake<C: ?Sized> {
    /// The longest it sleeps when nothing comes (it looks again: its heartbeat, a SIGTERM).
    fn idle(&self) -> Duration;

    /// Waits until `until` (CLOCK_MONOTONIC, ns) at most, or until an input may have come;
    /// `deadline`: `until` is the core's timer (a precise wait).
    fn wait(&mut self, core: &C, until: Nanos, deadline: bool);

    /// How many messages of `topic` to take at this wake-up at most (`u32::MAX`: all there
    /// are), asked once per wake-up before any is taken. A wake that knows what came saves
    /// the receive that would find a queue empty.
    fn budget(&mut self, core: &C, topic: Topic) -> u32 {
        let _ = (core, topic);
        u32::MAX
    }

    /// How many frames to take from the bus at this wake-up at most, asked after its
    /// messages.
    fn frame_budget(&mut self, core: &C) -> usize {
        let _ = core;
        FRAMES_PER_WAKE
    }

    /// `message` is about to be published (what its consumers count on must be set first).
    fn before_publish(&mut self, message: &Message) {
        let _ = message;
    }

    /// `message` was published: ring whoever waits for it.
    fn published(&mut self, message: &Message) {
        let _ = message;
    }

    /// Frames were sent: ring whoever reads them.
    fn sent_frames(&mut self) {}

    /// The host's next event, if one is there (the processes it started, the operator's
    /// requests and signal, what it found when it looked: `Output::Look`). Asked after the
    /// messages and frames of a wake-up, and after each output the host carried out.
    fn host_event(&mut self, core: &C) -> Option<HostEvent> {
        let _ = core;
        None
    }

    /// Carries out an output of the host's (`Output::Spawn`, `Signal`, `StatusPublished`,
    /// `Answer`, `Look`, `Ask`); what it causes comes back through [`Self::host_event`].
    fn carry_out(&mut self, core: &C, output: &Output) {
        let _ = (core, output);
    }

    /// The core cannot go on without the next message of `topic` (`Core::waits_for`): tell
    /// its publisher. True to look once more at once, before the next wait.
    fn wait_for(&mut self, topic: Topic) -> bool {
        let _ = topic;
        false
    }
}

/// A process woken by its inbox (the high level), ringing others through `published`.
pub struct InboxWake<'a, F: FnMut(&Message)> {
    pub inbox: &'a Inbox,
    pub published: F,
}

impl<F: FnMut(&Message)> core::fmt::Debug for InboxWake<'_, F> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("InboxWake").finish_non_exhaustive()
    }
}

impl<C: ?Sized, F: FnMut(&Message)> Wake<C> for InboxWake<'_, F> {
    fn idle(&self) -> Duration {
        IDLE
    }

    fn wait(&mut self, _core: &C, until: Nanos, deadline: bool) {
        self.inbox.wait_until(until, deadline);
    }

    fn published(&mut self, message: &Message) {
        (self.published)(message);
    }
}

/// A process woken by its core's timer alone (a visitor draining its subscriptions on its
/// core's period: the recorder). It sleeps to the timer's absolute time.
#[derive(Debug, Clone, Copy, Default)]
pub struct TimerWake;

impl<C: ?Sized> Wake<C> for TimerWake {
    fn idle(&self) -> Duration {
        IDLE
    }

    fn wait(&mut self, _core: &C, until: Nanos, _deadline: bool) {
        crate::sleep_until(until);
    }
}

/// Runs a core woken by its inbox until it ends or the process is asked to terminate
/// ([`drive`] with an [`InboxWake`]): `published` is called
/// after each publication (to ring whoever consumes it). Returns how the core ended
/// (`Exit::Done` on a termination request).
///
/// # Errors
/// A port cannot be had or used.
pub fn serve<C: Core>(
    shell: &mut Shell,
    core: &mut C,
    inbox: &Inbox,
    published: impl FnMut(&Message),
) -> Result<Exit, RuntimeError> {
    drive(shell, core, &mut InboxWake { inbox, published })
}

/// A CAN bus as the driver uses it (`can_bus` gives its transports this shape).
pub trait Frames {
    type Error: core::fmt::Display;

    /// Queues `frame` for the bus.
    ///
    /// # Errors
    /// It could not be queued.
    fn send(&mut self, frame: &Frame) -> Result<(), Self::Error>;

    /// The next frame from the bus, if one waits (never blocks).
    ///
    /// # Errors
    /// The bus could not be read.
    fn receive(&mut self) -> Result<Option<Frame>, Self::Error>;

    /// What only the transport counts (frames it skipped, the kernel's drops).
    fn counts(&self) -> TransportCounts {
        TransportCounts::default()
    }
}

/// No bus: a process that only publishes and subscribes.
#[derive(Debug, Clone, Copy)]
pub struct NoBus;

impl Frames for NoBus {
    type Error = core::convert::Infallible;

    fn send(&mut self, _frame: &Frame) -> Result<(), Self::Error> {
        Ok(())
    }

    fn receive(&mut self) -> Result<Option<Frame>, Self::Error> {
        Ok(None)
    }
}

/// The most frames one wake-up takes from the bus: a few cycles' worth (a wake-up late by
/// some milliseconds), so that a flood cannot hold the loop.
pub const FRAMES_PER_WAKE: usize = 256;

fn nanos(d: Duration) -> Nanos {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Runs `core` until it ends or the process is asked to terminate: waits (until the core's
/// timer, the next heartbeat or the wake's idle time), hands it what came (its messages at
/// the wake-up, then its polled inputs before each poll, its host's events), carries out what
/// they caused, then hands it its timer when due and carries out what that caused (a failed
/// send is told before the timer moves on), and journals each of these calls as it makes it.
/// Returns how the core ended; on a termination request the core is told
/// (`Core::handle_terminate`) and its outputs carried out first (`Exit::Done` if it gives no
/// end), unless it ends in its own time (`Core::ends_at_terminate`).
///
/// # Errors
/// A port cannot be had or used.
pub fn drive<C: Core>(
    shell: &mut Shell,
    core: &mut C,
    wake: &mut impl Wake<C>,
) -> Result<Exit, RuntimeError> {
    drive_on_bus(shell, core, wake, &mut NoBus)
}

/// What the driver carries a core's outputs out with.
struct Hands<'a, W, B> {
    shell: &'a mut Shell,
    ports: Ports,
    wake: &'a mut W,
    bus: &'a mut B,
    polled: &'static [Topic],
    /// The core measures its own latency (else: each output's time from the wake-up).
    own_latency: bool,
}

impl<W, B: Frames> Hands<'_, W, B> {
    /// Hands the core every event its host has, each journaled, at `now`.
    fn host_events<C: Core>(&mut self, core: &mut C, now: Nanos)
    where
        W: Wake<C>,
    {
        while let Some(e) = self.wake.host_event(core) {
            self.shell.journal.host(&e, now);
            core.handle_host(&e, now);
        }
    }

    /// Carries out the core's outputs until it has none, its polled inputs handed to it
    /// before each poll; the end it gave, if it did.
    fn carry_out<C: Core>(
        &mut self,
        core: &mut C,
        woke: Nanos,
    ) -> Result<Option<Exit>, RuntimeError>
    where
        W: Wake<C>,
    {
        let (mut exit, mut sent) = (None, false);
        loop {
            for &topic in self.polled {
                if core.wants(topic) {
                    let journal = &mut self.shell.journal;
                    self.ports.receive_topic(topic, |m, sender| {
                        journal.message(&m, sender, woke);
                        core.handle_message_from(&m, sender, woke);
                    })?;
                }
            }
            let o = core.poll_output();
            self.shell.journal.poll(o.is_some());
            let Some(o) = o else { break };
            match o {
                Output::Publish(m) => {
                    self.wake.before_publish(&m);
                    self.ports.publish(&m)?;
                    let now = monotonic_ns();
                    self.shell.journal.published(now);
                    core.handle_carried_out(now);
                    self.wake.published(&m);
                    if !self.own_latency && m.cycle().is_some() {
                        self.shell.beacon.record_latency(now - woke);
                    }
                }
                Output::Send(f) => {
                    if let Err(e) = self.bus.send(&f) {
                        let now = monotonic_ns();
                        self.shell.journal.send_error(&f, now);
                        core.handle_send_error(&f, &e.to_string(), now);
                    } else {
                        sent = true;
                        let now = monotonic_ns();
                        self.shell.journal.published(now);
                        core.handle_carried_out(now);
                        if !self.own_latency {
                            self.shell.beacon.record_latency(now - woke);
                        }
                    }
                }
                Output::Measured(Measured::Latency(ns)) => self.shell.beacon.record_latency(ns),
                Output::Measured(Measured::TickLate(ns)) => self.shell.beacon.record_jitter(ns),
                Output::Log(l) => self.shell.say(&l),
                Output::Exit(e) => exit = exit.or(Some(e)),
                Output::Spawn(_)
                | Output::Signal(..)
                | Output::StatusPublished
                | Output::Answer(_)
                | Output::Look
                | Output::Ask(_) => {
                    self.wake.carry_out(core, &o);
                    self.host_events(core, monotonic_ns());
                }
            }
        }
        if sent {
            self.wake.sent_frames();
        }
        Ok(exit)
    }
}

/// [`drive`] for a core on the CAN bus: after its messages the frames that wait on `bus` (at
/// most what the wake's `frame_budget` says) go to the core, and the frames it returns go
/// out on `bus`; a bus that cannot be read or written is told to the core, and so are the
/// transport's counts when they change. Every frame, error and count is journaled.
///
/// # Errors
/// A port cannot be had or used.
pub fn drive_on_bus<C: Core, W: Wake<C>, B: Frames>(
    shell: &mut Shell,
    core: &mut C,
    wake: &mut W,
    bus: &mut B,
) -> Result<Exit, RuntimeError> {
    let ports = Ports::of(&shell.rt, core)?;
    run(shell, ports, core, wake, bus)
}

/// [`drive`] on `ports` opened before the core was made (a recorder listens before it makes
/// its file, so that a launcher waiting for the file knows it is listening).
///
/// # Errors
/// A port cannot be used.
pub fn drive_opened<C: Core>(
    shell: &mut Shell,
    ports: Ports,
    core: &mut C,
    wake: &mut impl Wake<C>,
) -> Result<Exit, RuntimeError> {
    run(shell, ports, core, wake, &mut NoBus)
}

fn run<C: Core, W: Wake<C>, B: Frames>(
    shell: &mut Shell,
    ports: Ports,
    core: &mut C,
    wake: &mut W,
    bus: &mut B,
) -> Result<Exit, RuntimeError> {
    let mut hands = Hands {
        ports,
        shell,
        wake,
        bus,
        polled: core.polled_inputs(),
        own_latency: core.measures_latency(),
    };
    let mut counts = TransportCounts::default();
    let mut budgets = [0_u32; Topic::ALL.len()];
    // a core that waits for a topic has said so once, and looked once more before it sleeps
    let (mut asked, mut look_again) = (false, false);
    let mut terminated = false;
    loop {
        if !terminated && !hands.shell.keep_running() {
            terminated = true;
            let now = monotonic_ns();
            hands.shell.journal.terminate(now);
            core.handle_terminate(now);
            let exit = hands.carry_out(core, now)?;
            if exit.is_some() || core.ends_at_terminate() {
                return Ok(exit.unwrap_or(Exit::Done));
            }
        }
        if !std::mem::take(&mut look_again) {
            let now = monotonic_ns();
            let timer = core.poll_timeout();
            let until = timer
                .unwrap_or(u64::MAX)
                .min(hands.shell.beacon.next_due())
                .min(now.saturating_add(nanos(hands.wake.idle())));
            hands
                .wake
                .wait(core, until, timer.is_some_and(|t| t <= until));
        }
        let woke = monotonic_ns();
        if hands.shell.supervisor_died() {
            hands.shell.journal.supervisor_gone(woke);
            core.handle_supervisor_gone(woke);
        }
        hands.ports.close_unused(core);
        for &t in core.inputs() {
            budgets[usize::from(t.code())] = hands.wake.budget(core, t);
        }
        let journal = &mut hands.shell.journal;
        hands.ports.receive_budgeted(
            hands.polled,
            |t| budgets[usize::from(t.code())],
            |m, sender| {
                journal.message(&m, sender, woke);
                core.handle_message_from(&m, sender, woke);
            },
        )?;
        for _ in 0..hands.wake.frame_budget(core) {
            match hands.bus.receive() {
                Ok(Some(f)) => {
                    hands.shell.journal.frame(&f, woke);
                    core.handle_frame(&f, woke);
                }
                Ok(None) => break,
                Err(e) => {
                    hands.shell.journal.receive_error(woke);
                    core.handle_receive_error(&e.to_string(), woke);
                    break;
                }
            }
        }
        hands.host_events(core, woke);
        let c = hands.bus.counts();
        if c != counts {
            hands.shell.journal.transport(&counts, &c, woke);
            counts = c;
            core.handle_transport_counts(&c, woke);
        }
        let mut exit = hands.carry_out(core, woke)?;
        if exit.is_none() && core.poll_timeout().is_some_and(|t| t <= woke) {
            hands.shell.journal.timeout(woke);
            core.handle_timeout(woke);
            exit = hands.carry_out(core, woke)?;
        }
        if let Some(e) = exit {
            return Ok(e);
        }
        match core.waits_for() {
            Some(topic) if !asked => {
                asked = true;
                look_again = hands.wake.wait_for(topic);
            }
            Some(_) => {}
            None => asked = false,
        }
        hands.shell.publish_journal();
        hands.shell.beacon.tick(&core.status());
    }
}
