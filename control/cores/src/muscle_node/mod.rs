//! One muscle's node: its low-level controller at 1 kHz on its own sensors and the reference
//! the schedule makes active.
//!
//! The schedule (logical execution time): the high level's references of cycle
//! `e * floor((k - 1) / e)` (`e` the high level's period in cycles) become active at cycle
//! k; lockstep waits for them, real time takes the newest that has arrived (a late high level
//! is counted, never waited for). The [`guard::Guard`] checks every input and decides between
//! tracking and the passive state; in a safe stop the node takes its force law (CFC's or
//! DSC's) from the supervisor's status, so that a controller switch changes it.

pub mod guard;

use controllers::{ControllerKind, Gains, LowLevelKind, MuscleController, MuscleInput};
use robot_description::Robot;
use shared_types::{
    Message, MuscleCommand, MuscleReferences, MuscleSensor, MuscleSensors, SafetyState,
    SupervisorStatus, Topic,
};

pub use controllers::MuscleReference;
pub use guard::{Guard, GuardConfig, Mode as GuardMode, Rejections};

use crate::watch::HOLD_NS;
use crate::{
    Core, CycleQueue, Exit, Mode, Nanos, Outbox, Output, Status, Supervision, SupervisorWatch,
};

/// A muscle node's bounds and schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MuscleNodeConfig {
    /// Which muscle (index in the robot file).
    pub muscle: usize,
    pub mode: Mode,
    /// The high level's period in cycles.
    pub high_level_every_cycles: u64,
    pub cycle_s: f64,
    pub guard: GuardConfig,
    /// Started by a supervisor (how it watches it): held passive while it is not heard,
    /// ended once it is gone (see [`crate::watch`]).
    pub supervision: Option<Supervision>,
}

/// Inputs a node keeps waiting (its subscriber buffers' depth).
const QUEUE: usize = 64;

/// A node that misses more of its cycles than this (100: the gateway's hold and the driver's
/// watchdog have long cut its muscle) slept through a stall.
pub const STALL_BOUND_MS: u64 = 100;

/// Real time: a node awake and on time that has had no sample for this long records the
/// cycles since as lost (its sensor stream is silent: lost on the way, or the gateway stopped);
/// beyond the window's bound, the alarm. As long as the stall bound: a gateway held up for tens
/// of milliseconds on this machine (its tick's jitter) is ridden through.
pub const SENSOR_SILENCE_MS: u64 = STALL_BOUND_MS;

/// A timer that fires this much after its time means the node itself was held (stopped,
/// starved, the host stalled): the silence is its own, told by its next sample's time.
const LATE_WAKE_NS: Nanos = 5 * crate::MS;

/// References older than this are not tracked (real time), unless the process is told
/// otherwise (`muscle-node --reference-timeout-ms`).
pub const REFERENCE_TIMEOUT_MS: u64 = 500;

impl MuscleNodeConfig {
    /// The shipped bounds for muscle `muscle` of `robot`: the sensor stream supervised by
    /// [`E2eConfig::SENSORS`](crate::e2e::E2eConfig::SENSORS) (the deployment may set its
    /// own), 50 identical force readings are a stuck sensor, a force is read
    /// within -20 N and twice the muscle's `force_max_n`, a reference asks for at most
    /// `max_force_factor` times it, and references older than `reference_timeout_ms` are not
    /// tracked (real time).
    #[must_use]
    pub fn new(
        robot: &Robot,
        gains: &Gains,
        muscle: usize,
        mode: Mode,
        reference_timeout_ms: u64,
    ) -> Self {
        let m = &robot.muscles[muscle.min(robot.muscles.len().saturating_sub(1))];
        let cycle_ms = (robot.driver.cycle_s * 1e3).max(1e-3);
        Self {
            muscle,
            mode,
            high_level_every_cycles: u64::from(gains.schedule.high_level_every_cycles).max(1),
            cycle_s: robot.driver.cycle_s,
            guard: GuardConfig {
                reference_timeout_cycles: (reference_timeout_ms as f64 / cycle_ms).ceil() as u64,
                sensors: crate::e2e::E2eConfig::SENSORS,
                stuck_bound_cycles: 50,
                force_min_n: -20.0,
                force_max_n: 2.0 * m.force_max_n,
                reference_force_max_n: gains.safety.max_force_factor * m.force_max_n,
                pretension_n: m.pretension_n,
                stall_bound_cycles: (STALL_BOUND_MS as f64 / cycle_ms).ceil() as u64,
            },
            supervision: None,
        }
    }
}

/// One muscle's node.
#[derive(Debug, Clone)]
pub struct MuscleNodeCore {
    config: MuscleNodeConfig,
    robot: Robot,
    gains: Gains,
    law: LowLevelKind,
    controller: MuscleController,
    guard: Guard,
    sensors: CycleQueue<(u64, MuscleSensor)>,
    references: CycleQueue<(u64, MuscleReference)>,
    active: MuscleReference,
    /// Lockstep: the front sample waits for its references.
    waiting_for_references: bool,
    late_references: u64,
    /// The newest cycle it computed, and when.
    last_cycle: Option<(u64, Nanos)>,
    /// Real time: when its newest sensor sample came (or its silence was last recorded).
    heard_sensors_at: Option<Nanos>,
    /// Inputs the guard never saw: statuses whose codes are none of theirs, references
    /// without this muscle.
    bad_inputs: u64,
    watch: SupervisorWatch,
    /// The time of its newest input.
    now: Nanos,
    ended: bool,
    status: Status,
    out: Outbox,
}

impl MuscleNodeCore {
    /// The node of `config.muscle`, running the force law of `controller`.
    ///
    /// # Panics
    /// If the robot has no such muscle (the shell checks the argument first).
    #[must_use]
    pub fn new(
        config: MuscleNodeConfig,
        robot: &Robot,
        gains: &Gains,
        controller: ControllerKind,
    ) -> Self {
        assert!(config.muscle < robot.muscle_count(), "no such muscle");
        let law = LowLevelKind::of(controller);
        let status = Status {
            law: law.code(),
            ..Status::default()
        };
        let mut node = Self {
            controller: MuscleController::new(law, robot, config.muscle, gains),
            robot: robot.clone(),
            gains: *gains,
            law,
            guard: Guard::new(config.guard),
            sensors: CycleQueue::new(QUEUE),
            references: CycleQueue::new(QUEUE),
            active: MuscleReference::default(),
            waiting_for_references: false,
            late_references: 0,
            last_cycle: None,
            heard_sensors_at: None,
            bad_inputs: 0,
            watch: SupervisorWatch::new(config.supervision),
            now: 0,
            ended: false,
            status,
            out: Outbox::with_capacity(QUEUE + 4),
            config,
        };
        // started by a supervisor: passive until it is heard
        node.watch_supervisor();
        node
    }

    #[must_use]
    pub fn guard(&self) -> &Guard {
        &self.guard
    }

    /// The force law it runs.
    #[must_use]
    pub fn law(&self) -> LowLevelKind {
        self.law
    }

    /// Lockstep: whether it waits for the references of its next cycle (the shell says so to
    /// whoever publishes them, and looks once more).
    #[must_use]
    pub fn waits_for_references(&self) -> bool {
        self.waiting_for_references
    }

    /// Whether the next sample to work on needs references (the shell receives them then
    /// only: every fifth cycle).
    #[must_use]
    pub fn needs_references(&self) -> bool {
        self.sensors
            .front()
            .is_some_and(|(k, _)| self.takes_references(k))
    }

    fn takes_references(&self, k: u64) -> bool {
        k >= 1 && (k - 1).is_multiple_of(self.config.high_level_every_cycles)
    }

    /// The gateway's sensors of a cycle (this muscle's are kept).
    pub fn handle_sensors(&mut self, sensors: &MuscleSensors, now: Nanos) {
        self.now = self.now.max(now);
        // a sample without this muscle is an invalid one (the guard rejects it)
        let own = if self.config.muscle < usize::from(sensors.muscle_count) {
            sensors.muscles[self.config.muscle.min(shared_types::MAX_MUSCLES - 1)]
        } else {
            MuscleSensor::default()
        };
        self.sensors.push((sensors.cycle, own));
        if self.config.mode == Mode::Realtime {
            self.heard_sensors_at = Some(self.now);
        }
    }

    /// When its sensors' silence is next judged.
    fn silence_deadline(&self) -> Option<Nanos> {
        self.heard_sensors_at
            .map(|t| t + SENSOR_SILENCE_MS * crate::MS)
    }

    /// Real time: no sample since the deadline. On time, the stream is silent: the cycles
    /// since the last sample are lost; late, the node was held itself.
    fn judge_silence(&mut self, now: Nanos) {
        let (Some(t), Some(due)) = (self.heard_sensors_at, self.silence_deadline()) else {
            return;
        };
        if now < due || !self.sensors.is_empty() {
            return;
        }
        if now - due <= LATE_WAKE_NS {
            let cycle_ns = robot_description::cycle_ns(self.config.cycle_s);
            self.guard.on_silence((now - t) / cycle_ns);
        }
        self.heard_sensors_at = Some(now);
    }

    /// The high level's references of a cycle (this muscle's are kept).
    pub fn handle_references(&mut self, references: &MuscleReferences, now: Nanos) {
        self.now = self.now.max(now);
        let Some(m) = references
            .muscles
            .get(self.config.muscle)
            .filter(|_| self.config.muscle < usize::from(references.muscle_count))
        else {
            self.bad_inputs += 1;
            return;
        };
        self.references.push((
            references.cycle,
            MuscleReference {
                force_n: m.force_n,
                lr_m_s: m.lr_m_s,
                length_rate_m_s: m.length_rate_m_s,
                valid: m.valid,
            },
        ));
    }

    /// The supervisor's status: its safety state, and in a safe stop the controller's law.
    pub fn handle_supervisor_status(&mut self, status: &SupervisorStatus, now: Nanos) {
        self.now = self.now.max(now);
        if !self.watch.take(status.time_ns, now) {
            return;
        }
        let Ok(state) = status.safety_state() else {
            self.bad_inputs += 1;
            return;
        };
        self.guard.on_safety(state);
        // a controller switch between CFC and DSC changes this node's law too; taken in a
        // safe stop only (the arm is passive, held at its pretension by whichever law)
        if state == SafetyState::SafeStop
            && let Ok(kind) = status.controller()
        {
            let wanted = LowLevelKind::of(kind);
            if wanted != self.law {
                self.law = wanted;
                self.controller =
                    MuscleController::new(wanted, &self.robot, self.config.muscle, &self.gains);
                self.status.law = wanted.code();
            }
        }
    }

    /// What the watch of the supervisor says now, to the guard.
    fn watch_supervisor(&mut self) {
        if !self.watch.supervised() {
            return;
        }
        let lost = self.watch.lost_since(self.now).is_some();
        let present = !self.watch.supervised() || (self.watch.ever_heard() && !lost);
        self.guard.on_supervisor(present, lost);
    }

    /// Works on the next sample it can: the references the schedule makes active, the guard,
    /// the controller's step; the command (none while it waits for references).
    fn next_command(&mut self) -> Option<MuscleCommand> {
        if self.ended {
            self.sensors.clear();
            return None;
        }
        self.watch_supervisor();
        let realtime = self.config.mode == Mode::Realtime;
        let (k, own) = self.sensors.front()?;
        if self.takes_references(k) {
            let taken = if realtime {
                self.references.take_up_to(k - 1)
            } else {
                self.references.take(k - 1)
            };
            match taken {
                Some((cycle, r)) => {
                    self.waiting_for_references = false;
                    if self.guard.on_reference(&r, cycle) {
                        self.active = r;
                    }
                }
                // real time: go on with what is active, and count it; lockstep: the
                // references of k - 1 will never come when newer ones are waiting (they were
                // published before this node subscribed)
                None if realtime || self.references.passed(k - 1) => {
                    self.late_references += 1;
                    self.status.late_inputs += 1;
                }
                None => {
                    self.waiting_for_references = true;
                    return None;
                }
            }
        }
        self.sensors.pop();
        // its own stall: cycles slept through (its muscle meanwhile cut, the arm sagged); the
        // controller's state from before is dropped and the muscle held passive
        let bound = self.guard.config().stall_bound_cycles;
        let slept = self.last_cycle.is_some_and(|(last, at)| {
            // cycles missed (more than its buffer holds), or time (its inputs stopped)
            k.saturating_sub(last).saturating_sub(1) > bound
                || self.now.saturating_sub(at)
                    > bound.saturating_mul(robot_description::cycle_ns(self.config.cycle_s))
        });
        if realtime && slept {
            self.guard.on_own_stall();
            self.controller =
                MuscleController::new(self.law, &self.robot, self.config.muscle, &self.gains);
        }
        self.last_cycle = Some((self.last_cycle.map_or(k, |(l, _)| l.max(k)), self.now));
        if !realtime {
            self.guard.excuse_gap();
        }
        let usable = self.guard.on_sensor(&own, k);
        let input = MuscleInput::from_sensors(own.force_n, own.spindle_velocity_rad_s, usable);
        let tracked = self.guard.reference(k, realtime, &self.active);
        let v = self.controller.step(&input, &tracked, self.config.cycle_s);
        self.status.cycle = k;
        self.status.cycles_run = k + 1;
        Some(MuscleCommand {
            cycle: k,
            muscle: self.config.muscle as u8,
            voltage_v: v,
        })
    }
}

impl Core for MuscleNodeCore {
    fn inputs(&self) -> &'static [Topic] {
        &[
            Topic::MuscleSensors,
            Topic::MuscleReferences,
            Topic::SupervisorStatus,
        ]
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::MuscleCommands]
    }

    fn polled_inputs(&self) -> &'static [Topic] {
        &[Topic::MuscleReferences]
    }

    fn wants(&self, topic: Topic) -> bool {
        topic != Topic::MuscleReferences || self.needs_references()
    }

    fn waits_for(&self) -> Option<Topic> {
        self.waits_for_references()
            .then_some(Topic::MuscleReferences)
    }

    /// A supervisor's status only from the supervisor's process ([`SupervisorWatch::takes`]).
    fn handle_message_from(&mut self, message: &Message, sender: crate::Sender, now: Nanos) {
        if self.watch.takes(message, sender, &mut self.out) {
            self.handle_message(message, now);
        }
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        match message {
            Message::MuscleSensors(s) => self.handle_sensors(s, now),
            Message::MuscleReferences(r) => self.handle_references(r, now),
            Message::SupervisorStatus(s) => self.handle_supervisor_status(s, now),
            _ => {}
        }
    }

    /// The supervisor's loss (its alarm at once), and the end after the hold.
    fn handle_timeout(&mut self, now: Nanos) {
        self.now = self.now.max(now);
        self.watch_supervisor();
        if !self.ended {
            self.judge_silence(now);
        }
        if !self.ended
            && let Some(lost) = self.watch.lost_since(now)
            && now >= lost + HOLD_NS
        {
            self.ended = true;
            self.out.push(Output::Exit(Exit::Failed(format!(
                "{}: the muscle was held at its pretension for {} ms",
                self.watch.lost(now).unwrap_or(crate::Lost::Died),
                (now - lost) / crate::MS
            ))));
        }
    }

    fn handle_supervisor_gone(&mut self, now: Nanos) {
        self.watch.died(now);
        self.handle_timeout(now);
    }

    fn poll_timeout(&self) -> Option<Nanos> {
        if self.ended {
            return None;
        }
        let watch = match self.watch.lost_since(self.now) {
            Some(_) => self.watch.end_at(HOLD_NS),
            None => self.watch.deadline(),
        };
        match (watch, self.silence_deadline()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    /// Its exit first, else the command of the next sample it can work on (made here, not
    /// queued: one sample per poll).
    fn poll_output(&mut self) -> Option<Output> {
        if let Some(o) = self.out.pop() {
            return Some(o);
        }
        self.next_command()
            .map(|c| Output::Publish(Message::MuscleCommand(c)))
    }

    fn status(&self) -> Status {
        Status {
            rejected_inputs: self.guard.rejections().total()
                + self.watch.refused()
                + self.bad_inputs
                + self.sensors.rejected()
                + self.references.rejected(),
            alarm: self.guard.alarm(),
            ..self.status
        }
    }

    fn holds_passive(&self) -> bool {
        self.guard.mode() != GuardMode::Tracking
    }

    fn summary(&self) -> Vec<String> {
        let i = self.config.muscle;
        let mut lines = Vec::new();
        let r = self.guard.rejections();
        if r.total() > 0 {
            lines.push(format!(
                "muscle-node-{i}: rejected inputs: {} sensor samples invalid, {} out of range, {} stuck, {} of a cycle again, {} references",
                r.sensor_invalid, r.sensor_range, r.sensor_stuck, r.sensor_cycle, r.reference
            ));
        }
        if self.config.mode == Mode::Realtime && self.late_references > 0 {
            lines.push(format!(
                "muscle-node-{i}: {} cycles ran on older references (the high level was late)",
                self.late_references
            ));
        }
        lines
    }
}

#[cfg(test)]
mod tests;
