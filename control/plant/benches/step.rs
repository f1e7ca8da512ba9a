//! One 1 ms plant step of the full Anthrob (11 muscles) and of the shoulder (8 muscles).
//! Target (BENCHMARKS.md): at most 20 us per step, so closed-loop experiments run at 50x
//! real time or more.
//!
//! Criterion gives the mean; afterwards the step is timed one by one for its distribution
//! (p50/p99/p99.9/max), next to a baseline measured in the same process: one evaluation of the
//! skeleton's H, C and tau_G with a Cholesky solve (the plant calls the equivalent of it five
//! times per step).

use std::hint::black_box;

use bench_stats::measure;
use criterion::{Criterion, criterion_group, criterion_main};
use plant::Plant;
use robot_description::Robot;
use skeleton::{Configuration, Skeleton, VecQ};

fn robot(file: &str) -> Robot {
    let path = format!("{}/../../deploy/robots/{file}", env!("CARGO_MANIFEST_DIR"));
    Robot::from_file(path).expect("robot file").true_plant()
}

fn stepper(file: &str) -> impl FnMut() {
    let mut plant = Plant::new(&robot(file)).expect("plant");
    let m = plant.muscle_count();
    let mut k = 0u64;
    let mut cmds = vec![None; m];
    move || {
        k += 1;
        // slowly varying commands keep the arm moving (wrapping engages and releases)
        for (i, c) in cmds.iter_mut().enumerate() {
            *c = Some(0.1 + 0.4 * ((k as f64) * 0.002 + i as f64).sin());
        }
        black_box(plant.step(black_box(&cmds)).expect("stable"));
    }
}

fn baseline() -> impl FnMut() {
    let s = Skeleton::new(&robot("anthrob.toml"));
    let mut alpha = Configuration::rest();
    alpha.elbow_rad = 0.3;
    let v = VecQ::new(0.1, 0.2, 0.3, 0.4);
    move || {
        black_box(s.forward_dynamics(black_box(&alpha), &v, &VecQ::zeros()));
    }
}

fn bench(c: &mut Criterion) {
    for (name, file) in [
        ("plant_step_full_arm", "anthrob.toml"),
        ("plant_step_shoulder", "anthrob-shoulder.toml"),
    ] {
        let mut step = stepper(file);
        c.bench_function(name, |b| b.iter(&mut step));
    }
    let mut base = baseline();
    c.bench_function("baseline_forward_dynamics", |b| b.iter(&mut base));

    println!("\nper-call distribution (100000 calls each, after 10000 warm-up calls):");
    let base = {
        let mut f = baseline();
        measure(10_000, &mut f);
        measure(100_000, f)
    };
    println!("{}", base.line("baseline_forward_dynamics"));
    for (name, file) in [
        ("plant_step_full_arm", "anthrob.toml"),
        ("plant_step_shoulder", "anthrob-shoulder.toml"),
    ] {
        let mut f = stepper(file);
        measure(10_000, &mut f);
        let d = measure(100_000, f);
        println!("{}", d.line(name));
        println!("{}", d.ratio_line(name, &base));
        println!("{name:<32} real-time factor at p50: {:.0}x", 1e6 / d.p50_ns);
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
