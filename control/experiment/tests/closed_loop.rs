//! Closed-loop behaviour on the simulated robot with the exact muscle geometry as the
//! controllers' Jacobian (the learned model is tested separately): isolates the control laws.

use controllers::{ControllerKind, Gains, MuscleJacobian};
use experiment::{Setup, run_cycles};
use muscle_geometry::{MuscleGeometry, MuscleKinematics};
use robot_description::{MAX_MUSCLES, Robot};
use skeleton::{Configuration, VecQ};
use trajectory::Trajectory;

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

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

fn env(name: &str) -> Option<f64> {
    std::env::var(name).ok().and_then(|v| v.parse().ok())
}

fn setup(file: &str) -> Setup {
    let description = Robot::from_file(root(&format!("deploy/robots/{file}"))).unwrap();
    let mut gains = Gains::from_file(root("deploy/gains/paper.toml")).unwrap();
    if let Some(v) = env("KD") {
        gains.dsc.kd_per_s = v;
        gains.dsc.adaptive_kd_per_s = v;
    }
    if let Some(v) = env("L1") {
        gains.dsc.lambda1_per_s = v;
    }
    if let Some(v) = env("L2") {
        gains.dsc.lambda2_per_s = v;
    }
    if let Some(v) = env("L3") {
        gains.dsc.lambda3_per_s = v;
    }
    if let Some(v) = env("GJ") {
        gains.adaptation.joint_gamma = v;
    }
    if let Some(v) = env("GM") {
        gains.adaptation.muscle_gamma = v;
    }
    if let Some(v) = env("MU1") {
        gains.dsc.mu1_s = v;
    }
    if let Some(v) = env("P") {
        gains.cfc.p_per_s2 = v;
    }
    if let Some(v) = env("D") {
        gains.cfc.d_per_s = v;
    }
    if let Some(v) = env("FW") {
        gains.cfc.force_bandwidth_rad_s = v;
    }
    Setup {
        plant: description.true_plant(),
        description,
        gains,
        trajectory: Trajectory::from_file(root("deploy/trajectories/paper.toml")).unwrap(),
    }
}

#[test]
#[ignore = "exploration: prints the comparison with the exact Jacobian; run with --ignored --nocapture"]
fn explore() {
    let files: Vec<String> = std::env::var("FILES")
        .map(|f| f.split(',').map(String::from).collect())
        .unwrap_or(vec!["anthrob-shoulder.toml".into(), "anthrob.toml".into()]);
    let kinds: Vec<ControllerKind> =
        std::env::var("KINDS").map_or(ControllerKind::ALL.to_vec(), |k| {
            k.split(',')
                .map(|x| ControllerKind::from_name(x).unwrap())
                .collect()
        });
    for file in &files {
        let s = setup(file);
        for &kind in &kinds {
            let geometry = MuscleGeometry::new(&s.description).unwrap();
            let t = std::time::Instant::now();
            let results =
                run_cycles(&s, kind, 2, || Box::new(Exact(geometry.clone())), |_, _| {}).unwrap();
            for r in results {
                println!(
                    "{file} {:8} cycle {} mean {:.4} max {:.4} ss {:?} stable {} {:?} qp {:?} maxf {:.0} ({:.1}s)",
                    kind.name(),
                    r.cycle,
                    r.mean_error_rad,
                    r.max_error_rad,
                    r.steady_state_error_rad
                        .iter()
                        .map(|x| format!("{x:.4}"))
                        .collect::<Vec<_>>(),
                    r.stable,
                    r.reason,
                    r.qp,
                    r.max_force_n,
                    t.elapsed().as_secs_f64()
                );
            }
        }
    }
}

#[test]
#[ignore = "exploration"]
fn debug_dsc() {
    use controllers::*;
    use plant::Plant;
    let s = setup("anthrob-shoulder.toml");
    let desc = &s.description;
    let m = desc.muscle_count();
    let g = s.gains;
    let mut plant = Plant::new(&s.plant).unwrap();
    let mut obs = Observer::new(&g.observer, false);
    let geometry = MuscleGeometry::new(desc).unwrap();
    let kind = std::env::var("KIND").map_or(ControllerKind::Dsc, |k| {
        ControllerKind::from_name(&k).unwrap()
    });
    let mut high = HighLevel::with_jacobian(kind, desc, Box::new(Exact(geometry)), &g).unwrap();
    let lk = if kind == ControllerKind::Cfc {
        LowLevelKind::Cfc
    } else {
        LowLevelKind::Dsc
    };
    let mut low: Vec<MuscleController> = (0..m)
        .map(|i| MuscleController::new(lk, desc, i, &g))
        .collect();
    let mut active = [MuscleReference::default(); 16];
    let mut pending = [MuscleReference::default(); 16];
    let mut cmd = vec![None; m];
    for k in 0..3000u64 {
        let t = k as f64 * 1e-3;
        let sens = *plant.sensors();
        let r = s.trajectory.sample(t).restricted(false);
        let est = *obs.step(
            &ObserverInput {
                mocap: sens.mocap.map(|f| (f.shoulder, f.capture_time_s)),
                elbow_rad: None,
                gamma0: r.q_ddot,
            },
            t,
            1e-3,
        );
        for i in 0..m {
            cmd[i] = Some(low[i].step(
                &MuscleInput {
                    force_n: sens.muscles[i].force_n,
                    spindle_velocity_rad_s: sens.muscles[i].spindle_velocity_rad_s,
                },
                &active[i],
                1e-3,
            ));
        }
        let mut rep = None;
        if k % 5 == 0 && est.valid {
            rep = Some(high.step(&est, &r, 5e-3, &mut pending[..m]));
        }
        plant.step(&cmd).unwrap();
        if k % 5 == 0 && est.valid {
            active = pending;
        }
        if k % 100 == 0 {
            let tr = plant.true_state();
            println!(
                "t {t:.1} err {:.4} est_err {:.4} qdot_hat {:.3?} qp {:?}",
                skeleton::joint_error(&tr.alpha, &r.alpha).norm(),
                skeleton::joint_error(&est.alpha, &tr.alpha).norm(),
                est.q_dot.as_slice(),
                rep.map(|x| x.qp)
            );
            println!(
                "   ref f {:.1?}",
                active[..m].iter().map(|a| a.force_n).collect::<Vec<_>>()
            );
            println!(
                "   meas f {:.1?}",
                sens.muscles[..m]
                    .iter()
                    .map(|a| a.force_n)
                    .collect::<Vec<_>>()
            );
            println!(
                "   volts {:.2?}",
                cmd.iter().map(|c| c.unwrap()).collect::<Vec<_>>()
            );
        }
    }
}
