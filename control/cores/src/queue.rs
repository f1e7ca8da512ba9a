//! Messages waiting for their cycle's turn, oldest first (a core that needs several inputs of
//! the same cycle keeps each stream in one).

use std::collections::VecDeque;

use shared_types::{
    JointState, MocapFrame, MuscleCommand, MuscleReferences, MuscleSensors, Reference,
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
    MuscleCommand
);

/// A value tagged with its cycle.
impl<T: Copy> Cycled for (u64, T) {
    fn cycle(&self) -> u64 {
        self.0
    }
}

/// Messages waiting for their cycle, oldest first.
#[derive(Debug, Clone)]
pub struct CycleQueue<T: Cycled> {
    items: VecDeque<T>,
    limit: usize,
}

impl<T: Cycled> CycleQueue<T> {
    /// Room for `limit` messages, allocated once; beyond it the oldest is dropped (as a
    /// subscriber buffer with safe overflow drops it).
    #[must_use]
    pub fn new(limit: usize) -> Self {
        Self {
            items: VecDeque::with_capacity(limit.max(1)),
            limit: limit.max(1),
        }
    }

    /// Adds a message; returns whether one was dropped to make room.
    pub fn push(&mut self, item: T) -> bool {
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
