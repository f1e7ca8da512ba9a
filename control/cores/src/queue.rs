//! Messages waiting for their cycle's turn, oldest first (a core that needs several inputs of
//! the same cycle keeps each stream in one).
//!
//! A stream's cycles move in a window, as AUTOSAR E2E profile 5 has its counters do: a message
//! more than [`CYCLE_WINDOW`] cycles from the newest one taken (ahead: forged or wild; behind:
//! from a sender that started anew) is rejected and counted, so that no single message can
//! block the queue (one far ahead would stay at its front for good). A run of
//! [`RESYNC_AFTER`] rejected messages that follow each other within the window is the
//! stream's new base: it is taken, and what the queue held outside the window is dropped.

use std::collections::VecDeque;

use shared_types::{
    JointState, LengthSample, MocapFrame, MuscleCommand, MuscleReferences, MuscleSensors, Reference,
};

/// A message that belongs to a cycle.
pub trait Cycled: Copy {
    fn cycle(&self) -> u64;
}

macro_rules! cycled {
    ($($t:ty),*) => {
        $(impl Cycled for $t {
            fn cycle(&self) -> u64 {
                self.cycle
            }
        })*
    };
}

cycled!(
    MuscleSensors,
    MocapFrame,
    JointState,
    Reference,
    MuscleReferences,
    MuscleCommand,
    LengthSample
);

/// A value tagged with its cycle.
impl<T: Copy> Cycled for (u64, T) {
    fn cycle(&self) -> u64 {
        self.0
    }
}

/// How far a stream's cycle may move from the newest one taken (one second of cycles: more
/// than any stall a process rides through).
pub const CYCLE_WINDOW: u64 = 1_000;

/// Rejected messages in a row, each following the last within the window, that make the
/// stream's new base.
pub const RESYNC_AFTER: u32 = 3;

/// Where a stream's cycle may go: within [`CYCLE_WINDOW`] of the newest one taken.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleWindow {
    /// The newest cycle taken.
    newest: Option<u64>,
    /// Rejected messages that follow each other: the last one's cycle and how many.
    run: Option<(u64, u32)>,
    rejected: u64,
    resyncs: u64,
}

/// What the window says of a message's cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InWindow {
    Taken,
    /// Outside the window: not taken (counted).
    Rejected,
    /// It ends a consistent run outside the window: taken as the stream's new base.
    NewBase,
}

impl CycleWindow {
    /// The verdict on `cycle`.
    pub fn check(&mut self, cycle: u64) -> InWindow {
        let Some(newest) = self.newest else {
            self.newest = Some(cycle);
            return InWindow::Taken;
        };
        if cycle.abs_diff(newest) <= CYCLE_WINDOW {
            self.newest = Some(newest.max(cycle));
            self.run = None;
            return InWindow::Taken;
        }
        let run = match self.run {
            Some((prev, k)) if cycle > prev && cycle - prev <= CYCLE_WINDOW => k + 1,
            _ => 1,
        };
        if run < RESYNC_AFTER {
            self.run = Some((cycle, run));
            self.rejected += 1;
            return InWindow::Rejected;
        }
        self.resyncs += 1;
        self.run = None;
        self.newest = Some(cycle);
        InWindow::NewBase
    }

    /// Messages rejected for a cycle outside the window.
    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.rejected
    }

    /// Times a run of rejected messages became the stream's new base.
    #[must_use]
    pub fn resyncs(&self) -> u64 {
        self.resyncs
    }
}

/// Messages waiting for their cycle, oldest first.
#[derive(Debug, Clone)]
pub struct CycleQueue<T: Cycled> {
    items: VecDeque<T>,
    limit: usize,
    window: CycleWindow,
}

impl<T: Cycled> CycleQueue<T> {
    /// Room for `limit` messages, allocated once; beyond it the oldest is dropped (as a
    /// subscriber buffer with safe overflow drops it).
    #[must_use]
    pub fn new(limit: usize) -> Self {
        Self {
            items: VecDeque::with_capacity(limit.max(1)),
            limit: limit.max(1),
            window: CycleWindow::default(),
        }
    }

    /// Messages rejected for a cycle outside the window.
    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.window.rejected()
    }

    /// Times a run of rejected messages became the stream's new base.
    #[must_use]
    pub fn resyncs(&self) -> u64 {
        self.window.resyncs()
    }

    /// Adds a message (if its cycle is in the window); returns whether one was dropped to
    /// make room.
    pub fn push(&mut self, item: T) -> bool {
        let cycle = item.cycle();
        match self.window.check(cycle) {
            InWindow::Taken => {}
            InWindow::Rejected => return false,
            // the sender's new base: what the queue holds from the old one goes
            InWindow::NewBase => self
                .items
                .retain(|m| m.cycle().abs_diff(cycle) <= CYCLE_WINDOW),
        }
        let full = self.items.len() >= self.limit;
        if full {
            self.items.pop_front();
        }
        self.items.push_back(item);
        full
    }

    /// The oldest message, if any.
    #[must_use]
    pub fn front(&self) -> Option<T> {
        self.items.front().copied()
    }

    pub fn pop(&mut self) -> Option<T> {
        self.items.pop_front()
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.items.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Forgets every message.
    pub fn clear(&mut self) {
        self.items.clear();
    }

    /// Whether a message newer than `cycle` is waiting: the one of `cycle` will never come (it
    /// was published before this process subscribed, e.g. after a restart).
    #[must_use]
    pub fn passed(&self, cycle: u64) -> bool {
        self.items.front().is_some_and(|m| m.cycle() > cycle)
    }

    /// The message of `cycle`: older ones are dropped, a newer one stays; `None` while it has
    /// not arrived.
    pub fn take(&mut self, cycle: u64) -> Option<T> {
        while self.items.front().is_some_and(|m| m.cycle() < cycle) {
            self.items.pop_front();
        }
        if self.items.front().is_some_and(|m| m.cycle() == cycle) {
            self.items.pop_front()
        } else {
            None
        }
    }

    /// The newest message of `cycle` or before (older ones dropped); `None` if there is none.
    pub fn take_up_to(&mut self, cycle: u64) -> Option<T> {
        let mut last = None;
        while self.items.front().is_some_and(|m| m.cycle() <= cycle) {
            last = self.items.pop_front();
        }
        last
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_message_far_ahead_is_rejected_and_blocks_nothing() {
        let mut q: CycleQueue<(u64, u8)> = CycleQueue::new(8);
        q.push((10, 0));
        q.push((1 << 31, 0));
        q.push((11, 0));
        assert_eq!(q.rejected(), 1);
        assert_eq!(q.take(10), Some((10, 0)));
        assert_eq!(q.take(11), Some((11, 0)), "nothing stands in front of it");
        assert!(!q.passed(11));
        // so is one far behind (a replay of a run long gone)
        q.push((12, 0));
        assert!(
            !q.push((12 - 12, 0)) && q.rejected() == 1,
            "0 is within the window of 12"
        );
        q.push((5_000, 0));
        assert_eq!(q.rejected(), 2);
    }

    #[test]
    fn a_sender_that_started_anew_is_followed_after_a_consistent_run() {
        let mut q: CycleQueue<(u64, u8)> = CycleQueue::new(8);
        // the first message is a forged one far ahead: the stream's base, for now
        q.push((1 << 31, 0));
        for c in 100..103 {
            q.push((c, 0));
        }
        assert_eq!((q.rejected(), q.resyncs()), (2, 1));
        assert_eq!(
            q.front(),
            Some((102, 0)),
            "the forged one dropped with the old base"
        );
        q.push((103, 0));
        assert_eq!(q.take(103), Some((103, 0)));
        // rejections that do not follow each other make no base
        let mut q: CycleQueue<(u64, u8)> = CycleQueue::new(8);
        q.push((10, 0));
        for c in [1 << 31, 10_000, 1 << 40, 20_000] {
            q.push((c, 0));
        }
        assert_eq!((q.rejected(), q.resyncs()), (4, 0));
    }

    #[test]
    fn a_queue_takes_its_cycle_drops_older_and_keeps_newer() {
        let mut q: CycleQueue<(u64, u8)> = CycleQueue::new(4);
        for c in [3, 4, 6] {
            q.push((c, 0));
        }
        assert_eq!(q.take(4), Some((4, 0)), "3 dropped");
        assert_eq!(q.take(5), None, "6 stays");
        assert!(q.passed(5));
        assert_eq!(q.take_up_to(9), Some((6, 0)));
        assert!(q.is_empty());
        for c in 0..5 {
            let dropped = q.push((c, 0));
            assert_eq!(dropped, c == 4, "the fifth overflows a queue of four");
        }
        assert_eq!(q.front(), Some((1, 0)));
    }
}
