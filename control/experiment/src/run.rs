//! One closed-loop run of a controller over a trajectory on the simulated robot: the cores of
//! the system's processes composed in one process ([`crate::system::InProcess`]), scored on
//! the plant's truth.
//!
//! The schedule (logical execution time), per 1 ms cycle k at t_k = k dt:
//!
//! 1. the gateway's core sends SYNC(k) over an in-memory bus; the sim's driver boards answer
//!    with the sensor frames of cycle k (the plant's readings at t_k, with their noise,
//!    quantised to the wire format); the gateway decodes them into `MuscleSensors[k]`. The
//!    camera frames go around the bus (over iceoryx2 in the real system);
//! 2. the observer steps on them (mocap frame if one arrived, elbow potentiometer, and the
//!    reference acceleration at t_k as gamma_0);
//! 3. every muscle computes its voltage from its own sensors of cycle k and the muscle
//!    reference that was *active* at cycle k;
//! 4. on every `high_level_every_cycles`-th cycle the high level runs on the estimate of cycle k
//!    and the reference at t_k; its output becomes active at cycle k + 1 (so the high level
//!    may take up to a cycle and is never on the muscles' critical path);
//! 5. the gateway encodes the 11 commands of cycle k (with its rule for missing ones) into the
//!    command frame, the driver boards decode it, and the plant advances one cycle under it.
//!
//! The multi-process system runs the same cores on the same schedule, so a lockstep run there
//! computes the same numbers as this function.

use controllers::{ControllerKind, Gains, HighLevel, MuscleJacobian};
pub use cores::controller::LearningCounts;
pub use cores::controller::QpCounts as Counts;
use plant::Plant;
use robot_description::Robot;
use serde::Serialize;
use skeleton::{VecQ, joint_error};

use crate::score::Scorer;
use crate::system::{Ended, InProcess, Parts};
use trajectory::Trajectory;

/// Error traces, decimated for plots.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Trace {
    pub time_s: Vec<f64>,
    /// Delta q (eq. 13) per joint coordinate: shoulder x, y, z, elbow.
    pub error: Vec<[f64; 4]>,
    pub error_norm: Vec<f64>,
    /// Muscle forces (sensor, true value) per muscle.
    pub force_n: Vec<Vec<f64>>,
    /// The true configuration: shoulder quaternion [w, x, y, z] and elbow angle.
    pub alpha: Vec<[f64; 5]>,
}

/// The figures of one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub robot: String,
    pub controller: ControllerKind,
    pub cycle: u32,
    /// Mean over the run of |Delta q| (the true state against the reference).
    pub mean_error_rad: f64,
    pub max_error_rad: f64,
    /// Mean |Delta q| over the last 0.5 s of each held pose.
    pub steady_state_error_rad: Vec<f64>,
    /// The elbow's part of it (|elbow error|), empty without an elbow.
    pub elbow_steady_state_error_rad: Vec<f64>,
    pub hold_names: Vec<String>,
    pub stable: bool,
    pub reason: Option<String>,
    pub max_force_n: f64,
    pub qp: Counts,
    pub joint_weight_norm: f64,
    pub muscle_weight_norm: f64,
    /// What learning the muscle lengths online did, if it was on.
    pub online_learning: Option<LearningCounts>,
    pub simulated_s: f64,
    #[serde(skip)]
    pub trace: Trace,
}

/// What the experiment runs on: the nominal description (the controllers' view), the true
/// plant (the simulation), the gains and the trajectory.
#[derive(Debug, Clone)]
pub struct Setup {
    pub description: Robot,
    pub plant: Robot,
    pub gains: Gains,
    pub trajectory: Trajectory,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Controller(#[from] controllers::ControllerError),
    #[error("plant: {0}")]
    Plant(#[from] plant::PlantError),
    #[error("the trajectory has {0} elbow angles but the robot {1} an elbow")]
    Elbow(&'static str, &'static str),
}

/// Every how many cycles a trace point is kept.
const TRACE_EVERY: u64 = 10;

/// Runs `kind` over the trajectory once. `carry`: a high level whose adaptive weights this run
/// starts from (the previous cycle). Returns the result and the high level (for the next cycle).
pub fn run(
    setup: &Setup,
    kind: ControllerKind,
    jacobian: Box<dyn MuscleJacobian>,
    carry: Option<&HighLevel>,
    cycle: u32,
    mut progress: impl FnMut(f64),
) -> Result<(RunResult, HighLevel), RunError> {
    let desc = &setup.description;
    let has_elbow = desc.elbow.is_some();
    if has_elbow && !setup.trajectory.has_elbow() {
        return Err(RunError::Elbow("no", "has"));
    }
    let g = &setup.gains;
    let m = desc.muscle_count();
    let dt = desc.driver.cycle_s;
    let mut high = HighLevel::with_jacobian(kind, desc, jacobian, g)?;
    if let Some(prev) = carry {
        high.take_weights_from(prev);
    }
    let duration = setup.trajectory.duration_s();
    let cycles = (duration / dt).round() as u64;
    let mut system = InProcess::new(
        Parts {
            description: desc,
            plant: &setup.plant,
            gains: g,
            trajectory: &setup.trajectory,
            cycles,
        },
        high,
    )?;
    let mut scorer = Scorer::new(&setup.trajectory, has_elbow);
    let mut max_force: f64 = 0.0;
    let mut trace = Trace {
        force_n: vec![Vec::new(); m],
        ..Trace::default()
    };
    let mut reason = None;
    let force_limit: Vec<f64> = desc
        .muscles
        .iter()
        .map(|x| x.force_max_n * g.safety.max_force_factor)
        .collect();
    // each cycle looked at on the truth at t_k, before its SYNC reaches the robot
    while system.run_to_next_cycle() {
        let k = system.sim().steps();
        let t = k as f64 * dt;
        let reference = setup.trajectory.sample(t).restricted(has_elbow);
        let truth = system.sim().plant().true_state();
        let dq = scorer.add(t, &truth.alpha, &reference.alpha);
        let e = dq.norm();
        for i in 0..m {
            max_force = max_force.max(truth.sensor_force_n[i]);
        }
        if k % TRACE_EVERY == 0 {
            trace.time_s.push(t);
            trace.error.push([dq[0], dq[1], dq[2], dq[3]]);
            trace.error_norm.push(e);
            let q = truth.alpha.shoulder.quaternion();
            trace
                .alpha
                .push([q.w, q.i, q.j, q.k, truth.alpha.elbow_rad]);
            for i in 0..m {
                trace.force_n[i].push(truth.sensor_force_n[i]);
            }
        }
        if !e.is_finite() || e > g.safety.max_joint_error_rad {
            reason = Some(format!(
                "joint error {e:.3} rad beyond the safety bound of {} rad at t = {t:.3} s",
                g.safety.max_joint_error_rad
            ));
            break;
        }
        if let Some(i) = (0..m).find(|&i| truth.sensor_force_n[i] > force_limit[i]) {
            reason = Some(format!(
                "muscle `{}` force {:.1} N beyond {:.0} N at t = {t:.3} s",
                desc.muscles[i].name, truth.sensor_force_n[i], force_limit[i]
            ));
            break;
        }
        if k % 1000 == 0 {
            progress(t / duration);
        }
    }
    if let Some(Ended::Failed(why)) = system.ended() {
        reason.get_or_insert_with(|| why.clone());
    }
    progress(1.0);
    let done = system.sim().steps();
    let counts = system.controller().qp_counts();
    let weights = system.controller().weight_norms();
    let stable = reason.is_none();
    let result = RunResult {
        robot: desc.name.clone(),
        controller: kind,
        cycle,
        mean_error_rad: scorer.mean(),
        max_error_rad: scorer.max(),
        steady_state_error_rad: scorer.steady_state(),
        elbow_steady_state_error_rad: scorer.elbow_steady_state(),
        hold_names: scorer
            .hold_poses()
            .iter()
            .map(|i| setup.trajectory.poses[*i].name.clone())
            .collect(),
        stable,
        reason,
        max_force_n: max_force,
        qp: counts,
        joint_weight_norm: weights.0,
        muscle_weight_norm: weights.1,
        online_learning: system
            .controller()
            .high_level()
            .learns_online()
            .then(|| system.controller().learning_counts()),
        simulated_s: done as f64 * dt,
        trace,
    };
    Ok((result, system.into_high_level()))
}

/// The error vector of eq. 13 at the truth (used by tests).
#[must_use]
pub fn true_error(plant: &Plant, reference: &trajectory::Reference) -> VecQ {
    joint_error(&plant.true_state().alpha, &reference.alpha)
}
