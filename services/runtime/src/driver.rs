//! The one loop every core runs under ([`drive`]): it waits as the process's [`Wake`] says
//! (an inbox, the cycle latch), hands the core what came and its timer, carries out what it
//! returns, and writes the journal itself: every input, every timer and every poll goes
//! through here, so no shell writes one beside its core. A process on the CAN bus hands the
//! driver its bus too ([`drive_on_bus`]): its frames are inputs and outputs like messages.

use std::time::Duration;

use can_codec::Frame;
use cores::{Core, Exit, Nanos, Output};
use shared_types::{Message, Topic};

use crate::shell::{IDLE, Ports, Shell};
use crate::{Inbox, RuntimeError, monotonic_ns};

/// How a process is woken and whom it wakes: the one thing its loop does its own way.
pub trait Wake {
    /// The longest it sleeps when nothing comes (it looks again: its heartbeat, a SIGTERM).
    fn idle(&self) -> Duration;

    /// Waits until `until` (CLOCK_MONOTONIC, ns) at most, or until an input may have come;
    /// `deadline`: `until` is the core's timer (a precise wait).
    fn wait(&mut self, until: Nanos, deadline: bool);

    /// How many messages of `topic` to take at this wake-up at most (`u32::MAX`: all there
    /// are). A wake that knows what came saves the receive that would find a queue empty.
    fn budget(&mut self, topic: Topic) -> u32 {
        let _ = topic;
        u32::MAX
    }

    /// `message` was published: ring whoever waits for it.
    fn published(&mut self, message: &Message) {
        let _ = message;
    }

    /// Frames were sent at this wake-up: ring whoever reads them.
    fn sent_frames(&mut self) {}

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

impl<F: FnMut(&Message)> Wake for InboxWake<'_, F> {
    fn idle(&self) -> Duration {
        IDLE
    }

    fn wait(&mut self, until: Nanos, deadline: bool) {
        self.inbox.wait_until(until, deadline);
    }

    fn published(&mut self, message: &Message) {
        (self.published)(message);
    }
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
/// timer, the next heartbeat or the wake's idle time), hands it what came (its inputs at the
/// wake-up, then its polled inputs before each poll), its timer when due, carries out what it
/// returns, and journals each of these calls as it makes it. Returns how the core ended
/// (`Exit::Done` on a termination request); the outputs it had before its end are carried
/// out first.
///
/// # Errors
/// A port cannot be had or used.
pub fn drive<C: Core>(
    shell: &mut Shell,
    core: &mut C,
    wake: &mut impl Wake,
) -> Result<Exit, RuntimeError> {
    drive_on_bus(shell, core, wake, &mut NoBus)
}

/// [`drive`] for a core on the CAN bus: after its messages the frames that wait on `bus` (at
/// most [`FRAMES_PER_WAKE`]) go to the core, and the frames it returns go out on `bus`; a
/// bus that cannot be read or written is told to the core. Every frame and error is
/// journaled by its frame's key.
///
/// # Errors
/// A port cannot be had or used.
pub fn drive_on_bus<C: Core, B: Frames>(
    shell: &mut Shell,
    core: &mut C,
    wake: &mut impl Wake,
    bus: &mut B,
) -> Result<Exit, RuntimeError> {
    let mut ports = Ports::of(&shell.rt, core)?;
    let polled = core.polled_inputs();
    // a core that waits for a topic has said so once, and looked once more before it sleeps
    let (mut asked, mut look_again) = (false, false);
    while shell.keep_running() {
        if !std::mem::take(&mut look_again) {
            let now = monotonic_ns();
            let timer = core.poll_timeout();
            let until = timer
                .unwrap_or(u64::MAX)
                .min(shell.beacon.next_due())
                .min(now.saturating_add(nanos(wake.idle())));
            wake.wait(until, timer.is_some_and(|t| t <= until));
        }
        let woke = monotonic_ns();
        if shell.supervisor_died() {
            shell.journal.supervisor_gone(woke);
            core.handle_supervisor_gone(woke);
        }
        ports.close_unused(core);
        let journal = &mut shell.journal;
        ports.receive_budgeted(
            polled,
            |t| wake.budget(t),
            |m, sender| {
                journal.message(&m, sender, woke);
                core.handle_message_from(&m, sender, woke);
            },
        )?;
        for _ in 0..FRAMES_PER_WAKE {
            match bus.receive() {
                Ok(Some(f)) => {
                    journal.frame(&f, woke);
                    core.handle_frame(&f, woke);
                }
                Ok(None) => break,
                Err(e) => {
                    journal.receive_error(woke);
                    core.handle_receive_error(&e.to_string(), woke);
                    break;
                }
            }
        }
        if core.poll_timeout().is_some_and(|t| t <= woke) {
            journal.timeout(woke);
            core.handle_timeout(woke);
        }
        let (mut exit, mut sent) = (None, false);
        loop {
            for &topic in polled {
                if core.wants(topic) {
                    let journal = &mut shell.journal;
                    ports.receive_topic(topic, |m, sender| {
                        journal.message(&m, sender, woke);
                        core.handle_message_from(&m, sender, woke);
                    })?;
                }
            }
            let o = core.poll_output();
            shell.journal.poll(o.is_some());
            let Some(o) = o else { break };
            match o {
                Output::Publish(m) => {
                    ports.publish(&m)?;
                    wake.published(&m);
                    let now = monotonic_ns();
                    shell.journal.published(now);
                    if m.cycle().is_some() {
                        shell.beacon.record_latency(now - woke);
                    }
                }
                Output::Send(f) => {
                    if let Err(e) = bus.send(&f) {
                        let now = monotonic_ns();
                        shell.journal.send_error(&f, now);
                        core.handle_send_error(&f, &e.to_string(), now);
                    } else {
                        sent = true;
                        let now = monotonic_ns();
                        shell.journal.published(now);
                        shell.beacon.record_latency(now - woke);
                    }
                }
                Output::Log(l) => shell.say(&l),
                Output::Exit(e) => exit = exit.or(Some(e)),
                // not asked of the cores this loop drives
                Output::Spawn(_) | Output::Signal(..) | Output::StatusPublished => {}
            }
        }
        if sent {
            wake.sent_frames();
        }
        if let Some(e) = exit {
            return Ok(e);
        }
        match core.waits_for() {
            Some(topic) if !asked => {
                asked = true;
                look_again = wake.wait_for(topic);
            }
            Some(_) => {}
            None => asked = false,
        }
        shell.publish_journal();
        shell.beacon.tick(&core.status());
    }
    Ok(Exit::Done)
}
