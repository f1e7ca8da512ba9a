//! From the file as written to a [`Robot`]: every check names the field it rejects.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Quaternion, Unit, UnitQuaternion, Vector3};

use crate::model::{
    Body, Driver, Elbow, Encoder, ForceSensor, JointFriction, MotionCapture, Motor, Muscle,
    MusclePath, Obstacle, ObstacleShape, PathPoint, Pose, Potentiometer, Robot, RoutingFriction,
    Segment, Sensors, Shoulder, SpringLaw, TruePlant,
};
use crate::schema::{
    JointFrictionFile, MotorFile, MuscleFile, ObstacleFile, RobotFile, SegmentFile, SpringFile,
};

/// A field that failed validation: its dotted path and what was wrong.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Invalid {
    pub field: String,
    pub reason: String,
}

type Check<T> = Result<T, Invalid>;

fn invalid<T>(field: impl Into<String>, reason: impl Into<String>) -> Check<T> {
    Err(Invalid {
        field: field.into(),
        reason: reason.into(),
    })
}

fn finite(field: &str, v: f64) -> Check<f64> {
    if v.is_finite() {
        Ok(v)
    } else {
        invalid(field, format!("expected a finite number, got {v}"))
    }
}

fn positive(field: &str, v: f64) -> Check<f64> {
    finite(field, v)?;
    if v > 0.0 {
        Ok(v)
    } else {
        invalid(field, format!("expected a positive number, got {v}"))
    }
}

fn non_negative(field: &str, v: f64) -> Check<f64> {
    finite(field, v)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        invalid(field, format!("expected a number >= 0, got {v}"))
    }
}

fn in_range(field: &str, v: f64, lo: f64, hi: f64) -> Check<f64> {
    finite(field, v)?;
    if (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        invalid(field, format!("expected a number in [{lo}, {hi}], got {v}"))
    }
}

fn vector(field: &str, v: [f64; 3]) -> Check<Vector3<f64>> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *x)?;
    }
    Ok(Vector3::from(v))
}

fn unit_axis(field: &str, v: [f64; 3]) -> Check<Unit<Vector3<f64>>> {
    let a = vector(field, v)?;
    let n = a.norm();
    if (n - 1.0).abs() > 1e-6 {
        return invalid(field, format!("expected a unit vector, got norm {n}"));
    }
    Ok(Unit::new_normalize(a))
}

fn body(field: &str, name: &str, has_forearm: bool) -> Check<Body> {
    match name {
        "scapula" => Ok(Body::Scapula),
        "humerus" => Ok(Body::Humerus),
        "forearm" if has_forearm => Ok(Body::Forearm),
        "forearm" => invalid(
            field,
            "body `forearm` does not exist: this robot has no [segments.forearm]",
        ),
        other => invalid(
            field,
            format!(
                "unknown body `{other}`, expected one of: {}",
                known_bodies(has_forearm)
            ),
        ),
    }
}

fn known_bodies(has_forearm: bool) -> &'static str {
    if has_forearm {
        "scapula, humerus, forearm"
    } else {
        "scapula, humerus"
    }
}

fn segment(field: &str, s: &SegmentFile) -> Check<Segment> {
    positive(&format!("{field}.length_m"), s.length_m)?;
    positive(&format!("{field}.mass_kg"), s.mass_kg)?;
    let com = vector(&format!("{field}.com_m"), s.com_m)?;
    let f = format!("{field}.inertia_kg_m2");
    for (i, x) in s.inertia_kg_m2.iter().enumerate() {
        finite(&format!("{f}[{i}]"), *x)?;
    }
    let [ixx, iyy, izz, ixy, ixz, iyz] = s.inertia_kg_m2;
    let inertia = Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz);
    let eig = inertia.symmetric_eigenvalues();
    if eig.iter().any(|&e| e <= 0.0) {
        return invalid(
            f,
            "expected a positive definite inertia [ixx, iyy, izz, ixy, ixz, iyz]",
        );
    }
    let mut sorted = [eig[0], eig[1], eig[2]];
    sorted.sort_by(f64::total_cmp);
    if sorted[0] + sorted[1] < sorted[2] * (1.0 - 1e-9) {
        return invalid(
            f,
            "principal moments violate the triangle inequality (not a physical body)",
        );
    }
    Ok(Segment {
        length_m: s.length_m,
        mass_kg: s.mass_kg,
        com_m: com,
        inertia_kg_m2: inertia,
    })
}

fn spring(field: &str, s: &SpringFile) -> Check<SpringLaw> {
    if s.law != "quadratic" {
        return invalid(
            format!("{field}.law"),
            format!("unknown spring law `{}`, expected `quadratic`", s.law),
        );
    }
    positive(&format!("{field}.k1_n_per_m"), s.k1_n_per_m)?;
    non_negative(&format!("{field}.k2_n_per_m2"), s.k2_n_per_m2)?;
    Ok(SpringLaw {
        k1_n_per_m: s.k1_n_per_m,
        k2_n_per_m2: s.k2_n_per_m2,
    })
}

fn motor(field: &str, m: &MotorFile) -> Check<Motor> {
    let p = |name: &str, v: f64| positive(&format!("{field}.{name}"), v);
    let nn = |name: &str, v: f64| non_negative(&format!("{field}.{name}"), v);
    Ok(Motor {
        torque_constant_nm_per_a: p("torque_constant_nm_per_a", m.torque_constant_nm_per_a)?,
        back_emf_v_s_per_rad: p("back_emf_v_s_per_rad", m.back_emf_v_s_per_rad)?,
        resistance_ohm: p("resistance_ohm", m.resistance_ohm)?,
        inductance_h: nn("inductance_h", m.inductance_h)?,
        rotor_inertia_kg_m2: p("rotor_inertia_kg_m2", m.rotor_inertia_kg_m2)?,
        gear_inertia_kg_m2: nn("gear_inertia_kg_m2", m.gear_inertia_kg_m2)?,
        gear_ratio: p("gear_ratio", m.gear_ratio)?,
        gear_efficiency: {
            let e = in_range(
                &format!("{field}.gear_efficiency"),
                m.gear_efficiency,
                0.0,
                1.0,
            )?;
            if e == 0.0 {
                return invalid(
                    format!("{field}.gear_efficiency"),
                    "expected a number in (0, 1], got 0",
                );
            }
            e
        },
        viscous_nms_per_rad: nn("viscous_nms_per_rad", m.viscous_nms_per_rad)?,
        coulomb_nm: nn("coulomb_nm", m.coulomb_nm)?,
        coulomb_velocity_rad_s: p("coulomb_velocity_rad_s", m.coulomb_velocity_rad_s)?,
        supply_voltage_v: p("supply_voltage_v", m.supply_voltage_v)?,
    })
}

fn obstacle(field: &str, name: &str, o: &ObstacleFile, has_forearm: bool) -> Check<Obstacle> {
    let body = body(&format!("{field}.body"), &o.body, has_forearm)?;
    let center = vector(&format!("{field}.center_m"), o.center_m)?;
    let radius = positive(&format!("{field}.radius_m"), o.radius_m)?;
    let shape = match (o.kind.as_str(), o.axis) {
        ("sphere", None) => ObstacleShape::Sphere,
        ("sphere", Some(_)) => return invalid(format!("{field}.axis"), "a sphere has no axis"),
        ("cylinder", Some(a)) => ObstacleShape::Cylinder {
            axis: unit_axis(&format!("{field}.axis"), a)?,
        },
        ("cylinder", None) => {
            return invalid(format!("{field}.axis"), "a cylinder needs a unit axis");
        }
        (other, _) => {
            return invalid(
                format!("{field}.type"),
                format!("unknown obstacle type `{other}`, expected `sphere` or `cylinder`"),
            );
        }
    };
    Ok(Obstacle {
        name: name.to_owned(),
        body,
        center_m: center,
        radius_m: radius,
        shape,
    })
}

fn muscle(
    field: &str,
    m: &MuscleFile,
    obstacles: &[Obstacle],
    springs: &BTreeMap<String, SpringLaw>,
    motors: &BTreeMap<String, Motor>,
    has_forearm: bool,
) -> Check<Muscle> {
    if m.name.trim().is_empty() {
        return invalid(format!("{field}.name"), "expected a non-empty name");
    }
    let mut points = Vec::new();
    let mut wraps: Vec<Option<usize>> = Vec::new();
    let mut pending_wrap: Option<usize> = None;
    for (i, e) in m.path.iter().enumerate() {
        let ef = format!("{field}.path[{i}]");
        match (&e.body, &e.point_m, &e.wrap) {
            (Some(b), Some(p), None) => {
                let b = body(&format!("{ef}.body"), b, has_forearm)?;
                let p = vector(&format!("{ef}.point_m"), *p)?;
                if !points.is_empty() {
                    wraps.push(pending_wrap.take());
                }
                points.push(PathPoint {
                    body: b,
                    point_m: p,
                });
            }
            (None, None, Some(w)) => {
                let Some(idx) = obstacles.iter().position(|o| &o.name == w) else {
                    return invalid(
                        format!("{ef}.wrap"),
                        format!("no obstacle named `{w}` in [obstacles]"),
                    );
                };
                if points.is_empty() {
                    return invalid(ef, "a wrap needs a point before it");
                }
                if pending_wrap.is_some() {
                    return invalid(ef, "two wraps in a row: put a point between them");
                }
                pending_wrap = Some(idx);
            }
            _ => {
                return invalid(ef, "expected either { body, point_m } or { wrap }");
            }
        }
    }
    if pending_wrap.is_some() {
        return invalid(
            format!("{field}.path"),
            "the path ends with a wrap: it needs a point after it",
        );
    }
    if points.len() < 2 {
        return invalid(
            format!("{field}.path"),
            "expected at least an origin and an insertion point",
        );
    }
    let first = points[0].body;
    let last = points[points.len() - 1].body;
    if first == last && points.iter().all(|p| p.body == first) {
        return invalid(
            format!("{field}.path"),
            format!(
                "every point is on `{}`: the muscle spans no joint",
                first.name()
            ),
        );
    }
    let spring = *springs.get(&m.spring).ok_or_else(|| Invalid {
        field: format!("{field}.spring"),
        reason: format!("no spring named `{}` in [springs]", m.spring),
    })?;
    let motor = *motors.get(&m.motor).ok_or_else(|| Invalid {
        field: format!("{field}.motor"),
        reason: format!("no motor named `{}` in [motors]", m.motor),
    })?;
    positive(&format!("{field}.spindle_radius_m"), m.spindle_radius_m)?;
    non_negative(&format!("{field}.force_min_n"), m.force_min_n)?;
    positive(&format!("{field}.force_max_n"), m.force_max_n)?;
    if m.force_max_n <= m.force_min_n {
        return invalid(
            format!("{field}.force_max_n"),
            format!("expected more than force_min_n = {}", m.force_min_n),
        );
    }
    positive(&format!("{field}.pretension_n"), m.pretension_n)?;
    non_negative(&format!("{field}.routing_wrap_rad"), m.routing_wrap_rad)?;
    Ok(Muscle {
        name: m.name.clone(),
        path: MusclePath { points, wraps },
        spring,
        motor,
        spindle_radius_m: m.spindle_radius_m,
        force_min_n: m.force_min_n,
        force_max_n: m.force_max_n,
        pretension_n: m.pretension_n,
        routing_wrap_rad: m.routing_wrap_rad,
    })
}

fn joint_friction(field: &str, j: &JointFrictionFile) -> Check<JointFriction> {
    Ok(JointFriction {
        mu: non_negative(&format!("{field}.mu"), j.mu)?,
        pin_radius_m: non_negative(&format!("{field}.pin_radius_m"), j.pin_radius_m)?,
        coulomb_nm: non_negative(&format!("{field}.coulomb_nm"), j.coulomb_nm)?,
        viscous_nms_per_rad: non_negative(
            &format!("{field}.viscous_nms_per_rad"),
            j.viscous_nms_per_rad,
        )?,
        stribeck_velocity_rad_s: positive(
            &format!("{field}.stribeck_velocity_rad_s"),
            j.stribeck_velocity_rad_s,
        )?,
    })
}

/// Checks a parsed file and builds the robot.
pub fn robot(f: &RobotFile) -> Check<Robot> {
    if f.robot.name.trim().is_empty() {
        return invalid("robot.name", "expected a non-empty name");
    }
    let gravity = vector("robot.gravity_m_s2", f.robot.gravity_m_s2)?;

    let humerus = segment("segments.humerus", &f.segments.humerus)?;
    let forearm = f
        .segments
        .forearm
        .as_ref()
        .map(|s| segment("segments.forearm", s))
        .transpose()?;
    let has_forearm = forearm.is_some();

    let sh = &f.joints.shoulder;
    if sh.kind != "spherical" {
        return invalid(
            "joints.shoulder.type",
            format!("expected `spherical`, got `{}`", sh.kind),
        );
    }
    if sh.parent != "scapula" {
        return invalid(
            "joints.shoulder.parent",
            format!("expected `scapula`, got `{}`", sh.parent),
        );
    }
    if sh.child != "humerus" {
        return invalid(
            "joints.shoulder.child",
            format!("expected `humerus`, got `{}`", sh.child),
        );
    }
    let shoulder = Shoulder {
        swing_limit_rad: in_range(
            "joints.shoulder.swing_limit_rad",
            sh.swing_limit_rad,
            0.0,
            std::f64::consts::PI,
        )?,
        twist_limit_rad: in_range(
            "joints.shoulder.twist_limit_rad",
            sh.twist_limit_rad,
            0.0,
            std::f64::consts::PI,
        )?,
        limit_stiffness_nm_per_rad: non_negative(
            "joints.shoulder.limit_stiffness_nm_per_rad",
            sh.limit_stiffness_nm_per_rad,
        )?,
        limit_damping_nms_per_rad: non_negative(
            "joints.shoulder.limit_damping_nms_per_rad",
            sh.limit_damping_nms_per_rad,
        )?,
    };

    let elbow = match (&f.joints.elbow, has_forearm) {
        (None, false) => None,
        (None, true) => {
            return invalid("joints.elbow", "[segments.forearm] needs a [joints.elbow]");
        }
        (Some(_), false) => return invalid("joints.elbow", "an elbow needs a [segments.forearm]"),
        (Some(e), true) => {
            if e.kind != "revolute" {
                return invalid(
                    "joints.elbow.type",
                    format!("expected `revolute`, got `{}`", e.kind),
                );
            }
            if e.parent != "humerus" {
                return invalid(
                    "joints.elbow.parent",
                    format!("expected `humerus`, got `{}`", e.parent),
                );
            }
            if e.child != "forearm" {
                return invalid(
                    "joints.elbow.child",
                    format!("expected `forearm`, got `{}`", e.child),
                );
            }
            let lo = finite("joints.elbow.lower_limit_rad", e.lower_limit_rad)?;
            let hi = finite("joints.elbow.upper_limit_rad", e.upper_limit_rad)?;
            if hi <= lo {
                return invalid(
                    "joints.elbow.upper_limit_rad",
                    format!("expected more than lower_limit_rad = {lo}"),
                );
            }
            Some(Elbow {
                position_m: vector("joints.elbow.position_m", e.position_m)?,
                axis: unit_axis("joints.elbow.axis", e.axis)?,
                lower_limit_rad: lo,
                upper_limit_rad: hi,
                limit_stiffness_nm_per_rad: non_negative(
                    "joints.elbow.limit_stiffness_nm_per_rad",
                    e.limit_stiffness_nm_per_rad,
                )?,
                limit_damping_nms_per_rad: non_negative(
                    "joints.elbow.limit_damping_nms_per_rad",
                    e.limit_damping_nms_per_rad,
                )?,
            })
        }
    };

    let obstacles = f
        .obstacles
        .iter()
        .map(|(name, o)| obstacle(&format!("obstacles.{name}"), name, o, has_forearm))
        .collect::<Check<Vec<_>>>()?;
    let springs = f
        .springs
        .iter()
        .map(|(name, s)| Ok((name.clone(), spring(&format!("springs.{name}"), s)?)))
        .collect::<Check<BTreeMap<_, _>>>()?;
    let motors = f
        .motors
        .iter()
        .map(|(name, m)| Ok((name.clone(), motor(&format!("motors.{name}"), m)?)))
        .collect::<Check<BTreeMap<_, _>>>()?;

    if f.muscles.is_empty() {
        return invalid("muscles", "expected at least one [[muscles]]");
    }
    if f.muscles.len() > crate::MAX_MUSCLES {
        return invalid(
            "muscles",
            format!(
                "at most {} muscles are supported, got {}",
                crate::MAX_MUSCLES,
                f.muscles.len()
            ),
        );
    }
    let mut muscles = Vec::with_capacity(f.muscles.len());
    for (i, m) in f.muscles.iter().enumerate() {
        let field = format!("muscles[{i}]");
        if muscles.iter().any(|x: &Muscle| x.name == m.name) {
            return invalid(
                format!("{field}.name"),
                format!("duplicate muscle name `{}`", m.name),
            );
        }
        muscles.push(muscle(
            &field,
            m,
            &obstacles,
            &springs,
            &motors,
            has_forearm,
        )?);
    }

    let shoulder_friction = joint_friction("friction.shoulder", &f.friction.shoulder)?;
    let elbow_friction = match (&f.friction.elbow, has_forearm) {
        (Some(e), true) => Some(joint_friction("friction.elbow", e)?),
        (None, false) => None,
        (None, true) => {
            return invalid(
                "friction.elbow",
                "a robot with an elbow needs [friction.elbow]",
            );
        }
        (Some(_), false) => return invalid("friction.elbow", "this robot has no elbow"),
    };
    let routing_friction = RoutingFriction {
        coefficient: non_negative(
            "friction.routing.coefficient",
            f.friction.routing.coefficient,
        )?,
        velocity_scale_m_s: positive(
            "friction.routing.velocity_scale_m_s",
            f.friction.routing.velocity_scale_m_s,
        )?,
    };

    let s = &f.sensors;
    let elbow_potentiometer = match (&s.elbow_potentiometer, has_forearm) {
        (Some(p), true) => Some(Potentiometer {
            rate_hz: positive("sensors.elbow_potentiometer.rate_hz", p.rate_hz)?,
            noise_std_rad: non_negative(
                "sensors.elbow_potentiometer.noise_std_rad",
                p.noise_std_rad,
            )?,
            resolution_rad: non_negative(
                "sensors.elbow_potentiometer.resolution_rad",
                p.resolution_rad,
            )?,
        }),
        (None, false) => None,
        (None, true) => {
            return invalid(
                "sensors.elbow_potentiometer",
                "a robot with an elbow needs an elbow potentiometer",
            );
        }
        (Some(_), false) => {
            return invalid("sensors.elbow_potentiometer", "this robot has no elbow");
        }
    };
    let mc = &s.motion_capture;
    let motion_capture = MotionCapture {
        rate_hz: positive("sensors.motion_capture.rate_hz", mc.rate_hz)?,
        latency_s: non_negative("sensors.motion_capture.latency_s", mc.latency_s)?,
        latency_jitter_s: non_negative(
            "sensors.motion_capture.latency_jitter_s",
            mc.latency_jitter_s,
        )?,
        noise_std_rad: non_negative("sensors.motion_capture.noise_std_rad", mc.noise_std_rad)?,
    };
    if motion_capture.latency_jitter_s > motion_capture.latency_s {
        return invalid(
            "sensors.motion_capture.latency_jitter_s",
            "expected no more than latency_s",
        );
    }
    let sensors = Sensors {
        seed: s.seed,
        encoder: Encoder {
            rate_hz: positive("sensors.encoder.rate_hz", s.encoder.rate_hz)?,
            counts_per_motor_rev: positive(
                "sensors.encoder.counts_per_motor_rev",
                s.encoder.counts_per_motor_rev,
            )?,
            velocity_noise_rad_s: non_negative(
                "sensors.encoder.velocity_noise_rad_s",
                s.encoder.velocity_noise_rad_s,
            )?,
        },
        force: ForceSensor {
            rate_hz: positive("sensors.force.rate_hz", s.force.rate_hz)?,
            noise_std_n: non_negative("sensors.force.noise_std_n", s.force.noise_std_n)?,
            resolution_n: non_negative("sensors.force.resolution_n", s.force.resolution_n)?,
        },
        elbow_potentiometer,
        motion_capture,
    };

    let driver = Driver {
        watchdog_cycles: f.driver.watchdog_cycles,
        cycle_s: positive("driver.cycle_s", f.driver.cycle_s)?,
    };
    if driver.watchdog_cycles == 0 {
        return invalid("driver.watchdog_cycles", "expected at least 1");
    }
    let rate_matches = |field: &str, hz: f64| -> Check<()> {
        let per_cycle = hz * driver.cycle_s;
        if (per_cycle - 1.0).abs() > 1e-9 {
            return invalid(
                field,
                format!(
                    "expected one sample per driver cycle ({} Hz), got {hz} Hz",
                    1.0 / driver.cycle_s
                ),
            );
        }
        Ok(())
    };
    rate_matches("sensors.encoder.rate_hz", sensors.encoder.rate_hz)?;
    rate_matches("sensors.force.rate_hz", sensors.force.rate_hz)?;
    if let Some(p) = sensors.elbow_potentiometer {
        rate_matches("sensors.elbow_potentiometer.rate_hz", p.rate_hz)?;
    }
    if motion_capture.rate_hz * driver.cycle_s > 1.0 {
        return invalid(
            "sensors.motion_capture.rate_hz",
            "expected at most one frame per driver cycle",
        );
    }

    let q = f.initial_pose.shoulder_wxyz;
    for (i, x) in q.iter().enumerate() {
        finite(&format!("initial_pose.shoulder_wxyz[{i}]"), *x)?;
    }
    let quat = Quaternion::new(q[0], q[1], q[2], q[3]);
    if (quat.norm() - 1.0).abs() > 1e-6 {
        return invalid(
            "initial_pose.shoulder_wxyz",
            format!("expected a unit quaternion, got norm {}", quat.norm()),
        );
    }
    let elbow_rad = match (f.initial_pose.elbow_rad, &elbow) {
        (Some(a), Some(e)) => in_range(
            "initial_pose.elbow_rad",
            a,
            e.lower_limit_rad,
            e.upper_limit_rad,
        )?,
        (None, None) => 0.0,
        (None, Some(_)) => {
            return invalid(
                "initial_pose.elbow_rad",
                "a robot with an elbow needs its initial angle",
            );
        }
        (Some(_), None) => return invalid("initial_pose.elbow_rad", "this robot has no elbow"),
    };
    let initial_pose = Pose {
        shoulder: UnitQuaternion::from_quaternion(quat),
        elbow_rad,
    };

    if f.integrator.substeps == 0 || f.integrator.substeps > 100 {
        return invalid(
            "integrator.substeps",
            format!("expected 1 to 100, got {}", f.integrator.substeps),
        );
    }

    let deviations = match &f.true_plant {
        None => TruePlant::default(),
        Some(t) => {
            let mut d = TruePlant {
                spring_stiffness_scale: positive(
                    "true_plant.spring_stiffness_scale",
                    t.spring_stiffness_scale,
                )?,
                motor_resistance_scale: positive(
                    "true_plant.motor_resistance_scale",
                    t.motor_resistance_scale,
                )?,
                joint_friction_scale: positive(
                    "true_plant.joint_friction_scale",
                    t.joint_friction_scale,
                )?,
                routing_friction_scale: positive(
                    "true_plant.routing_friction_scale",
                    t.routing_friction_scale,
                )?,
                ..TruePlant::default()
            };
            for (k, shift) in t.point_shift.iter().enumerate() {
                let field = format!("true_plant.point_shift[{k}]");
                let Some(i) = muscles.iter().position(|m: &Muscle| m.name == shift.muscle) else {
                    return invalid(
                        format!("{field}.muscle"),
                        format!("no muscle `{}` in this robot", shift.muscle),
                    );
                };
                let points = muscles[i].path.points.len();
                if shift.point >= points {
                    return invalid(
                        format!("{field}.point"),
                        format!(
                            "muscle `{}` has {points} path points (0 to {}), got {}",
                            shift.muscle,
                            points - 1,
                            shift.point
                        ),
                    );
                }
                let v = vector(&format!("{field}.shift_m"), shift.shift_m)?;
                if v.norm() > 0.05 {
                    return invalid(
                        format!("{field}.shift_m"),
                        format!("expected at most 0.05 m, got {:.3} m", v.norm()),
                    );
                }
                d.point_shifts.push((i, shift.point, v));
            }
            for (name, s) in &t.mass_scale {
                let field = format!("true_plant.mass_scale.{name}");
                positive(&field, *s)?;
                match body(&field, name, has_forearm)? {
                    Body::Humerus => d.humerus_mass_scale = *s,
                    Body::Forearm => d.forearm_mass_scale = *s,
                    Body::Scapula => {
                        return invalid(field, "the scapula is fixed: it has no mass to scale");
                    }
                }
            }
            for (name, v) in &t.com_shift_m {
                let field = format!("true_plant.com_shift_m.{name}");
                let v = vector(&field, *v)?;
                match body(&field, name, has_forearm)? {
                    Body::Humerus => d.humerus_com_shift_m = v,
                    Body::Forearm => d.forearm_com_shift_m = v,
                    Body::Scapula => {
                        return invalid(field, "the scapula is fixed: it has no centre of mass");
                    }
                }
            }
            d
        }
    };

    Ok(Robot {
        name: f.robot.name.clone(),
        description: f.robot.description.clone(),
        gravity_m_s2: gravity,
        humerus,
        forearm,
        shoulder,
        elbow,
        obstacles,
        muscles,
        shoulder_friction,
        elbow_friction,
        routing_friction,
        sensors,
        driver,
        initial_pose,
        substeps: f.integrator.substeps,
        deviations,
    })
}
