//! The way back onto a trajectory from where the arm is (after a resume from a sagged arm).
//!
//! At the rejoin's start the arm is `Q0` and the trajectory `R(t0)`; their offset in the
//! trajectory's humerus frame, `e0 = log(R(t0)^-1 Q0)`, and the elbow's, `d0`, decay to zero
//! with a quintic timing `s(t)` while the trajectory goes on:
//! `Q(t) = R(t) exp((1 - s) e0)`, `elbow(t) = elbow_R(t) + (1 - s) d0`. The offset keeps its
//! axis, so the body velocity and acceleration are exact:
//! `w = E^-1 w_R - s' e0`, `w' = E^-1 w_R' + s' e0 x (E^-1 w_R) - s'' e0` with
//! `E = exp((1 - s) e0)` (tested by differentiation). It starts at the arm's pose and ends on
//! the trajectory, its own part of the motion at most [`Rejoin::PEAK_RATE_RAD_S`].
//!
//! Without it a resumed controller sees the whole sag as its error at once, and the catch-up
//! it commands stretches the tendons past their force bound.

use nalgebra::{UnitQuaternion, Vector3};
use skeleton::{Configuration, VecQ};

use crate::{Reference, quintic};

/// A rejoin of a trajectory from a pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rejoin {
    /// `log(R(t0)^-1 Q0)`, humerus frame of the trajectory.
    offset: Vector3<f64>,
    elbow_offset_rad: f64,
    start_s: f64,
    duration_s: f64,
}

impl Rejoin {
    /// The largest rate of the rejoin's own motion (the quintic's peak: 15/8 of the offset
    /// over the duration).
    pub const PEAK_RATE_RAD_S: f64 = 1.0;
    /// The shortest rejoin.
    pub const MIN_DURATION_S: f64 = 0.5;

    /// From the arm at `from` onto the trajectory, which is at `onto` at time `t_s`.
    #[must_use]
    pub fn new(from: &Configuration, onto: &Reference, t_s: f64) -> Self {
        let offset = (onto.alpha.shoulder.inverse() * from.shoulder).scaled_axis();
        let elbow_offset_rad = from.elbow_rad - onto.alpha.elbow_rad;
        let (offset, elbow_offset_rad) =
            if offset.iter().all(|v| v.is_finite()) && elbow_offset_rad.is_finite() {
                (offset, elbow_offset_rad)
            } else {
                // nothing to rejoin from: the trajectory as it is
                (Vector3::zeros(), 0.0)
            };
        let distance_rad = offset.norm().hypot(elbow_offset_rad);
        Self {
            offset,
            elbow_offset_rad,
            start_s: t_s,
            duration_s: (1.875 * distance_rad / Self::PEAK_RATE_RAD_S).max(Self::MIN_DURATION_S),
        }
    }

    /// How far the arm was from the trajectory (shoulder and elbow together).
    #[must_use]
    pub fn distance_rad(&self) -> f64 {
        self.offset.norm().hypot(self.elbow_offset_rad)
    }

    #[must_use]
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Whether the trajectory has been rejoined at `t_s`.
    #[must_use]
    pub fn done(&self, t_s: f64) -> bool {
        t_s >= self.start_s + self.duration_s
    }

    /// The reference at `t_s`, the trajectory's being `r`.
    #[must_use]
    pub fn apply(&self, r: &Reference, t_s: f64) -> Reference {
        let (s, ds, dds) = quintic(t_s - self.start_s, self.duration_s);
        let left = 1.0 - s;
        let e = UnitQuaternion::from_scaled_axis(self.offset * left);
        let w_r = Vector3::new(r.q_dot[0], r.q_dot[1], r.q_dot[2]);
        let dw_r = Vector3::new(r.q_ddot[0], r.q_ddot[1], r.q_ddot[2]);
        let w_in_e = e.inverse_transform_vector(&w_r);
        let w = w_in_e - self.offset * ds;
        let dw = e.inverse_transform_vector(&dw_r) + (self.offset * ds).cross(&w_in_e)
            - self.offset * dds;
        Reference {
            alpha: Configuration {
                shoulder: r.alpha.shoulder * e,
                elbow_rad: r.alpha.elbow_rad + left * self.elbow_offset_rad,
            },
            q_dot: VecQ::new(w.x, w.y, w.z, r.q_dot[3] - ds * self.elbow_offset_rad),
            q_ddot: VecQ::new(dw.x, dw.y, dw.z, r.q_ddot[3] - dds * self.elbow_offset_rad),
            phase: r.phase,
        }
    }
}
