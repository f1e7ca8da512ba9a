//! The paper's controllers as pure state machines, split the way the real system runs them:
//!
//! - [`HighLevel`] (200 Hz): CFC's computed force (eq. 9) or DSC's `phi_1` (eq. 12) with the
//!   force distribution QP, and the adaptive RBF joint- and muscle-friction compensators
//!   (eq. 14-19). It sends every muscle a [`MuscleReference`].
//! - [`MuscleController`] (1 kHz, one per muscle): DSC's two low-level stages with their
//!   first-order filters (eq. 11, 20, 21), or CFC's state-space tendon force controller. It needs
//!   only its own muscle's sensors and its reference: no cross-muscle data.
//! - [`Observer`] (1 kHz): the high-gain observer of eq. 22.
//!
//! The controllers use the nominal robot (skeleton from the description, actuator data sheets)
//! and the learned muscle model; never the plant's truth.

pub mod gains;
pub mod observer;
pub mod rbf;

use actuator::MotorModel;
use force_distribution::{ForceDistribution, Outcome, SetupError};
use muscle_model::MuscleModel;
use muscle_model::online::{Learned, OnlineLearner};
use robot_description::{MAX_MUSCLES, Robot, SpringLaw};
use skeleton::{Configuration, Skeleton, VecQ, joint_error};
use trajectory::Reference;

pub use gains::Gains;
pub use observer::{Estimate, Observer, ObserverInput};
use rbf::Rbf;

pub use shared_types::ControllerKind;

/// What the high level sends one muscle each high-level cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MuscleReference {
    /// DSC: `phi_1` (force, friction compensation included); CFC: the computed force `f_d`.
    pub force_n: f64,
    /// DSC's feed-forward `(L r)_i` of eq. 20.
    pub lr_m_s: f64,
    /// The muscle's estimated length rate `L_i q_dot` (for `f_1` of eq. 7).
    pub length_rate_m_s: f64,
    /// False until the high level has run (the muscle then holds its force).
    pub valid: bool,
}

/// One muscle's sensors, as its node gets them.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MuscleInput {
    pub force_n: f64,
    pub spindle_velocity_rad_s: f64,
}

impl MuscleInput {
    /// From the gateway's decoded sensors: a muscle whose frame did not arrive valid gives
    /// non-finite inputs, which the controller answers with 0 V.
    #[must_use]
    pub fn from_sensors(force_n: f64, spindle_velocity_rad_s: f64, valid: bool) -> Self {
        if valid {
            Self {
                force_n,
                spindle_velocity_rad_s,
            }
        } else {
            Self {
                force_n: f64::NAN,
                spindle_velocity_rad_s: f64::NAN,
            }
        }
    }
}

/// What a high-level step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HighLevelReport {
    pub joint_error: VecQ,
    pub qp: Outcome,
    /// How far the demanded torque is inside what the muscles can make within their force
    /// bounds (negative: how far out; `feasibility::Margin`), N m.
    pub torque_margin_nm: f64,
    /// Norms of the adaptive weights (joint, muscle).
    pub joint_weight_norm: f64,
    pub muscle_weight_norm: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error(transparent)]
    Qp(#[from] SetupError),
    #[error("muscle model: {0}")]
    Model(String),
    #[error("adaptive weights: {0}")]
    Weights(String),
}

/// Where the high level gets the muscle Jacobian: the learned model in the real system, the
/// exact geometry in tests of the control law itself.
pub trait MuscleJacobian: std::fmt::Debug + Send {
    /// Rows `L_i = dl_i/dq` at `alpha`, one per muscle.
    fn jacobian(&self, alpha: &Configuration, out: &mut [VecQ]);

    /// The online learner behind it, if the model learns on during control.
    fn learner(&self) -> Option<&OnlineLearner> {
        None
    }

    /// The same, to learn.
    fn learner_mut(&mut self) -> Option<&mut OnlineLearner> {
        None
    }
}

/// The learned model, learning on (`gains.online_learning`), with its exact derivative.
impl MuscleJacobian for OnlineLearner {
    fn jacobian(&self, alpha: &Configuration, out: &mut [VecQ]) {
        self.model().jacobian_exact(alpha, out);
    }

    fn learner(&self) -> Option<&OnlineLearner> {
        Some(self)
    }

    fn learner_mut(&mut self) -> Option<&mut OnlineLearner> {
        Some(self)
    }
}

impl MuscleJacobian for MuscleModel {
    fn jacobian(&self, alpha: &Configuration, out: &mut [VecQ]) {
        MuscleModel::jacobian(self, alpha, out);
    }
}

/// The learned model with the networks' exact derivative in place of the paper's difference
/// quotient ([`MuscleModel::jacobian_exact`]).
#[derive(Debug, Clone)]
pub struct ExactJacobian(pub MuscleModel);

impl MuscleJacobian for ExactJacobian {
    fn jacobian(&self, alpha: &Configuration, out: &mut [VecQ]) {
        self.0.jacobian_exact(alpha, out);
    }
}

/// Where the high level of these gains takes its Jacobian from: the model's exact derivative,
/// the model learning on with `gains.online_learning`.
///
/// # Errors
/// The online learning's settings are out of range.
pub fn muscle_source(
    model: MuscleModel,
    gains: &Gains,
) -> Result<Box<dyn MuscleJacobian>, ControllerError> {
    Ok(match gains.online_learning {
        Some(settings) => Box::new(
            OnlineLearner::new(model, settings)
                .map_err(|e| ControllerError::Model(e.to_string()))?,
        ),
        None => Box::new(ExactJacobian(model)),
    })
}

/// The high-level controller (200 Hz).
#[derive(Debug)]
pub struct HighLevel {
    kind: ControllerKind,
    gains: Gains,
    skeleton: Skeleton,
    model: Box<dyn MuscleJacobian>,
    qp: ForceDistribution,
    m: usize,
    dof: usize,
    f_min: [f64; MAX_MUSCLES],
    f_max: [f64; MAX_MUSCLES],
    jacobian: [VecQ; MAX_MUSCLES],
    forces: [f64; MAX_MUSCLES],
    /// The torques the muscles can make at the step's pose (rebuilt in place each step).
    reach: feasibility::ReachableTorques,
    joint_rbf: Box<[Rbf; 4]>,
    muscle_rbf: Box<[Rbf; MAX_MUSCLES]>,
    /// Learning rate of each joint's network: `joint_gamma` scaled by the joint's share of the
    /// largest diagonal inertia at the initial pose.
    joint_gamma: [f64; 4],
    /// Whether the adaptation laws run (not while the loop is open: see [`Self::set_adapting`]).
    adapting: bool,
}

impl HighLevel {
    /// A high level for the nominal `robot` with its learned muscle model, whose Jacobian it
    /// takes exactly ([`ExactJacobian`]: as accurate as the paper's difference quotient
    /// against the geometry, in 0.3 of its time; BENCHMARKS.md), learning the model on with
    /// `gains.online_learning` ([`muscle_source`]).
    pub fn new(
        kind: ControllerKind,
        robot: &Robot,
        model: MuscleModel,
        gains: &Gains,
    ) -> Result<Self, ControllerError> {
        model.matches(robot).map_err(ControllerError::Model)?;
        Self::with_jacobian(kind, robot, muscle_source(model, gains)?, gains)
    }

    /// A high level with any source of the muscle Jacobian.
    pub fn with_jacobian(
        kind: ControllerKind,
        robot: &Robot,
        model: Box<dyn MuscleJacobian>,
        gains: &Gains,
    ) -> Result<Self, ControllerError> {
        let m = robot.muscle_count();
        let f_min: Vec<f64> = robot.muscles.iter().map(|x| x.force_min_n).collect();
        let f_max: Vec<f64> = robot.muscles.iter().map(|x| x.force_max_n).collect();
        let qp = ForceDistribution::new(robot.dof(), &f_min, &f_max)?;
        let a = &gains.adaptation;
        let joint = Rbf::new(
            1,
            a.centres_per_input,
            a.input_range[0],
            a.input_range[1],
            a.width,
        );
        let muscle = Rbf::new(
            2,
            a.centres_per_input,
            a.input_range[0],
            a.input_range[1],
            a.width,
        );
        let mut lo = [0.0; MAX_MUSCLES];
        let mut hi = [0.0; MAX_MUSCLES];
        lo[..m].copy_from_slice(&f_min);
        hi[..m].copy_from_slice(&f_max);
        let mut forces = [0.0; MAX_MUSCLES];
        for (f, mu) in forces.iter_mut().zip(&robot.muscles) {
            *f = mu.pretension_n;
        }
        let skeleton = Skeleton::new(robot);
        let h0 = skeleton
            .dynamics(
                &Configuration {
                    shoulder: robot.initial_pose.shoulder,
                    elbow_rad: robot.initial_pose.elbow_rad,
                },
                &VecQ::zeros(),
            )
            .mass_matrix;
        let h_max = (0..robot.dof()).map(|j| h0[(j, j)]).fold(0.0, f64::max);
        let mut joint_gamma = [0.0; 4];
        for (j, g) in joint_gamma.iter_mut().enumerate().take(robot.dof()) {
            *g = gains.adaptation.joint_gamma * h0[(j, j)] / h_max;
        }
        Ok(Self {
            kind,
            gains: *gains,
            skeleton,
            model,
            qp,
            m,
            dof: robot.dof(),
            f_min: lo,
            f_max: hi,
            jacobian: [VecQ::zeros(); MAX_MUSCLES],
            forces,
            reach: feasibility::ReachableTorques::new(&[], &[], &[], robot.dof()),
            joint_rbf: Box::new([joint; 4]),
            muscle_rbf: vec![muscle; MAX_MUSCLES]
                .into_boxed_slice()
                .try_into()
                .expect("MAX_MUSCLES networks"),
            joint_gamma,
            adapting: true,
        })
    }

    /// Whether it learns the muscle lengths on ([`Self::learn_lengths`]).
    #[must_use]
    pub fn learns_online(&self) -> bool {
        self.model.learner().is_some()
    }

    /// Learns the muscle lengths from one sample (pose, every muscle's measured length), if
    /// it learns online; frozen while the caller says so ([`Self::set_learning`]).
    pub fn learn_lengths(&mut self, alpha: &Configuration, lengths_m: &[f64]) -> Option<Learned> {
        self.model
            .learner_mut()
            .map(|l| l.handle_sample(alpha, lengths_m))
    }

    /// Stops (or resumes) the online learning (the caller's alarms); the model stays as it is.
    pub fn set_learning(&mut self, learning: bool) {
        if let Some(l) = self.model.learner_mut() {
            l.set_frozen(!learning);
        }
    }

    /// The online learner, if any.
    #[must_use]
    pub fn learner(&self) -> Option<&OnlineLearner> {
        self.model.learner()
    }

    /// Whether the adaptation laws run. While the muscles are held passive (a safe stop) the
    /// loop is open: the error the sagging arm builds is not the controller's, and weights
    /// adapted to it would drive the catch-up after the resume. The networks still give
    /// their compensation; only their weights are frozen.
    pub fn set_adapting(&mut self, adapting: bool) {
        self.adapting = adapting;
    }

    #[must_use]
    pub fn adapting(&self) -> bool {
        self.adapting
    }

    #[must_use]
    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    /// Iterations of the last force distribution (the dual Newton method's, or the
    /// interior-point solver's when it fell back to it).
    #[must_use]
    pub fn qp_iterations(&self) -> u32 {
        self.qp.last_iterations()
    }

    /// Keeps the adaptive weights of another high level (a second cycle of the experiment),
    /// and the muscle lengths it learnt online.
    pub fn take_weights_from(&mut self, other: &HighLevel) {
        self.joint_rbf.clone_from(&other.joint_rbf);
        self.muscle_rbf.clone_from(&other.muscle_rbf);
        // and what it learnt of the muscle lengths
        if let (Some(mine), Some(theirs)) = (self.model.learner_mut(), other.model.learner()) {
            mine.clone_from(theirs);
        }
    }

    /// The adaptive weights: one network per joint (4, unused joints' stay zero) and one per
    /// muscle of the robot, each a weight per neuron.
    pub fn weights(
        &self,
    ) -> (
        impl ExactSizeIterator<Item = &[f64]>,
        impl ExactSizeIterator<Item = &[f64]>,
    ) {
        (
            self.joint_rbf.iter().map(Rbf::weights),
            self.muscle_rbf[..self.m].iter().map(Rbf::weights),
        )
    }

    /// Takes over adaptive weights that another high level learnt (a restarted controller
    /// continues where the one before it stopped). They must have this controller's shape (4
    /// joint networks, one per muscle, as many neurons each) and be finite; otherwise nothing
    /// changes.
    pub fn load_weights(
        &mut self,
        joint: &[&[f64]],
        muscle: &[&[f64]],
    ) -> Result<(), ControllerError> {
        let fits = |nets: &[&[f64]], rbf: &[Rbf]| {
            nets.len() == rbf.len()
                && nets
                    .iter()
                    .zip(rbf)
                    .all(|(w, r)| w.len() == r.neurons() && w.iter().all(|x| x.is_finite()))
        };
        if !fits(joint, &self.joint_rbf[..]) || !fits(muscle, &self.muscle_rbf[..self.m]) {
            return Err(ControllerError::Weights(format!(
                "expected 4 joint networks of {} neurons and {} muscle networks of {}, all \
                 finite; got {} and {}",
                self.joint_rbf[0].neurons(),
                self.m,
                self.muscle_rbf[0].neurons(),
                joint.len(),
                muscle.len()
            )));
        }
        for (r, w) in self.joint_rbf.iter_mut().zip(joint) {
            r.set_weights(w);
        }
        for (r, w) in self.muscle_rbf.iter_mut().zip(muscle) {
            r.set_weights(w);
        }
        Ok(())
    }

    /// One high-level step on the observer's estimate and the reference. `dt_s` is the
    /// high-level period (for the adaptation laws).
    pub fn step(
        &mut self,
        est: &Estimate,
        reference: &Reference,
        dt_s: f64,
        out: &mut [MuscleReference],
    ) -> HighLevelReport {
        let (m, dof) = (self.m, self.dof);
        let mask = |mut v: VecQ| {
            if dof == 3 {
                v[3] = 0.0;
            }
            v
        };
        let dq = mask(joint_error(&est.alpha, &reference.alpha));
        let q_dot = mask(est.q_dot);
        let d = self.skeleton.dynamics(&est.alpha, &q_dot);
        self.model.jacobian(&est.alpha, &mut self.jacobian[..m]);
        let g = &self.gains;
        let lambda1 = g.dsc.lambda1_per_s;
        let r = q_dot - reference.q_dot - dq * lambda1;
        let tau_d = if self.kind == ControllerKind::Cfc {
            let acc =
                reference.q_ddot + (reference.q_dot - q_dot) * g.cfc.d_per_s + dq * g.cfc.p_per_s2;
            d.mass_matrix * acc + d.coriolis * q_dot + d.gravity
        } else {
            let qr_dot = reference.q_dot + dq * lambda1;
            let qr_ddot = reference.q_ddot + (reference.q_dot - q_dot) * lambda1;
            let mut tau = d.mass_matrix * (qr_ddot - r * g.dsc.kd_of(self.kind))
                + d.coriolis * qr_dot
                + d.gravity;
            if self.kind.joint_friction() {
                let a = &g.adaptation;
                for j in 0..dof {
                    let x = [q_dot[j] / a.joint_rate_scale_rad_s, 0.0];
                    tau[j] += self.joint_rbf[j].evaluate(&x);
                    if self.adapting {
                        self.joint_rbf[j].adapt(
                            r[j],
                            self.joint_gamma[j],
                            a.joint_sigma_damping,
                            dt_s,
                        );
                    }
                }
            }
            mask(tau)
        };
        self.reach
            .rebuild(&self.jacobian[..m], &self.f_min[..m], &self.f_max[..m]);
        let torque_margin_nm = self.reach.margin(&tau_d).margin_nm;
        let previous = self.forces;
        let outcome = self.qp.solve(
            &self.jacobian[..m],
            &tau_d,
            &previous[..m],
            &mut self.forces[..m],
        );
        let a = &g.adaptation;
        for i in 0..m {
            let l = &self.jacobian[i];
            let length_rate = l.dot(&q_dot);
            let lr = l.dot(&r);
            let mut force = self.forces[i];
            if self.kind.muscle_friction() {
                let x = [
                    length_rate / a.muscle_rate_scale_m_s,
                    (self.forces[i] - a.muscle_force_centre_n) / a.muscle_force_scale_n,
                ];
                force += self.muscle_rbf[i].evaluate(&x);
                // eq. 19: r_MF = -L r
                if self.adapting {
                    self.muscle_rbf[i].adapt(-lr, a.muscle_gamma, a.muscle_sigma_damping, dt_s);
                }
            }
            out[i] = MuscleReference {
                force_n: force.clamp(0.5 * self.f_min[i], self.f_max[i]),
                lr_m_s: lr,
                length_rate_m_s: length_rate,
                valid: true,
            };
        }
        HighLevelReport {
            joint_error: dq,
            qp: outcome,
            torque_margin_nm,
            joint_weight_norm: self.joint_rbf[..dof]
                .iter()
                .map(|n| n.weight_norm().powi(2))
                .sum::<f64>()
                .sqrt(),
            muscle_weight_norm: self.muscle_rbf[..m]
                .iter()
                .map(|n| n.weight_norm().powi(2))
                .sum::<f64>()
                .sqrt(),
        }
    }
}

/// Which low-level law a muscle runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LowLevelKind {
    Dsc,
    Cfc,
}

impl LowLevelKind {
    /// The force law a controller's muscles run: CFC its own force controller, the DSC
    /// family DSC's.
    #[must_use]
    pub fn of(kind: ControllerKind) -> Self {
        if kind == ControllerKind::Cfc {
            Self::Cfc
        } else {
            Self::Dsc
        }
    }

    /// Its code in a heartbeat's `law`: CFC's force controller 0, DSC's 1 (as the indices of
    /// the controllers they belong to).
    #[must_use]
    pub fn code(self) -> u8 {
        match self {
            Self::Cfc => ControllerKind::Cfc.code(),
            Self::Dsc => ControllerKind::Dsc.code(),
        }
    }
}

/// The low-level controller of one muscle (1 kHz).
#[derive(Debug, Clone, Copy)]
pub struct MuscleController {
    kind: LowLevelKind,
    spring: SpringLaw,
    motor: MotorModel,
    spindle_radius_m: f64,
    lambda2: f64,
    lambda3: f64,
    mu1: f64,
    mu2: f64,
    force_omega: f64,
    force_zeta: f64,
    /// The muscle's bound: its force is never driven beyond it (`force_ceiling_voltage`).
    force_max_n: f64,
    s1: f64,
    s2: f64,
    started: bool,
}

impl MuscleController {
    /// The controller of muscle `index` of the nominal `robot`.
    #[must_use]
    pub fn new(kind: LowLevelKind, robot: &Robot, index: usize, gains: &Gains) -> Self {
        let mu = &robot.muscles[index];
        Self {
            kind,
            spring: mu.spring,
            motor: MotorModel::new(&mu.motor),
            spindle_radius_m: mu.spindle_radius_m,
            lambda2: gains.dsc.lambda2_per_s,
            lambda3: gains.dsc.lambda3_per_s,
            mu1: gains.dsc.mu1_s,
            mu2: gains.dsc.mu2_s,
            force_omega: gains.cfc.force_bandwidth_rad_s,
            force_zeta: gains.cfc.force_damping_ratio,
            force_max_n: mu.force_max_n,
            s1: 0.0,
            s2: 0.0,
            started: false,
        }
    }

    /// The DSC filter states (s1 force, s2 spindle rate).
    #[must_use]
    pub fn filters(&self) -> (f64, f64) {
        (self.s1, self.s2)
    }

    /// The most voltage that keeps the force from passing `force_max_n`: the DSC law's own
    /// structure with the bound as its reference and no filters. The spindle rate that would
    /// bring the force to the bound at `lambda2` (the stretch by the joints' motion, `k l_dot`,
    /// taken off), and the voltage that reaches that rate at `lambda3`. Far below the bound it
    /// is far above the supply (it never binds); near it, winding on at speed, it brakes.
    #[allow(
        clippy::too_many_arguments,
        reason = "the terms the law has already computed"
    )]
    fn force_ceiling_voltage(
        &self,
        f: f64,
        w: f64,
        l_dot: f64,
        g1: f64,
        g2: f64,
        f2: f64,
        k: f64,
    ) -> f64 {
        let w_bound = (self.lambda2 * (self.force_max_n - f) - k * l_dot) / g1;
        (self.lambda3 * (w_bound - w) - f2) / g2
    }

    /// One cycle: the voltage to apply, clamped to the supply; 0 V for non-finite inputs.
    pub fn step(&mut self, input: &MuscleInput, reference: &MuscleReference, dt_s: f64) -> f64 {
        let f = input.force_n;
        let w = input.spindle_velocity_rad_s;
        if !(f.is_finite() && w.is_finite()) {
            return 0.0;
        }
        if !self.started {
            self.s1 = f;
            self.s2 = w;
            self.started = true;
        }
        let usable = reference.valid
            && reference.force_n.is_finite()
            && reference.lr_m_s.is_finite()
            && reference.length_rate_m_s.is_finite();
        let (phi1, lr, l_dot) = if usable {
            (
                reference.force_n,
                reference.lr_m_s,
                reference.length_rate_m_s,
            )
        } else {
            (self.s1, 0.0, 0.0)
        };
        let r_s = self.spindle_radius_m;
        let k = self.spring.stiffness_n_per_m(f);
        let g1 = k * r_s;
        let g2 = self.motor.g2();
        let f2 = self.motor.f2(f, w, r_s);
        let v = match self.kind {
            LowLevelKind::Dsc => {
                let s1_dot = (phi1 - self.s1) / self.mu1;
                let z2 = f - self.s1;
                let f1 = k * l_dot;
                let phi2 = (s1_dot + lr - self.lambda2 * z2 - f1) / g1;
                let s2_dot = (phi2 - self.s2) / self.mu2;
                let z3 = w - self.s2;
                let v = (s2_dot - g1 * z2 - self.lambda3 * z3 - f2) / g2;
                self.s1 += dt_s * s1_dot;
                self.s2 += dt_s * s2_dot;
                v
            }
            LowLevelKind::Cfc => {
                // state feedback on (force error, spindle rate): e'' = -w^2 e - 2 zeta w e'
                let e = f - phi1;
                let om = self.force_omega;
                self.s1 = phi1;
                (-f2 - om * om / g1 * e - 2.0 * self.force_zeta * om * w) / g2
            }
        };
        // whatever the law asks, no more than what holds the force at its bound
        let v = v.min(self.force_ceiling_voltage(f, w, l_dot, g1, g2, f2, k));
        if v.is_finite() {
            v.clamp(-self.motor.supply_voltage_v, self.motor.supply_voltage_v)
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests;
