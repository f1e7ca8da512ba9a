//! The system in one process: the cores of the sixteen processes (sim, gateway, planner,
//! observer, controller, one node per muscle) wired as the processes are, in lockstep, on
//! simulated time. What one core publishes goes to every core that takes its topic at once
//! (nothing is handled before what caused it, and each core's outputs keep their order);
//! frames go through the real codec on an in-memory wire. So a lockstep run of the sixteen
//! processes computes the same numbers as this, by construction.

use can_codec::{Frame, SYNC_ID};
use controllers::{ControllerKind, Gains, HighLevel};
use cores::controller::{ControllerConfig, ControllerCore};
use cores::gateway::{CodecConfig, GatewayConfig, GatewayCore};
use cores::muscle_node::{MuscleNodeConfig, MuscleNodeCore, REFERENCE_TIMEOUT_MS};
use cores::observer::{MOCAP_TIMEOUT_MS, ObserverConfig, ObserverCore};
use cores::planner::PlannerCore;
use cores::sim::{SimConfig, SimCore};
use cores::{Core, Exit, Mode, Nanos, Output};
use plant::PlantError;
use robot_description::Robot;
use shared_types::{Message, Topic};
use trajectory::Trajectory;

const SIM: usize = 0;
const GATEWAY: usize = 1;
const PLANNER: usize = 2;
const OBSERVER: usize = 3;
const CONTROLLER: usize = 4;
const NODES: usize = 5;

/// How the run ended, if it has.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ended {
    /// The gateway ran its cycles.
    Completed,
    /// A core could not go on (the plant diverged).
    Failed(String),
}

/// The sixteen cores of the system and the wire between them.
#[derive(Debug)]
pub struct InProcess {
    sim: SimCore,
    gateway: GatewayCore,
    planner: PlannerCore,
    observer: ObserverCore,
    controller: ControllerCore,
    nodes: Vec<MuscleNodeCore>,
    /// Per topic, the cores that take it.
    routes: Vec<Vec<usize>>,
    period_ns: Nanos,
    /// A SYNC held back while the caller looks at the plant, and the steps it was held at.
    pending_sync: Option<Frame>,
    paused: Option<u64>,
    ended: Option<Ended>,
}

/// What the system runs on.
#[derive(Debug, Clone, Copy)]
pub struct Parts<'a> {
    /// The nominal description (the controllers' view).
    pub description: &'a Robot,
    /// The true plant (the simulation).
    pub plant: &'a Robot,
    pub gains: &'a Gains,
    pub trajectory: &'a Trajectory,
    pub cycles: u64,
}

impl InProcess {
    /// The system around `high` (the high level, with its Jacobian and any weights).
    ///
    /// # Errors
    /// The plant cannot be built.
    pub fn new(parts: Parts<'_>, high: HighLevel) -> Result<Self, PlantError> {
        let d = parts.description;
        let g = parts.gains;
        let m = d.muscle_count();
        let kind: ControllerKind = high.kind();
        let period_ns = d.driver.cycle_ns();
        // one process: the public key (no one else is on its bus)
        let codec = CodecConfig::of(d);
        let mut system = Self {
            sim: SimCore::new(parts.plant, SimConfig::new(false))?,
            gateway: GatewayCore::new(
                GatewayConfig::new(codec, Mode::Lockstep, parts.cycles, period_ns, Vec::new()),
                0,
            ),
            planner: PlannerCore::new(
                parts.trajectory.clone(),
                d.elbow.is_some(),
                d.driver.cycle_s,
            ),
            observer: ObserverCore::new(
                ObserverConfig::new(d, g, MOCAP_TIMEOUT_MS as f64 / 1e3, None),
                g,
            ),
            controller: ControllerCore::new(
                high,
                ControllerConfig::new(m, g.schedule.high_level_every_cycles, d.driver.cycle_s, 0),
                0,
            ),
            nodes: (0..m)
                .map(|i| {
                    let config =
                        MuscleNodeConfig::new(d, g, i, Mode::Lockstep, REFERENCE_TIMEOUT_MS);
                    MuscleNodeCore::new(config, d, g, kind)
                })
                .collect(),
            routes: Vec::new(),
            period_ns,
            pending_sync: None,
            paused: None,
            ended: None,
        };
        let mut routes = vec![Vec::new(); Topic::ALL.len()];
        for i in 0..NODES + m {
            for t in system.core(i).inputs() {
                routes[*t as usize].push(i);
            }
        }
        system.routes = routes;
        // what the cores have to say from the start (the gateway's first SYNC)
        for i in 0..NODES + m {
            system.drain(i);
        }
        Ok(system)
    }

    fn core(&mut self, i: usize) -> &mut dyn Core {
        match i {
            SIM => &mut self.sim,
            GATEWAY => &mut self.gateway,
            PLANNER => &mut self.planner,
            OBSERVER => &mut self.observer,
            CONTROLLER => &mut self.controller,
            n => &mut self.nodes[n - NODES],
        }
    }

    /// The simulated robot.
    #[must_use]
    pub fn sim(&self) -> &SimCore {
        &self.sim
    }

    #[must_use]
    pub fn controller(&self) -> &ControllerCore {
        &self.controller
    }

    /// The high level, for a next run that starts from its weights.
    #[must_use]
    pub fn into_high_level(self) -> HighLevel {
        self.controller.into_high_level()
    }

    /// How the run ended, if it has.
    #[must_use]
    pub fn ended(&self) -> Option<&Ended> {
        self.ended.as_ref()
    }

    /// Runs until the gateway's next SYNC is about to reach the robot (the plant is then at
    /// the start of that cycle, with as many steps done as the cycle's number) or the run
    /// ends. Returns false when it has ended.
    pub fn run_to_next_cycle(&mut self) -> bool {
        loop {
            if let Some(f) = self.pending_sync.take() {
                if self.paused != Some(self.sim.steps()) {
                    // the caller looks at the plant at the start of the cycle first
                    self.paused = Some(self.sim.steps());
                    self.pending_sync = Some(f);
                    return true;
                }
                let now = self.now();
                self.frame_to(SIM, &f, now);
                continue;
            }
            if self.ended.is_some() {
                return false;
            }
            // lockstep: the gateway's next cycle begins on a timer of now
            let Some(t) = self.gateway.poll_timeout() else {
                self.ended = Some(Ended::Failed("the gateway stopped".into()));
                return false;
            };
            let now = self.now();
            self.gateway.handle_timeout(t.max(now));
            let before = (self.sim.steps(), self.pending_sync.is_some());
            self.drain(GATEWAY);
            if self.ended.is_none() && self.pending_sync.is_none() && before.0 == self.sim.steps() {
                self.ended = Some(Ended::Failed(
                    "the system waits for an input that cannot come".into(),
                ));
                return false;
            }
        }
    }

    fn now(&self) -> Nanos {
        self.sim.steps() * self.period_ns
    }

    /// Carries out everything core `i` has to say, and what that causes, depth first (a
    /// core's output reaches its consumers, and theirs theirs, before its next output: the
    /// order of each core's own outputs is kept, which is all the lockstep schedule needs).
    fn drain(&mut self, i: usize) {
        while let Some(o) = self.poll(i) {
            self.carry(i, &o);
        }
    }

    /// Core `i`'s next output (dispatched statically: this is the experiment's inner loop).
    fn poll(&mut self, i: usize) -> Option<Output> {
        match i {
            SIM => self.sim.poll_output(),
            GATEWAY => self.gateway.poll_output(),
            PLANNER => self.planner.poll_output(),
            OBSERVER => self.observer.poll_output(),
            CONTROLLER => self.controller.poll_output(),
            n => self.nodes[n - NODES].poll_output(),
        }
    }

    /// An output, by reference: a few hundred bytes, moved as little as may be.
    fn carry(&mut self, from: usize, out: &Output) {
        let now = self.now();
        match out {
            Output::Publish(m) => self.deliver(m, now),
            Output::Send(f) => {
                if from == GATEWAY && f.id == SYNC_ID {
                    self.pending_sync = Some(*f);
                } else {
                    let to = if from == SIM { GATEWAY } else { SIM };
                    self.frame_to(to, f, now);
                }
            }
            Output::Exit(e) => {
                if self.ended.is_none() {
                    self.ended = Some(match e {
                        Exit::Done if from == GATEWAY => Ended::Completed,
                        Exit::Done => Ended::Failed("a core ended".into()),
                        Exit::Failed(why) => Ended::Failed(why.clone()),
                    });
                }
            }
            // nothing in the experiment reads logs, timing figures or the supervisor's outputs
            Output::Log(_)
            | Output::Measured(_)
            | Output::Spawn(_)
            | Output::Signal(..)
            | Output::StatusPublished
            | Output::Answer(_)
            | Output::Look
            | Output::Ask(_) => {}
        }
    }

    fn frame_to(&mut self, to: usize, frame: &Frame, now: Nanos) {
        match to {
            SIM => self.sim.handle_frame(frame, now),
            _ => self.gateway.handle_frame(frame, now),
        }
        self.drain(to);
    }

    fn deliver(&mut self, message: &Message, now: Nanos) {
        let topic = message.topic() as usize;
        for j in 0..self.routes[topic].len() {
            let to = self.routes[topic][j];
            match to {
                SIM => self.sim.handle_message(message, now),
                GATEWAY => self.gateway.handle_message(message, now),
                PLANNER => self.planner.handle_message(message, now),
                OBSERVER => self.observer.handle_message(message, now),
                CONTROLLER => self.controller.handle_message(message, now),
                n => self.nodes[n - NODES].handle_message(message, now),
            }
            self.drain(to);
        }
    }
}
