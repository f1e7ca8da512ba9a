//! The simulated robot's side of the bus: the plant, its driver boards, their own clock, its
//! camera system and the physical world's faults.
//!
//! [`SimCore`] takes bus frames (through the world's wire, [`faults::WorldFaults`]), fault
//! requests and timers; it answers a SYNC with the sensor frames of the plant's readings
//! (after publishing the camera frame that arrived in that cycle, so that it is out before the
//! cycle's sensors), steps the plant on the command frame of the synced cycle, and in real
//! time also on the drivers' own clock when command frames stop (1.5 ms after the last step,
//! then every 1 ms), so that their watchdogs cut the voltage when the gateway is gone.
//! The camera frames' time stamps are put on the system's clock (cycle k at k ms) by
//! subtracting the steps the drivers took on their own. `DriverStatus` goes out on every
//! change of the number of cut drivers and every 100 ms.

pub mod drivers;
pub mod faults;

use can_codec::{Frame, MAX_MUSCLES, MAX_SENSOR_FRAMES};
use plant::{Plant, PlantError};
use robot_description::Robot;
use shared_types::{
    DriverStatus, FaultRequest, Message, MocapFrame, SupervisorStatus, Topic, Truth,
};

pub use drivers::{DriverBoards, DriverEvent};
use faults::WorldFaults;

use crate::watch::{GATEWAY_LAST_NS, HOLD_NS, SIM_LAST_NS};
use crate::{Core, Exit, Level, MS, Nanos, Outbox, Output, Status, Supervision, SupervisorWatch};

/// How the drivers step the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimConfig {
    /// Real time: the drivers' own clock steps the robot when command frames stop.
    pub own_clock: bool,
    /// The first own step after the last command frame.
    pub own_step_after_ns: Nanos,
    /// Own steps after that.
    pub own_step_every_ns: Nanos,
    /// `DriverStatus` at least this often (after a step).
    pub status_every_ns: Nanos,
    /// Started by a supervisor (how it watches it): the robot's side ends once the
    /// supervisor is gone, after the gateway (its drivers' watchdogs cut first).
    pub supervision: Option<Supervision>,
    /// The bus's key (the drivers seal under it and take only frames sealed under it).
    pub bus_secret: can_codec::BusSecret,
}

impl SimConfig {
    /// The drivers as the shipped system runs them: in real time with their own clock.
    #[must_use]
    pub fn new(own_clock: bool) -> Self {
        Self {
            own_clock,
            own_step_after_ns: 1_500_000,
            own_step_every_ns: MS,
            status_every_ns: 100 * MS,
            supervision: None,
            bus_secret: can_codec::BusSecret::PUBLIC,
        }
    }
}

/// The robot's side of the bus.
#[derive(Debug, Clone)]
pub struct SimCore {
    config: SimConfig,
    plant: Plant,
    boards: DriverBoards,
    world: WorldFaults,
    muscle_count: usize,
    cycle_s: f64,
    synced_cycle: u32,
    /// Plant steps so far.
    steps: u64,
    own_step_due: Option<Nanos>,
    drivers: DriverStatus,
    last_status_ns: Option<Nanos>,
    /// The bus failed and has not worked since (reported once per outage).
    bus_failing: bool,
    watch: SupervisorWatch,
    ended: bool,
    /// Where the published ground truth lives (filled again each step).
    truth_slot: std::sync::Arc<Truth>,
    status: Status,
    out: Outbox,
}

/// When the robot's side ends after the supervisor was lost: after the gateway.
const SIM_END_AFTER_NS: Nanos = HOLD_NS + GATEWAY_LAST_NS + SIM_LAST_NS;

const NO_FRAME: Frame = Frame {
    id: 0,
    len: 0,
    data: [0; 64],
};

impl SimCore {
    /// A status of the supervisor (it is alive, as of the status's own time).
    pub fn handle_supervisor_status(&mut self, status: &SupervisorStatus, now: Nanos) {
        self.watch.heard(status.time_ns.min(now));
    }

    /// The robot of the description `robot` (the caller applies its `[true_plant]`).
    ///
    /// # Errors
    /// The plant cannot be built from the description.
    pub fn new(robot: &Robot, config: SimConfig) -> Result<Self, PlantError> {
        let plant = Plant::new(robot)?;
        let m = plant.muscle_count();
        Ok(Self {
            config,
            boards: DriverBoards::new(
                m,
                robot.elbow.is_some(),
                DriverBoards::encoder_step_of(robot),
                config.bus_secret,
            ),
            plant,
            world: WorldFaults::keyed(config.bus_secret),
            muscle_count: m,
            cycle_s: robot.driver.cycle_s,
            synced_cycle: 0,
            steps: 0,
            own_step_due: None,
            drivers: DriverStatus {
                muscle_count: m as u8,
                ..DriverStatus::default()
            },
            last_status_ns: None,
            bus_failing: false,
            watch: SupervisorWatch::new(config.supervision),
            ended: false,
            truth_slot: std::sync::Arc::new(Truth::default()),
            status: Status::default(),
            out: Outbox::with_capacity(2 * MAX_SENSOR_FRAMES + 8),
        })
    }

    /// The simulated robot (its true state: ground truth for tests, plots and the experiment's
    /// score, never for the controllers).
    #[must_use]
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// Plant steps so far.
    #[must_use]
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// What the drivers' status says now.
    #[must_use]
    pub fn driver_status(&self) -> &DriverStatus {
        &self.drivers
    }

    /// The codec's counts of the frames the drivers received.
    #[must_use]
    pub fn bus_counters(&self) -> &can_codec::Counters {
        self.boards.bus_counters()
    }

    /// A fault for the physical world to have, from now.
    pub fn handle_fault(&mut self, request: &FaultRequest, now: Nanos) {
        match self.world.request(request, self.muscle_count, now) {
            Ok(()) => self.out.log(
                Level::Info,
                format!(
                    "fault {} injected for {} ms",
                    request.kind().map_or("?", |k| k.name()),
                    request.duration_ms
                ),
            ),
            Err(e) => self
                .out
                .log(Level::Warn, format!("fault request refused: {e}")),
        }
    }

    fn bus_works(&mut self) {
        if std::mem::take(&mut self.bus_failing) {
            self.out.log(Level::Info, "CAN bus back");
        }
    }

    fn bus_failed(&mut self, error: &str) {
        if !self.bus_failing {
            self.out.log(Level::Warn, format!("CAN bus error: {error}"));
        }
        self.bus_failing = true;
    }

    /// A frame that came through the wire to the boards.
    fn on_frame(&mut self, frame: &Frame, now: Nanos) {
        match self.boards.on_frame(frame) {
            Some(DriverEvent::Sync(cycle)) => self.sample(cycle, now),
            Some(DriverEvent::Commands { voltage_v, cycle }) => {
                self.drivers.last_command_ns = now;
                self.drivers.last_command_step = self.steps + 1;
                self.step(&voltage_v, cycle, now);
                if self.config.own_clock {
                    self.own_step_due = Some(now + self.config.own_step_after_ns);
                }
            }
            None => {}
        }
    }

    /// SYNC(k): the camera frame of the cycle, then the sensor frames through the wire.
    fn sample(&mut self, cycle: u32, now: Nanos) {
        self.synced_cycle = cycle;
        // the readings as the world's faults change them (copied only while one may)
        let faulted;
        let s = if self.world.touches_readings() {
            let mut s = *self.plant.sensors();
            self.world.read(&mut s, now);
            faulted = s;
            &faulted
        } else {
            self.plant.sensors()
        };
        if let Some(f) = s.mocap {
            let q = f.shoulder.quaternion();
            // the robot's time runs ahead of the system's by the steps its drivers took on
            // their own clock (real time; none in lockstep)
            let steps = self.steps as f64;
            let ahead_s = if steps == f64::from(cycle) {
                0.0
            } else {
                (steps - f64::from(cycle)) * self.cycle_s
            };
            self.out.publish(Message::Mocap(MocapFrame {
                cycle: u64::from(cycle),
                capture_time_s: f.capture_time_s - ahead_s,
                shoulder_wxyz: [q.w, q.i, q.j, q.k],
            }));
        }
        let mut frames = [NO_FRAME; MAX_SENSOR_FRAMES];
        let count = self.boards.sensor_frames(cycle, s, &mut frames);
        for f in &frames[..count] {
            let out = &mut self.out;
            self.world.up.pass(f, now, |f| out.push(Output::Send(*f)));
        }
        self.status.cycle = u64::from(cycle);
    }

    /// One step of the robot with the drivers' commands (`None`: no command for that muscle).
    fn step(&mut self, voltage_v: &[Option<f64>; MAX_MUSCLES], cycle: u32, now: Nanos) {
        if self.ended {
            return;
        }
        let m = self.muscle_count;
        // the ground truth of the cycle, before it steps under the cycle's commands
        let t = self.plant.true_state();
        let q = t.alpha.shoulder.quaternion();
        let mut truth = Truth {
            cycle: u64::from(cycle),
            shoulder_wxyz: [q.w, q.i, q.j, q.k],
            elbow_rad: t.alpha.elbow_rad,
            q_dot: t.q_dot.into(),
            muscle_count: m as u8,
            ..Truth::default()
        };
        truth.force_n[..m].copy_from_slice(&t.sensor_force_n[..m]);
        truth.applied_voltage_v[..m].copy_from_slice(&t.applied_voltage_v[..m]);
        let truth = shared_types::refill(&mut self.truth_slot, truth);
        self.out.publish(Message::Truth(truth));
        if let Err(e) = self.plant.step(&voltage_v[..m]) {
            self.ended = true;
            self.out.push(Output::Exit(Exit::Failed(e.to_string())));
            return;
        }
        self.steps += 1;
        self.status.cycles_run = self.steps;
        self.after_step(now);
    }

    fn after_step(&mut self, now: Nanos) {
        let m = self.muscle_count;
        let before = self.drivers.cut;
        let cut = (0..m)
            .filter(|&i| self.plant.driver_state(i) == actuator::DriverState::Cut)
            .count() as u8;
        let d = &mut self.drivers;
        d.steps = self.steps;
        d.cut = cut;
        if usize::from(cut) == m && usize::from(before) < m {
            d.all_cut_ns = now;
            d.all_cut_step = self.steps;
        } else if usize::from(cut) < m {
            d.all_cut_ns = 0;
            d.all_cut_step = 0;
        }
        let due = self
            .last_status_ns
            .is_none_or(|t| now.saturating_sub(t) >= self.config.status_every_ns);
        if cut == before && !due {
            return;
        }
        // the rest of the status only when it goes out
        d.max_abs_voltage_v = self.plant.true_state().applied_voltage_v[..m]
            .iter()
            .fold(0.0, |a: f64, v| a.max(v.abs()));
        d.active_faults = self.world.active(now);
        d.frames_faulted = self.world.frames_faulted();
        let c = self.boards.bus_counters();
        d.rejected_frames = c.rejected();
        d.rejected_corrupt = c.crc + c.length + c.malformed;
        self.last_status_ns = Some(now);
        d.time_ns = now;
        self.out.publish(Message::DriverStatus(*d));
    }

    /// The drivers' own clock: a step with no command when command frames stopped.
    fn own_step(&mut self, now: Nanos) {
        let Some(due) = self.own_step_due else { return };
        if now < due {
            return;
        }
        self.drivers.steps_without_commands += 1;
        self.own_step_due = Some(due + self.config.own_step_every_ns);
        let cycle = self.synced_cycle;
        self.step(&[None; MAX_MUSCLES], cycle, now);
    }
}

impl Core for SimCore {
    fn inputs(&self) -> &'static [Topic] {
        &[Topic::Faults, Topic::SupervisorStatus]
    }

    fn takes(&self, topic: Topic) -> bool {
        topic == Topic::Faults || self.watch.supervised()
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::Mocap, Topic::DriverStatus, Topic::Truth]
    }

    /// A supervisor's status only from the supervisor's process ([`SupervisorWatch::takes`]).
    fn handle_message_from(&mut self, message: &Message, sender: crate::Sender, now: Nanos) {
        if self.watch.takes(message, sender, &mut self.out) {
            self.handle_message(message, now);
        }
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        match message {
            Message::Fault(r) => self.handle_fault(r, now),
            Message::SupervisorStatus(s) => self.handle_supervisor_status(s, now),
            _ => {}
        }
    }

    /// A frame from the bus: through the world's wire (which may lose, change, double or hold
    /// it back) to the boards.
    fn handle_frame(&mut self, frame: &Frame, now: Nanos) {
        self.bus_works();
        let mut arrived = [NO_FRAME; 2];
        let mut n = 0;
        self.world.down.pass(frame, now, |f| {
            if n < arrived.len() {
                arrived[n] = *f;
                n += 1;
            }
        });
        for f in &arrived[..n] {
            self.on_frame(f, now);
        }
    }

    fn handle_send_error(&mut self, _frame: &Frame, error: &str, _now: Nanos) {
        self.bus_failed(error);
    }

    fn handle_receive_error(&mut self, error: &str, _now: Nanos) {
        self.bus_failed(error);
    }

    fn handle_timeout(&mut self, now: Nanos) {
        // frames a delay fault held back, both directions
        while let Some(f) = self.world.down.pop_due(now) {
            self.on_frame(&f, now);
        }
        let out = &mut self.out;
        self.world.up.release(now, |f| out.push(Output::Send(*f)));
        self.own_step(now);
        if !self.ended
            && let Some(end) = self.watch.end_at(SIM_END_AFTER_NS)
            && now >= end
        {
            self.ended = true;
            let text = format!(
                "{}: the robot's side ended after the gateway (drivers cut: {} of {})",
                self.watch.lost(now).unwrap_or(crate::Lost::Died),
                self.drivers.cut,
                self.muscle_count
            );
            self.out.push(Output::Exit(Exit::Failed(text)));
        }
    }

    fn handle_supervisor_gone(&mut self, now: Nanos) {
        self.watch.died(now);
    }

    fn poll_timeout(&self) -> Option<Nanos> {
        if self.ended {
            return None;
        }
        [
            self.own_step_due,
            self.world.next_release(),
            self.watch.end_at(SIM_END_AFTER_NS),
        ]
        .into_iter()
        .flatten()
        .min()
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

    fn bus_counters(&self) -> Option<can_codec::Counters> {
        Some(*self.boards.bus_counters())
    }
}

#[cfg(test)]
mod tests;
