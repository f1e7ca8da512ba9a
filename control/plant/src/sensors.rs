//! The robot's sensors: encoders and force sensors per muscle and the elbow potentiometer at
//! the driver rate, motion capture of the shoulder at its own rate, late and noisy. All noise
//! comes from one generator seeded by the robot file.

use nalgebra::{UnitQuaternion, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal, Uniform};
use robot_description::{MAX_MUSCLES, Robot};

use crate::TrueState;

/// One muscle as its driver reports it.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MuscleReading {
    /// Spindle angle from the quantised encoder, zero at start-up.
    pub spindle_rad: f64,
    pub spindle_velocity_rad_s: f64,
    /// Driving-end force sensor.
    pub force_n: f64,
    /// Voltage the driver applied during the cycle that just ended.
    pub applied_voltage_v: f64,
}

/// A motion-capture frame of the shoulder.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapFrame {
    /// When the cameras exposed the frame (the frame's time stamp), plant time.
    pub capture_time_s: f64,
    pub shoulder: UnitQuaternion<f64>,
}

/// What the robot's sensors read at the end of a cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sensors {
    /// Cycles since start; the reading belongs to the start of cycle `cycle`.
    pub cycle: u64,
    pub time_s: f64,
    pub muscle_count: usize,
    pub muscles: [MuscleReading; MAX_MUSCLES],
    pub elbow_rad: Option<f64>,
    /// A frame that arrived during the cycle that just ended, if any.
    pub mocap: Option<MocapFrame>,
}

impl Sensors {
    #[must_use]
    pub fn empty(m: usize) -> Self {
        Self {
            cycle: 0,
            time_s: 0.0,
            muscle_count: m,
            muscles: [MuscleReading::default(); MAX_MUSCLES],
            elbow_rad: None,
            mocap: None,
        }
    }

    #[must_use]
    pub fn muscles(&self) -> &[MuscleReading] {
        &self.muscles[..self.muscle_count]
    }
}

fn quantise(x: f64, step: f64) -> f64 {
    if step > 0.0 {
        (x / step).round() * step
    } else {
        x
    }
}

#[derive(Debug, Clone)]
pub(crate) struct SensorModel {
    rng: ChaCha8Rng,
    encoder_step_rad: f64,
    velocity_noise: f64,
    force_noise: f64,
    force_step: f64,
    pot: Option<(f64, f64)>,
    mocap_period_s: f64,
    mocap_latency_s: f64,
    mocap_jitter_s: f64,
    mocap_noise_rad: f64,
    next_capture_s: f64,
    /// Frames captured and not yet delivered: (delivery time, frame). Latency is shorter than
    /// the frame period, so one slot suffices; two keep a jittered overlap safe.
    pending: [Option<(f64, MocapFrame)>; 2],
}

impl SensorModel {
    pub(crate) fn new(robot: &Robot) -> Self {
        let s = &robot.sensors;
        let gear = robot.muscles.first().map_or(1.0, |m| m.motor.gear_ratio);
        Self {
            rng: ChaCha8Rng::seed_from_u64(s.seed),
            encoder_step_rad: std::f64::consts::TAU / (s.encoder.counts_per_motor_rev * gear),
            velocity_noise: s.encoder.velocity_noise_rad_s,
            force_noise: s.force.noise_std_n,
            force_step: s.force.resolution_n,
            pot: s
                .elbow_potentiometer
                .map(|p| (p.noise_std_rad, p.resolution_rad)),
            mocap_period_s: 1.0 / s.motion_capture.rate_hz,
            mocap_latency_s: s.motion_capture.latency_s,
            mocap_jitter_s: s.motion_capture.latency_jitter_s,
            mocap_noise_rad: s.motion_capture.noise_std_rad,
            next_capture_s: 0.0,
            pending: [None; 2],
        }
    }

    fn normal(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// Called after each sub-step from `t0` to `t0 + dt`: exposes a frame if a capture instant
    /// falls inside it (orientation interpolated to that instant) and queues it for delivery.
    pub(crate) fn capture(
        &mut self,
        t0: f64,
        dt: f64,
        before: &UnitQuaternion<f64>,
        after: &UnitQuaternion<f64>,
    ) -> Option<MocapFrame> {
        let t1 = t0 + dt;
        while self.next_capture_s < t1 {
            let tc = self.next_capture_s;
            let frac = ((tc - t0) / dt).clamp(0.0, 1.0);
            let truth = before.slerp(after, frac);
            let noise =
                Vector3::new(self.normal(), self.normal(), self.normal()) * self.mocap_noise_rad;
            let measured = truth * UnitQuaternion::from_scaled_axis(noise);
            let jitter = if self.mocap_jitter_s > 0.0 {
                Uniform::new_inclusive(-self.mocap_jitter_s, self.mocap_jitter_s)
                    .map_or(0.0, |u| u.sample(&mut self.rng))
            } else {
                0.0
            };
            let frame = MocapFrame {
                capture_time_s: tc,
                shoulder: measured,
            };
            let slot = self.pending.iter_mut().find(|p| p.is_none());
            match slot {
                Some(s) => *s = Some((tc + self.mocap_latency_s + jitter, frame)),
                // both slots busy: the oldest frame is overwritten (a dropped frame)
                None => self.pending[0] = Some((tc + self.mocap_latency_s + jitter, frame)),
            }
            self.next_capture_s = tc + self.mocap_period_s;
        }
        // deliver the newest frame that is due by the end of this sub-step
        let mut delivered: Option<MocapFrame> = None;
        for p in &mut self.pending {
            if let Some((due, f)) = *p
                && due <= t1 + 1e-12
            {
                if delivered.is_none_or(|d| d.capture_time_s < f.capture_time_s) {
                    delivered = Some(f);
                }
                *p = None;
            }
        }
        delivered
    }

    pub(crate) fn read(
        &mut self,
        s: &TrueState,
        m: usize,
        cycle: u64,
        mocap: Option<MocapFrame>,
    ) -> Sensors {
        let mut out = Sensors::empty(m);
        out.cycle = cycle;
        out.time_s = s.time_s;
        for i in 0..m {
            let vel_noise = self.normal() * self.velocity_noise;
            let force_noise = self.normal() * self.force_noise;
            out.muscles[i] = MuscleReading {
                spindle_rad: quantise(s.spindle_rad[i], self.encoder_step_rad),
                spindle_velocity_rad_s: s.spindle_velocity_rad_s[i] + vel_noise,
                force_n: quantise(s.sensor_force_n[i] + force_noise, self.force_step),
                applied_voltage_v: s.applied_voltage_v[i],
            };
        }
        if let Some((noise, step)) = self.pot {
            let n = self.normal() * noise;
            out.elbow_rad = Some(quantise(s.alpha.elbow_rad + n, step));
        }
        out.mocap = mocap;
        out
    }
}
