//! Learning the muscle lengths on, during control: each sample (a pose from the camera and
//! the lengths from the spindles, the signals the sweep learns from) takes one gradient step
//! of the networks, bounded so that the model stays near the one learned offline.
//!
//! The bounds: a learning rate; a trust region (each network's weights within a distance of
//! the offline ones); a sample refused when it is further from the model than a slipped tendon
//! or a bad frame would explain; and a freeze (the caller's alarms: a safe stop, a lost
//! camera). The lengths are known only up to a constant per muscle (the spindle's zero), so
//! the learner keeps an offset per muscle, set by the first sample and followed slowly.
//!
//! Pure: samples in, a model out. [`OnlineLearner::handle_sample`] allocates nothing.

use robot_description::MAX_MUSCLES;
use skeleton::Configuration;

use crate::{MuscleModel, mlp};

/// How fast and how far the model may move (the gains file's `[online_learning]`, every field
/// optional).
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OnlineSettings {
    /// The gradient step per sample (standardised units, as the training's).
    pub rate: f64,
    /// How fast each muscle's length offset follows the residual (per sample, 0 to 1).
    pub offset_rate: f64,
    /// Each network's weights stay within this distance of the offline model's.
    pub trust_radius: f64,
    /// A sample with a muscle further than this from the model (after its offset) is refused.
    pub max_residual_m: f64,
    /// A sample is learnt from only once the arm has moved this far (rad, shoulder and elbow)
    /// from the last one learnt: a held pose would otherwise be fitted again and again, at
    /// the expense of everywhere else.
    pub min_move_rad: f64,
    /// Poses over the workspace at which each step also rehearses the offline model (one per
    /// step, in turn): what the control's samples do not reach stays as it was learned.
    /// 0: none.
    pub rehearsal_poses: usize,
}

impl Default for OnlineSettings {
    /// Measured on the rerouted arm's sweep (`experiment/tests/online.rs`): a rate of 0.02
    /// made the Jacobian five times worse (the sweep's samples come in a slow, correlated
    /// order, and a large step fits where the arm is at the expense of everywhere else);
    /// 0.002 and 0.0005 both improved it by a fifth over 6000 samples.
    fn default() -> Self {
        Self {
            rate: 0.002,
            offset_rate: 0.02,
            trust_radius: 0.5,
            max_residual_m: 0.05,
            min_move_rad: 0.05,
            rehearsal_poses: 256,
        }
    }
}

/// A setting out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("online learning: {field} must be {range}, got {value}")]
pub struct SettingsError {
    pub field: &'static str,
    pub range: &'static str,
    pub value: f64,
}

impl OnlineSettings {
    /// # Errors
    /// A setting out of its range (named).
    pub fn check(&self) -> Result<(), SettingsError> {
        let within = |field, value: f64, lo: f64, hi: f64, range| {
            if value.is_finite() && value >= lo && value <= hi {
                Ok(())
            } else {
                Err(SettingsError {
                    field,
                    range,
                    value,
                })
            }
        };
        within("rate", self.rate, 0.0, 1.0, "0 to 1")?;
        within("offset_rate", self.offset_rate, 0.0, 1.0, "0 to 1")?;
        within("trust_radius", self.trust_radius, 0.0, 1e3, "0 to 1000")?;
        within(
            "max_residual_m",
            self.max_residual_m,
            1e-6,
            1.0,
            "1e-6 to 1 m",
        )?;
        within("min_move_rad", self.min_move_rad, 0.0, 1.0, "0 to 1 rad")?;
        within(
            "rehearsal_poses",
            self.rehearsal_poses as f64,
            0.0,
            4096.0,
            "0 to 4096",
        )
    }
}

/// What a sample did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Learned {
    /// The learner is frozen: nothing changed.
    Frozen,
    /// The first sample: it set the offsets.
    Offsets,
    /// The arm has not moved far enough since the last sample learnt from.
    Still,
    /// Refused: a length not finite, or further than `max_residual_m` from the model (the
    /// largest residual, NaN for a non-finite one).
    Refused { residual_m: f64 },
    /// One step taken: the largest residual before it, and whether a network reached the
    /// trust region's edge.
    Step {
        residual_m: f64,
        at_trust_edge: bool,
    },
}

/// The model, learning.
#[derive(Debug, Clone)]
pub struct OnlineLearner {
    offline: MuscleModel,
    model: MuscleModel,
    settings: OnlineSettings,
    offsets_m: [f64; MAX_MUSCLES],
    has_offsets: bool,
    frozen: bool,
    /// The pose of the last sample learnt from.
    last_pose: Option<Configuration>,
    /// The rehearsal poses and the offline model's lengths there.
    rehearsal: Vec<(Configuration, [f64; MAX_MUSCLES])>,
    next_rehearsal: usize,
}

/// The workspace the rehearsal poses cover (the sweep's range): shoulder swing up to this in
/// any direction, twist within its plus or minus, elbow between these.
const REHEARSAL_SWING_RAD: f64 = 1.0;
const REHEARSAL_TWIST_RAD: f64 = 0.5;
const REHEARSAL_ELBOW_RAD: [f64; 2] = [0.2, 2.2];

/// The `k`-th of `n` rehearsal poses: a low-discrepancy sequence (the R4 sequence) over the
/// workspace, the same on every machine.
fn rehearsal_pose(k: usize) -> Configuration {
    use nalgebra::{Unit, UnitQuaternion, Vector3};
    // the generalised golden ratio of dimension 4 (x^5 = x + 1)
    const PHI: f64 = 1.167_303_978_261_418_7;
    let u = |d: i32| (0.5 + (k as f64 + 1.0) / PHI.powi(d)).fract();
    let dir = std::f64::consts::TAU * u(1);
    let swing = REHEARSAL_SWING_RAD * u(2).sqrt();
    let twist = REHEARSAL_TWIST_RAD * (2.0 * u(3) - 1.0);
    let elbow = REHEARSAL_ELBOW_RAD[0] + (REHEARSAL_ELBOW_RAD[1] - REHEARSAL_ELBOW_RAD[0]) * u(4);
    let axis = Unit::new_normalize(Vector3::new(dir.cos(), dir.sin(), 0.0));
    Configuration {
        shoulder: UnitQuaternion::from_axis_angle(&axis, swing)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), twist),
        elbow_rad: elbow,
    }
}

/// How far apart two poses are: the shoulder's rotation angle and the elbow's difference.
fn moved_rad(a: &Configuration, b: &Configuration) -> f64 {
    a.shoulder
        .angle_to(&b.shoulder)
        .hypot(a.elbow_rad - b.elbow_rad)
}

impl OnlineLearner {
    /// A learner starting from (and bounded around) `model`.
    ///
    /// # Errors
    /// A setting out of its range.
    pub fn new(model: MuscleModel, settings: OnlineSettings) -> Result<Self, SettingsError> {
        settings.check()?;
        let m = model.muscle_count();
        let rehearsal = (0..settings.rehearsal_poses)
            .map(|k| {
                let alpha = rehearsal_pose(k);
                let mut lengths = [0.0; MAX_MUSCLES];
                model.lengths(&alpha, &mut lengths[..m]);
                (alpha, lengths)
            })
            .collect();
        Ok(Self {
            offline: model.clone(),
            model,
            settings,
            offsets_m: [0.0; MAX_MUSCLES],
            has_offsets: false,
            frozen: false,
            last_pose: None,
            rehearsal,
            next_rehearsal: 0,
        })
    }

    /// The model as learnt so far.
    #[must_use]
    pub fn model(&self) -> &MuscleModel {
        &self.model
    }

    /// Stops (or resumes) learning; the model stays as it is.
    pub fn set_frozen(&mut self, frozen: bool) {
        self.frozen = frozen;
    }

    /// The largest distance of a network's weights from the offline model's.
    #[must_use]
    pub fn distance(&self) -> f64 {
        self.model
            .groups
            .iter()
            .zip(&self.offline.groups)
            .map(|(g, o)| g.mlp.weight_distance(&o.mlp))
            .fold(0.0, f64::max)
    }

    /// Learns from one sample: the pose and every muscle's measured length (spindle and
    /// spring, up to the muscle's constant).
    pub fn handle_sample(&mut self, alpha: &Configuration, lengths_m: &[f64]) -> Learned {
        if self.frozen {
            return Learned::Frozen;
        }
        let m = self.model.muscle_count();
        if lengths_m.len() < m || lengths_m[..m].iter().any(|l| !l.is_finite()) {
            return Learned::Refused {
                residual_m: f64::NAN,
            };
        }
        let mut predicted = [0.0; MAX_MUSCLES];
        self.model.lengths(alpha, &mut predicted[..m]);
        if !self.has_offsets {
            for i in 0..m {
                self.offsets_m[i] = lengths_m[i] - predicted[i];
            }
            self.has_offsets = true;
            self.last_pose = Some(*alpha);
            return Learned::Offsets;
        }
        let residual_m = (0..m)
            .map(|i| (lengths_m[i] - predicted[i] - self.offsets_m[i]).abs())
            .fold(0.0, f64::max);
        if residual_m.is_nan() || residual_m > self.settings.max_residual_m {
            return Learned::Refused { residual_m };
        }
        if self
            .last_pose
            .is_some_and(|p| moved_rad(&p, alpha) < self.settings.min_move_rad)
        {
            return Learned::Still;
        }
        let s = self.settings;
        for i in 0..m {
            self.offsets_m[i] += s.offset_rate * (lengths_m[i] - predicted[i] - self.offsets_m[i]);
        }
        self.last_pose = Some(*alpha);
        let mut at_trust_edge = false;
        let mut x = [0.0; 5];
        let mut target = [0.0; mlp::MAX_IO];
        let rehearsed = self.rehearsal.get(self.next_rehearsal);
        for (g, o) in self.model.groups.iter_mut().zip(&self.offline.groups) {
            g.inputs.write(alpha, &mut x);
            for (k, &i) in g.muscles.iter().enumerate() {
                target[k] = lengths_m[i] - self.offsets_m[i];
            }
            g.mlp.learn_sample(&x, &target, s.rate);
            if let Some((pose, lengths)) = rehearsed {
                g.inputs.write(pose, &mut x);
                for (k, &i) in g.muscles.iter().enumerate() {
                    target[k] = lengths[i];
                }
                g.mlp.learn_sample(&x, &target, s.rate);
            }
            at_trust_edge |= g.mlp.clamp_to(&o.mlp, s.trust_radius);
        }
        if !self.rehearsal.is_empty() {
            self.next_rehearsal = (self.next_rehearsal + 1) % self.rehearsal.len();
        }
        Learned::Step {
            residual_m,
            at_trust_edge,
        }
    }
}
