//! Reference trajectories: alpha_d(t), q_dot_d(t), q_ddot_d(t) through a list of poses.
//!
//! Each move takes the shoulder along the shortest rotation from one pose to the next,
//! `Q(s) = Q0 exp(s log(Q0^-1 Q1))`, with a quintic timing `s(t)` (zero velocity and
//! acceleration at both ends). In the humerus frame that rotation has a fixed axis `u` and angle
//! `theta`, so the reference body velocity is exactly `s_dot theta u` and its acceleration
//! `s_ddot theta u`: the three are consistent by construction (tested by differentiation). The
//! elbow follows the same timing. Between moves the pose is held.
//!
//! Pure: [`Trajectory::sample`] takes the time and returns the reference. No allocation.

use std::path::Path;

use nalgebra::{Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use skeleton::{Configuration, VecQ};

pub mod family;
mod rejoin;
pub use rejoin::Rejoin;

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct TrajectoryFile {
    trajectory: Header,
    poses: Vec<PoseFile>,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct Header {
    name: String,
    #[serde(default)]
    description: String,
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
struct PoseFile {
    name: String,
    shoulder_axis: [f64; 3],
    shoulder_angle_rad: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    elbow_rad: Option<f64>,
    move_s: f64,
    hold_s: f64,
}

/// Why a trajectory file could not be loaded.
pub type TrajectoryError = config_file::FileError;

/// One pose of the trajectory.
#[derive(Debug, Clone)]
pub struct Pose {
    pub name: String,
    pub alpha: Configuration,
    pub move_s: f64,
    pub hold_s: f64,
    has_elbow: bool,
}

impl Pose {
    /// Whether the file gave an elbow angle for this pose.
    #[must_use]
    pub fn has_elbow(&self) -> bool {
        self.has_elbow
    }
}

/// Where in the trajectory a time falls.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Moving into pose `to`.
    Moving { to: usize },
    /// Holding pose `pose`.
    Holding { pose: usize },
    /// After the end: the last pose, held.
    Done,
}

/// The reference at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Reference {
    pub alpha: Configuration,
    /// Body angular velocity (humerus frame), elbow rate.
    pub q_dot: VecQ,
    pub q_ddot: VecQ,
    pub phase: Phase,
}

impl Reference {
    /// The reference for a robot without an elbow: the elbow entries zeroed.
    #[must_use]
    pub fn restricted(mut self, has_elbow: bool) -> Self {
        if !has_elbow {
            self.alpha.elbow_rad = 0.0;
            self.q_dot[3] = 0.0;
            self.q_ddot[3] = 0.0;
        }
        self
    }
}

#[derive(Debug, Clone, Copy)]
struct Segment {
    start_s: f64,
    move_s: f64,
    hold_s: f64,
    from: Configuration,
    /// Rotation from the previous pose in the humerus frame: unit axis and angle.
    axis: Vector3<f64>,
    angle_rad: f64,
    elbow_delta_rad: f64,
}

/// A trajectory through poses.
#[derive(Debug, Clone)]
pub struct Trajectory {
    pub name: String,
    pub description: String,
    pub poses: Vec<Pose>,
    segments: Vec<Segment>,
    duration_s: f64,
}

/// Quintic timing: s, s_dot, s_ddot for tau = t / T in [0, 1].
fn quintic(t: f64, duration: f64) -> (f64, f64, f64) {
    if duration <= 0.0 {
        return (1.0, 0.0, 0.0);
    }
    let x = (t / duration).clamp(0.0, 1.0);
    let s = x * x * x * (10.0 - 15.0 * x + 6.0 * x * x);
    let ds = 30.0 * x * x * (1.0 - x) * (1.0 - x) / duration;
    let dds = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (duration * duration);
    (s, ds, dds)
}

impl Trajectory {
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self, TrajectoryError> {
        let text = config_file::read(&path)?;
        Self::from_toml_str(&text, path)
    }

    pub fn from_toml_str(text: &str, file: impl AsRef<Path>) -> Result<Self, TrajectoryError> {
        let file = file.as_ref().to_owned();
        let raw: TrajectoryFile = config_file::parse(text, &file)?;
        let invalid =
            |field: String, reason: String| TrajectoryError::invalid(&file, field, reason);
        if raw.poses.is_empty() {
            return Err(invalid(
                "poses".into(),
                "expected at least one [[poses]]".into(),
            ));
        }
        let mut poses = Vec::with_capacity(raw.poses.len());
        for (i, p) in raw.poses.iter().enumerate() {
            let f = |name: &str| format!("poses[{i}].{name}");
            let axis = Vector3::from(p.shoulder_axis);
            if axis.iter().any(|x| !x.is_finite()) {
                return Err(invalid(
                    f("shoulder_axis"),
                    "expected finite numbers".into(),
                ));
            }
            if (axis.norm() - 1.0).abs() > 1e-6 {
                return Err(invalid(
                    f("shoulder_axis"),
                    format!("expected a unit vector, got norm {}", axis.norm()),
                ));
            }
            if !p.shoulder_angle_rad.is_finite()
                || p.shoulder_angle_rad.abs() > std::f64::consts::PI
            {
                return Err(invalid(
                    f("shoulder_angle_rad"),
                    format!(
                        "expected a finite angle in [-pi, pi], got {}",
                        p.shoulder_angle_rad
                    ),
                ));
            }
            if let Some(e) = p.elbow_rad
                && !e.is_finite()
            {
                return Err(invalid(
                    f("elbow_rad"),
                    format!("expected a finite angle, got {e}"),
                ));
            }
            for (name, v) in [("move_s", p.move_s), ("hold_s", p.hold_s)] {
                if !v.is_finite() || v < 0.0 {
                    return Err(invalid(
                        f(name),
                        format!("expected a duration >= 0, got {v}"),
                    ));
                }
                if v > 3600.0 {
                    return Err(invalid(
                        f(name),
                        format!("expected at most an hour, got {v} s"),
                    ));
                }
            }
            if i > 0 && p.move_s == 0.0 {
                return Err(invalid(
                    f("move_s"),
                    "only the first pose may be reached in zero time".into(),
                ));
            }
            if i > 0 && (p.elbow_rad.is_some() != raw.poses[0].elbow_rad.is_some()) {
                return Err(invalid(
                    f("elbow_rad"),
                    "give an elbow angle for every pose or for none".into(),
                ));
            }
            let shoulder =
                UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), p.shoulder_angle_rad);
            poses.push(Pose {
                name: p.name.clone(),
                alpha: Configuration {
                    shoulder,
                    elbow_rad: p.elbow_rad.unwrap_or(0.0),
                },
                move_s: p.move_s,
                hold_s: p.hold_s,
                has_elbow: p.elbow_rad.is_some(),
            });
        }
        Ok(Self::from_poses(
            raw.trajectory.name,
            raw.trajectory.description,
            poses,
        ))
    }

    fn from_poses(name: String, description: String, poses: Vec<Pose>) -> Self {
        let mut segments = Vec::with_capacity(poses.len());
        let mut t = 0.0;
        let mut prev = poses[0].alpha;
        for p in &poses {
            // shortest rotation from the previous orientation, in the humerus frame
            let mut rel = prev.shoulder.inverse() * p.alpha.shoulder;
            if rel.w < 0.0 {
                rel = UnitQuaternion::new_unchecked(-rel.into_inner());
            }
            let (axis, angle_rad) = rel
                .axis_angle()
                .map_or((Vector3::x(), 0.0), |(a, ang)| (a.into_inner(), ang));
            segments.push(Segment {
                start_s: t,
                move_s: p.move_s,
                hold_s: p.hold_s,
                from: prev,
                axis,
                angle_rad,
                elbow_delta_rad: p.alpha.elbow_rad - prev.elbow_rad,
            });
            t += p.move_s + p.hold_s;
            prev = p.alpha;
        }
        Self {
            name,
            description,
            poses,
            segments,
            duration_s: t,
        }
    }

    #[must_use]
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Whether the poses carry elbow angles.
    #[must_use]
    pub fn has_elbow(&self) -> bool {
        self.poses[0].has_elbow
    }

    /// The start pose.
    #[must_use]
    pub fn start(&self) -> Configuration {
        self.poses[0].alpha
    }

    /// The reference at time `t_s` (before 0: the start pose; after the end: the last, held).
    #[must_use]
    pub fn sample(&self, t_s: f64) -> Reference {
        let t = t_s.max(0.0);
        let idx = self
            .segments
            .iter()
            .rposition(|s| s.start_s <= t)
            .unwrap_or(0);
        let seg = &self.segments[idx];
        let local = t - seg.start_s;
        let (s, ds, dds) = quintic(local, seg.move_s);
        let shoulder =
            seg.from.shoulder * UnitQuaternion::from_scaled_axis(seg.axis * (s * seg.angle_rad));
        let w = seg.axis * (ds * seg.angle_rad);
        let dw = seg.axis * (dds * seg.angle_rad);
        let phase = if local < seg.move_s {
            Phase::Moving { to: idx }
        } else if local < seg.move_s + seg.hold_s || idx + 1 < self.segments.len() {
            Phase::Holding { pose: idx }
        } else {
            Phase::Done
        };
        Reference {
            alpha: Configuration {
                shoulder,
                elbow_rad: seg.from.elbow_rad + s * seg.elbow_delta_rad,
            },
            q_dot: VecQ::new(w.x, w.y, w.z, ds * seg.elbow_delta_rad),
            q_ddot: VecQ::new(dw.x, dw.y, dw.z, dds * seg.elbow_delta_rad),
            phase,
        }
    }

    /// The held intervals `(pose index, start, end)`, for steady-state measures.
    #[must_use]
    pub fn holds(&self) -> Vec<(usize, f64, f64)> {
        self.segments
            .iter()
            .enumerate()
            .filter(|(_, s)| s.hold_s > 0.0)
            .map(|(i, s)| (i, s.start_s + s.move_s, s.start_s + s.move_s + s.hold_s))
            .collect()
    }
}

#[cfg(test)]
mod tests;
