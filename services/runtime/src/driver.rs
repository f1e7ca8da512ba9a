//! The one loop every core runs under ([`drive`]), in a process: the loop's rules are
//! `cores::driver` (the simulation runs the same), its IO here: it waits as the process's
//! [`Wake`] says (an inbox, the cycle latch), hands the core what came and its timer over
//! iceoryx2, carries out what it returns, and writes the journal itself: every input, every
//! timer and every poll goes through here, so no shell writes one beside its core. A process on the CAN bus hands the
//! driver its bus too ([`drive_on_bus`]): its frames are inputs and outputs like messages.

use std::time::Duration;

use can_codec::Frame;
use cores::driver::{Driver, Io, Next};
use cores::journal::Journal;
use cores::{Core, Exit, HostEvent, Log, Measured, Nanos, Output, Sender, TransportCounts};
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

pub use cores::driver::FRAMES_PER_WAKE;

fn nanos(d: Duration) -> Nanos {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Runs `core` until it ends or the process is asked to terminate, under the one loop
/// ([`cores::driver::Driver`]): waits (until the core's timer, the next heartbeat or the
/// wake's idle time), hands it what came (its messages at the wake-up, then its polled inputs
/// before each poll, its host's events), carries out what they caused, then hands it its
/// timer when due and carries out what that caused, and journals each of these calls as it
/// makes it. Returns how the core ended; on a termination request the core is told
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

/// The driver's IO in a process: the shell's ports, heartbeat and journal, the wake's waits,
/// the bus, the wall clock.
struct Hands<'a, W, B> {
    shell: &'a mut Shell,
    ports: Ports,
    wake: &'a mut W,
    bus: &'a mut B,
}

impl<C: Core, W: Wake<C>, B: Frames> Io<C> for Hands<'_, W, B> {
    type Error = RuntimeError;

    fn now(&mut self) -> Nanos {
        monotonic_ns()
    }

    fn idle_ns(&self) -> Nanos {
        nanos(self.wake.idle())
    }

    fn heartbeat_due(&self) -> Nanos {
        self.shell.beacon.next_due()
    }

    fn terminate_requested(&mut self) -> bool {
        !self.shell.keep_running()
    }

    fn supervisor_died(&mut self) -> bool {
        self.shell.supervisor_died()
    }

    fn close_unused(&mut self, core: &C) {
        self.ports.close_unused(core);
    }

    fn budget(&mut self, core: &C, topic: Topic) -> u32 {
        self.wake.budget(core, topic)
    }

    fn receive(
        &mut self,
        _core: &C,
        topic: Topic,
    ) -> Result<Option<(Message, Sender)>, RuntimeError> {
        self.ports.next(topic)
    }

    fn frame_budget(&mut self, core: &C) -> usize {
        self.wake.frame_budget(core)
    }

    fn receive_frame(&mut self, _core: &C) -> Result<Option<Frame>, String> {
        self.bus.receive().map_err(|e| e.to_string())
    }

    fn transport_counts(&self) -> TransportCounts {
        self.bus.counts()
    }

    fn host_event(&mut self, core: &C) -> Option<HostEvent> {
        self.wake.host_event(core)
    }

    fn publish(&mut self, message: &Message) -> Result<(), RuntimeError> {
        self.wake.before_publish(message);
        self.ports.publish(message)
    }

    fn published(&mut self, message: Message) {
        self.wake.published(&message);
    }

    fn send(&mut self, frame: &Frame) -> Result<(), String> {
        self.bus.send(frame).map_err(|e| e.to_string())
    }

    fn sent_frames(&mut self) {
        self.wake.sent_frames();
    }

    fn carry_out(&mut self, core: &C, output: &Output) {
        self.wake.carry_out(core, output);
    }

    fn measured(&mut self, figure: Measured) {
        match figure {
            Measured::Latency(ns) => self.shell.beacon.record_latency(ns),
            Measured::TickLate(ns) => self.shell.beacon.record_jitter(ns),
        }
    }

    fn say(&mut self, log: &Log) {
        self.shell.say(log);
    }

    fn wait_for(&mut self, topic: Topic) -> bool {
        self.wake.wait_for(topic)
    }

    fn journal(&mut self) -> Option<&mut Journal> {
        Some(&mut self.shell.journal)
    }

    fn woke(&mut self, core: &C) {
        self.shell.publish_journal();
        self.shell.beacon.tick(&core.status());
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
    let mut driver = Driver::new(core);
    let mut io = Hands {
        shell,
        ports,
        wake,
        bus,
    };
    loop {
        match driver.poll_wait(core, &mut io)? {
            Next::Exit(e) => return Ok(e),
            Next::Wait { until, deadline } => io.wake.wait(core, until, deadline),
            Next::Now => {}
        }
        if let Some(e) = driver.handle_wake(core, &mut io)? {
            return Ok(e);
        }
    }
}
