//! The muscle actuator (paper section II-C) and the friction models of the plant.
//!
//! - [`MotorModel`]: DC motor with gearbox in spindle coordinates, current dynamics neglected
//!   (eq. 8): `J_eq theta_ddot = N eta K_t i - r_s f - b theta_dot - coulomb`, with
//!   `i = (v - K_e N theta_dot) / R`. Its [`MotorModel::f2`] and [`MotorModel::g2`] are the
//!   nominal terms of eq. 8 the controllers use.
//! - The series elastic element is [`robot_description::SpringLaw`]; [`spring_rate`] is eq. 7.
//! - [`MotorDriver`]: clamps to the supply and cuts the voltage after a watchdog.
//! - [`routing_friction`]: capstan friction between the force sensor (driving end) and the
//!   skeleton.
//! - [`joint_friction`]: Stribeck-smoothed Coulomb friction that grows with the normal load,
//!   plus viscous friction.
//!
//! No IO, no clocks, no allocation.

use nalgebra::{Matrix3, Vector3};
use robot_description::{JointFriction, Motor, RoutingFriction};

/// Motor and gearbox at the spindle.
#[derive(Debug, Clone, Copy)]
pub struct MotorModel {
    /// N^2 (J_m + J_gear).
    pub inertia_kg_m2: f64,
    /// N eta K_t / R: spindle torque per volt at standstill.
    pub torque_per_volt: f64,
    /// N eta K_t K_e N / R: back-EMF damping at the spindle.
    pub emf_damping_nms: f64,
    pub viscous_nms: f64,
    pub coulomb_nm: f64,
    pub coulomb_velocity_rad_s: f64,
    pub supply_voltage_v: f64,
}

impl MotorModel {
    #[must_use]
    pub fn new(m: &Motor) -> Self {
        let n = m.gear_ratio;
        let torque_per_volt = n * m.gear_efficiency * m.torque_constant_nm_per_a / m.resistance_ohm;
        Self {
            inertia_kg_m2: m.spindle_inertia_kg_m2(),
            torque_per_volt,
            emf_damping_nms: torque_per_volt * m.back_emf_v_s_per_rad * n,
            viscous_nms: m.viscous_nms_per_rad,
            coulomb_nm: m.coulomb_nm,
            coulomb_velocity_rad_s: m.coulomb_velocity_rad_s,
            supply_voltage_v: m.supply_voltage_v,
        }
    }

    /// Spindle torque, and its derivative with respect to the spindle velocity (for implicit
    /// integration), at a voltage, velocity and sensed tendon force.
    #[must_use]
    pub fn torque_nm(
        &self,
        voltage_v: f64,
        velocity_rad_s: f64,
        force_n: f64,
        spindle_radius_m: f64,
    ) -> (f64, f64) {
        let x = velocity_rad_s / self.coulomb_velocity_rad_s;
        let t = x.tanh();
        let torque = self.torque_per_volt * voltage_v
            - (self.emf_damping_nms + self.viscous_nms) * velocity_rad_s
            - self.coulomb_nm * t
            - spindle_radius_m * force_n;
        let d = -(self.emf_damping_nms + self.viscous_nms)
            - self.coulomb_nm * (1.0 - t * t) / self.coulomb_velocity_rad_s;
        (torque, d)
    }

    /// Eq. 8, nominal drift: f2(f, theta_dot) (Coulomb friction left out, as a controller
    /// model would).
    #[must_use]
    pub fn f2(&self, force_n: f64, velocity_rad_s: f64, spindle_radius_m: f64) -> f64 {
        (-(self.emf_damping_nms + self.viscous_nms) * velocity_rad_s - spindle_radius_m * force_n)
            / self.inertia_kg_m2
    }

    /// Eq. 8, input gain g2 (rad/s^2 per volt).
    #[must_use]
    pub fn g2(&self) -> f64 {
        self.torque_per_volt / self.inertia_kg_m2
    }
}

/// Eq. 7: f_dot = K(f) (l_dot + r_s theta_dot).
#[must_use]
pub fn spring_rate(
    spring: &robot_description::SpringLaw,
    force_n: f64,
    length_rate_m_s: f64,
    spindle_velocity_rad_s: f64,
    spindle_radius_m: f64,
) -> f64 {
    spring.stiffness_n_per_m(force_n)
        * (length_rate_m_s + spindle_radius_m * spindle_velocity_rad_s)
}

/// A motor driver: applies the last valid command, clamped to the supply; after
/// `watchdog_cycles` cycles without a valid command it cuts the voltage to zero.
#[derive(Debug, Clone, Copy)]
pub struct MotorDriver {
    supply_voltage_v: f64,
    watchdog_cycles: u32,
    held_v: f64,
    cycles_without_command: u32,
    rejected: u64,
}

/// What the driver applies during a cycle, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriverState {
    /// A valid command arrived this cycle.
    Commanded,
    /// No valid command this cycle; the last one is held until the watchdog expires.
    Holding,
    /// The watchdog expired: the bridge is off (zero volts).
    Cut,
}

impl MotorDriver {
    #[must_use]
    pub fn new(supply_voltage_v: f64, watchdog_cycles: u32) -> Self {
        Self {
            supply_voltage_v,
            watchdog_cycles,
            held_v: 0.0,
            cycles_without_command: watchdog_cycles,
            rejected: 0,
        }
    }

    /// One cycle: `command` is `None` when nothing arrived. Non-finite commands are rejected
    /// and counted like missing ones. Returns the applied voltage.
    pub fn step(&mut self, command: Option<f64>) -> f64 {
        match command {
            Some(v) if v.is_finite() => {
                self.held_v = v.clamp(-self.supply_voltage_v, self.supply_voltage_v);
                self.cycles_without_command = 0;
            }
            Some(_) => {
                self.rejected += 1;
                self.cycles_without_command = self.cycles_without_command.saturating_add(1);
            }
            None => self.cycles_without_command = self.cycles_without_command.saturating_add(1),
        }
        self.voltage_v()
    }

    #[must_use]
    pub fn voltage_v(&self) -> f64 {
        if self.cycles_without_command >= self.watchdog_cycles {
            0.0
        } else {
            self.held_v
        }
    }

    #[must_use]
    pub fn state(&self) -> DriverState {
        match self.cycles_without_command {
            0 => DriverState::Commanded,
            c if c >= self.watchdog_cycles => DriverState::Cut,
            _ => DriverState::Holding,
        }
    }

    /// Non-finite commands seen so far.
    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}

/// Capstan friction of the routing: the force that reaches the skeleton, and its derivative
/// with respect to the muscle length rate (>= 0: the friction is dissipative).
///
/// The sensor sits at the motor. A shortening muscle (l_dot < 0) is pulled by the motor and the
/// routing eats force on the way: `f_ins = f e^(-mu w)`. A lengthening one is pulled by the
/// skeleton against the motor: `f = f_ins e^(-mu w)`, so `f_ins = f e^(+mu w)`. Hence
/// `f_ins = f exp(mu w tanh(l_dot / v))`. (The parameter brief prints the exponent with the
/// opposite sign while saying that shortening muscles lose force; that sign would make the
/// routing inject energy. The physics decides.)
#[must_use]
pub fn routing_friction(
    f: &RoutingFriction,
    wrap_rad: f64,
    sensor_force_n: f64,
    length_rate_m_s: f64,
) -> (f64, f64) {
    let t = (length_rate_m_s / f.velocity_scale_m_s).tanh();
    let k = f.coefficient * wrap_rad;
    let f_ins = sensor_force_n * (k * t).exp();
    let d = f_ins * k * (1.0 - t * t) / f.velocity_scale_m_s;
    (f_ins, d)
}

/// Friction of a spherical joint: magnitude `mu r |F_N| + tau_c`, opposing the angular
/// velocity, smoothed by tanh(|w| / v_s), plus viscous `b w`. Returns the torque and its
/// Jacobian with respect to `w` (symmetric positive semi-definite).
#[must_use]
pub fn spherical_joint_friction(
    f: &JointFriction,
    normal_load_n: f64,
    w: &Vector3<f64>,
) -> (Vector3<f64>, Matrix3<f64>) {
    let c = f.mu * f.pin_radius_m * normal_load_n.abs() + f.coulomb_nm;
    let v = f.stribeck_velocity_rad_s;
    let speed = w.norm();
    let b = f.viscous_nms_per_rad;
    if speed < 1e-9 * v {
        // tanh(|w|/v) w/|w| -> w / v
        return (w * (c / v + b), Matrix3::identity() * (c / v + b));
    }
    let u = w / speed;
    let t = (speed / v).tanh();
    let torque = u * (c * t) + w * b;
    let uu = u * u.transpose();
    let jac = (Matrix3::identity() - uu) * (c * t / speed)
        + uu * (c * (1.0 - t * t) / v)
        + Matrix3::identity() * b;
    (torque, jac)
}

/// Friction of a revolute joint, same law; returns the torque and d torque / d rate.
#[must_use]
pub fn revolute_joint_friction(
    f: &JointFriction,
    normal_load_n: f64,
    rate_rad_s: f64,
) -> (f64, f64) {
    let c = f.mu * f.pin_radius_m * normal_load_n.abs() + f.coulomb_nm;
    let v = f.stribeck_velocity_rad_s;
    let t = (rate_rad_s / v).tanh();
    (
        c * t + f.viscous_nms_per_rad * rate_rad_s,
        c * (1.0 - t * t) / v + f.viscous_nms_per_rad,
    )
}

#[cfg(test)]
mod tests;
