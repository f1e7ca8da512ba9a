//! The validated robot: every number finite and in range, every name resolved.

use nalgebra::{Matrix3, Unit, UnitQuaternion, Vector3};

/// The rigid bodies of the supported topology: a fixed scapula, a humerus on a spherical
/// shoulder, and optionally a forearm on a revolute elbow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Body {
    Scapula,
    Humerus,
    Forearm,
}

impl Body {
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            Body::Scapula => "scapula",
            Body::Humerus => "humerus",
            Body::Forearm => "forearm",
        }
    }
}

#[derive(Debug, Clone)]
pub struct Segment {
    pub length_m: f64,
    pub mass_kg: f64,
    pub com_m: Vector3<f64>,
    /// About the centre of mass, in the segment frame.
    pub inertia_kg_m2: Matrix3<f64>,
}

#[derive(Debug, Clone)]
pub struct Shoulder {
    pub swing_limit_rad: f64,
    pub twist_limit_rad: f64,
    pub limit_stiffness_nm_per_rad: f64,
    pub limit_damping_nms_per_rad: f64,
}

#[derive(Debug, Clone)]
pub struct Elbow {
    /// In the humerus frame.
    pub position_m: Vector3<f64>,
    /// In the humerus frame (and, being the rotation axis, the forearm frame).
    pub axis: Unit<Vector3<f64>>,
    pub lower_limit_rad: f64,
    pub upper_limit_rad: f64,
    pub limit_stiffness_nm_per_rad: f64,
    pub limit_damping_nms_per_rad: f64,
}

#[derive(Debug, Clone, Copy)]
pub enum ObstacleShape {
    Sphere,
    /// The tendon wraps counter-clockwise about the axis from the point before to the point after.
    Cylinder {
        axis: Unit<Vector3<f64>>,
    },
}

#[derive(Debug, Clone)]
pub struct Obstacle {
    pub name: String,
    pub body: Body,
    pub center_m: Vector3<f64>,
    pub radius_m: f64,
    pub shape: ObstacleShape,
}

#[derive(Debug, Clone, Copy)]
pub struct PathPoint {
    pub body: Body,
    pub point_m: Vector3<f64>,
}

/// A path: points, and between some neighbouring points an obstacle to wrap over.
#[derive(Debug, Clone)]
pub struct MusclePath {
    pub points: Vec<PathPoint>,
    /// `wraps[i]` is the obstacle index between `points[i]` and `points[i + 1]`, if any.
    pub wraps: Vec<Option<usize>>,
}

/// Series elastic element: f = k1 d + k2 d^2 for stretch d >= 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpringLaw {
    pub k1_n_per_m: f64,
    pub k2_n_per_m2: f64,
}

impl SpringLaw {
    /// Force for a stretch; a slack tendon carries nothing.
    #[must_use]
    pub fn force_n(&self, stretch_m: f64) -> f64 {
        let d = stretch_m.max(0.0);
        self.k1_n_per_m * d + self.k2_n_per_m2 * d * d
    }

    /// Stiffness df/dd at a force, K(f) = sqrt(k1^2 + 4 k2 f).
    #[must_use]
    pub fn stiffness_n_per_m(&self, force_n: f64) -> f64 {
        (self.k1_n_per_m * self.k1_n_per_m + 4.0 * self.k2_n_per_m2 * force_n.max(0.0)).sqrt()
    }

    /// Stretch that carries a force (inverse of [`Self::force_n`] for f >= 0).
    #[must_use]
    pub fn stretch_m(&self, force_n: f64) -> f64 {
        let f = force_n.max(0.0);
        if self.k2_n_per_m2 == 0.0 {
            f / self.k1_n_per_m
        } else {
            (self.stiffness_n_per_m(f) - self.k1_n_per_m) / (2.0 * self.k2_n_per_m2)
        }
    }
}

#[derive(Debug, Clone, Copy)]
pub struct Motor {
    pub torque_constant_nm_per_a: f64,
    pub back_emf_v_s_per_rad: f64,
    pub resistance_ohm: f64,
    pub inductance_h: f64,
    pub rotor_inertia_kg_m2: f64,
    pub gear_inertia_kg_m2: f64,
    pub gear_ratio: f64,
    pub gear_efficiency: f64,
    pub viscous_nms_per_rad: f64,
    pub coulomb_nm: f64,
    pub coulomb_velocity_rad_s: f64,
    pub supply_voltage_v: f64,
}

impl Motor {
    /// Inertia seen at the spindle, N^2 (J_m + J_gear).
    #[must_use]
    pub fn spindle_inertia_kg_m2(&self) -> f64 {
        self.gear_ratio * self.gear_ratio * (self.rotor_inertia_kg_m2 + self.gear_inertia_kg_m2)
    }
}

#[derive(Debug, Clone)]
pub struct Muscle {
    pub name: String,
    pub path: MusclePath,
    pub spring: SpringLaw,
    pub motor: Motor,
    pub spindle_radius_m: f64,
    pub force_min_n: f64,
    pub force_max_n: f64,
    pub pretension_n: f64,
    pub routing_wrap_rad: f64,
}

impl Muscle {
    /// Whether the muscle spans the shoulder (its path has points on the scapula).
    #[must_use]
    pub fn crosses_shoulder(&self) -> bool {
        let first = self.path.points.first().map(|p| p.body);
        let last = self.path.points.last().map(|p| p.body);
        (first == Some(Body::Scapula)) != (last == Some(Body::Scapula))
    }

    /// Whether the muscle spans the elbow (one end on the forearm, the other not).
    #[must_use]
    pub fn crosses_elbow(&self) -> bool {
        let first = self.path.points.first().map(|p| p.body);
        let last = self.path.points.last().map(|p| p.body);
        (first == Some(Body::Forearm)) != (last == Some(Body::Forearm))
    }
}

#[derive(Debug, Clone, Copy)]
pub struct JointFriction {
    pub mu: f64,
    pub pin_radius_m: f64,
    pub coulomb_nm: f64,
    pub viscous_nms_per_rad: f64,
    pub stribeck_velocity_rad_s: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct RoutingFriction {
    pub coefficient: f64,
    pub velocity_scale_m_s: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct Encoder {
    pub rate_hz: f64,
    pub counts_per_motor_rev: f64,
    pub velocity_noise_rad_s: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct ForceSensor {
    pub rate_hz: f64,
    pub noise_std_n: f64,
    pub resolution_n: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct Potentiometer {
    pub rate_hz: f64,
    pub noise_std_rad: f64,
    pub resolution_rad: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct MotionCapture {
    pub rate_hz: f64,
    pub latency_s: f64,
    pub latency_jitter_s: f64,
    pub noise_std_rad: f64,
}

#[derive(Debug, Clone, Copy)]
pub struct Sensors {
    pub seed: u64,
    pub encoder: Encoder,
    pub force: ForceSensor,
    pub elbow_potentiometer: Option<Potentiometer>,
    pub motion_capture: MotionCapture,
}

#[derive(Debug, Clone, Copy)]
pub struct Driver {
    pub watchdog_cycles: u32,
    pub cycle_s: f64,
}

impl Driver {
    /// The cycle's period in nanoseconds (the one conversion of `cycle_s`).
    #[must_use]
    pub fn cycle_ns(&self) -> u64 {
        cycle_ns(self.cycle_s)
    }
}

/// A period of `cycle_s` seconds in nanoseconds, rounded (at least 1).
#[must_use]
pub fn cycle_ns(cycle_s: f64) -> u64 {
    ((cycle_s * 1e9).round() as u64).max(1)
}

#[derive(Debug, Clone, Copy)]
pub struct Pose {
    pub shoulder: UnitQuaternion<f64>,
    /// Zero for a robot without an elbow.
    pub elbow_rad: f64,
}

/// Deviations of the simulated robot from the nominal description, already resolved.
#[derive(Debug, Clone)]
pub struct TruePlant {
    pub humerus_mass_scale: f64,
    pub forearm_mass_scale: f64,
    pub humerus_com_shift_m: Vector3<f64>,
    pub forearm_com_shift_m: Vector3<f64>,
    pub spring_stiffness_scale: f64,
    pub motor_resistance_scale: f64,
    pub joint_friction_scale: f64,
    pub routing_friction_scale: f64,
    /// (muscle, path point, shift in its body's frame).
    pub point_shifts: Vec<(usize, usize, Vector3<f64>)>,
}

impl Default for TruePlant {
    fn default() -> Self {
        Self {
            humerus_mass_scale: 1.0,
            forearm_mass_scale: 1.0,
            humerus_com_shift_m: Vector3::zeros(),
            forearm_com_shift_m: Vector3::zeros(),
            spring_stiffness_scale: 1.0,
            motor_resistance_scale: 1.0,
            joint_friction_scale: 1.0,
            routing_friction_scale: 1.0,
            point_shifts: Vec::new(),
        }
    }
}

/// A validated robot description.
///
/// The nominal model is what the controllers know. [`Robot::true_plant`] turns it into the
/// robot the simulation is: only the sim calls it.
#[derive(Debug, Clone)]
pub struct Robot {
    pub name: String,
    pub description: String,
    pub gravity_m_s2: Vector3<f64>,
    pub humerus: Segment,
    pub forearm: Option<Segment>,
    pub shoulder: Shoulder,
    pub elbow: Option<Elbow>,
    pub obstacles: Vec<Obstacle>,
    pub muscles: Vec<Muscle>,
    pub shoulder_friction: JointFriction,
    pub elbow_friction: Option<JointFriction>,
    pub routing_friction: RoutingFriction,
    pub sensors: Sensors,
    pub driver: Driver,
    pub initial_pose: Pose,
    pub substeps: u32,
    pub deviations: TruePlant,
}

impl Robot {
    /// Degrees of freedom: 3 for the shoulder, 4 with the elbow.
    #[must_use]
    pub fn dof(&self) -> usize {
        if self.elbow.is_some() { 4 } else { 3 }
    }

    #[must_use]
    pub fn muscle_count(&self) -> usize {
        self.muscles.len()
    }

    #[must_use]
    pub fn muscle_index(&self, name: &str) -> Option<usize> {
        self.muscles.iter().position(|m| m.name == name)
    }

    /// The robot as simulated: the nominal description with the deviations of its
    /// `[true_plant]` section applied.
    #[must_use]
    pub fn true_plant(&self) -> Robot {
        let d = &self.deviations;
        let mut r = self.clone();
        scale_segment(&mut r.humerus, d.humerus_mass_scale, d.humerus_com_shift_m);
        if let Some(f) = r.forearm.as_mut() {
            scale_segment(f, d.forearm_mass_scale, d.forearm_com_shift_m);
        }
        for m in &mut r.muscles {
            m.spring.k1_n_per_m *= d.spring_stiffness_scale;
            m.spring.k2_n_per_m2 *= d.spring_stiffness_scale;
            m.motor.resistance_ohm *= d.motor_resistance_scale;
        }
        scale_friction(&mut r.shoulder_friction, d.joint_friction_scale);
        if let Some(f) = r.elbow_friction.as_mut() {
            scale_friction(f, d.joint_friction_scale);
        }
        r.routing_friction.coefficient *= d.routing_friction_scale;
        for &(muscle, point, shift) in &d.point_shifts {
            r.muscles[muscle].path.points[point].point_m += shift;
        }
        r.deviations = TruePlant::default();
        r
    }
}

fn scale_friction(f: &mut JointFriction, scale: f64) {
    f.mu *= scale;
    f.coulomb_nm *= scale;
    f.viscous_nms_per_rad *= scale;
}

fn scale_segment(s: &mut Segment, mass_scale: f64, com_shift: Vector3<f64>) {
    s.mass_kg *= mass_scale;
    s.inertia_kg_m2 *= mass_scale;
    s.com_m += com_shift;
}
