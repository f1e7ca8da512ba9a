//! The file as written: serde structures that mirror the TOML one to one.
//!
//! Nothing here is trusted: [`crate::validate`] turns a [`RobotFile`] into a
//! [`crate::Robot`] or an error naming the field. Every table denies unknown keys so
//! that a typo is an error, not a silently ignored value.

use std::collections::BTreeMap;

use serde::Deserialize;

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotFile {
    pub robot: RobotSection,
    pub segments: Segments,
    pub joints: Joints,
    #[serde(default)]
    pub obstacles: BTreeMap<String, ObstacleFile>,
    pub springs: BTreeMap<String, SpringFile>,
    pub motors: BTreeMap<String, MotorFile>,
    pub muscles: Vec<MuscleFile>,
    pub friction: FrictionFile,
    pub sensors: SensorsFile,
    pub driver: DriverFile,
    pub initial_pose: PoseFile,
    pub integrator: IntegratorFile,
    #[serde(default)]
    pub true_plant: Option<TruePlantFile>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSection {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub gravity_m_s2: [f64; 3],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Segments {
    pub humerus: SegmentFile,
    #[serde(default)]
    pub forearm: Option<SegmentFile>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SegmentFile {
    pub length_m: f64,
    pub mass_kg: f64,
    /// Centre of mass in the segment frame.
    pub com_m: [f64; 3],
    /// Inertia about the centre of mass in the segment frame: [ixx, iyy, izz, ixy, ixz, iyz].
    pub inertia_kg_m2: [f64; 6],
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joints {
    pub shoulder: ShoulderFile,
    #[serde(default)]
    pub elbow: Option<ElbowFile>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShoulderFile {
    #[serde(rename = "type")]
    pub kind: String,
    pub parent: String,
    pub child: String,
    /// Swing of the humeral axis away from its rest direction.
    pub swing_limit_rad: f64,
    /// Twist about the humeral axis, symmetric.
    pub twist_limit_rad: f64,
    pub limit_stiffness_nm_per_rad: f64,
    pub limit_damping_nms_per_rad: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ElbowFile {
    #[serde(rename = "type")]
    pub kind: String,
    pub parent: String,
    pub child: String,
    /// Joint centre in the parent (humerus) frame.
    pub position_m: [f64; 3],
    /// Unit axis in the parent frame; positive rotation is flexion.
    pub axis: [f64; 3],
    pub lower_limit_rad: f64,
    pub upper_limit_rad: f64,
    pub limit_stiffness_nm_per_rad: f64,
    pub limit_damping_nms_per_rad: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleFile {
    #[serde(rename = "type")]
    pub kind: String,
    pub body: String,
    pub center_m: [f64; 3],
    pub radius_m: f64,
    /// Cylinders only: unit axis; the tendon wraps counter-clockwise about it.
    #[serde(default)]
    pub axis: Option<[f64; 3]>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpringFile {
    /// `quadratic`: f = k1 d + k2 d^2 for stretch d >= 0, zero when slack.
    pub law: String,
    pub k1_n_per_m: f64,
    pub k2_n_per_m2: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorFile {
    pub torque_constant_nm_per_a: f64,
    pub back_emf_v_s_per_rad: f64,
    pub resistance_ohm: f64,
    pub inductance_h: f64,
    pub rotor_inertia_kg_m2: f64,
    pub gear_inertia_kg_m2: f64,
    pub gear_ratio: f64,
    pub gear_efficiency: f64,
    /// Viscous friction of motor and gearbox, at the spindle.
    pub viscous_nms_per_rad: f64,
    /// Coulomb friction of motor and gearbox, at the spindle.
    pub coulomb_nm: f64,
    pub coulomb_velocity_rad_s: f64,
    pub supply_voltage_v: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MuscleFile {
    pub name: String,
    pub path: Vec<PathElementFile>,
    pub spring: String,
    pub motor: String,
    pub spindle_radius_m: f64,
    pub force_min_n: f64,
    pub force_max_n: f64,
    /// Spring force at the initial pose with the spindle at zero: fixes the tendon length.
    pub pretension_n: f64,
    /// Wrap angle of the routing between force sensor and skeleton (capstan friction).
    pub routing_wrap_rad: f64,
}

/// A point on a body, or a wrap over a named obstacle between the neighbouring points.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PathElementFile {
    #[serde(default)]
    pub body: Option<String>,
    #[serde(default)]
    pub point_m: Option<[f64; 3]>,
    #[serde(default)]
    pub wrap: Option<String>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionFile {
    pub shoulder: JointFrictionFile,
    #[serde(default)]
    pub elbow: Option<JointFrictionFile>,
    pub routing: RoutingFrictionFile,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointFrictionFile {
    /// Coefficient of friction of the bearing.
    pub mu: f64,
    /// Effective radius at which the normal load acts.
    pub pin_radius_m: f64,
    /// Load-independent Coulomb torque.
    pub coulomb_nm: f64,
    pub viscous_nms_per_rad: f64,
    pub stribeck_velocity_rad_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoutingFrictionFile {
    pub coefficient: f64,
    /// Tendon speed over which the friction direction changes smoothly.
    pub velocity_scale_m_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorsFile {
    pub seed: u64,
    pub encoder: EncoderFile,
    pub force: ForceSensorFile,
    #[serde(default)]
    pub elbow_potentiometer: Option<PotentiometerFile>,
    pub motion_capture: MotionCaptureFile,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderFile {
    pub rate_hz: f64,
    /// Counts per motor revolution (after quadrature decoding).
    pub counts_per_motor_rev: f64,
    /// Noise of the velocity estimate reported by the driver, at the spindle.
    pub velocity_noise_rad_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceSensorFile {
    pub rate_hz: f64,
    pub noise_std_n: f64,
    pub resolution_n: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PotentiometerFile {
    pub rate_hz: f64,
    pub noise_std_rad: f64,
    pub resolution_rad: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionCaptureFile {
    pub rate_hz: f64,
    pub latency_s: f64,
    /// Uniform jitter of the latency, plus or minus.
    pub latency_jitter_s: f64,
    /// Standard deviation of the orientation noise, per axis.
    pub noise_std_rad: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriverFile {
    /// Cycles without a valid command after which the driver cuts the voltage.
    pub watchdog_cycles: u32,
    pub cycle_s: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseFile {
    /// Shoulder orientation as a unit quaternion [w, x, y, z].
    pub shoulder_wxyz: [f64; 4],
    #[serde(default)]
    pub elbow_rad: Option<f64>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntegratorFile {
    /// Sub-steps of each plant step.
    pub substeps: u32,
}

/// How the simulated robot differs from the nominal description (the sim only).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruePlantFile {
    #[serde(default)]
    pub mass_scale: BTreeMap<String, f64>,
    #[serde(default)]
    pub com_shift_m: BTreeMap<String, [f64; 3]>,
    #[serde(default = "one")]
    pub spring_stiffness_scale: f64,
    #[serde(default = "one")]
    pub motor_resistance_scale: f64,
    /// Scales every joint's friction (its load-dependent, Coulomb and viscous parts).
    #[serde(default = "one")]
    pub joint_friction_scale: f64,
    /// Scales the tendons' routing friction coefficient.
    #[serde(default = "one")]
    pub routing_friction_scale: f64,
    /// Path points of the true robot away from where the description puts them.
    #[serde(default)]
    pub point_shift: Vec<PointShiftFile>,
}

/// One path point moved: which muscle, which point of its path (from 0, the origin), by how much
/// in its body's frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PointShiftFile {
    pub muscle: String,
    pub point: usize,
    pub shift_m: [f64; 3],
}

fn one() -> f64 {
    1.0
}
