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

/// How fast and how far the model may move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OnlineSettings {
    /// The gradient step per sample (standardised units, as the training's).
    pub rate: f64,
    /// How fast each muscle's length offset follows the residual (per sample, 0 to 1).
    pub offset_rate: f64,
    /// Each network's weights stay within this distance of the offline model's.
    pub trust_radius: f64,
    /// A sample with a muscle further than this from the model (after its offset) is refused.
    pub max_residual_m: f64,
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
}

impl OnlineLearner {
    /// A learner starting from (and bounded around) `model`.
    ///
    /// # Errors
    /// A setting out of its range.
    pub fn new(model: MuscleModel, settings: OnlineSettings) -> Result<Self, SettingsError> {
        settings.check()?;
        Ok(Self {
            offline: model.clone(),
            model,
            settings,
            offsets_m: [0.0; MAX_MUSCLES],
            has_offsets: false,
            frozen: false,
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
            return Learned::Offsets;
        }
        let residual_m = (0..m)
            .map(|i| (lengths_m[i] - predicted[i] - self.offsets_m[i]).abs())
            .fold(0.0, f64::max);
        if residual_m.is_nan() || residual_m > self.settings.max_residual_m {
            return Learned::Refused { residual_m };
        }
        let s = self.settings;
        for i in 0..m {
            self.offsets_m[i] += s.offset_rate * (lengths_m[i] - predicted[i] - self.offsets_m[i]);
        }
        let mut at_trust_edge = false;
        let mut x = [0.0; 5];
        let mut target = [0.0; mlp::MAX_IO];
        for (g, o) in self.model.groups.iter_mut().zip(&self.offline.groups) {
            g.inputs.write(alpha, &mut x);
            for (k, &i) in g.muscles.iter().enumerate() {
                target[k] = lengths_m[i] - self.offsets_m[i];
            }
            g.mlp.learn_sample(&x, &target, s.rate);
            at_trust_edge |= g.mlp.clamp_to(&o.mlp, s.trust_radius);
        }
        Learned::Step {
            residual_m,
            at_trust_edge,
        }
    }
}
