//! The high-level controller (200 Hz: every 5th cycle) on the observer's estimate and the
//! planner's reference; its muscle references are active from the next cycle.
//!
//! The adaptive weights outlive a controller process: it publishes them every 100 ms
//! (`adaptive_weights`), the supervisor keeps the newest and hands them back
//! (`weights_checkpoint`), and a fresh controller takes over those of another process of its
//! own kind and shape within its first second; it publishes its own only after that, so that
//! it never hands out its zeros as the weights to keep.
//!
//! A resume (the supervisor's state from safe stop back to running) rejoins the
//! trajectory from where the arm is ([`trajectory::Rejoin`]): the first step after it starts
//! from the estimate, and the offset to the trajectory decays over at most a rad per second.
//! The arm sagged while it was passive; the whole sag as an error at once would drive a
//! catch-up that stretches tendons past their force bound. A controller that starts while the
//! system runs (a restart) does not rejoin: the arm is where the trajectory is. While the
//! muscles are passive the adaptation laws are frozen (the loop is open).
//!
//! With `[online_learning]` in its gains it learns the muscle lengths on from the observer's
//! length samples: the step of cycle `c` first learns from every sample of cycles up to `c`,
//! in order. That is the same whichever way the inputs come: the observer publishes a cycle's
//! sample before its estimate, and the shell receives the estimates before the samples
//! ([`Core::inputs`]'s order), so when an estimate is in, every sample before it is too. The
//! learning is frozen while the muscles are passive, without a valid estimate, and while the
//! tracking alarm is up.

use controllers::{ControllerKind, Estimate, HighLevel, MuscleReference as CoreReference};
use force_distribution::Outcome;
use muscle_model::online::Learned;
use nalgebra::{Quaternion, UnitQuaternion};
use shared_types::{
    AdaptiveWeights, Alarm, JointState, LengthSample, MAX_MUSCLES, Message, MuscleReference,
    MuscleReferences, QpOutcome, Reference, SafetyState, Topic,
};
use trajectory::Rejoin;

use crate::tracking::TrackingMonitor;
use skeleton::{Configuration, VecQ};

use crate::{
    Core, CycleQueue, Level, MS, Nanos, Outbox, Output, Status, Supervision, SupervisorWatch,
};

// every network fits the message
const _: () = assert!(controllers::rbf::MAX_NEURONS <= shared_types::MAX_NEURONS);

/// Inputs kept waiting per stream.
const QUEUE: usize = 64;

/// The controller's schedule.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControllerConfig {
    pub muscle_count: usize,
    pub high_level_every_cycles: u64,
    pub cycle_s: f64,
    /// This process's id (weights it published itself are not taken over).
    pub pid: u32,
    /// How long a fresh controller looks for the weights of the one before it.
    pub take_over_window_ns: Nanos,
    /// Its weights go out every this many high-level steps.
    pub publish_weights_every: u64,
    /// Started by a supervisor (how it watches it): it ends once the supervisor is gone.
    pub supervision: Option<Supervision>,
    /// The robot's safety bound on the joint error (`gains.safety.max_joint_error_rad`): the
    /// tracking monitor's (none: not watched).
    pub max_joint_error_rad: f64,
}

impl ControllerConfig {
    /// The shipped schedule: weights taken over within 1 s, published every 100 ms.
    #[must_use]
    pub fn new(muscle_count: usize, high_level_every_cycles: u32, cycle_s: f64, pid: u32) -> Self {
        let every = u64::from(high_level_every_cycles).max(1);
        let high_dt = cycle_s * every as f64;
        Self {
            muscle_count,
            high_level_every_cycles: every,
            cycle_s,
            pid,
            take_over_window_ns: 1_000 * MS,
            publish_weights_every: (0.1 / high_dt).round().max(1.0) as u64,
            supervision: None,
            max_joint_error_rad: f64::INFINITY,
        }
    }
}

/// QP outcomes over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct QpCounts {
    pub solves: u64,
    /// High-level steps whose torque the muscles could not make within their bounds (the
    /// robot at its limit, not the controller), and the trajectory time of the first.
    pub unreachable: u64,
    pub first_unreachable_s: Option<f64>,
    pub failed: u64,
}

impl QpCounts {
    /// One step's outcome, at trajectory time `t_s`.
    pub fn count(&mut self, outcome: QpOutcome, t_s: f64) {
        self.solves += 1;
        match outcome {
            QpOutcome::Solved => {}
            QpOutcome::Unreachable => {
                self.unreachable += 1;
                self.first_unreachable_s.get_or_insert(t_s);
            }
            QpOutcome::Failed => self.failed += 1,
        }
    }
}

/// What the online learning did with the samples it was handed.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LearningCounts {
    /// Gradient steps taken.
    pub steps: u64,
    /// Refused: a length not finite or too far from the model, or not a pose.
    pub refused: u64,
    /// Not learnt from: the learning was frozen.
    pub frozen: u64,
    /// Not learnt from: the arm had not moved far enough since the last one.
    pub still: u64,
    /// Steps that ended at the trust region's edge.
    pub at_trust_edge: u64,
    /// The largest distance of a network's weights from the offline model's.
    pub distance: f64,
}

impl LearningCounts {
    /// One line of what the learning did.
    #[must_use]
    pub fn summary(&self) -> String {
        format!(
            "online learning: {} steps, {} refused, {} frozen, {} skipped (held poses), {} at the trust region's edge; weights {:.3} from the offline model's",
            self.steps, self.refused, self.frozen, self.still, self.at_trust_edge, self.distance
        )
    }
}

/// Why another controller's weights are not taken over.
#[derive(Debug, thiserror::Error)]
pub enum TakeOverError {
    #[error("they are another controller's ({0})")]
    OtherController(String),
    #[error(
        "{joint} joint neurons, {muscle} muscle neurons, {muscles} muscles: beyond the message"
    )]
    Shape {
        joint: usize,
        muscle: usize,
        muscles: usize,
    },
    #[error(transparent)]
    Rejected(#[from] controllers::ControllerError),
}

/// The high level's weights into the message.
fn snapshot(high: &HighLevel, cycle: u64, pid: u32, out: &mut AdaptiveWeights) {
    let (joint, muscle) = high.weights();
    out.cycle = cycle;
    out.pid = pid;
    out.controller = high.kind().code();
    out.muscle_count = muscle.len() as u8;
    for (o, w) in out.joint.iter_mut().zip(joint) {
        o[..w.len()].copy_from_slice(w);
        out.joint_neurons = w.len() as u16;
    }
    for (o, w) in out.muscle.iter_mut().zip(muscle) {
        o[..w.len()].copy_from_slice(w);
        out.muscle_neurons = w.len() as u16;
    }
}

/// Takes over another controller's weights, if they are of this controller and this robot.
fn take_over(high: &mut HighLevel, w: &AdaptiveWeights) -> Result<(), TakeOverError> {
    if w.controller != high.kind().code() {
        return Err(TakeOverError::OtherController(
            w.controller()
                .map_or_else(|e| e.to_string(), |k| k.name().to_owned()),
        ));
    }
    let (jn, mn, m) = (
        usize::from(w.joint_neurons),
        usize::from(w.muscle_neurons),
        usize::from(w.muscle_count),
    );
    if jn > shared_types::MAX_NEURONS || mn > shared_types::MAX_NEURONS || m > MAX_MUSCLES {
        return Err(TakeOverError::Shape {
            joint: jn,
            muscle: mn,
            muscles: m,
        });
    }
    let joint: Vec<&[f64]> = w.joint.iter().map(|n| &n[..jn]).collect();
    let muscle: Vec<&[f64]> = w.muscle[..m].iter().map(|n| &n[..mn]).collect();
    high.load_weights(&joint, &muscle)?;
    Ok(())
}

fn quaternion([w, x, y, z]: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
}

/// The controller's core.
#[derive(Debug)]
pub struct ControllerCore {
    config: ControllerConfig,
    high: HighLevel,
    states: CycleQueue<JointState>,
    references: CycleQueue<Reference>,
    samples: CycleQueue<LengthSample>,
    learning: LearningCounts,
    /// Until when it looks for another controller's weights (`None`: no longer).
    taking_over_until: Option<Nanos>,
    forces: [CoreReference; MAX_MUSCLES],
    counts: QpCounts,
    weight_norms: (f64, f64),
    watch: SupervisorWatch,
    tracking: TrackingMonitor,
    /// The supervisor's state as last heard.
    safety: Option<SafetyState>,
    /// A resume was heard: the next step rejoins from the estimate.
    rejoin_pending: bool,
    rejoin: Option<Rejoin>,
    ended: bool,
    /// Where the published references live (filled again each time, see `refill`).
    references_slot: std::sync::Arc<MuscleReferences>,
    status: Status,
    out: Outbox,
}

impl ControllerCore {
    /// A controller around `high` (built with the learned model, or any Jacobian), started at
    /// `now`.
    #[must_use]
    pub fn new(high: HighLevel, config: ControllerConfig, now: Nanos) -> Self {
        let status = Status {
            law: high.kind().code(),
            ..Status::default()
        };
        Self {
            taking_over_until: high
                .kind()
                .is_adaptive()
                .then_some(now + config.take_over_window_ns),
            high,
            config,
            states: CycleQueue::new(QUEUE),
            references: CycleQueue::new(QUEUE),
            samples: CycleQueue::new(QUEUE),
            learning: LearningCounts::default(),
            forces: [CoreReference::default(); MAX_MUSCLES],
            counts: QpCounts::default(),
            weight_norms: (0.0, 0.0),
            watch: SupervisorWatch::new(config.supervision),
            // without a supervisor nothing says the run runs: it does from the start
            tracking: TrackingMonitor::new(
                config.max_joint_error_rad,
                config.supervision.is_none(),
            ),
            safety: None,
            rejoin_pending: false,
            rejoin: None,
            ended: false,
            references_slot: std::sync::Arc::new(MuscleReferences {
                cycle: 0,
                muscle_count: 0,
                controller: 0,
                qp_outcome: 0,
                joint_error: [0.0; 4],
                joint_weight_norm: 0.0,
                muscle_weight_norm: 0.0,
                torque_margin_nm: f64::NAN,
                muscles: [MuscleReference::default(); MAX_MUSCLES],
            }),
            status,
            out: Outbox::with_capacity(8),
        }
    }

    #[must_use]
    pub fn kind(&self) -> ControllerKind {
        self.high.kind()
    }

    #[must_use]
    pub fn high_level(&self) -> &HighLevel {
        &self.high
    }

    /// The high level, for a next run that starts from its weights.
    #[must_use]
    pub fn into_high_level(self) -> HighLevel {
        self.high
    }

    /// The QP's outcomes of the steps run on a valid estimate.
    #[must_use]
    pub fn qp_counts(&self) -> QpCounts {
        self.counts
    }

    /// What the online learning did (all zero without it).
    #[must_use]
    pub fn learning_counts(&self) -> LearningCounts {
        self.learning
    }

    /// Learns from the samples up to `cycle` (the step of `cycle` comes next), if it may.
    fn learn_up_to(&mut self, cycle: u64, estimate_valid: bool) {
        let may = estimate_valid && self.high.adapting() && self.status.alarm == Alarm::None;
        self.high.set_learning(may);
        let m = self.config.muscle_count.min(MAX_MUSCLES);
        while let Some(x) = self.samples.front().filter(|x| x.cycle <= cycle) {
            self.samples.pop();
            let pose = crate::rotation(x.shoulder_wxyz)
                .filter(|_| x.elbow_rad.is_finite() && usize::from(x.muscle_count) == m);
            let Some(q) = pose else {
                self.learning.refused += 1;
                continue;
            };
            let alpha = Configuration {
                shoulder: UnitQuaternion::new_normalize(q),
                elbow_rad: x.elbow_rad,
            };
            match self.high.learn_lengths(&alpha, &x.lengths_m[..m]) {
                Some(Learned::Step { at_trust_edge, .. }) => {
                    self.learning.steps += 1;
                    self.learning.at_trust_edge += u64::from(at_trust_edge);
                }
                Some(Learned::Refused { .. }) => self.learning.refused += 1,
                Some(Learned::Frozen) => self.learning.frozen += 1,
                Some(Learned::Still) => self.learning.still += 1,
                Some(Learned::Offsets) | None => {}
            }
        }
        if let Some(l) = self.high.learner() {
            self.learning.distance = l.distance();
        }
    }

    /// The norms of the adaptive weights (joint, muscle) after the last step.
    #[must_use]
    pub fn weight_norms(&self) -> (f64, f64) {
        self.weight_norms
    }

    /// Whether it still looks for the weights of the controller before it.
    #[must_use]
    pub fn takes_checkpoints(&self) -> bool {
        self.taking_over_until.is_some()
    }

    fn high_level_cycle(&self, cycle: u64) -> bool {
        cycle.is_multiple_of(self.config.high_level_every_cycles)
    }

    pub fn handle_joint_state(&mut self, state: &JointState, _now: Nanos) {
        if self.high_level_cycle(state.cycle) {
            self.states.push(*state);
        }
    }

    pub fn handle_reference(&mut self, reference: &Reference, _now: Nanos) {
        if self.high_level_cycle(reference.cycle) {
            self.references.push(*reference);
        }
    }

    /// The supervisor's checkpoint of the weights: taken over once, within the window, if
    /// they are another process's of this controller's kind and shape.
    pub fn handle_checkpoint(&mut self, weights: &AdaptiveWeights, _now: Nanos) {
        if self.taking_over_until.is_none() || weights.pid == self.config.pid {
            return;
        }
        match take_over(&mut self.high, weights) {
            Ok(()) => {
                self.taking_over_until = None;
                self.out.log(
                    Level::Info,
                    format!(
                        "took over the adaptive weights of cycle {} (process {})",
                        weights.cycle, weights.pid
                    ),
                );
            }
            Err(e) => self.out.log(
                Level::Warn,
                format!(
                    "not taking over the weights of process {}: {e}",
                    weights.pid
                ),
            ),
        }
    }

    fn work(&mut self) {
        let m = self.config.muscle_count.min(MAX_MUSCLES);
        let every = self.config.high_level_every_cycles;
        let high_dt = self.config.cycle_s * every as f64;
        while let Some(s) = self.states.front() {
            let Some(r) = self.references.take(s.cycle) else {
                // the estimate's reference will never come (published before this process
                // subscribed)
                if self.references.passed(s.cycle) {
                    self.states.pop();
                    self.status.late_inputs += 1;
                    continue;
                }
                return;
            };
            self.states.pop();
            if self.high.learns_online() {
                self.learn_up_to(s.cycle, s.valid);
            }
            let mut msg = MuscleReferences {
                cycle: s.cycle,
                muscle_count: m as u8,
                controller: self.high.kind().code(),
                qp_outcome: QpOutcome::Solved.code(),
                joint_error: [0.0; 4],
                joint_weight_norm: 0.0,
                muscle_weight_norm: 0.0,
                torque_margin_nm: f64::NAN,
                muscles: [MuscleReference::default(); MAX_MUSCLES],
            };
            // without a valid estimate the references are marked invalid: the muscles keep
            // what they have
            if s.valid {
                let est = Estimate {
                    alpha: Configuration {
                        shoulder: quaternion(s.shoulder_wxyz),
                        elbow_rad: s.elbow_rad,
                    },
                    q_dot: VecQ::from(s.q_dot),
                    valid: true,
                    frame_age_s: s.frame_age_s,
                };
                let on_trajectory = trajectory::Reference {
                    alpha: Configuration {
                        shoulder: quaternion(r.shoulder_wxyz),
                        elbow_rad: r.elbow_rad,
                    },
                    q_dot: VecQ::from(r.q_dot),
                    q_ddot: VecQ::from(r.q_ddot),
                    phase: trajectory::Phase::Done,
                };
                let t_s = s.cycle as f64 * self.config.cycle_s;
                if std::mem::take(&mut self.rejoin_pending) {
                    let rejoin = Rejoin::new(&est.alpha, &on_trajectory, t_s);
                    self.out.log(
                        Level::Info,
                        format!(
                            "rejoining the trajectory from {:.2} rad away over {:.2} s",
                            rejoin.distance_rad(),
                            rejoin.duration_s()
                        ),
                    );
                    self.rejoin = Some(rejoin);
                }
                if self.rejoin.is_some_and(|j| j.done(t_s)) {
                    self.rejoin = None;
                }
                let reference = match &self.rejoin {
                    Some(j) => j.apply(&on_trajectory, t_s),
                    None => on_trajectory,
                };
                let report = self
                    .high
                    .step(&est, &reference, high_dt, &mut self.forces[..m]);
                let outcome = match report.qp {
                    Outcome::Solved => QpOutcome::Solved,
                    Outcome::Unreachable { .. } => QpOutcome::Unreachable,
                    Outcome::Failed => QpOutcome::Failed,
                };
                self.counts.count(outcome, t_s);
                msg.qp_outcome = outcome.code();
                msg.joint_error = report.joint_error.into();
                self.tracking.on_error(report.joint_error.norm());
                self.status.alarm = if self.tracking.alarm() {
                    Alarm::TrackingError
                } else {
                    Alarm::None
                };
                msg.joint_weight_norm = report.joint_weight_norm;
                msg.muscle_weight_norm = report.muscle_weight_norm;
                msg.torque_margin_nm = report.torque_margin_nm;
                self.weight_norms = (report.joint_weight_norm, report.muscle_weight_norm);
                for (o, c) in msg.muscles.iter_mut().zip(&self.forces[..m]) {
                    *o = MuscleReference {
                        force_n: c.force_n,
                        lr_m_s: c.lr_m_s,
                        length_rate_m_s: c.length_rate_m_s,
                        valid: c.valid,
                    };
                }
            }
            let m = shared_types::refill(&mut self.references_slot, msg);
            self.out.publish(Message::MuscleReferences(m));
            // the weights for the supervisor to keep (once this controller has its own)
            if self.taking_over_until.is_none()
                && self.high.kind().is_adaptive()
                && (s.cycle / every).is_multiple_of(self.config.publish_weights_every)
            {
                let mut w = Box::new(AdaptiveWeights::empty());
                snapshot(&self.high, s.cycle, self.config.pid, &mut w);
                self.out.publish(Message::AdaptiveWeights(w));
            }
            self.status.cycle = s.cycle;
            self.status.cycles_run = s.cycle / every + 1;
        }
    }
}

impl Core for ControllerCore {
    fn inputs(&self) -> &'static [Topic] {
        // the samples after the estimates (see the module's text)
        &[
            Topic::JointState,
            Topic::Reference,
            Topic::WeightsCheckpoint,
            Topic::SupervisorStatus,
            Topic::LengthSamples,
        ]
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::MuscleReferences, Topic::AdaptiveWeights]
    }

    /// A supervisor's status only from the supervisor's process ([`SupervisorWatch::takes`]).
    fn handle_message_from(&mut self, message: &Message, sender: crate::Sender, now: Nanos) {
        if self.watch.takes(message, sender, &mut self.out) {
            self.handle_message(message, now);
        }
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        match message {
            Message::JointState(s) => self.handle_joint_state(s, now),
            Message::Reference(r) => self.handle_reference(r, now),
            Message::WeightsCheckpoint(w) => self.handle_checkpoint(w, now),
            Message::LengthSample(x) if self.high.learns_online() => {
                self.samples.push(**x);
            }
            Message::SupervisorStatus(s) => {
                if self.watch.take(s.time_ns, now)
                    && let Ok(state) = s.safety_state()
                {
                    if state == SafetyState::Running
                        && self.safety.is_some_and(SafetyState::is_passive)
                    {
                        self.rejoin_pending = true;
                    }
                    if state != SafetyState::Running {
                        self.rejoin_pending = false;
                        self.rejoin = None;
                    }
                    self.safety = Some(state);
                    self.high.set_adapting(!state.is_passive());
                    self.tracking.on_safety(state);
                    if !self.tracking.alarm() && self.status.alarm == Alarm::TrackingError {
                        self.status.alarm = Alarm::None;
                    }
                }
            }
            _ => {}
        }
    }

    fn takes(&self, topic: Topic) -> bool {
        match topic {
            Topic::WeightsCheckpoint => self.takes_checkpoints(),
            Topic::SupervisorStatus => self.watch.supervised(),
            Topic::LengthSamples => self.high.learns_online(),
            _ => true,
        }
    }

    fn handle_timeout(&mut self, now: Nanos) {
        if self.taking_over_until.is_some_and(|t| now >= t) {
            self.taking_over_until = None;
        }
        if !self.ended && self.watch.lost_since(now).is_some() {
            self.ended = true;
            self.out.push(crate::watch::supervisor_gone(
                "controller",
                self.watch.lost(now),
            ));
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
        match (self.taking_over_until, self.watch.deadline()) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }

    fn poll_output(&mut self) -> Option<Output> {
        if self.out.is_empty() {
            self.work();
        }
        self.out.pop()
    }

    fn status(&self) -> Status {
        Status {
            rejected_inputs: self.status.rejected_inputs
                + self.states.rejected()
                + self.references.rejected()
                + self.samples.rejected()
                + self.watch.refused(),
            ..self.status
        }
    }

    fn summary(&self) -> Vec<String> {
        self.high
            .learns_online()
            .then(|| self.learning.summary())
            .into_iter()
            .collect()
    }
}

#[cfg(test)]
mod tests;
