//! Learned muscle kinematics (paper section II-B).
//!
//! One MLP (one hidden layer of tanh units, 30 in the paper) per joint group maps joint angles
//! to muscle lengths: the shoulder muscles take the shoulder quaternion, the elbow muscles the
//! elbow angle, the bi-articular muscles both. The muscle Jacobian is the difference quotient of
//! the network with respect to alpha, multiplied by A(alpha) (eq. 5): `L = dl/dalpha A(alpha)`.
//!
//! Lengths are only known up to a constant per muscle (they come from spindle positions), which
//! the Jacobian does not see.
//!
//! [`MuscleModel::jacobian`] and [`MuscleModel::lengths`] allocate nothing.

pub mod mlp;
pub mod online;

use std::path::Path;

use robot_description::{MAX_MUSCLES, Robot};
use serde::{Deserialize, Serialize};
use skeleton::{Configuration, VecQ, quaternion_rate_matrix};

pub use mlp::{Mlp, Progress};

/// What a group's network takes as input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroupInputs {
    /// The shoulder quaternion [w, x, y, z].
    Shoulder,
    /// The elbow angle.
    Elbow,
    /// Quaternion and elbow angle.
    ShoulderAndElbow,
}

impl GroupInputs {
    #[must_use]
    pub fn dimension(self) -> usize {
        match self {
            GroupInputs::Shoulder => 4,
            GroupInputs::Elbow => 1,
            GroupInputs::ShoulderAndElbow => 5,
        }
    }

    /// The input vector at a configuration (quaternion with non-negative real part).
    fn write(self, alpha: &Configuration, out: &mut [f64; 5]) -> usize {
        let c = alpha.canonical();
        let q = c.shoulder.quaternion();
        match self {
            GroupInputs::Shoulder => {
                *out = [q.w, q.i, q.j, q.k, 0.0];
                4
            }
            GroupInputs::Elbow => {
                *out = [c.elbow_rad, 0.0, 0.0, 0.0, 0.0];
                1
            }
            GroupInputs::ShoulderAndElbow => {
                *out = [q.w, q.i, q.j, q.k, c.elbow_rad];
                5
            }
        }
    }
}

/// A joint group: its muscles (indices into the robot's muscles) and their network.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Group {
    pub name: String,
    pub inputs: GroupInputs,
    pub muscles: Vec<usize>,
    pub mlp: Mlp,
    pub train_samples: usize,
    pub validation_samples: usize,
    /// Validation RMSE over the group's muscles, metres.
    pub validation_rmse_m: f64,
    pub validation_rmse_per_muscle_m: Vec<f64>,
}

/// The learned muscle kinematics of a robot, as saved to and loaded from a model file.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MuscleModel {
    pub robot: String,
    pub muscle_names: Vec<String>,
    /// Step of the difference quotient, rad (and per unit of a quaternion component).
    pub difference_step: f64,
    pub groups: Vec<Group>,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{file}: cannot read: {error}")]
    Read { file: String, error: std::io::Error },
    #[error("{file}: not a muscle model: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: {reason}")]
    Invalid { file: String, reason: String },
    #[error("{file}: cannot write: {error}")]
    Write { file: String, error: std::io::Error },
}

/// The joint groups of a robot: muscles that cross only the shoulder, only the elbow, or both.
#[must_use]
pub fn groups_of(robot: &Robot) -> Vec<(String, GroupInputs, Vec<usize>)> {
    let mut shoulder = Vec::new();
    let mut elbow = Vec::new();
    let mut both = Vec::new();
    for (i, m) in robot.muscles.iter().enumerate() {
        match (m.crosses_shoulder(), m.crosses_elbow()) {
            (true, false) => shoulder.push(i),
            (false, true) => elbow.push(i),
            _ => both.push(i),
        }
    }
    [
        ("shoulder", GroupInputs::Shoulder, shoulder),
        ("elbow", GroupInputs::Elbow, elbow),
        ("bi-articular", GroupInputs::ShoulderAndElbow, both),
    ]
    .into_iter()
    .filter(|g| !g.2.is_empty())
    .map(|(n, i, m)| (n.to_owned(), i, m))
    .collect()
}

/// One training sample: the measured configuration and the muscle lengths (up to a constant).
#[derive(Debug, Clone, Copy)]
pub struct Sample {
    pub alpha: Configuration,
    pub lengths_m: [f64; MAX_MUSCLES],
}

/// How a muscle's length is read from its sensors, as the sweep and the online learner take
/// it: `-r_s theta + d(f)`, the tendon the spindle took up, corrected by the nominal spring's
/// stretch at the measured force (so up to the spindle's zero).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LengthReadout {
    muscle_count: usize,
    spindle_radius_m: [f64; MAX_MUSCLES],
    spring: [robot_description::SpringLaw; MAX_MUSCLES],
}

impl LengthReadout {
    /// The readout of the nominal `robot`.
    #[must_use]
    pub fn of(robot: &Robot) -> Self {
        let zero = robot_description::SpringLaw {
            k1_n_per_m: 1.0,
            k2_n_per_m2: 0.0,
        };
        let mut r = Self {
            muscle_count: robot.muscle_count(),
            spindle_radius_m: [0.0; MAX_MUSCLES],
            spring: [zero; MAX_MUSCLES],
        };
        for (i, mu) in robot.muscles.iter().enumerate().take(MAX_MUSCLES) {
            r.spindle_radius_m[i] = mu.spindle_radius_m;
            r.spring[i] = mu.spring;
        }
        r
    }

    #[must_use]
    pub fn muscle_count(&self) -> usize {
        self.muscle_count
    }

    /// Muscle `i`'s length from its spindle angle and its measured force (NaN in, NaN out).
    #[must_use]
    pub fn length_m(&self, i: usize, spindle_rad: f64, force_n: f64) -> f64 {
        let stretch = if force_n.is_nan() {
            f64::NAN
        } else {
            self.spring[i].stretch_m(force_n)
        };
        -self.spindle_radius_m[i] * spindle_rad + stretch
    }
}

impl MuscleModel {
    /// Fits one network per joint group. Samples are split in order: the first
    /// `1 - validation_fraction` train, the rest validate (they come from one continuous sweep,
    /// so the validation set is a part of the sweep the networks never saw).
    pub fn fit(
        robot: &Robot,
        samples: &[Sample],
        hidden: usize,
        validation_fraction: f64,
        max_iterations: usize,
        seed: u64,
        mut on_progress: impl FnMut(&str, Progress),
    ) -> Self {
        let n_train = ((1.0 - validation_fraction) * samples.len() as f64).round() as usize;
        let (train, validate) = samples.split_at(n_train.min(samples.len()));
        let mut groups = Vec::new();
        for (gi, (name, inputs, muscles)) in groups_of(robot).into_iter().enumerate() {
            let dim = inputs.dimension();
            let to_xy = |set: &[Sample]| {
                let mut x = Vec::with_capacity(set.len() * dim);
                let mut y = Vec::with_capacity(set.len() * muscles.len());
                let mut buf = [0.0; 5];
                for s in set {
                    let d = inputs.write(&s.alpha, &mut buf);
                    x.extend_from_slice(&buf[..d]);
                    y.extend(muscles.iter().map(|&m| s.lengths_m[m]));
                }
                (x, y)
            };
            let (xt, yt) = to_xy(train);
            let (xv, yv) = to_xy(validate);
            let net = mlp::train(
                &xt,
                &yt,
                dim,
                muscles.len(),
                hidden,
                seed.wrapping_add(gi as u64),
                max_iterations,
                |p| on_progress(&name, p),
            );
            let (rmse, per) = if validate.is_empty() {
                (f64::NAN, vec![f64::NAN; muscles.len()])
            } else {
                mlp::rmse(&net, &xv, &yv)
            };
            groups.push(Group {
                name,
                inputs,
                muscles,
                mlp: net,
                train_samples: train.len(),
                validation_samples: validate.len(),
                validation_rmse_m: rmse,
                validation_rmse_per_muscle_m: per,
            });
        }
        Self {
            robot: robot.name.clone(),
            muscle_names: robot.muscles.iter().map(|m| m.name.clone()).collect(),
            difference_step: 1e-3,
            groups,
        }
    }

    pub fn load(path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Read {
            file: path.display().to_string(),
            error: source,
        })?;
        Self::from_json_str(&text, path)
    }

    /// As [`load`](Self::load), from the file's text (`path` names it in errors).
    ///
    /// # Errors
    /// Not a model's JSON, or a model that does not hold together.
    pub fn from_json_str(text: &str, path: impl AsRef<Path>) -> Result<Self, ModelError> {
        let file = path.as_ref().display().to_string();
        let model: MuscleModel = serde_json::from_str(text).map_err(|e| ModelError::Parse {
            file: file.clone(),
            message: e.to_string(),
        })?;
        model.check(&file)?;
        Ok(model)
    }

    fn check(&self, file: &str) -> Result<(), ModelError> {
        let invalid = |reason: String| {
            Err(ModelError::Invalid {
                file: file.to_owned(),
                reason,
            })
        };
        let m = self.muscle_names.len();
        if m == 0 || m > MAX_MUSCLES {
            return invalid(format!("{m} muscles, expected 1 to {MAX_MUSCLES}"));
        }
        if !(self.difference_step.is_finite()
            && self.difference_step > 0.0
            && self.difference_step < 0.1)
        {
            return invalid(format!(
                "difference_step {} is not in (0, 0.1)",
                self.difference_step
            ));
        }
        let mut covered = vec![false; m];
        for g in &self.groups {
            if !g.mlp.is_well_formed()
                || g.mlp.inputs != g.inputs.dimension()
                || g.mlp.outputs != g.muscles.len()
            {
                return invalid(format!(
                    "group `{}`: network shape does not match its inputs and muscles",
                    g.name
                ));
            }
            for &i in &g.muscles {
                if i >= m || covered[i] {
                    return invalid(format!(
                        "group `{}`: muscle index {i} is out of range or in two groups",
                        g.name
                    ));
                }
                covered[i] = true;
            }
        }
        if let Some(i) = covered.iter().position(|c| !c) {
            return invalid(format!("muscle `{}` is in no group", self.muscle_names[i]));
        }
        Ok(())
    }

    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), ModelError> {
        let path = path.as_ref();
        let file = path.display().to_string();
        let text = serde_json::to_string_pretty(self).map_err(|e| ModelError::Parse {
            file: file.clone(),
            message: e.to_string(),
        })?;
        std::fs::write(path, text).map_err(|source| ModelError::Write {
            file,
            error: source,
        })
    }

    /// Whether this model was learned for (a robot with the muscles of) `robot`.
    pub fn matches(&self, robot: &Robot) -> Result<(), String> {
        let names: Vec<&str> = robot.muscles.iter().map(|m| m.name.as_str()).collect();
        if names.len() != self.muscle_names.len()
            || names.iter().zip(&self.muscle_names).any(|(a, b)| a != b)
        {
            return Err(format!(
                "the model is for the muscles [{}] of `{}`, the robot `{}` has [{}]",
                self.muscle_names.join(", "),
                self.robot,
                robot.name,
                names.join(", ")
            ));
        }
        Ok(())
    }

    #[must_use]
    pub fn muscle_count(&self) -> usize {
        self.muscle_names.len()
    }

    /// Learned lengths (up to a constant per muscle).
    pub fn lengths(&self, alpha: &Configuration, out: &mut [f64]) {
        let mut x = [0.0; 5];
        let mut y = [0.0; mlp::MAX_IO];
        for g in &self.groups {
            g.inputs.write(alpha, &mut x);
            g.mlp.forward(&x, &mut y);
            for (k, &i) in g.muscles.iter().enumerate() {
                out[i] = y[k];
            }
        }
    }

    /// The muscle Jacobian rows `L_i = dl_i/dalpha A(alpha)`, the derivative by central
    /// difference quotients of the networks (the paper's).
    pub fn jacobian(&self, alpha: &Configuration, out: &mut [VecQ]) {
        self.jacobian_by(alpha, out, Derivative::DifferenceQuotient);
    }

    /// The same rows with the networks' exact derivative (one pass through the tanh layer
    /// instead of two forward passes per input).
    pub fn jacobian_exact(&self, alpha: &Configuration, out: &mut [VecQ]) {
        self.jacobian_by(alpha, out, Derivative::Exact);
    }

    fn jacobian_by(&self, alpha: &Configuration, out: &mut [VecQ], how: Derivative) {
        let h = self.difference_step;
        let a = quaternion_rate_matrix(&alpha.canonical().shoulder);
        let mut x = [0.0; 5];
        let mut yp = [0.0; mlp::MAX_IO];
        let mut ym = [0.0; mlp::MAX_IO];
        let mut exact = [[0.0; mlp::MAX_IO]; mlp::MAX_IO];
        for g in &self.groups {
            let dim = g.inputs.write(alpha, &mut x);
            // dl/dalpha for every input of the group
            let mut dl = [[0.0; 5]; mlp::MAX_IO];
            match how {
                Derivative::DifferenceQuotient => {
                    for j in 0..dim {
                        let mut xp = x;
                        let mut xm = x;
                        xp[j] += h;
                        xm[j] -= h;
                        g.mlp.forward(&xp, &mut yp);
                        g.mlp.forward(&xm, &mut ym);
                        for k in 0..g.muscles.len() {
                            dl[k][j] = (yp[k] - ym[k]) / (2.0 * h);
                        }
                    }
                }
                Derivative::Exact => {
                    g.mlp.forward_with_derivative(&x, &mut yp, &mut exact);
                    for k in 0..g.muscles.len() {
                        dl[k][..dim].copy_from_slice(&exact[k][..dim]);
                    }
                }
            }
            for (k, &i) in g.muscles.iter().enumerate() {
                let mut row = VecQ::zeros();
                match g.inputs {
                    GroupInputs::Shoulder | GroupInputs::ShoulderAndElbow => {
                        for c in 0..3 {
                            row[c] = (0..4).map(|r| dl[k][r] * a[(r, c)]).sum();
                        }
                        if g.inputs == GroupInputs::ShoulderAndElbow {
                            row[3] = dl[k][4];
                        }
                    }
                    GroupInputs::Elbow => row[3] = dl[k][0],
                }
                out[i] = row;
            }
        }
    }
}

/// How the networks are differentiated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Derivative {
    DifferenceQuotient,
    Exact,
}

#[cfg(test)]
mod tests;
