use super::*;
use nalgebra::{Unit, UnitQuaternion};
use proptest::prelude::*;

fn robot(file: &str) -> Robot {
    let path = format!("{}/../../deploy/robots/{file}", env!("CARGO_MANIFEST_DIR"));
    Robot::from_file(path).expect("robot file")
}

fn config(axis: [f64; 3], angle: f64, elbow: f64) -> Configuration {
    let axis = Vector3::from(axis);
    let q = if axis.norm() < 1e-12 {
        UnitQuaternion::identity()
    } else {
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), angle)
    };
    Configuration {
        shoulder: q,
        elbow_rad: elbow,
    }
}

type Sweep = Box<dyn Fn(f64) -> Configuration>;

fn eval(g: &MuscleGeometry, alpha: &Configuration) -> Vec<MuscleKinematics> {
    let mut out = vec![MuscleKinematics::default(); g.muscle_count()];
    g.evaluate(alpha, &mut out);
    out
}

/// Central differences of l along each generalised coordinate.
fn numeric_jacobian(g: &MuscleGeometry, alpha: &Configuration, muscle: usize) -> VecQ {
    let h = 1e-6;
    VecQ::from_fn(|i, _| {
        let mut e = VecQ::zeros();
        e[i] = 1.0;
        (g.length_m(&alpha.integrate(&e, h), muscle) - g.length_m(&alpha.integrate(&e, -h), muscle))
            / (2.0 * h)
    })
}

/// Poses in the working range: swing up to 1.2 rad in any direction, twist up to 0.8 rad.
fn arb_working_pose() -> impl Strategy<Value = Configuration> {
    (
        0.0f64..std::f64::consts::TAU,
        0.0f64..1.2,
        -0.8f64..0.8,
        0.0f64..2.4,
    )
        .prop_map(|(dir, swing, twist, elbow)| {
            let swing_axis = Unit::new_normalize(Vector3::new(dir.cos(), dir.sin(), 0.0));
            let q = UnitQuaternion::from_axis_angle(&swing_axis, swing)
                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), twist);
            Configuration {
                shoulder: q,
                elbow_rad: elbow,
            }
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    /// Eq. 5: the analytic L equals central differences of the lengths, wrapped or not.
    #[test]
    fn jacobian_matches_central_differences(alpha in arb_working_pose()) {
        for file in ["anthrob.toml", "anthrob-shoulder.toml"] {
            let g = MuscleGeometry::new(&robot(file)).unwrap();
            for (i, k) in eval(&g, &alpha).iter().enumerate() {
                let n = numeric_jacobian(&g, &alpha, i);
                prop_assert!((k.jacobian - n).norm() < 1e-6, "{file} muscle {i}: {} vs {}", k.jacobian, n);
            }
        }
    }
}

/// Each muscle's moment arm has the sign its anatomy implies, at the rest pose of the paper
/// (a muscle that produces a motion shortens during it: dl/dq < 0 along that motion).
#[test]
fn moment_arms_have_anatomical_signs() {
    let r = robot("anthrob.toml");
    let g = MuscleGeometry::new(&r).unwrap();
    let rest = config([0.0; 3], 0.0, 0.6);
    let k = eval(&g, &rest);
    let l = |name: &str| k[r.muscle_index(name).unwrap()].jacobian;
    // abduction = +x, anteversion = -y, external rotation = +z, elbow flexion = +elbow
    assert!(
        l("middle_deltoid")[0] < -0.02,
        "abductor shortens in abduction: {}",
        l("middle_deltoid")
    );
    assert!(
        l("teres_major")[0] > 0.02,
        "adductor lengthens in abduction: {}",
        l("teres_major")
    );
    assert!(
        l("pectoralis")[1] > 0.02,
        "anteverter shortens in anteversion (-y): {}",
        l("pectoralis")
    );
    assert!(
        l("latissimus")[1] < -0.02,
        "retroverter lengthens in anteversion: {}",
        l("latissimus")
    );
    for internal in ["anterior_deltoid", "subscapularis"] {
        assert!(
            l(internal)[2] > 1e-3,
            "{internal} rotates internally (-z): {}",
            l(internal)
        );
    }
    for external in ["posterior_deltoid", "infraspinatus"] {
        assert!(
            l(external)[2] < -1e-3,
            "{external} rotates externally (+z): {}",
            l(external)
        );
    }
    for flexor in ["brachialis", "biceps"] {
        assert!(
            l(flexor)[3] < -0.005,
            "{flexor} flexes the elbow: {}",
            l(flexor)
        );
    }
    assert!(
        l("triceps")[3] > 0.015,
        "triceps extends the elbow: {}",
        l("triceps")
    );
    assert!(
        l("biceps")[1] > 0.0,
        "biceps antevertes the shoulder: {}",
        l("biceps")
    );
    // muscles that do not cross the shoulder have no shoulder moment arm
    for elbow_only in ["brachialis", "triceps"] {
        let j = l(elbow_only);
        assert!(
            j[0].abs() + j[1].abs() + j[2].abs() < 1e-12,
            "{elbow_only}: {j}"
        );
    }
}

/// The triceps wraps the elbow pulley with a moment arm equal to the pulley radius.
#[test]
fn wrapped_extensor_moment_arm_is_the_pulley_radius() {
    let r = robot("anthrob.toml");
    let g = MuscleGeometry::new(&r).unwrap();
    let i = r.muscle_index("triceps").unwrap();
    for elbow in [0.6, 1.2, 2.0] {
        let k = eval(&g, &config([0.0; 3], 0.0, elbow))[i];
        assert!(k.wrapping);
        // planar path in the pulley plane: moment arm = radius exactly
        assert!((k.jacobian[3] - 0.02).abs() < 1e-9, "{}", k.jacobian[3]);
    }
}

/// Sweep a line of poses through the point where a wrap engages: the length is continuous
/// (and so is its slope: the tangent construction is C1 at engagement).
#[test]
fn lengths_are_continuous_where_wrapping_engages() {
    let r = robot("anthrob.toml");
    let g = MuscleGeometry::new(&r).unwrap();
    let sweeps: Vec<(usize, Sweep)> = vec![
        (
            r.muscle_index("triceps").unwrap(),
            Box::new(|t| config([0.0; 3], 0.0, t * 1.0)),
        ),
        (
            r.muscle_index("teres_major").unwrap(),
            Box::new(|t| config([1.0, 0.0, 0.0], t * 1.4, 0.2)),
        ),
        (
            r.muscle_index("latissimus").unwrap(),
            Box::new(|t| config([0.0, -1.0, 0.0], t * 1.4, 0.2)),
        ),
        (
            r.muscle_index("biceps").unwrap(),
            Box::new(|t| config([0.0, 1.0, 0.0], t * 1.0, 0.2)),
        ),
    ];
    for (muscle, pose) in sweeps {
        let n = 20_000;
        let mut engaged = 0;
        let mut prev = eval(&g, &pose(0.0))[muscle];
        for s in 1..=n {
            let t = f64::from(s) / f64::from(n);
            let k = eval(&g, &pose(t))[muscle];
            if k.wrapping != prev.wrapping {
                engaged += 1;
                let jump = (k.length_m - prev.length_m).abs();
                assert!(
                    jump < 1e-4,
                    "muscle {muscle}: length jumps {jump} m at t = {t}"
                );
                let slope_jump = (k.jacobian - prev.jacobian).norm();
                assert!(
                    slope_jump < 2e-3,
                    "muscle {muscle}: Jacobian jumps {slope_jump} at t = {t}"
                );
            }
            prev = k;
        }
        assert!(
            engaged > 0,
            "muscle {muscle} never engaged its wrap along the sweep"
        );
    }
}

/// Wrapping makes lengths genuinely non-linear: over the sweep the moment arm of a wrapping
/// muscle changes by a large fraction.
#[test]
fn wrapping_muscles_have_pose_dependent_moment_arms() {
    let r = robot("anthrob.toml");
    let g = MuscleGeometry::new(&r).unwrap();
    let i = r.muscle_index("teres_major").unwrap();
    let at = |a: f64| eval(&g, &config([1.0, 0.0, 0.0], a, 0.2))[i].jacobian[0];
    let (lo, hi) = (at(0.0), at(1.3));
    assert!((hi - lo).abs() > 0.3 * lo.abs(), "moment arm {lo} -> {hi}");
}

/// A straight muscle from the scapula pulls its insertion towards its origin.
#[test]
fn straight_muscle_pulls_towards_origin() {
    let r = robot("anthrob.toml");
    let g = MuscleGeometry::new(&r).unwrap();
    let i = r.muscle_index("middle_deltoid").unwrap();
    let k = eval(&g, &Configuration::rest())[i];
    let path = &r.muscles[i].path;
    let dir = (path.points[0].point_m - path.points[1].point_m).normalize();
    assert!((k.pull_on_humerus - dir).norm() < 1e-12);
    assert_eq!(k.pull_on_forearm, Vector3::zeros());
}

#[test]
fn point_inside_an_obstacle_is_rejected_at_load() {
    let mut r = robot("anthrob.toml");
    let i = r.muscle_index("biceps").unwrap();
    r.muscles[i].path.points[0].point_m = Vector3::new(0.0, 0.0, 0.01);
    let e = MuscleGeometry::new(&r).unwrap_err();
    assert_eq!(e.muscle, "biceps");
    assert_eq!(e.obstacle, "humeral_head");
}
