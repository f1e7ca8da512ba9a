use super::*;
use nalgebra::{DMatrix, DVector, Unit};

fn robot(file: &str) -> Robot {
    let path = format!("{}/../../deploy/robots/{file}", env!("CARGO_MANIFEST_DIR"));
    Robot::from_file(path).expect("robot file")
}

fn frictionless_unactuated(mut r: Robot) -> Robot {
    r.muscles.clear();
    for f in [&mut r.shoulder_friction]
        .into_iter()
        .chain(r.elbow_friction.as_mut())
    {
        f.mu = 0.0;
        f.coulomb_nm = 0.0;
        f.viscous_nms_per_rad = 0.0;
    }
    // no end stops either (their damping dissipates and their springs store energy)
    r.shoulder.limit_damping_nms_per_rad = 0.0;
    r.shoulder.limit_stiffness_nm_per_rad = 0.0;
    if let Some(e) = r.elbow.as_mut() {
        e.limit_damping_nms_per_rad = 0.0;
        e.limit_stiffness_nm_per_rad = 0.0;
    }
    r
}

fn energy(p: &Plant) -> f64 {
    let s = Skeleton::new(p.robot());
    let t = p.true_state();
    s.kinetic_energy_j(&t.alpha, &t.q_dot) + s.potential_energy_j(&t.alpha)
}

/// The frictionless, unactuated arm keeps its energy over 10 s (the drift is reported; run
/// with --nocapture to see it).
#[test]
fn frictionless_unactuated_arm_conserves_energy() {
    for (file, substeps) in [
        ("anthrob.toml", None),
        ("anthrob.toml", Some(4)),
        ("anthrob-shoulder.toml", None),
    ] {
        let mut r = frictionless_unactuated(robot(file));
        let substeps = substeps.unwrap_or(r.substeps);
        r.substeps = substeps;
        let mut p = Plant::new(&r).unwrap();
        // start swung out, moving, inside the joint limits
        let start = Configuration {
            shoulder: UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vector3::new(1.0, 0.5, 0.0)),
                0.8,
            ),
            elbow_rad: 1.0,
        };
        p.set_configuration(start);
        p.state.q_dot = VecQ::new(
            1.0,
            -0.5,
            0.8,
            if p.skeleton.has_elbow() { 1.0 } else { 0.0 },
        );
        let e0 = energy(&p);
        let swing = {
            let s = Skeleton::new(&r);
            s.kinetic_energy_j(&start, &p.state.q_dot) + s.potential_energy_j(&start)
                - s.potential_energy_j(&Configuration::rest())
        };
        let mut worst: f64 = 0.0;
        let mut mean_first = 0.0;
        let mut mean_last = 0.0;
        let n = 10_000;
        for k in 0..n {
            p.step(&[]).unwrap();
            let de = energy(&p) - e0;
            worst = worst.max(de.abs());
            if k < 1000 {
                mean_first += de / 1000.0;
            }
            if k >= n - 1000 {
                mean_last += de / 1000.0;
            }
        }
        let drift = mean_last - mean_first;
        // the free arm (elbow without end stops) tumbles; the error must stay tiny all the same
        assert!(worst < 1e-3 * swing, "energy error {worst} J of {swing} J");
        assert!(drift.abs() < 1e-4 * swing, "energy drifts by {drift} J");
        eprintln!(
            "energy over 10 s ({file}, {substeps} sub-steps): E0 = {e0:.4} J, swing energy {swing:.4} J, \
             max |dE| = {worst:.2e} J ({:.3} % of the swing), drift of the mean {drift:.2e} J",
            100.0 * worst / swing
        );
    }
}

#[test]
fn quaternion_stays_on_the_unit_sphere() {
    let r = robot("anthrob.toml").true_plant();
    let mut p = Plant::new(&r).unwrap();
    let mut worst: f64 = 0.0;
    for k in 0..5000 {
        // a vigorous pattern of voltages that swings the arm about
        let cmds: Vec<Option<f64>> = (0..p.muscle_count())
            .map(|i| Some(12.0 * (f64::from(k) * 0.004 + i as f64).sin()))
            .collect();
        p.step(&cmds).unwrap();
        worst = worst.max((p.true_state().alpha.shoulder.quaternion().norm() - 1.0).abs());
    }
    assert!(worst < 1e-12, "quaternion norm error {worst}");
}

#[test]
fn same_inputs_and_seed_give_the_same_bytes() {
    let run = || {
        let mut p = Plant::new(&robot("anthrob.toml").true_plant()).unwrap();
        let mut bytes = Vec::new();
        for k in 0..3000u32 {
            let cmds: Vec<Option<f64>> = (0..p.muscle_count())
                .map(|i| Some(3.0 * (f64::from(k) * 0.01 + i as f64).cos()))
                .collect();
            let s = p.step(&cmds).unwrap();
            for m in s.muscles() {
                bytes.extend_from_slice(&m.spindle_rad.to_le_bytes());
                bytes.extend_from_slice(&m.force_n.to_le_bytes());
                bytes.extend_from_slice(&m.spindle_velocity_rad_s.to_le_bytes());
            }
            if let Some(f) = s.mocap {
                bytes.extend_from_slice(&f.shoulder.coords.x.to_le_bytes());
            }
            bytes.extend_from_slice(&p.true_state().q_dot[0].to_le_bytes());
        }
        bytes
    };
    let a = run();
    assert!(a.len() > 100_000);
    assert_eq!(a, run());
}

#[test]
fn driver_without_commands_leaves_the_motors_unpowered() {
    let mut p = Plant::new(&robot("anthrob.toml")).unwrap();
    for _ in 0..50 {
        let s = *p.step(&[]).unwrap();
        assert!(s.muscles().iter().all(|m| m.applied_voltage_v == 0.0));
    }
    // commands, then silence: the voltage is cut after the watchdog
    let watchdog = p.robot().driver.watchdog_cycles as usize;
    let on = vec![Some(6.0); p.muscle_count()];
    p.step(&on).unwrap();
    for k in 1..=watchdog + 2 {
        let s = *p.step(&[]).unwrap();
        let v = s.muscles()[0].applied_voltage_v;
        if k < watchdog {
            assert_eq!(v, 6.0, "held at cycle {k}");
        } else {
            assert_eq!(v, 0.0, "cut at cycle {k}");
        }
    }
}

/// Forces that hold a pose statically: the pretension plus the smallest correction that balances
/// gravity, -L^T f = tau_G (least squares on the true model).
fn holding_forces(p: &Plant, pretension: f64) -> Vec<f64> {
    let m = p.muscle_count();
    let dof = p.robot().dof();
    let alpha = p.true_state().alpha;
    let g = p.skeleton.dynamics(&alpha, &VecQ::zeros()).gravity;
    let mut kin = vec![MuscleKinematics::default(); m];
    p.geometry.evaluate(&alpha, &mut kin);
    let lt = DMatrix::from_fn(dof, m, |r, c| -kin[c].jacobian[r]);
    let f0 = DVector::from_element(m, pretension);
    let g = DVector::from_fn(dof, |r, _| g[r]);
    let residual = &lt * &f0 - g;
    let correction = lt.transpose() * (&lt * lt.transpose()).try_inverse().unwrap() * residual;
    (f0 - correction).iter().copied().collect()
}

/// Pretensions the muscles to forces that hold the current pose and returns the voltages
/// at which the motors hold those forces at standstill.
fn pretension_and_hold(p: &mut Plant, pretension_n: f64) -> (Vec<f64>, Vec<Option<f64>>) {
    let forces = holding_forces(p, pretension_n);
    assert!(forces.iter().all(|&f| f > 5.0), "{forces:?}");
    let spindles: Vec<f64> = (0..p.muscle_count())
        .map(|i| p.spindle_for_force(i, forces[i]))
        .collect();
    p.set_spindles(&spindles);
    let volts = forces
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mp = p.muscles[i].unwrap();
            Some(mp.spindle_radius_m * f / mp.motor.torque_per_volt)
        })
        .collect();
    (forces, volts)
}

/// With every muscle pretensioned and the motors holding still against the springs, the arm
/// hangs at rest under gravity: it stays where it is, and the forces stay what they were.
#[test]
fn arm_hangs_at_rest_under_gravity_with_pretensioned_muscles() {
    for file in ["anthrob.toml", "anthrob-shoulder.toml"] {
        let mut p = Plant::new(&robot(file).true_plant()).unwrap();
        let (forces, volts) = pretension_and_hold(&mut p, 15.0);
        let start = p.true_state().alpha;
        for _ in 0..3000 {
            p.step(&volts).unwrap();
        }
        let end = p.true_state();
        let moved = skeleton::joint_error(&end.alpha, &start).norm();
        assert!(moved < 1e-6, "{file}: the arm moved {moved} from rest");
        for (i, f) in forces.iter().enumerate() {
            assert!(
                (end.sensor_force_n[i] - f).abs() < 0.05,
                "muscle {i}: {} vs {f}",
                end.sensor_force_n[i]
            );
        }
    }
}

/// Nudged away from rest, the pretensioned arm does not run away: it settles within the nudge
/// (friction may hold it a little off rest, as it would hold a real arm).
#[test]
fn nudged_pretensioned_arm_settles() {
    for file in ["anthrob.toml", "anthrob-shoulder.toml"] {
        let mut p = Plant::new(&robot(file).true_plant()).unwrap();
        let (_, volts) = pretension_and_hold(&mut p, 15.0);
        let start = p.true_state().alpha;
        let nudge =
            UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0)), 0.1);
        let nudged = Configuration {
            shoulder: start.shoulder * nudge,
            elbow_rad: start.elbow_rad + 0.1,
        };
        p.set_configuration(nudged);
        let initial = skeleton::joint_error(&nudged, &start).norm();
        let mut worst: f64 = 0.0;
        for _ in 0..4000 {
            p.step(&volts).unwrap();
            worst = worst.max(skeleton::joint_error(&p.true_state().alpha, &start).norm());
        }
        let end = p.true_state();
        let off = skeleton::joint_error(&end.alpha, &start).norm();
        eprintln!(
            "{file}: nudged {initial:.3}, worst {worst:.3}, settled {off:.3} off rest, speed {:.1e}",
            end.q_dot.norm()
        );
        assert!(worst < 1.5 * initial, "{file}: ran away to {worst}");
        assert!(
            end.q_dot.norm() < 1e-3,
            "{file}: still moving at {}",
            end.q_dot.norm()
        );
    }
}

/// Without the motors holding, the spring pretension back-drives the spindles: the tension
/// relaxes and the arm settles hanging under gravity.
#[test]
fn unpowered_arm_relaxes_and_hangs() {
    let mut p = Plant::new(&robot("anthrob.toml").true_plant()).unwrap();
    for _ in 0..8000 {
        p.step(&[]).unwrap();
    }
    let s = p.true_state();
    assert!(s.q_dot.norm() < 1e-2, "{}", s.q_dot.norm());
    let swing = (s.alpha.shoulder * Vector3::new(0.0, 0.0, -1.0))
        .dot(&Vector3::new(0.0, 0.0, -1.0))
        .acos();
    assert!(
        swing < 0.1,
        "humerus hangs within 0.1 rad of vertical, got {swing}"
    );
}

/// A full-voltage step on one muscle: the force rises (the motor winds), the plant stays stable
/// at the spring stiffness, and the arm moves the way the muscle pulls.
#[test]
fn voltage_step_winds_the_muscle_and_moves_the_arm() {
    let r = robot("anthrob.toml").true_plant();
    let deltoid = r.muscle_index("middle_deltoid").unwrap();
    let mut p = Plant::new(&r).unwrap();
    let mut cmds = vec![Some(0.0); p.muscle_count()];
    cmds[deltoid] = Some(24.0);
    let f0 = p.true_state().sensor_force_n[deltoid];
    for _ in 0..200 {
        p.step(&cmds).unwrap();
    }
    let s = p.true_state();
    assert!(
        s.sensor_force_n[deltoid] > f0 + 20.0,
        "force {} from {f0}",
        s.sensor_force_n[deltoid]
    );
    // abduction is +x: the error from rest to the current pose has positive x
    let e = skeleton::joint_error(&Configuration::rest(), &s.alpha);
    assert!(e[0] > 0.01, "abducted by {e}");
}

#[test]
fn motion_capture_runs_at_its_rate_with_its_latency() {
    let r = robot("anthrob.toml");
    let mc = r.sensors.motion_capture;
    let mut p = Plant::new(&r).unwrap();
    let mut frames = Vec::new();
    for _ in 0..3000 {
        let s = *p.step(&[]).unwrap();
        if let Some(f) = s.mocap {
            frames.push((s.time_s, f.capture_time_s));
        }
    }
    let expected = 3.0 * mc.rate_hz;
    assert!(
        (frames.len() as f64 - expected).abs() <= 1.0,
        "{} frames",
        frames.len()
    );
    for (arrival, capture) in &frames {
        let age = arrival - capture;
        // arrival is read at the end of a 1 ms cycle: up to one cycle later than due
        assert!(
            age >= mc.latency_s - mc.latency_jitter_s - 1e-9,
            "age {age}"
        );
        assert!(
            age <= mc.latency_s + mc.latency_jitter_s + r.driver.cycle_s + 1e-9,
            "age {age}"
        );
    }
    let periods: Vec<f64> = frames.windows(2).map(|w| w[1].1 - w[0].1).collect();
    assert!(periods.iter().all(|d| (d - 1.0 / mc.rate_hz).abs() < 1e-9));
}

#[test]
fn sensor_noise_has_the_configured_spread() {
    let r = robot("anthrob.toml");
    let mut p = Plant::new(&r).unwrap();
    // hold the spindles still: with the motors off the springs relax slowly; measure the noise
    // as the spread of successive differences (the signal barely moves within 1 ms)
    let mut diffs = Vec::new();
    let mut prev = p.sensors().muscles()[0].force_n;
    for _ in 0..4000 {
        let f = p.step(&[]).unwrap().muscles()[0].force_n;
        diffs.push(f - prev);
        prev = f;
    }
    let var = diffs.iter().map(|d| d * d).sum::<f64>() / diffs.len() as f64;
    let std = (var / 2.0).sqrt();
    let configured = r.sensors.force.noise_std_n;
    assert!(
        (std - configured).abs() < 0.15 * configured,
        "force noise {std} vs {configured}"
    );
}

fn vigorous_trace(substeps: u32) -> Vec<(Configuration, [f64; MAX_MUSCLES])> {
    let mut r = robot("anthrob.toml").true_plant();
    r.substeps = substeps;
    let mut p = Plant::new(&r).unwrap();
    let mut trace = Vec::new();
    for k in 0..3000 {
        let cmds: Vec<Option<f64>> = (0..p.muscle_count())
            .map(|i| Some(0.5 + 1.5 * (f64::from(k) * 0.003 + i as f64).sin()))
            .collect();
        p.step(&cmds).unwrap();
        trace.push((p.true_state().alpha, p.true_state().sensor_force_n));
    }
    trace
}

/// Largest pose and force differences between two traces, and the peak force.
fn trace_difference(
    a: &[(Configuration, [f64; MAX_MUSCLES])],
    b: &[(Configuration, [f64; MAX_MUSCLES])],
) -> (f64, f64, f64) {
    let mut worst_angle: f64 = 0.0;
    let mut worst_force: f64 = 0.0;
    let mut peak_force: f64 = 0.0;
    for ((xa, fa), (xb, fb)) in a.iter().zip(b) {
        worst_angle = worst_angle.max(skeleton::joint_error(xa, xb).norm());
        for i in 0..11 {
            worst_force = worst_force.max((fa[i] - fb[i]).abs());
            peak_force = peak_force.max(fa[i]);
        }
    }
    (worst_angle, worst_force, peak_force)
}

/// One step per cycle (the robot files' setting) converges to the many-sub-step solution on a
/// vigorous co-contracted motion. The error is first order (the linearly implicit friction
/// steps; the routing friction dominates it) and small: a few milliradians over 3 s of motion
/// that stick-slip friction makes sensitive.
#[test]
fn substeps_converge() {
    let reference = vigorous_trace(16);
    let mut errors = Vec::new();
    for n in [1u32, 2, 4] {
        let (angle, force, peak) = trace_difference(&vigorous_trace(n), &reference);
        eprintln!(
            "{n} vs 16 sub-steps over 3 s: max |dq| {angle:.2e}, max force difference {force:.2e} N (peak force {peak:.0} N)"
        );
        assert!(
            peak > 50.0,
            "the motion should load the springs: peak {peak} N"
        );
        errors.push((angle, force));
    }
    assert!(
        errors[0].0 < 1e-2 && errors[0].1 < 1.0,
        "one step per cycle: {:?}",
        errors[0]
    );
    for w in errors.windows(2) {
        assert!(
            w[1].0 < 0.7 * w[0].0 && w[1].1 < 0.7 * w[0].1,
            "not converging: {errors:?}"
        );
    }
}
