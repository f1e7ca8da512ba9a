//! A muscle node's guard: what it accepts as input and when it stops tracking.
//!
//! [`Guard`] is a pure state machine beside the muscle's low-level controller. It checks every
//! input (the sensor sample of a cycle, the references of the high level) and rejects and counts
//! what cannot be true: NaN, a force outside what the sensor can read, a force reading repeated
//! bit for bit for longer than sensor noise allows (a stuck sensor), a cycle counter that does
//! not advance. It decides what the controller tracks:
//!
//! - **tracking**: the high level's references, held while they are younger than
//!   `reference_timeout_cycles` (a late or stalled high level is ridden through);
//! - **passive**: the muscle's own pretension (`pretension_n` of the robot file) by its force
//!   controller, which needs nothing but the muscle's own force sensor. The node goes passive
//!   when its references are older than the bound (and raises an alarm while they are), when
//!   the supervisor is in a safe stop or fault, and stays passive after stale references until
//!   the supervisor resumes (or, with no supervisor, until references are fresh again);
//! - **slept through a stall**: a node that misses more than `stall_bound_cycles` of its
//!   sensors (it was stopped or starved; its muscle meanwhile cut by its driver's watchdog,
//!   the arm sagged, the references moved on) goes passive with an alarm, and stays passive
//!   until the supervisor resumes (without a supervisor: until its references are fresh);
//! - a muscle whose sensor is rejected gets 0 V (the controller's output for an invalid input);
//!   the sensor stream is supervised end to end over a window ([`crate::e2e`]): lost samples
//!   (a jump of the cycle) and rejected ones beyond the window's bound raise an alarm, which
//!   stands until nearly the whole window is good again.

use controllers::MuscleReference;
use shared_types::{Alarm, MuscleSensor, SafetyState};

use crate::e2e::{E2eConfig, E2eState, E2eWindow, Reception};

/// The bounds of a muscle node's checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardConfig {
    /// References older than this (in cycles) are not tracked (real time only).
    pub reference_timeout_cycles: u64,
    /// The sensor stream's supervision: lost or rejected samples within a window beyond
    /// which the alarm stands.
    pub sensors: E2eConfig,
    /// Identical force readings in a row that mean a stuck sensor (its noise is gone).
    pub stuck_bound_cycles: u32,
    /// What the force sensor can read.
    pub force_min_n: f64,
    pub force_max_n: f64,
    /// The largest force a reference may ask for.
    pub reference_force_max_n: f64,
    /// The passive state's force.
    pub pretension_n: f64,
    /// Cycles the node may miss (real time: a jump of its sensors' cycle) and go on from
    /// where it was; beyond, it slept through a stall: passive until a resume.
    pub stall_bound_cycles: u64,
}

/// What the muscle tracks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Tracking,
    /// The supervisor's safe stop or fault.
    SafeStop,
    /// References older than the bound.
    StaleReferences,
    /// Started by a supervisor that is not heard (not yet, or no longer).
    NoSupervisor,
}

/// Rejected inputs by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Rejections {
    pub sensor_invalid: u64,
    pub sensor_range: u64,
    pub sensor_stuck: u64,
    pub sensor_cycle: u64,
    pub reference: u64,
}

impl Rejections {
    #[must_use]
    pub fn total(&self) -> u64 {
        self.sensor_invalid
            + self.sensor_range
            + self.sensor_stuck
            + self.sensor_cycle
            + self.reference
    }
}

/// What of the next jump of the sensors' cycle is not the stream's loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Gap {
    /// All of it is.
    None,
    /// None of it (a stall, or lockstep).
    Excused,
    /// This many cycles were recorded lost already (the silence's timer).
    Recorded(u64),
}

#[derive(Debug, Clone)]
pub struct Guard {
    config: GuardConfig,
    mode: Mode,
    /// The cycle of the newest accepted reference (or of the first sensor sample).
    fresh_cycle: Option<u64>,
    last_sensor_cycle: Option<u64>,
    /// The sensor stream over its window.
    stream: E2eWindow,
    /// What of the next sample's gap is already accounted for.
    gap: Gap,
    last_force_bits: u64,
    same_force: u32,
    supervisor: Option<SafetyState>,
    /// A stale-reference alarm waits for a resume.
    latched: bool,
    /// Whether the supervisor that started the node is heard (always, for a node without one).
    supervisor_present: bool,
    /// The supervisor was heard and then lost.
    supervisor_lost: bool,
    rejections: Rejections,
    alarm: Alarm,
}

impl Guard {
    #[must_use]
    pub fn new(config: GuardConfig) -> Self {
        Self {
            config,
            mode: Mode::Tracking,
            fresh_cycle: None,
            last_sensor_cycle: None,
            stream: E2eWindow::new(config.sensors),
            gap: Gap::None,
            last_force_bits: 0,
            same_force: 0,
            supervisor: None,
            latched: false,
            supervisor_present: true,
            supervisor_lost: false,
            rejections: Rejections::default(),
            alarm: Alarm::None,
        }
    }

    /// The supervisor's safety state, whenever its status arrives.
    pub fn on_safety(&mut self, state: SafetyState) {
        let was = self.supervisor.replace(state);
        let resumed =
            was.is_some_and(|w| w == SafetyState::SafeStop) && state == SafetyState::Running;
        if resumed {
            self.latched = false;
            if self.alarm == Alarm::StaleReferences {
                self.alarm = Alarm::None;
            }
        }
        // a stall's alarm has done its work once the system is stopped: the node stays
        // passive (latched) until the resume, which the alarm no longer blocks
        if self.alarm == Alarm::Stalled
            && matches!(state, SafetyState::SafeStop | SafetyState::Fault)
        {
            self.alarm = Alarm::None;
        }
    }

    /// The node slept through a stall (its sensors' cycle jumped beyond the bound): passive,
    /// with the alarm, until a resume.
    pub fn on_own_stall(&mut self) {
        self.latched = true;
        self.alarm = Alarm::Stalled;
        // the samples it slept through are not the stream's: its supervision starts over
        self.stream.reset();
        self.gap = Gap::Excused;
    }

    /// The next sample's jump of the cycle is no loss (lockstep: a node that subscribed late
    /// or waited for its references; nothing is lost on the way there).
    pub fn excuse_gap(&mut self) {
        self.gap = Gap::Excused;
    }

    /// No sample has come for `cycles` cycles (the node's timer, awake and on time: the
    /// stream is silent, not the node): that many recorded lost.
    pub fn on_silence(&mut self, cycles: u64) {
        self.stream.record_many(Reception::Lost, cycles);
        self.gap = match self.gap {
            Gap::Excused => Gap::Excused,
            Gap::None => Gap::Recorded(cycles),
            Gap::Recorded(n) => Gap::Recorded(n.saturating_add(cycles)),
        };
        self.judge_stream();
    }

    fn judge_stream(&mut self) {
        // the supervisor's loss and the node's own stall say more: they stand
        match self.stream.state() {
            E2eState::Invalid if matches!(self.alarm, Alarm::None | Alarm::StaleReferences) => {
                self.alarm = Alarm::InvalidInputs;
            }
            E2eState::Invalid => {}
            _ if self.alarm == Alarm::InvalidInputs => self.alarm = Alarm::None,
            _ => {}
        }
    }

    /// The sensor stream's supervision.
    #[must_use]
    pub fn stream(&self) -> &E2eWindow {
        &self.stream
    }

    #[must_use]
    pub fn config(&self) -> &GuardConfig {
        &self.config
    }

    /// A reference for this muscle from the high level's output of `cycle`: whether it may be
    /// used. One flagged not valid is the high level saying it has none (no estimate yet): not
    /// used and not counted. A rejected one is counted; a used one makes the references fresh.
    pub fn on_reference(&mut self, r: &MuscleReference, cycle: u64) -> bool {
        if !r.valid {
            return false;
        }
        let ok = r.force_n.is_finite()
            && r.lr_m_s.is_finite()
            && r.length_rate_m_s.is_finite()
            && (0.0..=self.config.reference_force_max_n).contains(&r.force_n);
        if ok {
            self.fresh_cycle = Some(self.fresh_cycle.map_or(cycle, |c| c.max(cycle)));
        } else {
            self.rejections.reference += 1;
        }
        ok
    }

    /// Whether the supervisor that started the node is heard; `lost`: it was and is no
    /// longer (an alarm). Without it the muscle is held passive.
    pub fn on_supervisor(&mut self, present: bool, lost: bool) {
        self.supervisor_present = present;
        if !present {
            self.mode = Mode::NoSupervisor;
        }
        if lost && !self.supervisor_lost {
            self.alarm = Alarm::SupervisorLost;
        }
        self.supervisor_lost = lost;
    }

    /// Whether the sensor sample of `cycle` may be used; a rejected one is counted (the muscle
    /// then gets 0 V from its controller).
    pub fn on_sensor(&mut self, s: &MuscleSensor, cycle: u64) -> bool {
        let c = &self.config;
        let reason = if self.last_sensor_cycle.is_some_and(|last| cycle <= last) {
            Some(&mut self.rejections.sensor_cycle)
        } else if !(s.valid && s.force_n.is_finite() && s.spindle_velocity_rad_s.is_finite()) {
            Some(&mut self.rejections.sensor_invalid)
        } else if !(c.force_min_n..=c.force_max_n).contains(&s.force_n) {
            Some(&mut self.rejections.sensor_range)
        } else {
            let bits = s.force_n.to_bits();
            if bits == self.last_force_bits {
                self.same_force = self.same_force.saturating_add(1);
            } else {
                self.same_force = 0;
                self.last_force_bits = bits;
            }
            (self.same_force >= c.stuck_bound_cycles).then_some(&mut self.rejections.sensor_stuck)
        };
        // samples the cycle jumped over were lost on the way
        if let Some(last) = self.last_sensor_cycle
            && cycle > last
        {
            let gap = cycle - last - 1;
            let lost = match std::mem::replace(&mut self.gap, Gap::None) {
                Gap::None => gap,
                Gap::Excused => 0,
                Gap::Recorded(n) => gap.saturating_sub(n),
            };
            self.stream.record_many(Reception::Lost, lost);
        }
        if self.last_sensor_cycle.is_none_or(|last| cycle > last) {
            self.last_sensor_cycle = Some(cycle);
        }
        self.fresh_cycle.get_or_insert(cycle);
        let usable = if let Some(count) = reason {
            *count += 1;
            self.stream.record(Reception::Invalid);
            false
        } else {
            self.stream.record(Reception::Valid);
            true
        };
        self.judge_stream();
        usable
    }

    /// What the muscle tracks in cycle `k` (real time: with the staleness bound), given the
    /// references the schedule made active.
    pub fn reference(
        &mut self,
        k: u64,
        realtime: bool,
        active: &MuscleReference,
    ) -> MuscleReference {
        let stale = realtime
            && self
                .fresh_cycle
                .is_some_and(|c| k.saturating_sub(c) > self.config.reference_timeout_cycles);
        if stale && !self.latched {
            self.latched = true;
            self.alarm = Alarm::StaleReferences;
        }
        // fresh references clear the alarm (the supervisor may then resume); without a
        // supervisor they end the passive state on their own
        if self.latched && !stale {
            if self.alarm == Alarm::StaleReferences {
                self.alarm = Alarm::None;
            }
            if self.supervisor.is_none() {
                self.latched = false;
                if self.alarm == Alarm::Stalled {
                    self.alarm = Alarm::None;
                }
            }
        }
        let safe_stop = matches!(
            self.supervisor,
            Some(SafetyState::SafeStop | SafetyState::Fault)
        );
        self.mode = if !self.supervisor_present {
            Mode::NoSupervisor
        } else if safe_stop {
            Mode::SafeStop
        } else if self.latched {
            Mode::StaleReferences
        } else {
            Mode::Tracking
        };
        match self.mode {
            Mode::Tracking => *active,
            Mode::SafeStop | Mode::StaleReferences | Mode::NoSupervisor => self.passive(),
        }
    }

    /// The passive state's reference: the pretension, nothing moving.
    #[must_use]
    pub fn passive(&self) -> MuscleReference {
        MuscleReference {
            force_n: self.config.pretension_n,
            lr_m_s: 0.0,
            length_rate_m_s: 0.0,
            valid: true,
        }
    }

    #[must_use]
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The alarm to raise.
    #[must_use]
    pub fn alarm(&self) -> Alarm {
        self.alarm
    }

    #[must_use]
    pub fn rejections(&self) -> Rejections {
        self.rejections
    }
}

#[cfg(test)]
#[path = "guard_tests.rs"]
mod tests;
