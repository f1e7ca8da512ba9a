use super::*;
use nalgebra::Quaternion;
use proptest::prelude::*;

fn robot(file: &str) -> Robot {
    let path = format!("{}/../../deploy/robots/{file}", env!("CARGO_MANIFEST_DIR"));
    Robot::from_file(path).expect("robot file")
}

fn full() -> Skeleton {
    Skeleton::new(&robot("anthrob.toml"))
}

fn shoulder_only() -> Skeleton {
    Skeleton::new(&robot("anthrob-shoulder.toml"))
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

fn arb_config() -> impl Strategy<Value = (Configuration, VecQ)> {
    (
        prop::array::uniform3(-1.0f64..1.0),
        -3.0f64..3.0,
        0.0f64..2.4,
        prop::array::uniform4(-3.0f64..3.0),
    )
        .prop_map(|(axis, angle, elbow, v)| (config(axis, angle, elbow), VecQ::from(v)))
}

proptest! {
    #[test]
    fn mass_matrix_is_symmetric_positive_definite((alpha, _v) in arb_config()) {
        for s in [full(), shoulder_only()] {
            let h = s.dynamics(&alpha, &VecQ::zeros()).mass_matrix;
            prop_assert!((h - h.transpose()).abs().max() < 1e-12);
            let eig = h.symmetric_eigenvalues();
            prop_assert!(eig.min() > 1e-5, "eigenvalues {eig}");
        }
    }

    /// H_dot - 2C is skew-symmetric: the property passivity-based proofs rely on, and what makes
    /// q_dot^T (H q_ddot + C q_dot) the exact rate of kinetic energy.
    #[test]
    fn h_dot_minus_two_c_is_skew((alpha, v) in arb_config()) {
        let s = full();
        let dt = 1e-6;
        let h_plus = s.dynamics(&alpha.integrate(&v, dt), &v).mass_matrix;
        let h_minus = s.dynamics(&alpha.integrate(&v, -dt), &v).mass_matrix;
        let h_dot = (h_plus - h_minus) / (2.0 * dt);
        let c = s.dynamics(&alpha, &v).coriolis;
        let n = h_dot - 2.0 * c;
        let sym = (n + n.transpose()).abs().max();
        prop_assert!(sym < 1e-6 * (1.0 + c.abs().max()), "N + N^T = {sym}");
    }

    /// tau_G is the gradient of the potential energy along the generalised velocities.
    #[test]
    fn gravity_is_gradient_of_potential((alpha, _v) in arb_config()) {
        let s = full();
        let g = s.dynamics(&alpha, &VecQ::zeros()).gravity;
        let h = 1e-6;
        for i in 0..4 {
            let mut e = VecQ::zeros();
            e[i] = 1.0;
            let dv = (s.potential_energy_j(&alpha.integrate(&e, h))
                - s.potential_energy_j(&alpha.integrate(&e, -h))) / (2.0 * h);
            prop_assert!((dv - g[i]).abs() < 1e-6, "coordinate {i}: dV = {dv}, tau_G = {}", g[i]);
        }
    }

    /// Eq. 3: A(Q) w is the quaternion's time derivative.
    #[test]
    fn a_matrix_gives_quaternion_rate((alpha, v) in arb_config()) {
        let dt = 1e-6;
        let qp = alpha.integrate(&v, dt).shoulder.into_inner();
        let qm = alpha.integrate(&v, -dt).shoulder.into_inner();
        let rate = (qp.coords - qm.coords) / (2.0 * dt);
        let a = a_matrix(&alpha);
        let alpha_dot = a * v;
        let q = alpha.shoulder;
        // nalgebra stores [x, y, z, w]; eq. 3 is [w, x, y, z]
        let expected = Quaternion::new(alpha_dot[0], alpha_dot[1], alpha_dot[2], alpha_dot[3]);
        prop_assert!((rate - expected.coords).norm() < 1e-6, "{rate} vs {expected:?} at {q:?}");
        prop_assert!((alpha_dot[4] - v[3]).abs() < 1e-12);
    }
}

/// A closed-form case: the humerus alone swinging about x is a physical pendulum.
#[test]
fn shoulder_pendulum_matches_closed_form() {
    let r = robot("anthrob-shoulder.toml");
    let s = Skeleton::new(&r);
    let m = r.humerus.mass_kg;
    let c = r.humerus.com_m.norm();
    let ixx = r.humerus.inertia_kg_m2[(0, 0)];
    let alpha = config([1.0, 0.0, 0.0], 0.4, 0.0);
    let d = s.dynamics(&alpha, &VecQ::zeros());
    assert!((d.mass_matrix[(0, 0)] - (ixx + m * c * c)).abs() < 1e-12);
    // gravity torque about x: m g c sin(angle), restoring towards the hanging pose
    let expected = m * 9.81 * c * 0.4f64.sin();
    assert!(
        (d.gravity[0] - expected).abs() < 1e-12,
        "{} vs {expected}",
        d.gravity[0]
    );
    assert!(d.gravity[1].abs() < 1e-12 && d.gravity[2].abs() < 1e-12);
    // hanging straight down: no gravity torque at all
    let rest = s.dynamics(&Configuration::rest(), &VecQ::zeros());
    assert!(rest.gravity.norm() < 1e-12);
}

/// The forearm hangs: gravity flexes it back towards straight (restoring), so tau_G is positive
/// at positive flexion (tau_G enters eq. 1 on the left).
#[test]
fn elbow_gravity_restores_towards_hanging() {
    let s = full();
    let d = s.dynamics(&config([0.0; 3], 0.0, 0.5), &VecQ::zeros());
    assert!(d.gravity[3] > 0.0, "{}", d.gravity[3]);
}

fn rk4_step(s: &Skeleton, alpha: &Configuration, v: &VecQ, dt: f64) -> (Configuration, VecQ) {
    let acc = |a: &Configuration, v: &VecQ| s.forward_dynamics(a, v, &VecQ::zeros()).expect("H pd");
    let k1v = acc(alpha, v);
    let a2 = alpha.integrate(v, dt / 2.0);
    let v2 = v + k1v * dt / 2.0;
    let k2v = acc(&a2, &v2);
    let a3 = alpha.integrate(&v2, dt / 2.0);
    let v3 = v + k2v * dt / 2.0;
    let k3v = acc(&a3, &v3);
    let a4 = alpha.integrate(&v3, dt);
    let v4 = v + k3v * dt;
    let k4v = acc(&a4, &v4);
    // the configuration advances with the RK-weighted mean body velocity (a Lie-group RK4)
    let v_mean = (v + 2.0 * v2 + 2.0 * v3 + v4) / 6.0;
    (
        alpha.integrate(&v_mean, dt),
        v + (k1v + 2.0 * k2v + 2.0 * k3v + k4v) * dt / 6.0,
    )
}

/// With a correct H, C and tau_G the free arm conserves energy; a wrong Coriolis term, a
/// missing gyroscopic term or an inconsistent gravity would show as drift.
#[test]
fn free_arm_conserves_energy_under_fine_integration() {
    let s = full();
    let mut alpha = config([0.3, 1.0, 0.2], 0.9, 1.0);
    let mut v = VecQ::new(1.5, -2.0, 3.0, -1.0);
    let e0 = s.kinetic_energy_j(&alpha, &v) + s.potential_energy_j(&alpha);
    let dt = 1e-4;
    let mut worst = 0.0f64;
    for _ in 0..20_000 {
        (alpha, v) = rk4_step(&s, &alpha, &v, dt);
        let e = s.kinetic_energy_j(&alpha, &v) + s.potential_energy_j(&alpha);
        worst = worst.max((e - e0).abs());
    }
    assert!(
        worst < 1e-6 * e0.abs().max(1.0),
        "energy drift {worst} J of {e0} J"
    );
}

#[test]
fn joint_error_is_zero_at_the_desired_pose_and_sign_independent() {
    let a = config([0.2, -0.5, 0.7], 1.1, 0.7);
    assert!(joint_error(&a, &a).norm() < 1e-15);
    // q and -q are the same orientation
    let flipped = Configuration {
        shoulder: UnitQuaternion::new_unchecked(-a.shoulder.into_inner()),
        ..a
    };
    assert!(joint_error(&flipped, &a).norm() < 1e-15);
}

/// Small errors: half the rotation from actual to desired, in the humerus frame, at any pose.
#[test]
fn joint_error_is_the_body_frame_rotation_to_the_target() {
    let actual = config([1.0, 0.0, 0.0], 0.9, 0.3); // abducted
    let small = 1e-4;
    for (axis, idx) in [
        ([1.0, 0.0, 0.0], 0),
        ([0.0, 1.0, 0.0], 1),
        ([0.0, 0.0, 1.0], 2),
    ] {
        let delta =
            UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), small);
        let desired = Configuration {
            shoulder: actual.shoulder * delta,
            elbow_rad: 0.5,
        };
        let e = joint_error(&actual, &desired);
        let mut expected = VecQ::zeros();
        expected[idx] = (small / 2.0).sin();
        expected[3] = 0.2;
        assert!(
            (e - expected).norm() < 1e-10,
            "axis {idx}: {e} vs {expected}"
        );
        // the form printed in the paper mixes y and z at the abducted pose
        let printed = joint_error_scapula_frame(&actual, &desired);
        if idx != 0 {
            assert!(
                (printed - expected).norm() > 0.5 * small / 2.0,
                "axis {idx}: {printed}"
            );
        }
    }
}

/// The error decays under q_dot = q_dot_d + Lambda Delta_q (r = 0): the sign convention the
/// controllers rely on.
#[test]
fn joint_error_decays_under_the_tracking_law() {
    let desired = config([0.0, -1.0, 0.0], 0.67, 1.5);
    let mut alpha = config([1.0, 0.3, 0.0], 0.9, 0.2);
    let lambda = 8.0;
    let e0 = joint_error(&alpha, &desired).norm();
    for _ in 0..4000 {
        let v = lambda * joint_error(&alpha, &desired);
        alpha = alpha.integrate(&v, 1e-3);
    }
    let e1 = joint_error(&alpha, &desired).norm();
    assert!(e1 < 1e-5 * e0, "{e0} -> {e1}");
}
