//! The observer: the high-gain observer on each cycle's sensors, the camera frames and the
//! reference acceleration; the estimate of every cycle.
//!
//! A cycle is worked on when its sensors and its reference are in (the camera frame of a
//! cycle, if any, is published before its sensors). A camera frame that is no rotation (not
//! finite, not of unit length) is rejected and counted. Without a valid frame for longer
//! than its bound the estimate drifts: the alarm is raised (the supervisor then safe-stops).
//!
//! With the robot's length readout it also pairs each valid frame with the readings of the
//! cycle nearest its exposure (of the last [`HISTORY`] cycles worked on) into a
//! [`LengthSample`], published before the cycle's estimate: what the controller learns the
//! muscle lengths from online. The pairing uses only the cycles worked on, in order, so the
//! samples are the same however the inputs arrived.

use std::sync::Arc;

use controllers::{Gains, Observer, ObserverInput};
use muscle_model::LengthReadout;
use nalgebra::UnitQuaternion;
use shared_types::{
    Alarm, JointState, LengthSample, MAX_MUSCLES, Message, MocapFrame, MuscleSensors, Reference,
    Topic,
};
use skeleton::VecQ;

use crate::{Core, CycleQueue, Nanos, Outbox, Output, Status, Supervision, SupervisorWatch};

/// Inputs kept waiting per stream (the subscriber buffers' depth).
const QUEUE: usize = 64;

/// Cycles of readings kept to pair with late camera frames (the camera's latency is some tens
/// of cycles).
pub const HISTORY: usize = 64;

/// Camera frames older than this are not taken (the estimate goes on without them), unless
/// the process is told otherwise (`observer --mocap-timeout-ms`).
pub const MOCAP_TIMEOUT_MS: u64 = 500;

/// Of each cycle's sensors, what the observer takes: the elbow potentiometer and, with a
/// readout, the muscles' lengths.
#[derive(Debug, Clone, Copy)]
struct Readings {
    cycle: u64,
    elbow_rad: Option<f64>,
    lengths_m: [f64; MAX_MUSCLES],
}

impl crate::queue::Cycled for Readings {
    fn cycle(&self) -> u64 {
        self.cycle
    }
}

/// The observer's bounds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverConfig {
    pub cycle_s: f64,
    pub has_elbow: bool,
    /// The controller runs on every this many estimates.
    pub high_level_every_cycles: u64,
    /// Without a valid camera frame for this long, the alarm.
    pub mocap_timeout_s: f64,
    /// Started by a supervisor (how it watches it): it ends once the supervisor is gone.
    pub supervision: Option<Supervision>,
    /// How the muscles' lengths are read (the nominal robot's): with it, length samples.
    pub lengths: Option<LengthReadout>,
}

impl ObserverConfig {
    /// The observer of the nominal `robot` under `gains`, with its length readout.
    #[must_use]
    pub fn new(
        robot: &robot_description::Robot,
        gains: &Gains,
        mocap_timeout_s: f64,
        supervision: Option<Supervision>,
    ) -> Self {
        Self {
            cycle_s: robot.driver.cycle_s,
            has_elbow: robot.elbow.is_some(),
            high_level_every_cycles: u64::from(gains.schedule.high_level_every_cycles),
            mocap_timeout_s,
            supervision,
            lengths: Some(LengthReadout::of(robot)),
        }
    }
}

/// The observer's core.
#[derive(Debug, Clone)]
pub struct ObserverCore {
    config: ObserverConfig,
    observer: Observer,
    sensors: CycleQueue<Readings>,
    /// The readings of the last cycles worked on, by cycle modulo [`HISTORY`].
    history: Box<[Readings; HISTORY]>,
    /// Where the published samples live (filled again each time).
    sample_slot: Arc<LengthSample>,
    references: CycleQueue<Reference>,
    frames: CycleQueue<MocapFrame>,
    first_cycle: Option<u64>,
    watch: SupervisorWatch,
    ended: bool,
    status: Status,
    out: Outbox,
}

/// A camera frame as a rotation, if it is one.
fn plausible(f: &MocapFrame) -> Option<(UnitQuaternion<f64>, f64)> {
    let q = crate::rotation(f.shoulder_wxyz).filter(|_| f.capture_time_s.is_finite())?;
    Some((UnitQuaternion::new_unchecked(q), f.capture_time_s))
}

impl ObserverCore {
    #[must_use]
    pub fn new(config: ObserverConfig, gains: &Gains) -> Self {
        Self {
            observer: Observer::new(&gains.observer, config.has_elbow),
            config,
            sensors: CycleQueue::new(QUEUE),
            history: Box::new(
                [Readings {
                    cycle: u64::MAX,
                    elbow_rad: None,
                    lengths_m: [0.0; MAX_MUSCLES],
                }; HISTORY],
            ),
            sample_slot: Arc::new(LengthSample::default()),
            references: CycleQueue::new(QUEUE),
            frames: CycleQueue::new(QUEUE),
            first_cycle: None,
            watch: SupervisorWatch::new(config.supervision),
            ended: false,
            status: Status::default(),
            out: Outbox::with_capacity(QUEUE),
        }
    }

    /// Whether the controller runs on the estimate of `cycle` (its shell wakes it for these).
    #[must_use]
    pub fn feeds_the_high_level(&self, cycle: u64) -> bool {
        cycle.is_multiple_of(self.config.high_level_every_cycles.max(1))
    }

    /// What the observer keeps of a cycle's sensors.
    fn readings(&self, s: &MuscleSensors) -> Readings {
        let mut r = Readings {
            cycle: s.cycle,
            elbow_rad: s.has_elbow.then_some(s.elbow_rad),
            lengths_m: [f64::NAN; MAX_MUSCLES],
        };
        if let Some(readout) = &self.config.lengths {
            let m = readout.muscle_count().min(usize::from(s.muscle_count));
            for (i, (l, x)) in r.lengths_m.iter_mut().zip(&s.muscles).enumerate().take(m) {
                *l = if x.valid {
                    readout.length_m(i, x.spindle_rad, x.force_n)
                } else {
                    f64::NAN
                };
            }
        }
        r
    }

    /// The sample of a valid frame that came in `cycle`, if its exposure's readings are kept.
    fn sample(
        &self,
        cycle: u64,
        shoulder: &UnitQuaternion<f64>,
        capture_time_s: f64,
    ) -> Option<LengthSample> {
        let readout = self.config.lengths?;
        let at = (capture_time_s / self.config.cycle_s).round();
        if !(at >= 0.0 && at <= cycle as f64) {
            return None;
        }
        let reading_cycle = at as u64;
        let r = &self.history[(reading_cycle % HISTORY as u64) as usize];
        if r.cycle != reading_cycle {
            return None;
        }
        let q = shoulder.quaternion();
        Some(LengthSample {
            cycle,
            reading_cycle,
            shoulder_wxyz: [q.w, q.i, q.j, q.k],
            elbow_rad: r.elbow_rad.unwrap_or(0.0),
            muscle_count: readout.muscle_count() as u8,
            lengths_m: r.lengths_m,
        })
    }

    fn work(&mut self) {
        while let Some(readings) = self.sensors.front() {
            let (cycle, elbow_rad) = (readings.cycle, readings.elbow_rad);
            let Some(r) = self.references.take(cycle) else {
                // the sensors' reference will never come (published before this process
                // subscribed)
                if self.references.passed(cycle) {
                    self.sensors.pop();
                    self.status.late_inputs += 1;
                    continue;
                }
                return;
            };
            self.sensors.pop();
            self.history[(cycle % HISTORY as u64) as usize] = readings;
            let frame = self.frames.take_up_to(cycle).and_then(|f| {
                let p = plausible(&f);
                if p.is_none() {
                    self.status.rejected_inputs += 1;
                }
                p
            });
            if let Some(sample) = frame.and_then(|(q, t)| self.sample(cycle, &q, t)) {
                let s = shared_types::refill(&mut self.sample_slot, sample);
                self.out.publish(Message::LengthSample(s));
            }
            let dt = self.config.cycle_s;
            let input = ObserverInput {
                mocap: frame,
                elbow_rad,
                gamma0: VecQ::from(r.q_ddot),
            };
            let est = *self.observer.step(&input, cycle as f64 * dt, dt);
            // before the first frame, its age counts from the first cycle
            let first = *self.first_cycle.get_or_insert(cycle);
            let age_s = if est.frame_age_s.is_finite() {
                est.frame_age_s
            } else {
                cycle.saturating_sub(first) as f64 * dt
            };
            self.status.alarm = if age_s > self.config.mocap_timeout_s {
                Alarm::StaleEstimate
            } else {
                Alarm::None
            };
            let q = est.alpha.shoulder.quaternion();
            self.out.publish(Message::JointState(JointState {
                cycle,
                valid: est.valid,
                shoulder_wxyz: [q.w, q.i, q.j, q.k],
                elbow_rad: est.alpha.elbow_rad,
                q_dot: est.q_dot.into(),
                frame_age_s: est.frame_age_s,
            }));
            self.status.cycle = cycle;
            self.status.cycles_run = cycle + 1;
        }
    }
}

impl Core for ObserverCore {
    fn inputs(&self) -> &'static [Topic] {
        &[
            Topic::MuscleSensors,
            Topic::Reference,
            Topic::Mocap,
            Topic::SupervisorStatus,
        ]
    }

    fn takes(&self, topic: Topic) -> bool {
        topic != Topic::SupervisorStatus || self.watch.supervised()
    }

    fn outputs(&self) -> &'static [Topic] {
        &[Topic::LengthSamples, Topic::JointState]
    }

    /// A supervisor's status only from the supervisor's process ([`SupervisorWatch::takes`]).
    fn handle_message_from(&mut self, message: &Message, sender: crate::Sender, now: Nanos) {
        if self.watch.takes(message, sender, &mut self.out) {
            self.handle_message(message, now);
        }
    }

    fn handle_message(&mut self, message: &Message, now: Nanos) {
        match message {
            Message::MuscleSensors(s) => {
                let r = self.readings(s);
                self.sensors.push(r);
            }
            Message::Reference(r) => {
                self.references.push(*r);
            }
            Message::Mocap(f) => {
                self.frames.push(*f);
            }
            // the status's own time: statuses queued before a stall are old news after it
            Message::SupervisorStatus(s) => self.watch.heard(s.time_ns.min(now)),
            _ => {}
        }
    }

    fn handle_timeout(&mut self, now: Nanos) {
        if !self.ended && self.watch.lost_since(now).is_some() {
            self.ended = true;
            self.out.push(crate::watch::supervisor_gone(
                "observer",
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
        if self.out.is_empty() {
            self.work();
        }
        self.out.pop()
    }

    fn status(&self) -> Status {
        Status {
            rejected_inputs: self.status.rejected_inputs
                + self.sensors.rejected()
                + self.references.rejected()
                + self.frames.rejected()
                + self.watch.refused(),
            ..self.status
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{drain, gains};
    use shared_types::MuscleSensors;

    fn config() -> ObserverConfig {
        ObserverConfig {
            cycle_s: 1e-3,
            has_elbow: true,
            high_level_every_cycles: 5,
            mocap_timeout_s: 0.5,
            supervision: None,
            lengths: None,
        }
    }

    fn sensors(cycle: u64) -> MuscleSensors {
        MuscleSensors {
            cycle,
            muscle_count: 11,
            has_elbow: true,
            elbow_rad: 0.3,
            muscles: [shared_types::MuscleSensor::default(); shared_types::MAX_MUSCLES],
        }
    }

    fn reference(cycle: u64) -> Reference {
        Reference {
            cycle,
            shoulder_wxyz: [1.0, 0.0, 0.0, 0.0],
            ..Reference::default()
        }
    }

    fn frame(cycle: u64, wxyz: [f64; 4]) -> MocapFrame {
        MocapFrame {
            cycle,
            capture_time_s: cycle as f64 * 1e-3,
            shoulder_wxyz: wxyz,
        }
    }

    fn estimates(o: &mut ObserverCore) -> Vec<JointState> {
        drain(o)
            .into_iter()
            .filter_map(|x| match x {
                Output::Publish(Message::JointState(j)) => Some(j),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn a_cycle_waits_for_its_reference_and_rejects_a_frame_that_is_no_rotation() {
        let mut o = ObserverCore::new(config(), &gains());
        o.handle_message(&Message::Mocap(frame(0, [1.0, 0.0, 0.0, 0.0])), 0);
        o.handle_message(&Message::MuscleSensors(std::sync::Arc::new(sensors(0))), 0);
        assert!(estimates(&mut o).is_empty(), "no reference yet");
        o.handle_message(&Message::Reference(reference(0)), 0);
        let e = estimates(&mut o);
        assert_eq!(e.len(), 1);
        assert!(e[0].valid, "a frame came");
        o.handle_message(&Message::Mocap(frame(1, [f64::NAN, 0.0, 0.0, 0.0])), 0);
        o.handle_message(&Message::Mocap(frame(2, [2.0, 0.0, 0.0, 0.0])), 0);
        for k in 1..3 {
            o.handle_message(&Message::MuscleSensors(std::sync::Arc::new(sensors(k))), 0);
            o.handle_message(&Message::Reference(reference(k)), 0);
        }
        assert_eq!(estimates(&mut o).len(), 2);
        assert_eq!(o.status().rejected_inputs, 2);
    }

    #[test]
    fn without_camera_frames_beyond_the_bound_the_alarm_is_raised() {
        let mut o = ObserverCore::new(config(), &gains());
        for k in 0..=501 {
            o.handle_message(&Message::MuscleSensors(std::sync::Arc::new(sensors(k))), 0);
            o.handle_message(&Message::Reference(reference(k)), 0);
            estimates(&mut o);
            let expected = if k > 500 {
                Alarm::StaleEstimate
            } else {
                Alarm::None
            };
            assert_eq!(o.status().alarm, expected, "cycle {k}");
        }
    }

    #[test]
    fn a_valid_frame_gives_a_length_sample_of_its_exposures_readings_before_the_estimate() {
        let r = crate::testing::robot("anthrob.toml");
        let readout = LengthReadout::of(&r);
        let mut o = ObserverCore::new(
            ObserverConfig {
                lengths: Some(readout),
                ..config()
            },
            &gains(),
        );
        let with_spindles = |k: u64| {
            let mut s = sensors(k);
            for (i, m) in s.muscles.iter_mut().enumerate() {
                m.spindle_rad = k as f64 * 0.01 + i as f64;
                m.force_n = 20.0;
                m.valid = true;
            }
            s
        };
        let mut outputs = Vec::new();
        for k in 0..=70 {
            // arrived at 30, exposed at cycle 12; arrived at 70, exposed beyond the history kept
            let exposed = match k {
                30 => Some(0.0121),
                70 => Some(0.002),
                _ => None,
            };
            if let Some(capture_time_s) = exposed {
                o.handle_message(
                    &Message::Mocap(MocapFrame {
                        capture_time_s,
                        ..frame(k, [1.0, 0.0, 0.0, 0.0])
                    }),
                    0,
                );
            }
            o.handle_message(
                &Message::MuscleSensors(std::sync::Arc::new(with_spindles(k))),
                0,
            );
            o.handle_message(&Message::Reference(reference(k)), 0);
            outputs.extend(drain(&mut o));
        }
        let samples: Vec<(usize, LengthSample)> = outputs
            .iter()
            .enumerate()
            .filter_map(|(i, x)| match x {
                Output::Publish(Message::LengthSample(s)) => Some((i, **s)),
                _ => None,
            })
            .collect();
        assert_eq!(samples.len(), 1, "one frame within the history");
        let (at, s) = samples[0];
        assert_eq!((s.cycle, s.reading_cycle, s.muscle_count), (30, 12, 11));
        let r12 = with_spindles(12);
        for i in 0..11 {
            let l = readout.length_m(i, r12.muscles[i].spindle_rad, 20.0);
            assert_eq!(s.lengths_m[i].to_bits(), l.to_bits(), "muscle {i}");
        }
        assert_eq!(s.elbow_rad, 0.3);
        assert!(
            matches!(&outputs[at + 1], Output::Publish(Message::JointState(j)) if j.cycle == 30),
            "the sample goes out before its cycle's estimate"
        );
    }

    #[test]
    fn sensors_whose_reference_went_out_before_the_start_are_skipped() {
        let mut o = ObserverCore::new(config(), &gains());
        o.handle_message(&Message::MuscleSensors(std::sync::Arc::new(sensors(3))), 0);
        o.handle_message(&Message::MuscleSensors(std::sync::Arc::new(sensors(4))), 0);
        o.handle_message(&Message::Reference(reference(4)), 0);
        let e = estimates(&mut o);
        assert_eq!(e.iter().map(|j| j.cycle).collect::<Vec<_>>(), [4]);
        assert_eq!(o.status().late_inputs, 1);
    }
}
