use super::*;
use proptest::prelude::*;
use robot_description::Robot;

fn robot() -> Robot {
    let path = format!(
        "{}/../../deploy/robots/anthrob.toml",
        env!("CARGO_MANIFEST_DIR")
    );
    Robot::from_file(path).expect("robot file")
}

#[test]
fn driver_without_commands_cuts_the_voltage() {
    let mut d = MotorDriver::new(24.0, 3);
    for _ in 0..10 {
        assert_eq!(d.step(None), 0.0);
        assert_eq!(d.state(), DriverState::Cut);
    }
}

#[test]
fn driver_holds_then_cuts_after_its_watchdog() {
    let mut d = MotorDriver::new(24.0, 3);
    assert_eq!(d.step(Some(5.0)), 5.0);
    assert_eq!(d.step(None), 5.0);
    assert_eq!(d.step(None), 5.0);
    assert_eq!(d.state(), DriverState::Holding);
    assert_eq!(d.step(None), 0.0, "third cycle without a command");
    assert_eq!(d.state(), DriverState::Cut);
    assert_eq!(d.step(Some(-2.0)), -2.0, "a valid command re-arms it");
}

#[test]
fn driver_clamps_to_the_supply_and_rejects_non_finite_commands() {
    let mut d = MotorDriver::new(24.0, 2);
    assert_eq!(d.step(Some(100.0)), 24.0);
    assert_eq!(d.step(Some(-1e9)), -24.0);
    assert_eq!(d.step(Some(f64::NAN)), -24.0, "a NaN counts as no command");
    assert_eq!(d.step(Some(f64::INFINITY)), 0.0);
    assert_eq!(d.rejected(), 2);
}

#[test]
fn motor_no_load_speed_and_stall_force_follow_the_data() {
    let r = robot();
    let m = &r.muscles[0].motor;
    let model = MotorModel::new(m);
    // stall: torque at zero speed = N eta K_t V / R
    let (stall, _) = model.torque_nm(24.0, 0.0, 0.0, 4.5e-3);
    let expected =
        m.gear_ratio * m.gear_efficiency * m.torque_constant_nm_per_a * 24.0 / m.resistance_ohm;
    assert!((stall - expected).abs() < 1e-12);
    // no load: torque balance gives a speed just below V / (K_e N)
    let ideal = 24.0 / (m.back_emf_v_s_per_rad * m.gear_ratio);
    let (mut lo, mut hi) = (0.0, ideal * 1.01);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if model.torque_nm(24.0, mid, 0.0, 4.5e-3).0 > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    assert!(
        lo < ideal && lo > 0.95 * ideal,
        "no-load speed {lo} vs {ideal}"
    );
    // the spring force holds the spindle back by r_s f
    let (with_load, _) = model.torque_nm(0.0, 0.0, 10.0, 4.5e-3);
    assert!((with_load + 0.045).abs() < 1e-12);
}

#[test]
fn nominal_eq8_matches_the_model_without_coulomb() {
    let mut m = robot().muscles[0].motor;
    m.coulomb_nm = 0.0;
    let model = MotorModel::new(&m);
    let (torque, _) = model.torque_nm(6.0, 3.0, 20.0, 4.5e-3);
    let acc = torque / model.inertia_kg_m2;
    assert!((acc - (model.f2(20.0, 3.0, 4.5e-3) + model.g2() * 6.0)).abs() < 1e-9);
}

proptest! {
    #[test]
    fn motor_torque_derivative_matches_finite_difference(v in -24.0f64..24.0, w in -20.0f64..20.0, f in 0.0f64..120.0) {
        let model = MotorModel::new(&robot().muscles[0].motor);
        let h = 1e-6;
        let (_, d) = model.torque_nm(v, w, f, 4.5e-3);
        let fd = (model.torque_nm(v, w + h, f, 4.5e-3).0 - model.torque_nm(v, w - h, f, 4.5e-3).0) / (2.0 * h);
        prop_assert!((d - fd).abs() < 1e-5 * (1.0 + d.abs()));
    }

    /// The routing never injects energy, and a shortening muscle delivers less than the sensor reads.
    #[test]
    fn routing_friction_is_dissipative(f in 0.0f64..120.0, l_dot in -0.2f64..0.2, wrap in 0.0f64..1.5) {
        let r = robot();
        let (f_ins, d) = routing_friction(&r.routing_friction, wrap, f, l_dot);
        prop_assert!((f_ins - f) * l_dot >= 0.0);
        prop_assert!(d >= 0.0);
        if l_dot < -0.01 && wrap > 0.1 && f > 1.0 {
            prop_assert!(f_ins < f);
        }
        let h = 1e-7;
        let fd = (routing_friction(&r.routing_friction, wrap, f, l_dot + h).0
            - routing_friction(&r.routing_friction, wrap, f, l_dot - h).0) / (2.0 * h);
        prop_assert!((d - fd).abs() < 1e-4 * (1.0 + d.abs()), "{d} vs {fd}");
    }

    #[test]
    fn joint_friction_opposes_motion_and_grows_with_load(
        w in prop::array::uniform3(-2.0f64..2.0), load in 0.0f64..500.0,
    ) {
        let r = robot();
        let w = Vector3::from(w);
        let (t, jac) = spherical_joint_friction(&r.shoulder_friction, load, &w);
        prop_assert!(t.dot(&w) >= 0.0);
        let (t_more, _) = spherical_joint_friction(&r.shoulder_friction, load + 100.0, &w);
        prop_assert!(t_more.norm() >= t.norm());
        // Jacobian against finite differences
        let h = 1e-7;
        for i in 0..3 {
            let mut e = Vector3::zeros();
            e[i] = h;
            let fd = (spherical_joint_friction(&r.shoulder_friction, load, &(w + e)).0
                - spherical_joint_friction(&r.shoulder_friction, load, &(w - e)).0) / (2.0 * h);
            prop_assert!((jac.column(i) - fd).norm() < 1e-3 * (1.0 + jac.norm()), "{} vs {fd}", jac.column(i));
        }
        prop_assert!(jac.symmetric_eigenvalues().min() >= -1e-9);
    }
}

#[test]
fn stiction_scale_friction_at_high_speed_is_coulomb_plus_viscous() {
    let r = robot();
    let f = r.shoulder_friction;
    let (t, _) = revolute_joint_friction(&f, 200.0, 1.0);
    let expected = f.mu * f.pin_radius_m * 200.0 + f.coulomb_nm + f.viscous_nms_per_rad;
    assert!((t - expected).abs() < 1e-9);
}
