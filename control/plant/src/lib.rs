//! The simulated Anthrob: skeleton, muscles, motor drivers and sensors, one 1 ms cycle per
//! [`Plant::step`].
//!
//! Sans-IO: the plant owns its simulated time, takes one optional voltage command per muscle
//! and returns what the robot's sensors read at the end of the cycle. Same robot file, same
//! commands, same seed: the same bytes.
//!
//! Integrator: each cycle is split into `substeps` equal sub-steps, each Strang-split into
//! half a step of the dissipative forces, one classical Runge-Kutta step of everything else
//! (rigid body, springs, motors) and the other half of the dissipation. The dissipative forces
//! (Stribeck-smoothed joint friction, the routing's capstan loss, end-stop damping) are stiff
//! at low speed, so they are linearised and taken implicitly, which is unconditionally stable
//! for them. The quaternion advances by the exponential map and is renormalised, so it stays on
//! the unit sphere. Spring forces are algebraic in the positions: no force state to drift.
//!
//! No IO, no clocks, no allocation in `step`.

mod sensors;

use actuator::{
    MotorDriver, MotorModel, revolute_joint_friction, routing_friction, spherical_joint_friction,
};
use muscle_geometry::{GeometryError, MuscleGeometry, MuscleKinematics};
use nalgebra::{UnitQuaternion, Vector3};
use robot_description::{MAX_MUSCLES, Robot};
use skeleton::{Configuration, MatQ, Skeleton, VecQ};

pub use sensors::{MocapFrame, MuscleReading, Sensors};

/// The plant's true state (never seen by the controllers; tests and plots use it).
#[derive(Debug, Clone, Copy)]
pub struct TrueState {
    pub time_s: f64,
    pub alpha: Configuration,
    pub q_dot: VecQ,
    pub spindle_rad: [f64; MAX_MUSCLES],
    pub spindle_velocity_rad_s: [f64; MAX_MUSCLES],
    /// Spring force, as the sensor would read it without noise.
    pub sensor_force_n: [f64; MAX_MUSCLES],
    /// Force that reaches the skeleton after the routing friction.
    pub insertion_force_n: [f64; MAX_MUSCLES],
    pub muscle_length_m: [f64; MAX_MUSCLES],
    pub applied_voltage_v: [f64; MAX_MUSCLES],
    /// Normal loads of the shoulder and the elbow joint.
    pub shoulder_load_n: f64,
    pub elbow_load_n: f64,
}

/// The simulation lost its numbers (a non-finite state): it stops rather than make them up.
#[derive(Debug, Clone, Copy, thiserror::Error)]
#[error("the plant diverged at t = {time_s} s (non-finite state)")]
pub struct Diverged {
    pub time_s: f64,
}

#[derive(Debug, Clone, thiserror::Error)]
pub enum PlantError {
    #[error(transparent)]
    Geometry(#[from] GeometryError),
}

#[derive(Debug, Clone, Copy)]
struct MuscleParams {
    spindle_radius_m: f64,
    rest_length_m: f64,
    spring: robot_description::SpringLaw,
    motor: MotorModel,
    routing_wrap_rad: f64,
}

/// The simulated robot.
#[derive(Debug, Clone)]
pub struct Plant {
    robot: Robot,
    skeleton: Skeleton,
    geometry: MuscleGeometry,
    muscles: [Option<MuscleParams>; MAX_MUSCLES],
    m: usize,
    drivers: [MotorDriver; MAX_MUSCLES],
    state: TrueState,
    kin: [MuscleKinematics; MAX_MUSCLES],
    sensors: sensors::SensorModel,
    last: Sensors,
    cycle: u64,
    diverged: bool,
    /// The skeleton is moved by hand this cycle (see [`Plant::step_guided`]).
    guided: bool,
}

impl Plant {
    /// A plant of the *true* robot: call it with `robot.true_plant()` for the simulation of a
    /// description, or with the description itself for an ideal plant.
    pub fn new(robot: &Robot) -> Result<Self, PlantError> {
        let skeleton = Skeleton::new(robot);
        let geometry = MuscleGeometry::new(robot)?;
        let m = robot.muscle_count();
        let alpha = Configuration {
            shoulder: robot.initial_pose.shoulder,
            elbow_rad: robot.initial_pose.elbow_rad,
        };
        let mut kin = [MuscleKinematics::default(); MAX_MUSCLES];
        geometry.evaluate(&alpha, &mut kin[..m]);
        let mut muscles = [None; MAX_MUSCLES];
        for (i, mu) in robot.muscles.iter().enumerate() {
            muscles[i] = Some(MuscleParams {
                spindle_radius_m: mu.spindle_radius_m,
                // tendon length that stretches the spring to the pretension at spindle zero
                rest_length_m: kin[i].length_m - mu.spring.stretch_m(mu.pretension_n),
                spring: mu.spring,
                motor: MotorModel::new(&mu.motor),
                routing_wrap_rad: mu.routing_wrap_rad,
            });
        }
        let drivers = std::array::from_fn(|i| {
            let supply = robot
                .muscles
                .get(i)
                .map_or(0.0, |mu| mu.motor.supply_voltage_v);
            MotorDriver::new(supply, robot.driver.watchdog_cycles)
        });
        let state = TrueState {
            time_s: 0.0,
            alpha,
            q_dot: VecQ::zeros(),
            spindle_rad: [0.0; MAX_MUSCLES],
            spindle_velocity_rad_s: [0.0; MAX_MUSCLES],
            sensor_force_n: [0.0; MAX_MUSCLES],
            insertion_force_n: [0.0; MAX_MUSCLES],
            muscle_length_m: [0.0; MAX_MUSCLES],
            applied_voltage_v: [0.0; MAX_MUSCLES],
            shoulder_load_n: 0.0,
            elbow_load_n: 0.0,
        };
        let mut plant = Self {
            robot: robot.clone(),
            skeleton,
            geometry,
            muscles,
            m,
            drivers,
            state,
            kin,
            sensors: sensors::SensorModel::new(robot),
            last: Sensors::empty(m),
            cycle: 0,
            diverged: false,
            guided: false,
        };
        plant.refresh_forces();
        plant.last = plant.sensors.read(&plant.state, m, 0, None);
        Ok(plant)
    }

    #[must_use]
    pub fn robot(&self) -> &Robot {
        &self.robot
    }

    #[must_use]
    pub fn muscle_count(&self) -> usize {
        self.m
    }

    /// What the sensors read now (at the end of the last cycle, or at the start).
    #[must_use]
    pub fn sensors(&self) -> &Sensors {
        &self.last
    }

    /// Muscle `i`'s motor driver: commanded, holding, or cut by its watchdog.
    #[must_use]
    pub fn driver_state(&self, i: usize) -> actuator::DriverState {
        self.drivers[i].state()
    }

    /// The true state, for tests, plots and ground-truth logging. Controllers must not use it.
    #[must_use]
    pub fn true_state(&self) -> &TrueState {
        &self.state
    }

    /// Places the arm (and zeroes its velocity); spindles keep their angles. For experiments
    /// that start elsewhere than the initial pose.
    pub fn set_configuration(&mut self, alpha: Configuration) {
        self.state.alpha = alpha;
        self.state.q_dot = VecQ::zeros();
        self.refresh_forces();
    }

    /// Sets spindle angles (e.g. to hold a pretension at a new pose).
    pub fn set_spindles(&mut self, spindle_rad: &[f64]) {
        for (s, v) in self.state.spindle_rad.iter_mut().zip(spindle_rad) {
            *s = *v;
        }
        self.refresh_forces();
    }

    /// Spindle angle that gives muscle `i` the force `force_n` at the current pose.
    #[must_use]
    pub fn spindle_for_force(&self, i: usize, force_n: f64) -> f64 {
        let p = self.muscles[i].expect("muscle index");
        (p.spring.stretch_m(force_n) + p.rest_length_m - self.state.muscle_length_m[i])
            / p.spindle_radius_m
    }

    /// One cycle with the arm moved by hand: the skeleton follows the given configuration and
    /// velocity (held over the cycle) whatever the muscles do, while the drivers, motors,
    /// springs and sensors run as usual. This is how samples for learning the muscle lengths
    /// are taken: a person sweeps the arm through its range while every muscle is held at a
    /// small force.
    pub fn step_guided(
        &mut self,
        commands: &[Option<f64>],
        alpha: Configuration,
        q_dot: VecQ,
    ) -> Result<&Sensors, Diverged> {
        self.state.alpha = alpha;
        self.state.q_dot = q_dot;
        if !self.skeleton.has_elbow() {
            self.state.q_dot[3] = 0.0;
        }
        self.refresh_forces();
        self.guided = true;
        let r = self.step(commands).map(|_| ());
        self.guided = false;
        r.map(|()| &self.last)
    }

    /// One control cycle: each driver takes its command (`None` or a non-finite value: nothing
    /// valid arrived), the plant advances by the driver cycle, and the sensors are read.
    pub fn step(&mut self, commands: &[Option<f64>]) -> Result<&Sensors, Diverged> {
        if self.diverged {
            return Err(Diverged {
                time_s: self.state.time_s,
            });
        }
        for i in 0..self.m {
            let v = self.drivers[i].step(commands.get(i).copied().flatten());
            self.state.applied_voltage_v[i] = v;
        }
        let substeps = self.robot.substeps;
        let dt = self.robot.driver.cycle_s / f64::from(substeps);
        let mut mocap = None;
        for _ in 0..substeps {
            let before = self.state.alpha.shoulder;
            let t0 = self.state.time_s;
            self.substep(dt);
            if !self.state_is_finite() {
                self.diverged = true;
                return Err(Diverged { time_s: t0 });
            }
            if let Some(f) = self
                .sensors
                .capture(t0, dt, &before, &self.state.alpha.shoulder)
            {
                mocap = Some(f);
            }
        }
        self.cycle += 1;
        self.last = self.sensors.read(&self.state, self.m, self.cycle, mocap);
        Ok(&self.last)
    }

    fn state_is_finite(&self) -> bool {
        let s = &self.state;
        s.q_dot.iter().all(|x| x.is_finite())
            && s.alpha.shoulder.coords.iter().all(|x| x.is_finite())
            && s.alpha.elbow_rad.is_finite()
            && s.spindle_rad[..self.m]
                .iter()
                .chain(&s.spindle_velocity_rad_s[..self.m])
                .all(|x| x.is_finite())
    }

    /// Muscle kinematics, forces and joint loads at the current positions and velocities.
    fn refresh_forces(&mut self) {
        self.geometry
            .evaluate(&self.state.alpha, &mut self.kin[..self.m]);
        self.refresh_velocity_terms();
    }

    /// Forces and loads after a velocity change, with the kinematics of the same positions.
    fn refresh_velocity_terms(&mut self) {
        let m = self.m;
        let mut pull_humerus = Vector3::zeros();
        let mut pull_forearm = Vector3::zeros();
        for i in 0..m {
            let p = self.muscles[i].expect("muscle");
            let k = &self.kin[i];
            let f = p.sensor_force_n(k.length_m, self.state.spindle_rad[i]);
            let l_dot = k.jacobian.dot(&self.state.q_dot);
            let (f_ins, _) =
                routing_friction(&self.robot.routing_friction, p.routing_wrap_rad, f, l_dot);
            self.state.muscle_length_m[i] = k.length_m;
            self.state.sensor_force_n[i] = f;
            self.state.insertion_force_n[i] = f_ins;
            pull_humerus += k.pull_on_humerus * f_ins;
            pull_forearm += k.pull_on_forearm * f_ins;
        }
        // joint normal loads (quasi-static): what each joint reacts to hold the bodies beyond it
        let g = self.skeleton.gravity_m_s2();
        self.state.shoulder_load_n =
            (pull_humerus + pull_forearm + g * self.skeleton.moving_mass_kg()).norm();
        self.state.elbow_load_n = (pull_forearm + g * self.skeleton.forearm_mass_kg()).norm();
    }

    /// One sub-step, Strang-split: half a step of the dissipative forces (linearly implicit),
    /// a classical Runge-Kutta step of everything else, the other half of the dissipation.
    fn substep(&mut self, dt: f64) {
        // self.kin and the loads are current (refreshed at the end of the previous sub-step)
        self.dissipate(0.5 * dt);
        self.runge_kutta(dt);
        self.refresh_forces();
        self.dissipate(0.5 * dt);
        self.refresh_velocity_terms();
        self.state.time_s += dt;
    }

    /// The conservative and driven part: rigid body, springs, motors, end-stop springs.
    /// `kinematics_current`: `self.kin` already holds the kinematics at `x.alpha`.
    fn derivative(&mut self, x: &Stage, kinematics_current: bool) -> StageRate {
        let m = self.m;
        if !kinematics_current {
            self.geometry.evaluate(&x.alpha, &mut self.kin[..m]);
        }
        let mut tau = VecQ::zeros();
        let mut rate = StageRate {
            q_ddot: VecQ::zeros(),
            spindle_acc: [0.0; MAX_MUSCLES],
        };
        for i in 0..m {
            let p = self.muscles[i].expect("muscle");
            let k = &self.kin[i];
            let f = p.sensor_force_n(k.length_m, x.spindle_rad[i]);
            tau -= k.jacobian * f;
            let (torque, _) = p.motor.torque_nm(
                self.state.applied_voltage_v[i],
                x.spindle_velocity[i],
                f,
                p.spindle_radius_m,
            );
            rate.spindle_acc[i] = torque / p.motor.inertia_kg_m2;
        }
        tau += self.limit_spring_torque(&x.alpha);
        let d = self.skeleton.dynamics(&x.alpha, &x.q_dot);
        let rhs = tau - d.coriolis * x.q_dot - d.gravity;
        rate.q_ddot = d
            .mass_matrix
            .cholesky()
            .map_or_else(|| VecQ::from_element(f64::NAN), |ch| ch.solve(&rhs));
        if !self.skeleton.has_elbow() {
            rate.q_ddot[3] = 0.0;
        }
        rate
    }

    fn runge_kutta(&mut self, dt: f64) {
        let m = self.m;
        let x0 = Stage {
            alpha: self.state.alpha,
            q_dot: self.state.q_dot,
            spindle_rad: self.state.spindle_rad,
            spindle_velocity: self.state.spindle_velocity_rad_s,
        };
        let advance = |x: &Stage, v: &Stage, r: &StageRate, h: f64| {
            let mut y = *x;
            y.alpha = x.alpha.integrate(&v.q_dot, h);
            y.q_dot = x.q_dot + r.q_ddot * h;
            for i in 0..m {
                y.spindle_rad[i] = x.spindle_rad[i] + v.spindle_velocity[i] * h;
                y.spindle_velocity[i] = x.spindle_velocity[i] + r.spindle_acc[i] * h;
            }
            y
        };
        let k1 = self.derivative(&x0, true);
        let x1 = advance(&x0, &x0, &k1, 0.5 * dt);
        let k2 = self.derivative(&x1, false);
        let x2 = advance(&x0, &x1, &k2, 0.5 * dt);
        let k3 = self.derivative(&x2, false);
        let x3 = advance(&x0, &x2, &k3, dt);
        let k4 = self.derivative(&x3, false);
        // weighted means of the stage velocities and accelerations
        let mut v = x0;
        v.q_dot = (x0.q_dot + 2.0 * x1.q_dot + 2.0 * x2.q_dot + x3.q_dot) / 6.0;
        let mut r = k1;
        r.q_ddot = (k1.q_ddot + 2.0 * k2.q_ddot + 2.0 * k3.q_ddot + k4.q_ddot) / 6.0;
        for i in 0..m {
            v.spindle_velocity[i] = (x0.spindle_velocity[i]
                + 2.0 * x1.spindle_velocity[i]
                + 2.0 * x2.spindle_velocity[i]
                + x3.spindle_velocity[i])
                / 6.0;
            r.spindle_acc[i] = (k1.spindle_acc[i]
                + 2.0 * k2.spindle_acc[i]
                + 2.0 * k3.spindle_acc[i]
                + k4.spindle_acc[i])
                / 6.0;
        }
        let x = advance(&x0, &v, &r, dt);
        self.state.alpha = x.alpha;
        self.state.q_dot = x.q_dot;
        self.state.spindle_rad = x.spindle_rad;
        self.state.spindle_velocity_rad_s = x.spindle_velocity;
    }

    /// The dissipative forces, which are stiff at low speed (Stribeck-smoothed friction):
    /// joint friction, the routing's loss `f_ins - f`, end-stop damping. Linearly implicit:
    /// `(H + h D) dq = h tau_d(q_dot)` with `D = -d tau_d / d q_dot` positive semi-definite.
    fn dissipate(&mut self, h: f64) {
        if self.guided {
            return;
        }
        let m = self.m;
        let q_dot = self.state.q_dot;
        let mut tau = VecQ::zeros();
        let mut damping = MatQ::zeros();
        for i in 0..m {
            let p = self.muscles[i].expect("muscle");
            let k = &self.kin[i];
            let f = self.state.sensor_force_n[i];
            let (f_ins, d_f) = routing_friction(
                &self.robot.routing_friction,
                p.routing_wrap_rad,
                f,
                k.jacobian.dot(&q_dot),
            );
            tau -= k.jacobian * (f_ins - f);
            damping += k.jacobian * k.jacobian.transpose() * d_f;
        }
        let w = Vector3::new(q_dot[0], q_dot[1], q_dot[2]);
        let (t_sh, j_sh) = spherical_joint_friction(
            &self.robot.shoulder_friction,
            self.state.shoulder_load_n,
            &w,
        );
        for r in 0..3 {
            tau[r] -= t_sh[r];
            for c in 0..3 {
                damping[(r, c)] += j_sh[(r, c)];
            }
        }
        if let Some(ef) = &self.robot.elbow_friction {
            let (t_el, d_el) = revolute_joint_friction(ef, self.state.elbow_load_n, q_dot[3]);
            tau[3] -= t_el;
            damping[(3, 3)] += d_el;
        }
        self.add_limit_damping(&q_dot, &mut tau, &mut damping);
        let h_mat = self
            .skeleton
            .dynamics(&self.state.alpha, &q_dot)
            .mass_matrix;
        let dq = (h_mat + damping * h)
            .cholesky()
            .map_or_else(|| VecQ::from_element(f64::NAN), |ch| ch.solve(&(tau * h)));
        self.state.q_dot += dq;
        if !self.skeleton.has_elbow() {
            self.state.q_dot[3] = 0.0;
        }
    }

    /// Swing of the humeral axis from its rest direction (-z), and the unit swing axis in the
    /// humerus frame; twist about the humeral axis (swing-twist decomposition).
    fn shoulder_angles(alpha: &Configuration) -> (f64, Option<Vector3<f64>>, f64) {
        let q: &UnitQuaternion<f64> = &alpha.shoulder;
        let rest = Vector3::new(0.0, 0.0, -1.0);
        let axis_w = q * rest;
        let swing = rest.dot(&axis_w).clamp(-1.0, 1.0).acos();
        let n = rest.cross(&axis_w);
        let n_h = (n.norm() > 1e-9).then(|| q.inverse_transform_vector(&n.normalize()));
        let qq = q.quaternion();
        let twist = 2.0 * qq.k.atan2(qq.w);
        let twist =
            (twist + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        (swing, n_h, twist)
    }

    /// End stops, spring part: soft springs beyond the limits, back towards the range.
    fn limit_spring_torque(&self, alpha: &Configuration) -> VecQ {
        let mut tau = VecQ::zeros();
        let sh = &self.robot.shoulder;
        let (swing, n_h, twist) = Self::shoulder_angles(alpha);
        if let (true, Some(n_h)) = (swing > sh.swing_limit_rad, n_h) {
            let t = -sh.limit_stiffness_nm_per_rad * (swing - sh.swing_limit_rad);
            for r in 0..3 {
                tau[r] += t * n_h[r];
            }
        }
        if twist.abs() > sh.twist_limit_rad {
            tau[2] -= sh.limit_stiffness_nm_per_rad * (twist - twist.signum() * sh.twist_limit_rad);
        }
        if let Some(e) = &self.robot.elbow {
            let a = alpha.elbow_rad;
            if a < e.lower_limit_rad {
                tau[3] -= e.limit_stiffness_nm_per_rad * (a - e.lower_limit_rad);
            } else if a > e.upper_limit_rad {
                tau[3] -= e.limit_stiffness_nm_per_rad * (a - e.upper_limit_rad);
            }
        }
        tau
    }

    /// End stops, damping part: only beyond a limit and only while moving further out.
    fn add_limit_damping(&self, q_dot: &VecQ, tau: &mut VecQ, damping: &mut MatQ) {
        let sh = &self.robot.shoulder;
        let (swing, n_h, twist) = Self::shoulder_angles(&self.state.alpha);
        let w = Vector3::new(q_dot[0], q_dot[1], q_dot[2]);
        if let (true, Some(n_h)) = (swing > sh.swing_limit_rad, n_h)
            && n_h.dot(&w) > 0.0
        {
            let b = sh.limit_damping_nms_per_rad;
            let rate = n_h.dot(&w);
            for r in 0..3 {
                tau[r] -= b * rate * n_h[r];
                for c in 0..3 {
                    damping[(r, c)] += b * n_h[r] * n_h[c];
                }
            }
        }
        if twist.abs() > sh.twist_limit_rad && q_dot[2] * twist > 0.0 {
            tau[2] -= sh.limit_damping_nms_per_rad * q_dot[2];
            damping[(2, 2)] += sh.limit_damping_nms_per_rad;
        }
        if let Some(e) = &self.robot.elbow {
            let a = self.state.alpha.elbow_rad;
            let out = (a < e.lower_limit_rad && q_dot[3] < 0.0)
                || (a > e.upper_limit_rad && q_dot[3] > 0.0);
            if out {
                tau[3] -= e.limit_damping_nms_per_rad * q_dot[3];
                damping[(3, 3)] += e.limit_damping_nms_per_rad;
            }
        }
    }
}

/// State of one Runge-Kutta stage.
#[derive(Debug, Clone, Copy)]
struct Stage {
    alpha: Configuration,
    q_dot: VecQ,
    spindle_rad: [f64; MAX_MUSCLES],
    spindle_velocity: [f64; MAX_MUSCLES],
}

#[derive(Debug, Clone, Copy)]
struct StageRate {
    q_ddot: VecQ,
    spindle_acc: [f64; MAX_MUSCLES],
}

impl MuscleParams {
    /// Spring force for a muscle length and spindle angle: f_SEE(l + r_s theta - l0).
    fn sensor_force_n(&self, length_m: f64, spindle_rad: f64) -> f64 {
        self.spring
            .force_n(length_m + self.spindle_radius_m * spindle_rad - self.rest_length_m)
    }
}

#[cfg(test)]
mod tests;
