use proptest::prelude::*;

use super::*;

/// Three muscles each pulling one joint of three (`tau_i = f_i`): the box [0, 10]^3.
fn boxed() -> ReachableTorques {
    let rows: Vec<VecQ> = (0..3)
        .map(|i| {
            let mut l = VecQ::zeros();
            l[i] = -1.0;
            l
        })
        .collect();
    ReachableTorques::new(&rows, &[0.0; 3], &[10.0; 3], 3)
}

#[test]
fn in_a_box_the_margin_is_the_distance_to_the_nearest_face() {
    let r = boxed();
    let m = r.margin(&VecQ::new(5.0, 5.0, 5.0, 0.0));
    assert!((m.margin_nm - 5.0).abs() < 1e-12, "{m:?}");
    let m = r.margin(&VecQ::new(9.0, 5.0, 4.0, 0.0));
    assert!((m.margin_nm - 1.0).abs() < 1e-12, "{m:?}");
    assert_eq!(m.joint(), 0);
    assert!(m.direction[0] > 0.99);
    // towards +x only muscle 0 pulls: it is the one at its bound
    assert_eq!(m.binding_muscles().collect::<Vec<_>>(), [0]);
    let m = r.margin(&VecQ::new(5.0, -2.0, 5.0, 0.0));
    assert!((m.margin_nm + 2.0).abs() < 1e-12, "out by 2 N m: {m:?}");
    assert!(!m.reachable());
    assert_eq!(m.joint(), 1);
    // the elbow entry of a shoulder-only robot is no torque it must make
    assert!(r.margin(&VecQ::new(5.0, 5.0, 5.0, 99.0)).reachable());
}

#[test]
fn muscles_that_cannot_push_every_way_reach_no_torque() {
    // two muscles on three joints: a flat set
    let rows = [
        VecQ::new(-1.0, 0.0, 0.0, 0.0),
        VecQ::new(0.0, -1.0, 0.0, 0.0),
    ];
    let r = ReachableTorques::new(&rows, &[0.0; 2], &[10.0; 2], 3);
    // in their plane a torque has no margin; out of it, it is out
    let m = r.margin(&VecQ::new(5.0, 5.0, 0.0, 0.0));
    assert!(m.margin_nm.abs() < 1e-12, "{m:?}");
    let m = r.margin(&VecQ::new(5.0, 5.0, 1.0, 0.0));
    assert!((m.margin_nm + 1.0).abs() < 1e-12, "{m:?}");
    // one muscle on three joints spans no facet at all
    let r = ReachableTorques::new(&rows[..1], &[0.0], &[10.0], 3);
    assert_eq!(r.margin(&VecQ::zeros()).margin_nm, f64::NEG_INFINITY);
}

fn jacobian(dof: usize, m: usize) -> impl Strategy<Value = Vec<VecQ>> {
    prop::collection::vec(prop::array::uniform4(-0.03..0.03f64), m).prop_map(move |rows| {
        rows.into_iter()
            .map(|r| {
                let mut v = VecQ::from(r);
                if dof == 3 {
                    v[3] = 0.0;
                }
                v
            })
            .collect()
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    /// The margin says what the force distribution finds: a torque inside is met, one
    /// outside is not (with moment arms of a few centimetres and the robots' bounds).
    #[test]
    fn the_margin_agrees_with_the_force_distributions_reachability(
        (dof, rows) in prop_oneof![
            jacobian(3, 8).prop_map(|r| (3usize, r)),
            jacobian(4, 11).prop_map(|r| (4usize, r)),
        ],
        tau in prop::array::uniform4(-6.0..6.0f64),
    ) {
        let m = rows.len();
        let (f_min, f_max) = (vec![10.0; m], vec![120.0; m]);
        let mut tau = VecQ::from(tau);
        if dof == 3 {
            tau[3] = 0.0;
        }
        let margin = ReachableTorques::new(&rows, &f_min, &f_max, dof).margin(&tau);
        let mut qp = force_distribution::ForceDistribution::new(dof, &f_min, &f_max).unwrap();
        let mut forces = vec![0.0; m];
        let outcome = qp.solve(&rows, &tau, &f_min, &mut forces);
        // away from the boundary (the QP's tolerance), the two agree
        if margin.margin_nm > 1e-3 {
            prop_assert_eq!(outcome, force_distribution::Outcome::Solved, "{:?}", margin);
        } else if margin.margin_nm < -1e-3 {
            let unreachable = matches!(outcome, force_distribution::Outcome::Unreachable { .. });
            prop_assert!(unreachable, "{:?} {:?}", margin, outcome);
        }
    }
}

fn repo(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

fn shipped(robot: &str) -> (Robot, MuscleModel) {
    let r = Robot::from_file(repo(&format!("deploy/robots/{robot}.toml"))).unwrap();
    let m = MuscleModel::load(repo(&format!("deploy/models/{robot}.json"))).unwrap();
    (r, m)
}

#[test]
fn the_papers_trajectory_can_be_followed_by_both_robots() {
    let t = Trajectory::from_file(repo("deploy/trajectories/paper.toml")).unwrap();
    for name in ["anthrob", "anthrob-shoulder"] {
        let (robot, model) = shipped(name);
        let c = check(&robot, &t, &model, Settings::default()).unwrap();
        let summary = c.summary(&t);
        eprintln!("{name}: {summary}");
        assert!(c.feasible(), "{name}: {summary}");
        assert!(
            summary.starts_with("feasible: smallest margin "),
            "{summary}"
        );
        assert_eq!(c.model.samples.len(), 3001, "every 5 ms of 15 s");
    }
}

#[test]
fn a_move_too_fast_for_the_muscles_is_named_with_its_time_pose_and_joint() {
    let t = Trajectory::from_file(repo("tests/trajectories/rushed-abduction.toml")).unwrap();
    let (robot, model) = shipped("anthrob");
    let c = check(&robot, &t, &model, Settings::default()).unwrap();
    assert!(!c.feasible());
    let (s, _) = c.first_stretch().unwrap();
    assert!(s.start_s >= 0.5 && s.end_s <= 0.65, "{s:?}");
    assert_eq!(s.phase, Phase::Moving { to: 1 });
    let summary = c.summary(&t);
    assert!(
        summary.starts_with("cannot be followed: from 0.5")
            && summary.contains("(moving to `abduction`)"),
        "{summary}"
    );
}

#[test]
fn holding_still_needs_less_than_moving_and_the_rotated_hold_is_out_of_reach() {
    let (robot, model) = shipped("anthrob");
    let mut rows = vec![VecQ::zeros(); robot.muscle_count()];
    let at = |axis: [f64; 3], angle: f64, elbow_rad: f64| Configuration {
        shoulder: nalgebra::UnitQuaternion::from_axis_angle(
            &nalgebra::Unit::new_normalize(nalgebra::Vector3::from(axis)),
            angle,
        ),
        elbow_rad,
    };
    let rest = at([1.0, 0.0, 0.0], 0.0, 0.2);
    model.jacobian(&rest, &mut rows);
    let m = hold_margin(&robot, &rest, &rows);
    assert!(m.margin_nm > 1.0, "{m:?}");
    // the held pose of deploy/trajectories/rotated-abduction.toml: beyond the muscles
    let rotated = at([0.8, 0.0, 0.6], 0.75, 1.4);
    model.jacobian(&rotated, &mut rows);
    let m = hold_margin(&robot, &rotated, &rows);
    assert!(!m.reachable(), "{m:?}");
    assert_eq!(joint_name(m.joint()), "shoulder z");
}
