use super::*;

fn paper() -> Trajectory {
    Trajectory::from_file(format!(
        "{}/../../deploy/trajectories/paper.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap()
}

/// Body angular velocity between two orientations h apart, 2 vec(Q0^-1 Q1) / h, and the elbow rate.
fn body_rate(a: &Configuration, b: &Configuration, h: f64) -> VecQ {
    let mut v = skeleton::joint_error(a, b) * (2.0 / h);
    v[3] /= 2.0;
    v
}

#[test]
fn paper_trajectory_has_the_papers_timing() {
    let t = paper();
    assert!((t.duration_s() - 15.0).abs() < 1e-12);
    let holds = t.holds();
    assert_eq!(holds.len(), 4);
    // the moves b -> c at 5-7 s and c -> a at 10-12 s
    assert_eq!(t.sample(6.0).phase, Phase::Moving { to: 2 });
    assert_eq!(t.sample(11.0).phase, Phase::Moving { to: 3 });
    // the held poses are the poses
    let abd = t.sample(4.0).alpha;
    let expected = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.9);
    assert!(abd.shoulder.angle_to(&expected) < 1e-12);
    let ante = t.sample(9.0).alpha;
    assert!((ante.elbow_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert!(
        ante.shoulder
            .angle_to(&UnitQuaternion::from_axis_angle(&-Vector3::y_axis(), 0.67))
            < 1e-12
    );
    assert!(t.sample(14.0).alpha.shoulder.angle() < 1e-12);
    assert!((t.sample(14.0).alpha.elbow_rad - 0.2).abs() < 1e-12);
}

/// Over `[from, to)` every `step`: the reference's velocity is the derivative of its pose and
/// its acceleration that of its velocity (central differences).
fn assert_consistent(sample: impl Fn(f64) -> Reference, from: f64, to: f64, step: f64) {
    let h = 1e-6;
    let mut k = from;
    while k < to {
        let (a, b, r) = (sample(k - h), sample(k + h), sample(k));
        let numeric = body_rate(&a.alpha, &b.alpha, 2.0 * h);
        assert!(
            (numeric - r.q_dot).norm() < 1e-6,
            "t = {k}: {numeric} vs {}",
            r.q_dot
        );
        let acc = (b.q_dot - a.q_dot) / (2.0 * h);
        assert!(
            (acc - r.q_ddot).norm() < 1e-4 * (1.0 + acc.norm()),
            "t = {k}: {acc} vs {}",
            r.q_ddot
        );
        k += step;
    }
}

/// q_dot_d is the derivative of alpha_d and q_ddot_d that of q_dot_d, everywhere.
#[test]
fn velocity_and_acceleration_are_consistent_with_the_pose() {
    let t = paper();
    assert_consistent(|k| t.sample(k), 0.0, t.duration_s(), 0.0137);
}

#[test]
fn reference_is_continuous_and_smooth_at_segment_boundaries() {
    let t = paper();
    for boundary in [1.0, 3.0, 5.0, 7.0, 10.0, 12.0] {
        let a = t.sample(boundary - 1e-9);
        let b = t.sample(boundary + 1e-9);
        assert!(skeleton::joint_error(&a.alpha, &b.alpha).norm() < 1e-8);
        assert!((a.q_dot - b.q_dot).norm() < 1e-6);
        assert!(
            a.q_ddot.norm() < 1e-5 && b.q_ddot.norm() < 1e-5,
            "quintic: zero acceleration at {boundary}"
        );
    }
}

#[test]
fn restricted_reference_has_no_elbow() {
    let r = paper().sample(6.0).restricted(false);
    assert_eq!(
        (r.alpha.elbow_rad, r.q_dot[3], r.q_ddot[3]),
        (0.0, 0.0, 0.0)
    );
}

fn load(t: &str) -> Result<Trajectory, TrajectoryError> {
    Trajectory::from_toml_str(t, "t.toml")
}

#[test]
fn bad_files_name_the_field() {
    let good = std::fs::read_to_string(format!(
        "{}/../../deploy/trajectories/paper.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
    .unwrap();
    let cases = [
        (
            good.replacen(
                "shoulder_axis = [1.0, 0.0, 0.0]",
                "shoulder_axis = [1.0, 1.0, 0.0]",
                1,
            ),
            "poses[0].shoulder_axis",
        ),
        (
            good.replacen("hold_s = 2.0", "hold_s = -2.0", 1),
            "poses[1].hold_s",
        ),
        (
            good.replacen("move_s = 2.0", "move_s = 0.0", 1),
            "poses[1].move_s",
        ),
        (
            good.replacen("shoulder_angle_rad = 0.9", "shoulder_angle_rad = nan", 1),
            "poses[1].shoulder_angle_rad",
        ),
        (
            good.replacen("elbow_rad = 0.2\nmove_s = 2.0", "move_s = 2.0", 1),
            "poses[1].elbow_rad",
        ),
    ];
    for (text, field) in cases {
        let e = load(&text).unwrap_err();
        assert_eq!(e.field(), Some(field), "{e}");
        assert!(e.to_string().starts_with("t.toml: field"), "{e}");
    }
    let e = load(&good.replace("hold_s = 3.0", "hold_s = \"long\"")).unwrap_err();
    assert!(
        matches!(e, TrajectoryError::Parse { .. }) && e.to_string().contains("hold_s"),
        "{e}"
    );
    let e = load(&good.replace("[[poses]]", "[[pose]]")).unwrap_err();
    assert!(e.to_string().contains("pose"), "{e}");
    assert!(load("").is_err());
}

/// A rejoin starts at the arm's pose, ends on the trajectory, and its velocity and
/// acceleration are those of its pose, while the trajectory itself moves.
#[test]
fn a_rejoin_runs_from_the_arm_onto_the_moving_trajectory_consistently() {
    let t = paper();
    let t0 = 4.6; // holding, then the move b -> c from 5 s
    let onto = t.sample(t0);
    let sagged = Configuration {
        shoulder: onto.alpha.shoulder
            * UnitQuaternion::from_scaled_axis(Vector3::new(0.3, -1.1, 0.4)),
        elbow_rad: onto.alpha.elbow_rad - 0.7,
    };
    let rejoin = Rejoin::new(&sagged, &onto, t0);
    assert!((rejoin.distance_rad() - (1.2083f64.hypot(0.7))).abs() < 1e-3);
    assert!(
        (rejoin.duration_s() - 1.875 * rejoin.distance_rad() / Rejoin::PEAK_RATE_RAD_S).abs()
            < 1e-12
    );
    let at = |k: f64| rejoin.apply(&t.sample(k), k);
    let start = at(t0);
    assert!(skeleton::joint_error(&start.alpha, &sagged).norm() < 1e-12);
    let end_s = t0 + rejoin.duration_s();
    assert!(rejoin.done(end_s) && !rejoin.done(end_s - 1e-3));
    let end = at(end_s);
    assert!(skeleton::joint_error(&end.alpha, &t.sample(end_s).alpha).norm() < 1e-12);
    assert!((end.q_dot - t.sample(end_s).q_dot).norm() < 1e-12);
    assert_consistent(at, t0 + 1e-3, end_s, 0.0113);
}

#[test]
fn a_rejoin_from_the_trajectory_itself_is_the_trajectory() {
    let t = paper();
    let onto = t.sample(6.0);
    let rejoin = Rejoin::new(&onto.alpha, &onto, 6.0);
    assert_eq!(rejoin.duration_s(), Rejoin::MIN_DURATION_S);
    for k in [6.0, 6.1, 6.3] {
        let (r, j) = (t.sample(k), rejoin.apply(&t.sample(k), k));
        assert!(skeleton::joint_error(&r.alpha, &j.alpha).norm() < 1e-12);
        assert!((r.q_dot - j.q_dot).norm() < 1e-12 && (r.q_ddot - j.q_ddot).norm() < 1e-12);
    }
    // an estimate that is not a pose rejoins from nowhere
    let nan = Configuration {
        shoulder: onto.alpha.shoulder,
        elbow_rad: f64::NAN,
    };
    assert_eq!(Rejoin::new(&nan, &onto, 6.0).distance_rad(), 0.0);
}

mod family_tests {
    use super::*;
    use crate::family::{Workspace, generate};

    /// Swing (the humerus's axis away from hanging) and twist (about its own axis) of an
    /// orientation written swing * twist.
    fn swing_twist(q: &UnitQuaternion<f64>) -> (f64, f64) {
        let down = q * Vector3::new(0.0, 0.0, -1.0);
        let swing = (-down.z).clamp(-1.0, 1.0).acos();
        let twist = 2.0 * q.k.atan2(q.w);
        let twist =
            (twist + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI;
        (swing, twist)
    }

    #[test]
    fn a_generated_trajectory_is_an_ordinary_file_inside_its_workspace() {
        let w = Workspace::default();
        for index in 0..40 {
            let g = generate(&w, "test", 7, index, 0).unwrap();
            let t = g.trajectory().unwrap();
            assert_eq!(t.name, format!("test-{index:02}"));
            let n = t.poses.len();
            assert!((6..=8).contains(&n), "{n} poses");
            assert!(t.has_elbow());
            // from rest, back to rest
            for p in [&t.poses[0], &t.poses[n - 1]] {
                assert!(p.alpha.shoulder.angle() < 1e-12);
                assert!((p.alpha.elbow_rad - w.rest_elbow_rad).abs() < 1e-12);
            }
            assert_eq!(t.poses[0].move_s, 0.0);
            for p in &t.poses[1..] {
                assert!(
                    (w.move_s.0..=w.move_s.1).contains(&p.move_s),
                    "{}",
                    p.move_s
                );
            }
            for p in &t.poses {
                assert!(
                    (w.hold_s.0..=w.hold_s.1).contains(&p.hold_s),
                    "{}",
                    p.hold_s
                );
                let (swing, twist) = swing_twist(&p.alpha.shoulder);
                // the file's angles are rounded to 0.1 mrad
                assert!(swing <= w.swing_max_rad + 2e-4, "swing {swing}");
                assert!(twist.abs() <= w.twist_max_rad + 2e-4, "twist {twist}");
                assert!(
                    (w.elbow_min_rad..=w.elbow_max_rad).contains(&p.alpha.elbow_rad),
                    "elbow {}",
                    p.alpha.elbow_rad
                );
            }
        }
    }

    #[test]
    fn the_same_seed_gives_the_same_file_and_another_draw_another() {
        let w = Workspace::default();
        let a = generate(&w, "f", 3, 5, 0).unwrap();
        assert_eq!(a, generate(&w, "f", 3, 5, 0).unwrap());
        assert_ne!(a.text, generate(&w, "f", 3, 5, 1).unwrap().text);
        assert_ne!(a.text, generate(&w, "f", 3, 6, 0).unwrap().text);
        assert_ne!(a.text, generate(&w, "f", 4, 5, 0).unwrap().text);
        // the text read back samples the same reference as the file it is
        let t = a.trajectory().unwrap();
        let again = Trajectory::from_toml_str(&a.text, "again.toml").unwrap();
        for k in 0..200 {
            let time = f64::from(k) * t.duration_s() / 199.0;
            let (x, y) = (t.sample(time), again.sample(time));
            assert_eq!(x.alpha.shoulder, y.alpha.shoulder);
            assert_eq!(x.q_ddot, y.q_ddot);
        }
    }
}
