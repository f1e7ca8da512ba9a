//! `anthrob learn`: the paper's sampling sweep on the simulated robot and the MLP training.

use exit_status::OrBadInput as _;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use controllers::Gains;
use experiment::learn::{SweepConfig, collect_samples};
use indicatif::{ProgressBar, ProgressStyle};
use muscle_model::MuscleModel;
use robot_description::Robot;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Robot description file (the sweep runs on its true plant).
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: PathBuf,
    /// Where to write the model (JSON).
    #[arg(long)]
    out: PathBuf,
    /// Gains file (its DSC low level holds the muscles at 2 N during the sweep).
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: PathBuf,
    /// Samples to collect (the paper: 42208), split 80/20 into training and validation.
    #[arg(long, default_value_t = 42_208)]
    samples: usize,
    /// Hidden tanh units per joint group (the paper: 30).
    #[arg(long, default_value_t = 30)]
    hidden: usize,
    /// L-BFGS iterations per group.
    #[arg(long, default_value_t = 3000)]
    iterations: usize,
    /// Seed of the networks' initial weights.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn bar(len: u64, msg: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template(
            "{msg:24} [{elapsed_precise}] {wide_bar} {pos}/{len} {per_sec} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_message(msg.to_owned());
    pb
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    if args.samples < 100 {
        exit_status::bail_input!(
            "--samples {} is too few to train and validate (at least 100)",
            args.samples
        );
    }
    if !(1..=muscle_model::mlp::MAX_HIDDEN).contains(&args.hidden) {
        exit_status::bail_input!("--hidden must be 1 to {}", muscle_model::mlp::MAX_HIDDEN);
    }
    let description = Robot::from_file(&args.robot).bad_input()?;
    let gains = Gains::from_file(&args.gains).bad_input()?;
    let plant_robot = description.true_plant();
    let config = SweepConfig {
        samples: args.samples,
        ..SweepConfig::default()
    };
    println!(
        "sampling `{}`: every muscle held at {} N, samples outside {} +- {} N dropped, until {} samples",
        description.name, config.force_n, config.force_n, config.tolerance_n, config.samples
    );
    let started = Instant::now();
    let pb = bar(config.samples as u64, "sweep (samples)");
    let (samples, stats) = collect_samples(&description, &plant_robot, &gains, &config, |n| {
        pb.set_position(n as u64);
    })?;
    pb.finish();
    println!(
        "sweep: {:.0} s simulated in {:.1} s; {} camera frames, {} kept, {} dropped for force outside the band",
        stats.simulated_s,
        started.elapsed().as_secs_f64(),
        stats.frames,
        stats.accepted,
        stats.dropped_force
    );
    let groups = muscle_model::groups_of(&description);
    let pb = bar(
        (args.iterations * groups.len()) as u64,
        "training (iterations)",
    );
    let mut done_groups = 0usize;
    let mut last_group = String::new();
    let model = MuscleModel::fit(
        &description,
        &samples,
        args.hidden,
        0.2,
        args.iterations,
        args.seed,
        |group, p| {
            if group != last_group {
                if !last_group.is_empty() {
                    done_groups += 1;
                }
                group.clone_into(&mut last_group);
            }
            pb.set_message(format!("training {group}"));
            pb.set_position((done_groups * args.iterations + p.iteration) as u64);
            if p.iteration % 50 == 0 {
                pb.println(format!(
                    "  {group:12} iteration {:5}: training RMSE {:.3e} m",
                    p.iteration, p.train_rmse
                ));
            }
        },
    );
    pb.finish();
    if let Some(dir) = args.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    model.save(&args.out)?;
    println!("validation RMSE (paper: 3.46e-4 m for the shoulder):");
    for g in &model.groups {
        let names: Vec<&str> = g
            .muscles
            .iter()
            .map(|&i| description.muscles[i].name.as_str())
            .collect();
        println!(
            "  {:12} {:.3e} m over {} muscles ({}), {} training / {} validation samples",
            g.name,
            g.validation_rmse_m,
            g.muscles.len(),
            names.join(", "),
            g.train_samples,
            g.validation_samples
        );
    }
    println!(
        "wrote {} in {:.1} s",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(ExitCode::SUCCESS)
}
