//! The loop every core runs under, as a state machine with its IO behind a trait ([`Io`]):
//! what a process's driver decides (the order in which a wake-up hands its core the
//! termination request, the supervisor's death, its messages, its frames, its host's events
//! and its timer; when outputs go out and polled inputs come in; what is journaled; when it
//! looks again at once) is here, once. A process drives it over iceoryx2, its CAN bus and the
//! wall clock (`runtime::driver`); the deterministic simulation drives the very same over
//! simulated shared memory, a simulated wire and simulated time.
//!
//! A turn is [`Driver::poll_wait`] (the termination request, then how long to wait) and,
//! after the wait, [`Driver::handle_wake`] (everything that came, and what it caused).

use can_codec::Frame;
use shared_types::{Message, Topic};

use crate::journal::Journal;
use crate::{Core, Exit, HostEvent, Log, Measured, Nanos, Output, Sender, TransportCounts};

/// The most frames one wake-up takes from the bus by default: a few cycles' worth (a wake-up
/// late by some milliseconds), so that a flood cannot hold the loop.
pub const FRAMES_PER_WAKE: usize = 256;

/// What the driver does its IO with: the ports, the bus, the host, the clock, the heartbeat
/// and the journal of one process. A process's are iceoryx2's and the kernel's; a
/// simulation's are simulated.
pub trait Io<C: ?Sized> {
    /// A port that cannot be had or used (the loop ends with it).
    type Error;

    /// The time now (CLOCK_MONOTONIC, or the simulated clock).
    fn now(&mut self) -> Nanos;

    /// The longest it waits when nothing comes (`Nanos::MAX`: as long as it takes).
    fn idle_ns(&self) -> Nanos;

    /// When the process's next heartbeat is due (`Nanos::MAX`: it sends none).
    fn heartbeat_due(&self) -> Nanos;

    /// Whether the process was asked to terminate (SIGINT, SIGTERM).
    fn terminate_requested(&mut self) -> bool;

    /// True once, when the supervisor that started the process is first seen gone.
    fn supervisor_died(&mut self) -> bool;

    /// Closes the subscriptions `core` no longer takes (`Core::takes`).
    fn close_unused(&mut self, core: &C);

    /// How many messages of `topic` to take at this wake-up at most (`u32::MAX`: all there
    /// are), asked once per wake-up before any is taken.
    fn budget(&mut self, core: &C, topic: Topic) -> u32 {
        let _ = (core, topic);
        u32::MAX
    }

    /// The next message of `topic` that waits, with who published it (never blocks).
    ///
    /// # Errors
    /// The topic's port cannot be read.
    fn receive(&mut self, core: &C, topic: Topic)
    -> Result<Option<(Message, Sender)>, Self::Error>;

    /// How many frames to take from the bus at this wake-up at most.
    fn frame_budget(&mut self, core: &C) -> usize {
        let _ = core;
        FRAMES_PER_WAKE
    }

    /// The next frame that waits on the bus (never blocks; none: no bus).
    ///
    /// # Errors
    /// The bus could not be read: its words for the core.
    fn receive_frame(&mut self, core: &C) -> Result<Option<Frame>, String> {
        let _ = core;
        Ok(None)
    }

    /// The core has been handed the message or frame just received (a simulation checks
    /// what it made of it).
    fn received(&mut self, core: &C) {
        let _ = core;
    }

    /// What only the bus's transport counts.
    fn transport_counts(&self) -> TransportCounts {
        TransportCounts::default()
    }

    /// The host's next event, if one is there.
    fn host_event(&mut self, core: &C) -> Option<HostEvent> {
        let _ = core;
        None
    }

    /// Publishes `message` on its topic.
    ///
    /// # Errors
    /// The topic's port cannot be written.
    fn publish(&mut self, message: &Message) -> Result<(), Self::Error>;

    /// `message` was published and the core told: ring whoever waits for it.
    fn published(&mut self, message: Message) {
        let _ = message;
    }

    /// Queues `frame` for the bus.
    ///
    /// # Errors
    /// It could not be queued: the bus's words for the core.
    fn send(&mut self, frame: &Frame) -> Result<(), String> {
        let _ = frame;
        Err("this process has no bus".to_owned())
    }

    /// Frames were sent at this wake-up: ring whoever reads them.
    fn sent_frames(&mut self) {}

    /// Carries out an output of the host's (`Output::Spawn`, `Signal`, `StatusPublished`,
    /// `Answer`, `Look`, `Ask`); what it causes comes back through [`Self::host_event`].
    fn carry_out(&mut self, core: &C, output: &Output) {
        let _ = (core, output);
    }

    /// A timing figure for the heartbeat: the core's own, or the time from a wake-up to an
    /// output the driver carried out (`Measured::Latency`).
    fn measured(&mut self, figure: Measured) {
        let _ = figure;
    }

    /// Says a log line.
    fn say(&mut self, log: &Log);

    /// The core cannot go on without the next message of `topic`: tell its publisher. True
    /// to look once more at once, before the next wait.
    fn wait_for(&mut self, topic: Topic) -> bool {
        let _ = topic;
        false
    }

    /// The journal every call is written to (none: a run that is not journaled).
    fn journal(&mut self) -> Option<&mut Journal> {
        None
    }

    /// A wake-up is done: the heartbeat if one is due, the journal's full batches.
    fn woke(&mut self, core: &C) {
        let _ = core;
    }
}

/// What the driver does next.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Next {
    /// The core ended: how.
    Exit(Exit),
    /// Wait until `until` at most, or until an input may have come; `deadline`: `until` is
    /// the core's timer (a precise wait).
    Wait { until: Nanos, deadline: bool },
    /// Look again at once (the core waits for a topic whose publisher was told).
    Now,
}

/// The loop's state between wake-ups.
#[derive(Debug, Clone)]
pub struct Driver {
    polled: &'static [Topic],
    /// The core measures its own latency (else: each output's time from the wake-up).
    own_latency: bool,
    counts: TransportCounts,
    budgets: [u32; Topic::ALL.len()],
    asking: Asking,
    terminated: bool,
}

/// Whether the core waits for a topic whose publisher was told.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Asking {
    /// It waits for none (or has not been seen to).
    No,
    /// Its publisher was told once; `look_again`: it asked to look once more at once.
    Told { look_again: bool },
}

fn journal<C: ?Sized, I: Io<C>>(io: &mut I, write: impl FnOnce(&mut Journal)) {
    if let Some(j) = io.journal() {
        write(j);
    }
}

impl Driver {
    /// The driver of `core`.
    #[must_use]
    pub fn new<C: Core + ?Sized>(core: &C) -> Self {
        Self {
            polled: core.polled_inputs(),
            own_latency: core.measures_latency(),
            counts: TransportCounts::default(),
            budgets: [0; Topic::ALL.len()],
            asking: Asking::No,
            terminated: false,
        }
    }

    /// Whether the process was asked to terminate (and its core told).
    #[must_use]
    pub fn terminated(&self) -> bool {
        self.terminated
    }

    /// Before a wait: a termination request (the first) is handed to the core and its
    /// outputs carried out; then when to wake: the core's timer, the next heartbeat or the
    /// idle time, whichever comes first.
    ///
    /// # Errors
    /// A port cannot be used.
    pub fn poll_wait<C: Core + ?Sized, I: Io<C>>(
        &mut self,
        core: &mut C,
        io: &mut I,
    ) -> Result<Next, I::Error> {
        if !self.terminated && io.terminate_requested() {
            self.terminated = true;
            let now = io.now();
            journal(io, |j| j.terminate(now));
            core.handle_terminate(now);
            let exit = self.carry_out(core, io, now)?;
            if exit.is_some() || core.ends_at_terminate() {
                return Ok(Next::Exit(exit.unwrap_or(Exit::Done)));
            }
        }
        if self.asking == (Asking::Told { look_again: true }) {
            self.asking = Asking::Told { look_again: false };
            return Ok(Next::Now);
        }
        let now = io.now();
        let timer = core.poll_timeout();
        let until = timer
            .unwrap_or(Nanos::MAX)
            .min(io.heartbeat_due())
            .min(now.saturating_add(io.idle_ns()));
        Ok(Next::Wait {
            until,
            deadline: timer.is_some_and(|t| t <= until),
        })
    }

    /// After a wait: hands the core what came (the supervisor's death, its messages but the
    /// polled ones, its frames, its host's events, the transport's counts when they change),
    /// carries out what they caused (its polled inputs handed to it before each poll), then
    /// its timer when due and what that caused (a failed send is told before the timer moves
    /// on); journals each of these calls as it makes it. Returns the end the core gave.
    ///
    /// # Errors
    /// A port cannot be used.
    pub fn handle_wake<C: Core + ?Sized, I: Io<C>>(
        &mut self,
        core: &mut C,
        io: &mut I,
    ) -> Result<Option<Exit>, I::Error> {
        let woke = io.now();
        if io.supervisor_died() {
            journal(io, |j| j.supervisor_gone(woke));
            core.handle_supervisor_gone(woke);
        }
        io.close_unused(core);
        for &t in core.inputs() {
            self.budgets[usize::from(t.code())] = io.budget(core, t);
        }
        for &t in core.inputs() {
            if !self.polled.contains(&t) {
                Self::take(core, io, t, self.budgets[usize::from(t.code())], woke)?;
            }
        }
        for _ in 0..io.frame_budget(core) {
            match io.receive_frame(core) {
                Ok(Some(f)) => {
                    journal(io, |j| j.frame(&f, woke));
                    core.handle_frame(&f, woke);
                    io.received(core);
                }
                Ok(None) => break,
                Err(e) => {
                    journal(io, |j| j.receive_error(woke));
                    core.handle_receive_error(&e, woke);
                    break;
                }
            }
        }
        Self::host_events(core, io, woke);
        let c = io.transport_counts();
        if c != self.counts {
            let before = self.counts;
            journal(io, |j| j.transport(&before, &c, woke));
            self.counts = c;
            core.handle_transport_counts(&c, woke);
        }
        let mut exit = self.carry_out(core, io, woke)?;
        if exit.is_none() && core.poll_timeout().is_some_and(|t| t <= woke) {
            journal(io, |j| j.timeout(woke));
            core.handle_timeout(woke);
            exit = self.carry_out(core, io, woke)?;
        }
        if exit.is_some() {
            return Ok(exit);
        }
        match (core.waits_for(), self.asking) {
            (Some(topic), Asking::No) => {
                self.asking = Asking::Told {
                    look_again: io.wait_for(topic),
                };
            }
            (Some(_), Asking::Told { .. }) => {}
            (None, _) => self.asking = Asking::No,
        }
        io.woke(core);
        Ok(None)
    }

    /// Hands the core at most `budget` messages of `topic`, each journaled.
    fn take<C: Core + ?Sized, I: Io<C>>(
        core: &mut C,
        io: &mut I,
        topic: Topic,
        budget: u32,
        now: Nanos,
    ) -> Result<(), I::Error> {
        for _ in 0..budget {
            let Some((m, sender)) = io.receive(core, topic)? else {
                break;
            };
            journal(io, |j| j.message(&m, sender, now));
            core.handle_message_from(&m, sender, now);
            io.received(core);
        }
        Ok(())
    }

    /// Hands the core every event its host has, each journaled, at `now`.
    fn host_events<C: Core + ?Sized, I: Io<C>>(core: &mut C, io: &mut I, now: Nanos) {
        while let Some(e) = io.host_event(core) {
            journal(io, |j| j.host(&e, now));
            core.handle_host(&e, now);
        }
    }

    /// Carries out the core's outputs until it has none, its polled inputs handed to it
    /// before each poll; the end it gave, if it did.
    fn carry_out<C: Core + ?Sized, I: Io<C>>(
        &self,
        core: &mut C,
        io: &mut I,
        woke: Nanos,
    ) -> Result<Option<Exit>, I::Error> {
        let (mut exit, mut sent) = (None, false);
        loop {
            for &topic in self.polled {
                if core.wants(topic) {
                    Self::take(core, io, topic, u32::MAX, woke)?;
                }
            }
            let o = core.poll_output();
            journal(io, |j| j.poll(o.is_some()));
            let Some(o) = o else { break };
            match o {
                Output::Publish(m) => {
                    io.publish(&m)?;
                    let now = io.now();
                    journal(io, |j| j.published(now));
                    core.handle_carried_out(now);
                    let of_a_cycle = m.cycle().is_some();
                    io.published(m);
                    if !self.own_latency && of_a_cycle {
                        io.measured(Measured::Latency(now.saturating_sub(woke)));
                    }
                }
                Output::Send(f) => {
                    if let Err(e) = io.send(&f) {
                        let now = io.now();
                        journal(io, |j| j.send_error(&f, now));
                        core.handle_send_error(&f, &e, now);
                    } else {
                        sent = true;
                        let now = io.now();
                        journal(io, |j| j.published(now));
                        core.handle_carried_out(now);
                        if !self.own_latency {
                            io.measured(Measured::Latency(now.saturating_sub(woke)));
                        }
                    }
                }
                Output::Measured(figure) => io.measured(figure),
                Output::Log(l) => io.say(&l),
                Output::Exit(e) => exit = exit.or(Some(e)),
                Output::Spawn(_)
                | Output::Signal(..)
                | Output::StatusPublished
                | Output::Answer(_)
                | Output::Look
                | Output::Ask(_) => {
                    io.carry_out(core, &o);
                    let now = io.now();
                    Self::host_events(core, io, now);
                }
            }
        }
        if sent {
            io.sent_frames();
        }
        Ok(exit)
    }
}

#[cfg(test)]
mod tests;
