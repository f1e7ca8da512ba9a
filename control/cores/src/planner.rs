//! The planner: the reference of every cycle, on the cycle's sensors (the sensors are the
//! cycle's clock).

use shared_types::{Message, MuscleSensors, Phase as WirePhase, Reference, Topic};
use trajectory::{Phase, Trajectory};

use crate::queue::{CycleWindow, InWindow};
use crate::{Core, Nanos, Outbox, Output, Status, Supervision, SupervisorWatch};

/// The planner's core.
#[derive(Debug, Clone)]
pub struct PlannerCore {
    trajectory: Trajectory,
    has_elbow: bool,
    cycle_s: f64,
    watch: SupervisorWatch,
    /// The sensors' cycles (the planner's clock) in their window.
    window: CycleWindow,
    ended: bool,
    status: Status,
    out: Outbox,
}

impl PlannerCore {
    #[must_use]
    pub fn new(trajectory: Trajectory, has_elbow: bool, cycle_s: f64) -> Self {
        Self {
            trajectory,
            has_elbow,
            cycle_s,
            watch: SupervisorWatch::new(None),
            window: CycleWindow::default(),
            ended: false,
            status: Status::default(),
            out: Outbox::with_capacity(64),
        }
    }

    /// Started by a supervisor: it ends once the supervisor is gone.
    #[must_use]
    pub fn supervised(mut self, supervision: Option<Supervision>) -> Self {
        self.watch = SupervisorWatch::new(supervision);
        self
    }

    /// The reference of cycle `k`.
    #[must_use]
    pub fn reference(&self, k: u64) -> Reference {
        let r = self
            .trajectory
            .sample(k as f64 * self.cycle_s)
            .restricted(self.has_elbow);
        let q = r.alpha.shoulder.quaternion();
        let (phase, pose) = match r.phase {
            Phase::Moving { to } => (WirePhase::Moving, to),
            Phase::Holding { pose } => (WirePhase::Holding, pose),
            Phase::Done => (
                WirePhase::Done,
                self.trajectory.poses.len().saturating_sub(1),
            ),
        };
        Reference {
            cycle: k,
            shoulder_wxyz: [q.w, q.i, q.j, q.k],
            elbow_rad: r.alpha.elbow_rad,
            q_dot: r.q_dot.into(),
            q_ddot: r.q_ddot.into(),
            phase: phase.code(),
            pose: pose.min(usize::from(u8::MAX)) as u8,
        }
    }

    pub fn handle_sensors(&mut self, sensors: &MuscleSensors, _now: Nanos) {
        let k = sensors.cycle;
        if self.window.check(k) == InWindow::Rejected {
            self.status.rejected_inputs = self.window.rejected();
            return;
        }
        let r = self.reference(k);
        self.out.publish(Message::Reference(r));
        self.status.cycle = k;
        self.status.cycles_run = k + 1;
    }
}

impl Core for PlannerCore {
    fn inputs(&self) -> &'static [Topic] {
        &[Topic::MuscleSensors, Topic::SupervisorStatus]
    }

    fn takes(&self, topic: Topic) -> bool {
        topic == Topic::MuscleSensors || self.watch.supervised()
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::Reference]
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
            // the status's own time: statuses queued before a stall are old news after it
            Message::SupervisorStatus(s) => self.watch.heard(s.time_ns.min(now)),
            _ => {}
        }
    }

    fn handle_timeout(&mut self, now: Nanos) {
        if !self.ended && self.watch.lost_since(now).is_some() {
            self.ended = true;
            self.out.push(crate::watch::supervisor_gone(
                "planner",
                self.watch.lost(now),
            ));
        }
    }

    fn handle_supervisor_gone(&mut self, now: Nanos) {
        self.watch.died(now);
        self.handle_timeout(now);
    }

    fn poll_timeout(&self) -> Option<Nanos> {
        self.watch.deadline().filter(|_| !self.ended)
    }

    fn poll_output(&mut self) -> Option<Output> {
        self.out.pop()
    }

    fn status(&self) -> Status {
        Status {
            rejected_inputs: self.status.rejected_inputs + self.watch.refused(),
            ..self.status
        }
    }
}
