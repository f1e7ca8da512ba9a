use super::*;
use muscle_geometry::{MuscleGeometry, MuscleKinematics};
use nalgebra::{UnitQuaternion, Vector3};
use plant::Plant;

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

fn robot(file: &str) -> Robot {
    Robot::from_file(root(&format!("deploy/robots/{file}"))).unwrap()
}

fn gains() -> Gains {
    Gains::from_file(root("deploy/gains/paper.toml")).unwrap()
}

#[derive(Debug)]
struct Exact(MuscleGeometry);

impl MuscleJacobian for Exact {
    fn jacobian(&self, alpha: &Configuration, out: &mut [VecQ]) {
        let mut k = [MuscleKinematics::default(); MAX_MUSCLES];
        let m = out.len();
        self.0.evaluate(alpha, &mut k[..m]);
        for (o, k) in out.iter_mut().zip(&k[..m]) {
            *o = k.jacobian;
        }
    }
}

/// An RBF compensator learns a known friction curve on a one-joint plant: the tracking error
/// falls several times against the same loop without it, and the network's output matches the
/// friction at the speeds it visited.
#[test]
fn rbf_learns_a_known_friction_curve() {
    let friction = |v: f64| 0.3 * (v / 0.05).tanh() + 0.1 * v;
    let run = |adapt: bool| {
        let inertia = 0.05;
        let (lambda, kd) = (8.0, 20.0);
        let mut net = rbf::Rbf::new(1, 9, -2.0, 2.0, 0.6);
        let (mut x, mut v) = (0.0f64, 0.0f64);
        let dt = 1e-3;
        let mut late_error = 0.0;
        for k in 0..120_000 {
            let t = f64::from(k) * dt;
            let (xd, vd, ad) = (t.sin(), t.cos(), -t.sin());
            let e = xd - x;
            let r = v - vd - lambda * e;
            let comp = if adapt { net.evaluate(&[v / 0.5]) } else { 0.0 };
            let u = inertia * (ad + lambda * (vd - v) - kd * r) + comp;
            if adapt {
                net.adapt(r, 20.0, 1e-4, dt);
            }
            let a = (u - friction(v)) / inertia;
            v += a * dt;
            x += v * dt;
            if k >= 100_000 {
                late_error += e.abs() / 20_000.0;
            }
        }
        (late_error, net)
    };
    let (without, _) = run(false);
    let (with, mut net) = run(true);
    assert!(with < without / 5.0, "error with {with}, without {without}");
    // the smooth basis cannot follow the friction's sharp reversal at zero speed, so compare
    // away from it, at speeds the trajectory visits often
    for v in [-0.9, -0.6, 0.6, 0.9] {
        let learned = net.evaluate(&[v / 0.5]);
        assert!(
            (learned - friction(v)).abs() < 0.4 * friction(v).abs(),
            "at {v} rad/s: {learned} vs {}",
            friction(v)
        );
    }
    for v in [-0.3, 0.3] {
        assert!(
            net.evaluate(&[v / 0.5]) * friction(v) > 0.0,
            "sign at {v} rad/s"
        );
    }
}

/// Runs the observer for `steps` 1 ms steps along the paper trajectory, with 60 Hz camera
/// frames 4.3 ms late (those exposed when `exposed` says no are lost), the true elbow and the
/// true acceleration; `check` sees every step's time, estimate and reference.
fn observe_paper_trajectory(
    steps: u32,
    exposed: impl Fn(f64) -> bool,
    mut check: impl FnMut(f64, &Estimate, &trajectory::Reference),
) {
    let traj = trajectory::Trajectory::from_file(root("deploy/trajectories/paper.toml")).unwrap();
    let mut obs = Observer::new(&gains().observer, true);
    let dt = 1e-3;
    let mut next_frame = 0.0;
    let mut pending: Vec<f64> = Vec::new();
    for k in 0..steps {
        let t = f64::from(k) * dt;
        while next_frame <= t {
            if exposed(next_frame) {
                pending.push(next_frame);
            }
            next_frame += 1.0 / 60.0;
        }
        let due = pending.iter().position(|tc| tc + 4.3e-3 <= t);
        let mocap = due.map(|i| {
            let tc = pending.remove(i);
            (traj.sample(tc).alpha.shoulder, tc)
        });
        let r = traj.sample(t);
        let est = *obs.step(
            &ObserverInput {
                mocap,
                elbow_rad: Some(r.alpha.elbow_rad),
                gamma0: r.q_ddot,
            },
            t,
            dt,
        );
        check(t, &est, &r);
    }
}

/// The observer converges on a known trajectory from 60 Hz, 4.3 ms late frames.
#[test]
fn observer_converges_on_a_known_trajectory() {
    let mut worst_late: (f64, f64) = (0.0, 0.0);
    observe_paper_trajectory(
        15_000,
        |_| true,
        |t, est, r| {
            if t > 1.0 {
                let pose = joint_error(&est.alpha, &r.alpha).norm();
                let vel = (est.q_dot - r.q_dot).norm();
                worst_late = (worst_late.0.max(pose), worst_late.1.max(vel));
            }
        },
    );
    assert!(worst_late.0 < 2e-3, "pose error {}", worst_late.0);
    assert!(worst_late.1 < 5e-2, "velocity error {}", worst_late.1);
}

/// Through a 300 ms camera dropout the estimate follows the nominal motion from the last frame:
/// with the true acceleration as gamma_0, it stays within a few milliradians of the pose (it
/// swung by tens of milliradians when the last frame was carried forward in one jump with the
/// velocity of the moment), and it is back on the pose soon after the frames return.
#[test]
fn observer_rides_a_camera_dropout_on_the_nominal_motion() {
    let (out_from, out_to) = (6.0, 6.3);
    let (mut during, mut after) = (0.0_f64, 0.0_f64);
    observe_paper_trajectory(
        9_000,
        |tc| !(out_from..out_to).contains(&tc),
        |t, est, r| {
            let pose = joint_error(&est.alpha, &r.alpha).norm();
            if (out_from..out_to + 0.02).contains(&t) {
                during = during.max(pose);
                assert!(est.frame_age_s < 0.33, "the age counts from the last frame");
            } else if t > out_to + 0.2 {
                after = after.max(pose);
            }
        },
    );
    assert!(during < 5e-3, "pose error during the dropout {during}");
    assert!(after < 2e-3, "pose error after the dropout {after}");
}

#[test]
fn observer_rejects_bad_frames_and_waits_for_the_first() {
    let mut obs = Observer::new(&gains().observer, false);
    let none = ObserverInput::default();
    assert!(!obs.step(&none, 0.0, 1e-3).valid);
    let nan = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0.0, 0.0, 0.0));
    assert!(
        !obs.step(
            &ObserverInput {
                mocap: Some((nan, 0.0)),
                ..none
            },
            0.001,
            1e-3
        )
        .valid
    );
    let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.3);
    assert!(
        obs.step(
            &ObserverInput {
                mocap: Some((q, 0.001)),
                ..none
            },
            0.002,
            1e-3
        )
        .valid
    );
    // a frame from the future, and one older than the last, are refused
    obs.step(
        &ObserverInput {
            mocap: Some((q, 5.0)),
            ..none
        },
        0.003,
        1e-3,
    );
    obs.step(
        &ObserverInput {
            mocap: Some((q, 0.0005)),
            ..none
        },
        0.004,
        1e-3,
    );
    assert_eq!(obs.rejected_frames(), 3);
}

/// An ideal plant (the nominal robot: no friction, no sensor noise) under DSC with the exact
/// state and the exact muscle geometry: after the last move the error decays to nothing. The
/// trajectory's last pose is held for 10 s more: the humeral twist, with 1/50 of the swing
/// axes' inertia and the inertia-weighted gains, converges at about 1/s, the swing axes at the
/// rate of Lambda_1.
#[test]
fn dsc_on_an_ideal_plant_tracks_to_numerical_precision() {
    let mut desc = robot("anthrob-shoulder.toml");
    desc.shoulder_friction.mu = 0.0;
    desc.shoulder_friction.coulomb_nm = 0.0;
    desc.shoulder_friction.viscous_nms_per_rad = 0.0;
    desc.routing_friction.coefficient = 0.0;
    for m in &mut desc.muscles {
        m.motor.coulomb_nm = 0.0;
    }
    desc.sensors.force.noise_std_n = 0.0;
    desc.sensors.force.resolution_n = 0.0;
    desc.sensors.encoder.velocity_noise_rad_s = 0.0;
    let g = gains();
    let traj = trajectory::Trajectory::from_file(root("deploy/trajectories/paper.toml")).unwrap();
    let mut plant = Plant::new(&desc).unwrap();
    let mut high = HighLevel::with_jacobian(
        ControllerKind::Dsc,
        &desc,
        Box::new(Exact(MuscleGeometry::new(&desc).unwrap())),
        &g,
    )
    .unwrap();
    let m = desc.muscle_count();
    let mut low: Vec<MuscleController> = (0..m)
        .map(|i| MuscleController::new(LowLevelKind::Dsc, &desc, i, &g))
        .collect();
    let mut active = [MuscleReference::default(); MAX_MUSCLES];
    let mut pending = [MuscleReference::default(); MAX_MUSCLES];
    let mut cmds = vec![None; m];
    let mut mean = 0.0;
    let n = 25_000;
    let mut final_error = 0.0;
    for k in 0..n {
        let t = f64::from(k) * 1e-3;
        let s = *plant.sensors();
        let truth = *plant.true_state();
        let r = traj.sample(t).restricted(false);
        let e = joint_error(&truth.alpha, &r.alpha).norm();
        mean += e / f64::from(n);
        final_error = e;
        for i in 0..m {
            let input = MuscleInput {
                force_n: s.muscles[i].force_n,
                spindle_velocity_rad_s: s.muscles[i].spindle_velocity_rad_s,
            };
            cmds[i] = Some(low[i].step(&input, &active[i], 1e-3));
        }
        if k % 5 == 0 {
            let est = Estimate {
                alpha: truth.alpha,
                q_dot: truth.q_dot,
                valid: true,
                frame_age_s: 0.0,
            };
            high.step(&est, &r, 5e-3, &mut pending[..m]);
        }
        plant.step(&cmds).unwrap();
        if k % 5 == 0 {
            active = pending;
        }
    }
    assert!(mean < 0.01, "mean error {mean}");
    assert!(mean > 0.0, "the arm must have moved");
    assert!(
        final_error < 1e-5,
        "error at the end of the last hold {final_error}"
    );
}

/// The full arm held by hand at its start pose, every muscle on the law of `kind` with a
/// constant force reference (`force_n(i)`) for `cycles` steps; `each(k, forces)` sees the true
/// forces after step `k`.
fn on_a_held_arm(
    kind: LowLevelKind,
    cycles: usize,
    force_n: impl Fn(&Robot, usize) -> f64,
    mut each: impl FnMut(usize, &[f64; MAX_MUSCLES]),
) {
    let desc = robot("anthrob.toml");
    let g = gains();
    let mut plant = Plant::new(&desc.true_plant()).unwrap();
    let m = desc.muscle_count();
    let mut low: Vec<MuscleController> = (0..m)
        .map(|i| MuscleController::new(kind, &desc, i, &g))
        .collect();
    let references: Vec<MuscleReference> = (0..m)
        .map(|i| MuscleReference {
            force_n: force_n(&desc, i),
            lr_m_s: 0.0,
            length_rate_m_s: 0.0,
            valid: true,
        })
        .collect();
    let hold = *plant.true_state();
    let mut cmds = vec![None; m];
    for k in 0..cycles {
        let s = *plant.sensors();
        for i in 0..m {
            let input = MuscleInput {
                force_n: s.muscles[i].force_n,
                spindle_velocity_rad_s: s.muscles[i].spindle_velocity_rad_s,
            };
            cmds[i] = Some(low[i].step(&input, &references[i], 1e-3));
        }
        plant.step_guided(&cmds, hold.alpha, VecQ::zeros()).unwrap();
        each(k, &plant.true_state().sensor_force_n);
    }
}

/// Each low-level law brings a muscle's force to a step in its reference on a held arm.
#[test]
fn low_level_controllers_track_a_force_step() {
    let m = robot("anthrob.toml").muscle_count();
    for kind in [LowLevelKind::Dsc, LowLevelKind::Cfc] {
        let mut at_half_second = [0.0; MAX_MUSCLES];
        let mut last = [0.0; MAX_MUSCLES];
        on_a_held_arm(
            kind,
            1000,
            |_, _| 40.0,
            |k, f| {
                if k == 500 {
                    at_half_second = *f;
                }
                last = *f;
            },
        );
        for i in 0..m {
            assert!(
                (at_half_second[i] - 40.0).abs() < 2.0,
                "{kind:?} muscle {i}: {} N after 0.5 s",
                at_half_second[i]
            );
            assert!((last[i] - 40.0).abs() < 0.5, "{kind:?} muscle {i}");
        }
    }
}

#[test]
fn non_finite_inputs_give_zero_volts() {
    let desc = robot("anthrob.toml");
    let mut c = MuscleController::new(LowLevelKind::Dsc, &desc, 0, &gains());
    let r = MuscleReference {
        force_n: 10.0,
        lr_m_s: 0.0,
        length_rate_m_s: 0.0,
        valid: true,
    };
    assert_eq!(
        c.step(
            &MuscleInput {
                force_n: f64::NAN,
                spindle_velocity_rad_s: 0.0
            },
            &r,
            1e-3
        ),
        0.0
    );
    let v = c.step(
        &MuscleInput {
            force_n: 10.0,
            spindle_velocity_rad_s: 0.0,
        },
        &MuscleReference {
            force_n: f64::INFINITY,
            ..r
        },
        1e-3,
    );
    assert!(v.is_finite());
}

#[test]
fn gains_files_are_checked() {
    let good = std::fs::read_to_string(root("deploy/gains/paper.toml")).unwrap();
    let e = Gains::from_toml_str(
        &good.replace("lambda1_per_s = 8.0", "lambda1_per_s = -8.0"),
        "g.toml",
    )
    .unwrap_err();
    assert_eq!(e.field(), Some("dsc.lambda1_per_s"));
    let e = Gains::from_toml_str(
        &good.replace("epsilon_s = 0.02", "epsilon_s = nan"),
        "g.toml",
    )
    .unwrap_err();
    assert_eq!(e.field(), Some("observer.epsilon_s"));
    let e = Gains::from_toml_str(&good.replace("[safety]", "[safty]"), "g.toml").unwrap_err();
    assert!(e.to_string().contains("safty"), "{e}");
    // learning the muscle lengths online: off without the section, its defaults with it
    assert!(
        Gains::from_toml_str(&good, "g.toml")
            .unwrap()
            .online_learning
            .is_none()
    );
    let on = Gains::from_toml_str(&format!("{good}\n[online_learning]\n"), "g.toml").unwrap();
    assert_eq!(
        on.online_learning,
        Some(muscle_model::online::OnlineSettings::default())
    );
    // the shipped file's commented-out section is the defaults
    let uncommented: String = good
        .lines()
        .skip_while(|l| !l.starts_with("# [online_learning]"))
        .map(|l| l.trim_start_matches("# "))
        .collect::<Vec<_>>()
        .join("\n");
    assert!(uncommented.contains("rehearsal_poses"), "{uncommented}");
    let documented = Gains::from_toml_str(&format!("{good}\n{uncommented}\n"), "g.toml").unwrap();
    assert_eq!(documented.online_learning, on.online_learning);
    let e = Gains::from_toml_str(
        &format!("{good}\n[online_learning]\nrate = 2.0\n"),
        "g.toml",
    )
    .unwrap_err();
    assert_eq!(e.field(), Some("online_learning.rate"));
    assert!(e.to_string().contains("0 to 1"), "{e}");
    let e = Gains::from_toml_str(&format!("{good}\n[online_learning]\nrat = 0.1\n"), "g.toml")
        .unwrap_err();
    assert!(e.to_string().contains("rat"), "{e}");
    assert!(ControllerKind::from_name("pid").is_err());
    assert_eq!(
        ControllerKind::from_name("ad-jfmf").unwrap(),
        ControllerKind::AdJfmf
    );
}

#[test]
fn a_force_step_to_the_bound_does_not_carry_the_force_past_it() {
    let desc = robot("anthrob.toml");
    let m = desc.muscle_count();
    for kind in [LowLevelKind::Dsc, LowLevelKind::Cfc] {
        let mut worst = [0.0f64; MAX_MUSCLES];
        // the reference at the bound at once (a resume from a sagged arm asks that)
        on_a_held_arm(
            kind,
            1500,
            |d, i| d.muscles[i].force_max_n,
            |_, f| {
                for (w, f) in worst.iter_mut().zip(&f[..m]) {
                    *w = w.max(*f);
                }
            },
        );
        for i in 0..m {
            // without the ceiling: 125 N (DSC), 124 N (CFC)
            let max = desc.muscles[i].force_max_n;
            assert!(
                worst[i] <= max + 1.5,
                "{kind:?} muscle {i}: {:.1} N against its bound of {max} N",
                worst[i]
            );
            assert!(worst[i] >= max - 1.0, "{kind:?} muscle {i} reaches it");
        }
    }
}
