//! What every process shell of the system shares.
//!
//! - [`Runtime`]: the process's iceoryx2 node, under a system prefix (so that test systems and
//!   real ones never meet), and its ports, opened from the service specs of `shared-types`
//!   with their limits.
//! - [`Deadlines`]: sleeping to absolute deadlines on CLOCK_MONOTONIC (`clock_nanosleep` with
//!   TIMER_ABSTIME), which neither drifts nor rounds like a relative sleep.
//! - [`LoopStats`]: a latency histogram with no allocation after construction (p50, p99,
//!   p99.9, max).
//!
//! The cores the shells run are pure; this crate is the IO they need.

pub mod stats;

use core::fmt::Debug;
use std::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use shared_types::{Pattern, ServiceSpec};

pub use stats::LoopStats;

/// Messages waiting for their cycle's turn, oldest first (a process that needs several inputs
/// of the same cycle keeps each stream in one).
#[derive(Debug, Clone)]
pub struct CycleQueue<T: shared_types::Cycled> {
    items: std::collections::VecDeque<T>,
}

impl<T: shared_types::Cycled> Default for CycleQueue<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: shared_types::Cycled> CycleQueue<T> {
    /// Room for a few cycles, allocated once.
    #[must_use]
    pub fn new() -> Self {
        Self {
            items: std::collections::VecDeque::with_capacity(16),
        }
    }

    pub fn push(&mut self, item: T) {
        self.items.push_back(item);
    }

    /// The oldest message, if any.
    #[must_use]
    pub fn front(&self) -> Option<T> {
        self.items.front().copied()
    }

    pub fn pop(&mut self) -> Option<T> {
        self.items.pop_front()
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

/// Why the runtime could not set something up (each names what it was doing).
#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("invalid system prefix `{0}` (letters, digits, `_`, `-`, at most 32 characters)")]
    Prefix(String),
    #[error("invalid name `{0}`")]
    Name(String),
    #[error("cannot create the iceoryx2 node `{name}`: {message}")]
    Node { name: String, message: String },
    #[error("service `{service}`: {message}")]
    Service { service: String, message: String },
    #[error("service `{0}` is not a {1:?} service")]
    Pattern(String, Pattern),
}

/// A process's node and its ports.
pub struct Runtime {
    node: Node<ipc::Service>,
    prefix: String,
    name: String,
}

impl Debug for Runtime {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Runtime")
            .field("prefix", &self.prefix)
            .field("name", &self.name)
            .finish_non_exhaustive()
    }
}

fn valid_prefix(p: &str) -> bool {
    !p.is_empty()
        && p.len() <= 32
        && p.chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

impl Runtime {
    /// The node `name` of the system `prefix` (files in /dev/shm and /tmp start with
    /// `anthrob_<prefix>_`).
    pub fn new(name: &str, prefix: &str) -> Result<Self, RuntimeError> {
        if !valid_prefix(prefix) {
            return Err(RuntimeError::Prefix(prefix.to_owned()));
        }
        // iceoryx2's own warnings (no config file: defaults are used, which is intended) would
        // go to stderr of every process; errors still do. IOX2_LOG_LEVEL overrides.
        set_log_level_from_env_or(LogLevel::Error);
        let mut config = Config::default();
        let file_prefix = format!("anthrob_{prefix}_");
        config.global.prefix = FileName::new(file_prefix.as_bytes())
            .map_err(|_| RuntimeError::Prefix(prefix.to_owned()))?;
        let node_name = NodeName::new(name).map_err(|_| RuntimeError::Name(name.to_owned()))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| RuntimeError::Node {
                name: name.to_owned(),
                message: format!("{e:?}"),
            })?;
        Ok(Self {
            node,
            prefix: prefix.to_owned(),
            name: name.to_owned(),
        })
    }

    #[must_use]
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    #[must_use]
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn service_name(spec: &ServiceSpec) -> Result<ServiceName, RuntimeError> {
        ServiceName::new(&format!("anthrob/{}", spec.name))
            .map_err(|_| RuntimeError::Name(spec.name.to_owned()))
    }

    fn err(spec: &ServiceSpec, e: impl Debug) -> RuntimeError {
        RuntimeError::Service {
            service: spec.name.to_owned(),
            message: format!("{e:?}"),
        }
    }

    fn pub_sub<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &ServiceSpec,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>,
        RuntimeError,
    > {
        if spec.pattern != Pattern::PublishSubscribe {
            return Err(RuntimeError::Pattern(
                spec.name.to_owned(),
                Pattern::PublishSubscribe,
            ));
        }
        self.node
            .service_builder(&Self::service_name(spec)?)
            .publish_subscribe::<T>()
            .max_publishers(spec.max_publishers)
            .max_subscribers(spec.max_subscribers)
            .max_nodes(spec.max_nodes)
            .subscriber_max_buffer_size(spec.buffer)
            .history_size(0)
            .enable_safe_overflow(true)
            .open_or_create()
            .map_err(|e| Self::err(spec, e))
    }

    pub fn publisher<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &ServiceSpec,
    ) -> Result<Publisher<ipc::Service, T, ()>, RuntimeError> {
        self.pub_sub::<T>(spec)?
            .publisher_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    pub fn subscriber<T: Debug + Copy + ZeroCopySend + 'static>(
        &self,
        spec: &ServiceSpec,
    ) -> Result<Subscriber<ipc::Service, T, ()>, RuntimeError> {
        self.pub_sub::<T>(spec)?
            .subscriber_builder()
            .buffer_size(spec.buffer)
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    fn event(
        &self,
        spec: &ServiceSpec,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, RuntimeError>
    {
        if spec.pattern != Pattern::Event {
            return Err(RuntimeError::Pattern(spec.name.to_owned(), Pattern::Event));
        }
        self.node
            .service_builder(&Self::service_name(spec)?)
            .event()
            .max_notifiers(spec.max_publishers)
            .max_listeners(spec.max_subscribers)
            .max_nodes(spec.max_nodes)
            .open_or_create()
            .map_err(|e| Self::err(spec, e))
    }

    pub fn notifier(&self, spec: &ServiceSpec) -> Result<Notifier<ipc::Service>, RuntimeError> {
        self.event(spec)?
            .notifier_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    pub fn listener(&self, spec: &ServiceSpec) -> Result<Listener<ipc::Service>, RuntimeError> {
        self.event(spec)?
            .listener_builder()
            .create()
            .map_err(|e| Self::err(spec, e))
    }

    /// False once the process was asked to terminate (SIGINT, SIGTERM).
    #[must_use]
    pub fn keep_running(&self) -> bool {
        self.node.wait(Duration::ZERO).is_ok()
    }
}

/// Nanoseconds on CLOCK_MONOTONIC.
#[must_use]
pub fn monotonic_ns() -> u64 {
    clock_gettime(ClockId::CLOCK_MONOTONIC).map_or(0, |t| {
        (t.tv_sec() as u64) * 1_000_000_000 + t.tv_nsec() as u64
    })
}

/// A periodic schedule of absolute deadlines.
#[derive(Debug, Clone, Copy)]
pub struct Deadlines {
    next_ns: u64,
    period_ns: u64,
    misses: u64,
}

impl Deadlines {
    /// Deadlines every `period` starting one period from now.
    #[must_use]
    pub fn new(period: Duration) -> Self {
        let period_ns = period.as_nanos() as u64;
        Self {
            next_ns: monotonic_ns() + period_ns,
            period_ns,
            misses: 0,
        }
    }

    /// Sleeps until the next deadline (not at all if it has passed) and schedules the one after.
    /// Returns how late the wake-up was, in nanoseconds. A deadline found already passed by
    /// more than a period counts as missed, and the schedule skips ahead rather than bursting.
    pub fn wait(&mut self) -> u64 {
        let target = self.next_ns;
        let now = monotonic_ns();
        if now < target {
            let secs = i64::try_from(target / 1_000_000_000).unwrap_or(i64::MAX);
            let ts = TimeSpec::new(secs, i64::try_from(target % 1_000_000_000).unwrap_or(0));
            // an interrupted sleep (a signal) just wakes early; the caller checks keep_running
            let _ = clock_nanosleep(
                ClockId::CLOCK_MONOTONIC,
                ClockNanosleepFlags::TIMER_ABSTIME,
                &ts,
            );
        }
        let woke = monotonic_ns();
        let late = woke.saturating_sub(target);
        if late > self.period_ns {
            self.misses += late / self.period_ns;
            self.next_ns = target + (late / self.period_ns + 1) * self.period_ns;
        } else {
            self.next_ns = target + self.period_ns;
        }
        late
    }

    /// Deadlines skipped because the loop woke more than a period late.
    #[must_use]
    pub fn misses(&self) -> u64 {
        self.misses
    }
}

#[cfg(test)]
mod tests;

/// Wake-ups between processes: after publishing, notify; to wait for data, block on the
/// listener (with a timeout, so a missed wake-up costs at most that) and then drain the
/// subscribers.
pub struct Wake {
    notifier: Notifier<ipc::Service>,
    listener: Listener<ipc::Service>,
}

impl Debug for Wake {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Wake").finish_non_exhaustive()
    }
}

impl Wake {
    pub fn new(runtime: &Runtime) -> Result<Self, RuntimeError> {
        let spec = shared_types::spec("cycle_event")
            .ok_or_else(|| RuntimeError::Name("cycle_event".into()))?;
        Ok(Self {
            notifier: runtime.notifier(spec)?,
            listener: runtime.listener(spec)?,
        })
    }

    /// Wakes every waiting process.
    pub fn notify(&self) {
        // a failed notification only delays the others until their timeout
        let _ = self.notifier.notify();
    }

    /// Blocks until a notification or `timeout`, then consumes every pending notification.
    pub fn wait(&self, timeout: Duration) {
        let _ = self.listener.timed_wait(|_| {}, timeout);
        let _ = self.listener.try_wait(|_| {});
    }
}

/// A process's heartbeat: published at most every `period`, from the process's main loop.
pub struct Beacon {
    publisher: Publisher<ipc::Service, shared_types::Heartbeat, ()>,
    beat: shared_types::Heartbeat,
    period_ns: u64,
    last_ns: u64,
}

impl Debug for Beacon {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Beacon")
            .field("name", &self.beat.name())
            .finish_non_exhaustive()
    }
}

impl Beacon {
    pub fn new(runtime: &Runtime, name: &str, period: Duration) -> Result<Self, RuntimeError> {
        let spec = shared_types::spec("heartbeat")
            .ok_or_else(|| RuntimeError::Name("heartbeat".into()))?;
        let beat = shared_types::Heartbeat {
            name: shared_types::Heartbeat::name_field(name),
            pid: std::process::id(),
            cycle: 0,
            cycles_run: 0,
            deadline_misses: 0,
            latency_p50_ns: 0,
            latency_p99_ns: 0,
            latency_max_ns: 0,
        };
        Ok(Self {
            publisher: runtime.publisher(spec)?,
            beat,
            period_ns: period.as_nanos() as u64,
            last_ns: 0,
        })
    }

    /// Updates the figures the next heartbeat carries.
    pub fn set(&mut self, cycle: u64, cycles_run: u64) {
        self.beat.cycle = cycle;
        self.beat.cycles_run = cycles_run;
    }

    /// Publishes if a period has passed since the last heartbeat.
    pub fn tick(&mut self) {
        let now = monotonic_ns();
        if now.saturating_sub(self.last_ns) >= self.period_ns {
            self.last_ns = now;
            // a lost heartbeat is seen as a late one by whoever watches
            let _ = self.publisher.send_copy(self.beat);
        }
    }
}
