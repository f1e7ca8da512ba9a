//! The simulated robot's motor-driver boards on the CAN bus.
//!
//! [`DriverBoards`] is a pure state machine: bus frames in, events and frames out. On a SYNC it
//! tells the shell to sample the sensors, which [`DriverBoards::sensor_frames`] encodes; on the
//! command frame of the synced cycle it hands over the muscles' voltages (`None` for "no
//! command"); everything else is rejected and counted by the codec's receiver. The drivers' own
//! watchdog (the plant's `MotorDriver`) cuts a muscle's voltage when its commands stop.

use can_codec::{
    ELBOW_LSB_RAD, FORCE_LSB_N, Frame, MAX_MUSCLES, MAX_SENSOR_FRAMES, Message, MuscleSample,
    NO_COMMAND, Receiver, Role, Sender, VELOCITY_LSB_RAD_S, VOLTAGE_LSB_V, sensor_frame_plan,
};
use plant::Sensors;

/// What a bus frame meant to the drivers.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(
    clippy::large_enum_variant,
    reason = "a Copy value on the stack, never stored in bulk"
)]
pub enum DriverEvent {
    /// Sample the sensors for this cycle and send them.
    Sync(u32),
    /// The voltages for the synced cycle (`None`: no command for that muscle).
    Commands {
        cycle: u32,
        voltage_v: [Option<f64>; MAX_MUSCLES],
    },
}

#[derive(Debug, Clone)]
pub struct DriverBoards {
    tx: Sender,
    rx: Receiver,
    synced: Option<u32>,
    muscle_count: usize,
    has_elbow: bool,
    encoder_step_rad: f64,
}

fn round_i16(x: f64) -> i16 {
    if x.is_finite() {
        x.round()
            .clamp(f64::from(i16::MIN + 1), f64::from(i16::MAX)) as i16
    } else {
        i16::MIN + 1
    }
}

impl DriverBoards {
    /// The boards of `muscle_count` muscles (and the elbow's), on the bus of `secret`: they
    /// seal their frames under it and take only frames sealed under it.
    #[must_use]
    pub fn new(
        muscle_count: usize,
        has_elbow: bool,
        encoder_step_rad: f64,
        secret: can_codec::BusSecret,
    ) -> Self {
        Self {
            tx: Sender::keyed(secret.key()),
            rx: Receiver::keyed(Role::Drivers, secret.key()),
            synced: None,
            muscle_count: muscle_count.min(MAX_MUSCLES),
            has_elbow,
            encoder_step_rad,
        }
    }

    /// The encoder step of a robot: one count of the motor encoder at the spindle.
    #[must_use]
    pub fn encoder_step_of(robot: &robot_description::Robot) -> f64 {
        let gear = robot.muscles.first().map_or(1.0, |m| m.motor.gear_ratio);
        std::f64::consts::TAU / (robot.sensors.encoder.counts_per_motor_rev * gear)
    }

    #[must_use]
    pub fn bus_counters(&self) -> &can_codec::Counters {
        self.rx.counters()
    }

    /// A frame from the bus.
    pub fn on_frame(&mut self, frame: &Frame) -> Option<DriverEvent> {
        match self.rx.accept(frame, self.synced) {
            Ok(Message::Sync { cycle }) => {
                self.synced = Some(cycle);
                Some(DriverEvent::Sync(cycle))
            }
            Ok(Message::Command {
                cycle,
                count,
                voltage,
            }) => {
                let mut out = [None; MAX_MUSCLES];
                for i in 0..usize::from(count).min(self.muscle_count) {
                    out[i] =
                        (voltage[i] != NO_COMMAND).then(|| f64::from(voltage[i]) * VOLTAGE_LSB_V);
                }
                Some(DriverEvent::Commands {
                    cycle,
                    voltage_v: out,
                })
            }
            _ => None,
        }
    }

    /// The sensor frames of `cycle` from the plant's readings; returns how many were written.
    pub fn sensor_frames(
        &mut self,
        cycle: u32,
        sensors: &Sensors,
        out: &mut [Frame; MAX_SENSOR_FRAMES],
    ) -> usize {
        let (plan, frames) = sensor_frame_plan(self.muscle_count, self.has_elbow);
        let mut first = 0;
        let mut n = 0;
        for (k, &(count, elbow)) in plan[..frames].iter().enumerate() {
            let mut samples = [MuscleSample::default(); can_codec::MUSCLES_PER_SENSOR_FRAME];
            for (j, s) in samples.iter_mut().enumerate().take(count) {
                let r = &sensors.muscles[first + j];
                let counts = (r.spindle_rad / self.encoder_step_rad).round();
                *s = MuscleSample {
                    position_counts: if counts.is_finite() {
                        counts.clamp(-8_388_608.0, 8_388_607.0) as i32
                    } else {
                        0
                    },
                    velocity: round_i16(r.spindle_velocity_rad_s / VELOCITY_LSB_RAD_S),
                    force: round_i16(r.force_n / FORCE_LSB_N),
                    // a force sensor that reads nothing sensible is flagged by its board
                    status: if r.force_n.is_finite() {
                        0
                    } else {
                        can_codec::STATUS_FORCE_INVALID
                    },
                };
            }
            let elbow_wire = elbow.then(|| {
                let e = (sensors.elbow_rad.unwrap_or(0.0) / ELBOW_LSB_RAD).round();
                if e.is_finite() {
                    e.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
                } else {
                    0
                }
            });
            if let Ok(f) = self
                .tx
                .sensors(cycle, k as u8, &samples[..count], elbow_wire)
            {
                out[n] = f;
                n += 1;
            }
            first += count;
        }
        n
    }
}
