//! How a muscle node is woken and whom it wakes ([`NodeWake`]): the 1 kHz path's latch (or
//! iceoryx2's events with `--wake event`), under the one driver (`runtime::driver`).

use std::time::Duration;

use cores::Nanos;
use runtime::args::WakeArg;
use runtime::driver::Wake;
use runtime::{CycleLatch, Doorbell, Inbox, Runtime, RuntimeError, monotonic_ns};
use shared_types::{Message, Topic, WAKE_GATEWAY, WAKE_MUSCLES};

enum By {
    /// The cycle latch: the generation seen last.
    Futex { seen: u32 },
    Event {
        inbox: Box<Inbox>,
        gateway: Box<Doorbell>,
    },
}

/// A node's wake: it waits for its sensors, receives only what the latch says is there, and
/// says its command is out (the cycle latch is open either way: it also counts the
/// supervisor's statuses).
pub struct NodeWake {
    latch: CycleLatch,
    by: By,
    muscle: usize,
    count: usize,
    /// Sensor samples there are to receive: as many as the latch was rung since the last wait
    /// (each ring follows a publication, so they are there); all there are after a timeout,
    /// an event or a look again.
    sensors: u32,
    /// The supervisor's statuses seen (none yet: the first wake-up looks).
    statuses: u32,
}

impl core::fmt::Debug for NodeWake {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("NodeWake")
            .field("muscle", &self.muscle)
            .field("futex", &matches!(self.by, By::Futex { .. }))
            .finish_non_exhaustive()
    }
}

impl NodeWake {
    /// The wake of muscle `muscle` (of `count`), by `wake`.
    ///
    /// # Errors
    /// The latch or an event service cannot be opened.
    pub fn open(
        rt: &Runtime,
        latch: CycleLatch,
        wake: WakeArg,
        muscle: usize,
        count: usize,
    ) -> Result<Self, RuntimeError> {
        let by = match wake {
            WakeArg::Futex => By::Futex {
                seen: latch.muscles_generation(),
            },
            WakeArg::Event => By::Event {
                inbox: Box::new(Inbox::open(rt, WAKE_MUSCLES)?),
                gateway: Box::new(Doorbell::open(rt, WAKE_GATEWAY)?),
            },
        };
        Ok(Self {
            statuses: latch.status_generation().wrapping_sub(1),
            latch,
            by,
            muscle,
            count,
            sensors: u32::MAX,
        })
    }
}

impl<C: ?Sized> Wake<C> for NodeWake {
    /// The futex's timeout is a high-resolution timer: a long one is never the next to
    /// expire, so it costs no reprogramming of the timer when the wake-up comes first.
    fn idle(&self) -> Duration {
        match self.by {
            By::Futex { .. } => Duration::from_millis(20),
            By::Event { .. } => Duration::from_millis(1),
        }
    }

    fn wait(&mut self, _core: &C, until: Nanos, _deadline: bool) {
        let timeout = Duration::from_nanos(until.saturating_sub(monotonic_ns()));
        self.sensors = match &mut self.by {
            By::Futex { seen } => match self.latch.wait_muscles(seen, timeout) {
                0 => u32::MAX,
                rings => rings,
            },
            By::Event { inbox, .. } => {
                inbox.wait(timeout);
                u32::MAX
            }
        };
    }

    fn budget(&mut self, _core: &C, topic: Topic) -> u32 {
        match topic {
            Topic::MuscleSensors => self.sensors,
            Topic::SupervisorStatus => self.latch.statuses_to_take(&mut self.statuses),
            _ => u32::MAX,
        }
    }

    fn published(&mut self, message: &Message) {
        if let Message::MuscleCommand(c) = message {
            match &self.by {
                By::Futex { .. } => self.latch.command_in(c.cycle, self.muscle, self.count),
                By::Event { gateway, .. } => gateway.ring(),
            }
        }
    }

    /// Lockstep: a node that found no references says it waits for them (the controller's
    /// next publication rings) and looks once more before it sleeps
    /// (see `CycleLatch::want_references`).
    fn wait_for(&mut self, topic: Topic) -> bool {
        if topic != Topic::MuscleReferences {
            return false;
        }
        if let By::Futex { .. } = self.by {
            self.latch.want_references();
        }
        self.sensors = u32::MAX;
        true
    }
}
