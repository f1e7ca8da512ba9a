//! One high-level step (with the QP and the learned Jacobian) and one low-level muscle step:
//! criterion's means, then per-call distributions against a baseline measured in the same process.
//! Targets (BENCHMARKS.md): p99 at most 100 us and 2 us.

use std::hint::black_box;

use bench_stats::measure;
use controllers::{
    ControllerKind, Estimate, Gains, HighLevel, LowLevelKind, MuscleController, MuscleInput,
    MuscleReference,
};
use criterion::{Criterion, criterion_group, criterion_main};
use muscle_model::MuscleModel;
use nalgebra::{Unit, UnitQuaternion, Vector3};
use robot_description::{MAX_MUSCLES, Robot};
use skeleton::{Configuration, VecQ};
use trajectory::Trajectory;

fn root(p: &str) -> String {
    format!("{}/../../{p}", env!("CARGO_MANIFEST_DIR"))
}

/// Criterion's means of the same steps.
fn criterion_steps(c: &mut Criterion) {
    let robot = Robot::from_file(root("deploy/robots/anthrob.toml")).expect("robot");
    let gains = Gains::from_file(root("deploy/gains/paper.toml")).expect("gains");
    let model =
        MuscleModel::load(root("deploy/models/anthrob.json")).expect("model (anthrob learn)");
    let traj = Trajectory::from_file(root("deploy/trajectories/paper.toml")).expect("trajectory");
    let m = robot.muscle_count();
    let mut high =
        HighLevel::new(ControllerKind::AdJfmf, &robot, model, &gains).expect("high level");
    let mut out = [MuscleReference::default(); MAX_MUSCLES];
    let mut k = 0u32;
    c.bench_function("high_level_ad_jfmf", |b| {
        b.iter(|| {
            k += 1;
            let r = traj.sample(f64::from(k % 3000) * 5e-3);
            let est = Estimate {
                alpha: r.alpha,
                q_dot: r.q_dot,
                valid: true,
                frame_age_s: 0.0,
            };
            black_box(high.step(&est, &r, 5e-3, &mut out[..m]));
        });
    });
    let mut low = MuscleController::new(LowLevelKind::Dsc, &robot, 0, &gains);
    let r = MuscleReference {
        force_n: 20.0,
        lr_m_s: 0.001,
        length_rate_m_s: 0.01,
        valid: true,
    };
    c.bench_function("low_level_dsc_muscle", |b| {
        b.iter(|| {
            black_box(low.step(
                black_box(&MuscleInput {
                    force_n: 19.5,
                    spindle_velocity_rad_s: 0.1,
                }),
                &r,
                1e-3,
            ))
        });
    });
    distributions();
}

criterion_group!(benches, criterion_steps);
criterion_main!(benches);

/// The per-call distributions, after criterion.
fn distributions() {
    let robot = Robot::from_file(root("deploy/robots/anthrob.toml")).expect("robot");
    let gains = Gains::from_file(root("deploy/gains/paper.toml")).expect("gains");
    let model =
        MuscleModel::load(root("deploy/models/anthrob.json")).expect("model (anthrob learn)");
    let traj = Trajectory::from_file(root("deploy/trajectories/paper.toml")).expect("trajectory");
    let m = robot.muscle_count();
    println!("per-call distribution, full arm ({m} muscles), 20000 calls after 2000 warm-up:");
    // baseline: one evaluation of the learned Jacobian
    let base = {
        let mut out = [VecQ::zeros(); MAX_MUSCLES];
        let alpha = Configuration {
            shoulder: UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 0.5),
            elbow_rad: 1.0,
        };
        let mut f = || model.jacobian(black_box(&alpha), &mut out[..m]);
        measure(2000, &mut f);
        measure(20_000, f)
    };
    println!("{}", base.line("baseline: learned Jacobian"));
    for kind in [
        ControllerKind::Cfc,
        ControllerKind::Dsc,
        ControllerKind::AdJfmf,
    ] {
        let mut high = HighLevel::new(kind, &robot, model.clone(), &gains).expect("high level");
        let mut out = [MuscleReference::default(); MAX_MUSCLES];
        let mut k = 0u32;
        let mut f = || {
            k += 1;
            let t = f64::from(k % 3000) * 5e-3;
            let r = traj.sample(t);
            // an estimate a little off the reference, as in closed loop
            let wobble = UnitQuaternion::from_axis_angle(
                &Unit::new_normalize(Vector3::new(1.0, 0.3, 0.2)),
                0.02 * (f64::from(k) * 0.1).sin(),
            );
            let est = Estimate {
                alpha: Configuration {
                    shoulder: r.alpha.shoulder * wobble,
                    elbow_rad: r.alpha.elbow_rad + 0.01,
                },
                q_dot: r.q_dot,
                valid: true,
                frame_age_s: 0.0,
            };
            black_box(high.step(&est, &r, 5e-3, &mut out[..m]));
        };
        measure(2000, &mut f);
        let d = measure(20_000, f);
        let name = format!("high level {}", kind.name());
        println!("{}", d.line(&name));
        println!("{}", d.ratio_line(&name, &base));
        let mut iters = [0u32; 51];
        for k in 0..3000u32 {
            let r = traj.sample(f64::from(k) * 5e-3);
            let est = Estimate {
                alpha: r.alpha,
                q_dot: r.q_dot,
                valid: true,
                frame_age_s: 0.0,
            };
            high.step(&est, &r, 5e-3, &mut out[..m]);
            iters[high.qp_iterations().min(50) as usize] += 1;
        }
        let hist: Vec<String> = iters
            .iter()
            .enumerate()
            .filter(|(_, c)| **c > 0)
            .map(|(i, c)| format!("{i}:{c}"))
            .collect();
        println!(
            "{name:<32} QP iterations over the trajectory (iterations:count): {}",
            hist.join(" ")
        );
    }
    let mut low = MuscleController::new(LowLevelKind::Dsc, &robot, 0, &gains);
    let r = MuscleReference {
        force_n: 20.0,
        lr_m_s: 0.001,
        length_rate_m_s: 0.01,
        valid: true,
    };
    let mut k = 0u32;
    let mut f = || {
        k += 1;
        let input = MuscleInput {
            force_n: 19.0 + (f64::from(k) * 0.01).sin(),
            spindle_velocity_rad_s: 0.1,
        };
        black_box(low.step(black_box(&input), &r, 1e-3));
    };
    measure(2000, &mut f);
    let d = measure(200_000, f);
    println!("{}", d.line("low level dsc (one muscle)"));
    println!("{}", d.ratio_line("low level dsc (one muscle)", &base));
}
