//! High-gain observer (eq. 22) on late, 60 Hz motion capture and the 1 kHz elbow potentiometer.
//!
//! ```text
//! alpha_hat' = A(alpha_hat) [q_dot_hat + h1 e]      q_dot_hat' = gamma_0 + h2 e
//! ```
//!
//! with `h1 = a1 / epsilon`, `h2 = a2 / epsilon^2` (Khalil's form) and `gamma_0` the nominal
//! acceleration, which the paper takes as the reference acceleration `q_ddot_d`. The innovation
//! `e` is the eq. 13 error between the estimate and the measurement, with the shoulder part
//! doubled so that it is the rotation (small-angle) rather than the half-angle quaternion part.
//!
//! The camera frames are 16.7 ms apart and 4.3 ms late. Each frame carries its exposure time;
//! the observer carries the last frame forward to now with its own velocity estimate, so the
//! innovation is available at every 1 kHz step and does not lag by the latency. The frame is
//! carried step by step (integrating the velocity estimate, which follows `gamma_0`), not in
//! one jump with the velocity of the moment: during a camera dropout the estimate then follows
//! the nominal motion from the last frame instead of swinging with its velocity times the
//! frame's age. Until the first frame arrives the estimate is not valid.

use nalgebra::UnitQuaternion;
use skeleton::{Configuration, VecQ, joint_error};

use crate::gains::ObserverGains;

/// One step's measurements.
#[derive(Debug, Clone, Copy, Default)]
pub struct ObserverInput {
    /// A new camera frame (orientation, exposure time), if one arrived this cycle.
    pub mocap: Option<(UnitQuaternion<f64>, f64)>,
    /// The elbow potentiometer (absent on a shoulder-only robot).
    pub elbow_rad: Option<f64>,
    /// The nominal acceleration gamma_0 (the reference acceleration).
    pub gamma0: VecQ,
}

/// The estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub alpha: Configuration,
    pub q_dot: VecQ,
    /// False until the first camera frame.
    pub valid: bool,
    /// Time since the newest camera frame was exposed.
    pub frame_age_s: f64,
}

#[derive(Debug, Clone)]
pub struct Observer {
    h1: f64,
    h2: f64,
    has_elbow: bool,
    estimate: Estimate,
    last_frame: Option<(UnitQuaternion<f64>, f64)>,
    /// The last frame carried forward to the previous step.
    carried: UnitQuaternion<f64>,
    rejected_frames: u64,
}

impl Observer {
    #[must_use]
    pub fn new(gains: &ObserverGains, has_elbow: bool) -> Self {
        Self {
            h1: gains.a1 / gains.epsilon_s,
            h2: gains.a2 / (gains.epsilon_s * gains.epsilon_s),
            has_elbow,
            estimate: Estimate {
                alpha: Configuration::rest(),
                q_dot: VecQ::zeros(),
                valid: false,
                frame_age_s: f64::INFINITY,
            },
            last_frame: None,
            carried: UnitQuaternion::identity(),
            rejected_frames: 0,
        }
    }

    #[must_use]
    pub fn estimate(&self) -> &Estimate {
        &self.estimate
    }

    /// Frames rejected as non-finite or older than the one held.
    #[must_use]
    pub fn rejected_frames(&self) -> u64 {
        self.rejected_frames
    }

    /// One step at time `now_s`, `dt_s` after the last.
    pub fn step(&mut self, input: &ObserverInput, now_s: f64, dt_s: f64) -> &Estimate {
        let w = nalgebra::Vector3::new(
            self.estimate.q_dot[0],
            self.estimate.q_dot[1],
            self.estimate.q_dot[2],
        );
        let mut new_frame = false;
        if let Some((q, t)) = input.mocap {
            let fresh = self.last_frame.is_none_or(|(_, t0)| t > t0);
            if q.coords.iter().all(|x| x.is_finite()) && t.is_finite() && t <= now_s && fresh {
                if self.last_frame.is_none() {
                    // first frame: start the estimate there, at rest
                    self.estimate.alpha.shoulder = q;
                    self.estimate.alpha.elbow_rad =
                        input.elbow_rad.filter(|e| e.is_finite()).unwrap_or(0.0);
                    self.estimate.valid = true;
                }
                self.last_frame = Some((q, t));
                new_frame = true;
            } else {
                self.rejected_frames += 1;
            }
        }
        let Some((q_frame, t_frame)) = self.last_frame else {
            return &self.estimate;
        };
        let est = &mut self.estimate;
        est.frame_age_s = now_s - t_frame;
        // the frame carried forward to now with the estimated body velocity: a new frame over
        // its latency at once, then one step at a time
        self.carried = if new_frame {
            q_frame * UnitQuaternion::from_scaled_axis(w * est.frame_age_s)
        } else {
            self.carried * UnitQuaternion::from_scaled_axis(w * dt_s)
        };
        let predicted = self.carried;
        let elbow = input
            .elbow_rad
            .filter(|e| e.is_finite())
            .unwrap_or(est.alpha.elbow_rad);
        let measured = Configuration {
            shoulder: predicted,
            elbow_rad: elbow,
        };
        let mut e = joint_error(&est.alpha, &measured);
        e[0] *= 2.0;
        e[1] *= 2.0;
        e[2] *= 2.0;
        if !self.has_elbow {
            e[3] = 0.0;
        }
        let mut gamma0 = input.gamma0;
        if !gamma0.iter().all(|x| x.is_finite()) {
            gamma0 = VecQ::zeros();
        }
        let rate = est.q_dot + e * self.h1;
        est.alpha = est.alpha.integrate(&rate, dt_s);
        est.q_dot += (gamma0 + e * self.h2) * dt_s;
        if !self.has_elbow {
            est.alpha.elbow_rad = 0.0;
            est.q_dot[3] = 0.0;
        }
        est
    }
}
