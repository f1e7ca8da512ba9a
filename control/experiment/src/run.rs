//! One closed-loop run of a controller over a trajectory on the simulated robot.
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
//! The multi-process system runs the same schedule, so a lockstep run there computes the same
//! numbers as this function.

use can_codec::{Frame, MAX_SENSOR_FRAMES};
use can_gateway::{GatewayConfig, GatewayCore};
use controllers::{
    ControllerKind, Estimate, Gains, HighLevel, LowLevelKind, MuscleController, MuscleInput,
    MuscleJacobian, MuscleReference, Observer, ObserverInput,
};
pub use force_outcome::Counts;
use plant::Plant;
use robot_description::{MAX_MUSCLES, Robot};
use serde::Serialize;
use shared_types::MuscleCommand;
use sim::{DriverBoards, DriverEvent};
use skeleton::{VecQ, joint_error};

use crate::score::Scorer;
use trajectory::Trajectory;

mod force_outcome {
    /// QP outcomes over a run.
    #[derive(Debug, Clone, Copy, Default, serde::Serialize)]
    pub struct Counts {
        pub solves: u64,
        pub unreachable: u64,
        pub failed: u64,
    }
}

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
    let mut plant = Plant::new(&setup.plant)?;
    let mut observer = Observer::new(&g.observer, has_elbow);
    let mut high = HighLevel::with_jacobian(kind, desc, jacobian, g)?;
    if let Some(prev) = carry {
        high.take_weights_from(prev);
    }
    let low_kind = if kind == ControllerKind::Cfc {
        LowLevelKind::Cfc
    } else {
        LowLevelKind::Dsc
    };
    let mut low: Vec<MuscleController> = (0..m)
        .map(|i| MuscleController::new(low_kind, desc, i, g))
        .collect();
    let mut active = [MuscleReference::default(); MAX_MUSCLES];
    let mut pending = [MuscleReference::default(); MAX_MUSCLES];
    let encoder_step = DriverBoards::encoder_step_of(desc);
    let mut gateway = GatewayCore::new(GatewayConfig {
        muscle_count: m,
        has_elbow,
        encoder_step_rad: encoder_step,
        hold_cycles: 3,
    });
    let mut boards = DriverBoards::new(m, has_elbow, DriverBoards::encoder_step_of(&setup.plant));
    let mut bus = [Frame {
        id: 0,
        len: 0,
        data: [0; 64],
    }; MAX_SENSOR_FRAMES];
    let every = u64::from(g.schedule.high_level_every_cycles);
    let high_dt = dt * every as f64;
    let duration = setup.trajectory.duration_s();
    let cycles = (duration / dt).round() as u64;
    let mut scorer = Scorer::new(&setup.trajectory, has_elbow);
    let mut max_force: f64 = 0.0;
    let mut counts = Counts::default();
    let mut trace = Trace {
        force_n: vec![Vec::new(); m],
        ..Trace::default()
    };
    let mut reason = None;
    let mut done = 0u64;
    let mut weights = (0.0, 0.0);
    let force_limit: Vec<f64> = desc
        .muscles
        .iter()
        .map(|x| x.force_max_n * g.safety.max_force_factor)
        .collect();
    for k in 0..cycles {
        let t = k as f64 * dt;
        let sensors = *plant.sensors();
        // 1. SYNC, the sensor frames, MuscleSensors[k]
        let sync = gateway.begin_cycle(k);
        if let Some(DriverEvent::Sync(c)) = boards.on_frame(&sync) {
            let n = boards.sensor_frames(c, &sensors, &mut bus);
            for f in &bus[..n] {
                gateway.on_bus_frame(f);
            }
        }
        let wire = *gateway.sensors();
        let reference = setup.trajectory.sample(t).restricted(has_elbow);
        // metrics on the truth at t_k
        let truth = plant.true_state();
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
        // 2. observer
        let input = ObserverInput {
            mocap: sensors.mocap.map(|f| (f.shoulder, f.capture_time_s)),
            elbow_rad: has_elbow.then_some(wire.elbow_rad),
            gamma0: reference.q_ddot,
        };
        let est: Estimate = *observer.step(&input, t, dt);
        // 3. muscles on the active references
        for i in 0..m {
            let s = &wire.muscles[i];
            let input = MuscleInput::from_sensors(s.force_n, s.spindle_velocity_rad_s, s.valid);
            let v = low[i].step(&input, &active[i], dt);
            gateway.on_command(&MuscleCommand {
                cycle: k,
                muscle: i as u8,
                voltage_v: v,
            });
        }
        // 4. high level, active from the next cycle
        if k % every == 0 && est.valid {
            let report = high.step(&est, &reference, high_dt, &mut pending[..m]);
            counts.solves += 1;
            match report.qp {
                force_distribution::Outcome::Solved => {}
                force_distribution::Outcome::Unreachable { .. } => counts.unreachable += 1,
                force_distribution::Outcome::Failed => counts.failed += 1,
            }
            weights = (report.joint_weight_norm, report.muscle_weight_norm);
        }
        // 5. the command frame, the drivers, the plant
        let frame = gateway.command_frame();
        let volts = match boards.on_frame(&frame) {
            Some(DriverEvent::Commands { voltage_v, .. }) => voltage_v,
            _ => [None; MAX_MUSCLES],
        };
        if let Err(err) = plant.step(&volts[..m]) {
            reason = Some(err.to_string());
            break;
        }
        if k % every == 0 && est.valid {
            active = pending;
        }
        done = k + 1;
        if k % 1000 == 0 {
            progress(t / duration);
        }
    }
    progress(1.0);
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
        simulated_s: done as f64 * dt,
        trace,
    };
    Ok((result, high))
}

/// The error vector of eq. 13 at the truth (used by tests).
#[must_use]
pub fn true_error(plant: &Plant, reference: &trajectory::Reference) -> VecQ {
    joint_error(&plant.true_state().alpha, &reference.alpha)
}
