//! The learned model's muscle Jacobian, by difference quotient (the paper's, step 1e-3) and by
//! the network's exact derivative, against the robot file's analytic one (the muscle
//! geometry's `dl/dq`) over the workspace the model was learned over: RMSE and worst per
//! joint group, and the time of one evaluation of each.
//!
//! `cargo run --release -p muscle-model --example jacobian_accuracy [ROBOT] [MODEL]`

use std::time::Instant;

use muscle_geometry::{MuscleGeometry, MuscleKinematics};
use muscle_model::MuscleModel;
use nalgebra::{Unit, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use robot_description::Robot;
use skeleton::{Configuration, VecQ};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let robot_path = args
        .first()
        .map_or("deploy/robots/anthrob.toml", String::as_str);
    let model_path = args
        .get(1)
        .map_or("deploy/models/anthrob.json", String::as_str);
    let robot = Robot::from_file(robot_path)?;
    let model = MuscleModel::load(model_path)?;
    let geometry = MuscleGeometry::new(&robot)?;
    let m = robot.muscle_count();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(19);
    // the sweep's range: swing up to 1 rad in any direction, twist within ±0.5 rad, elbow
    // 0.2 to 2.2 rad
    let poses: Vec<Configuration> = (0..5000)
        .map(|_| {
            let dir: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let swing: f64 = rng.random_range(0.0..1.0);
            let twist: f64 = rng.random_range(-0.5..0.5);
            Configuration {
                shoulder: UnitQuaternion::from_axis_angle(
                    &Unit::new_normalize(Vector3::new(dir.cos(), dir.sin(), 0.0)),
                    swing,
                ) * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), twist),
                elbow_rad: rng.random_range(0.2..2.2),
            }
        })
        .collect();
    let mut truth = vec![MuscleKinematics::default(); m];
    let (mut quotient, mut exact) = (vec![VecQ::zeros(); m], vec![VecQ::zeros(); m]);
    // per group: sums of squares and worst, of both methods; and the scale
    let groups = &model.groups;
    let mut sq = vec![[0.0f64; 2]; groups.len()];
    let mut worst = vec![[0.0f64; 2]; groups.len()];
    let mut count = vec![0usize; groups.len()];
    let mut scale = vec![0.0f64; groups.len()];
    for alpha in &poses {
        geometry.evaluate(alpha, &mut truth);
        model.jacobian(alpha, &mut quotient);
        model.jacobian_exact(alpha, &mut exact);
        for (gi, g) in groups.iter().enumerate() {
            for &i in &g.muscles {
                let t = truth[i].jacobian;
                for (w, l) in [quotient[i], exact[i]].iter().enumerate() {
                    let e = (l - t).norm();
                    sq[gi][w] += e * e;
                    worst[gi][w] = worst[gi][w].max(e);
                }
                scale[gi] = scale[gi].max(t.norm());
                count[gi] += 1;
            }
        }
    }
    println!(
        "{} poses of {}'s workspace; error |L_learned - L_geometry| per muscle row, m per rad",
        poses.len(),
        robot.name
    );
    println!("| group | largest row | difference quotient RMSE | worst | exact RMSE | worst |");
    println!("|---|---|---|---|---|---|");
    for (gi, g) in groups.iter().enumerate() {
        let n = count[gi].max(1) as f64;
        println!(
            "| {} | {:.2e} | {:.3e} | {:.3e} | {:.3e} | {:.3e} |",
            g.name,
            scale[gi],
            (sq[gi][0] / n).sqrt(),
            worst[gi][0],
            (sq[gi][1] / n).sqrt(),
            worst[gi][1]
        );
    }
    // the time of one evaluation of each, interleaved
    let (mut t_quotient, mut t_exact) = (Vec::new(), Vec::new());
    for alpha in poses.iter().cycle().take(20_000) {
        let t = Instant::now();
        model.jacobian(alpha, &mut quotient);
        t_quotient.push(t.elapsed().as_nanos());
        let t = Instant::now();
        model.jacobian_exact(alpha, &mut exact);
        t_exact.push(t.elapsed().as_nanos());
    }
    t_quotient.sort_unstable();
    t_exact.sort_unstable();
    let q = |v: &[u128], p: f64| v[((v.len() - 1) as f64 * p).round() as usize] as f64 / 1e3;
    for (name, v) in [("difference quotient", &t_quotient), ("exact", &t_exact)] {
        println!(
            "{name:<20} p50 {:.2} us  p99 {:.2} us  p99.9 {:.2} us  max {:.2} us  ({:.2}x the quotient's p50)",
            q(v, 0.5),
            q(v, 0.99),
            q(v, 0.999),
            q(v, 1.0),
            q(v, 0.5) / q(&t_quotient, 0.5)
        );
    }
    Ok(())
}
