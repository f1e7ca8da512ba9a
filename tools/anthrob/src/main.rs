//! `anthrob`: the command-line front of the Anthrob control stack.

mod ctl;
mod dst;
mod experiment;
mod files;
mod generate;
mod jacobian;
mod learn;
mod replay;
mod report;
mod set;
mod simulate;
mod validate;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "anthrob",
    version,
    about = "The Anthrob musculoskeletal arm: simulate it, check its files"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Simulate the robot under open-loop muscle voltages: hold, step, release. Prints what the
    /// arm does and writes a PNG plot and a CSV of it.
    Simulate(simulate::Args),
    /// Check robot, trajectory, gains, deployment and muscle-model files; exit 0 if all are
    /// valid, 2 with the file, field and reason otherwise.
    Validate(validate::Args),
    /// Learn the muscle lengths as the paper did (sweep at 2 N, MLP per joint group) and save
    /// the model the controllers load; prints the validation RMSE.
    Learn(learn::Args),
    /// Run the controllers over the trajectory on the simulated robot and compare them (the
    /// paper's Fig. 4, 5, 6): prints the table, writes results.json and PNG plots.
    Experiment(experiment::Args),
    /// Write a set to judge the controllers on beyond the paper's trajectory: seeded
    /// trajectories inside the learned workspace that the robot can follow, and variants of
    /// the true plant (masses, friction, springs, motor resistance), as ordinary files with
    /// the set.toml that `experiment --set` runs.
    Generate(generate::Args),
    /// The result of a multi-process run from its results folder: the run's row (as
    /// `experiment` prints it), per-process cycle statistics, results.json and error.png.
    Report(report::Args),
    /// Replay a recorded run: the observer's, the controller's and every muscle node's
    /// journal (what each received, in order) fed to the same code their processes run,
    /// built from the command lines they started with and the run's files; every output
    /// compared with the recorded one bit for bit. Exit 0 when all are equal, 1 at the first
    /// divergence (its process, cycle, topic and field) or where the recording cannot say.
    Replay(replay::Args),
    /// The deterministic simulation of the whole system under faults: seeded scenarios of
    /// every process's core on simulated time, invariants checked every simulated
    /// millisecond; prints the rate and each failing seed with the command that replays it.
    Dst(dst::Args),
    /// The operator's requests to a running system (start, stop, safe-stop, resume, switch
    /// CONTROLLER) and its status: accepted 0, refused 1, with the supervisor's reason.
    Ctl(ctl::Args),
}

fn main() -> ExitCode {
    let cli: Cli = exit_status::parse();
    let result = match cli.command {
        Command::Simulate(a) => simulate::run(&a),
        Command::Validate(a) => Ok(validate::run(&a)),
        Command::Learn(a) => learn::run(&a),
        Command::Experiment(a) => experiment::run(&a),
        Command::Generate(a) => generate::run(&a),
        Command::Report(a) => report::run(&a),
        Command::Replay(a) => replay::run(&a),
        Command::Dst(a) => dst::run(&a),
        Command::Ctl(a) => ctl::run(&a),
    };
    exit_status::exit("anthrob", result)
}
