//! `anthrob generate`: a set to judge the controllers on: seeded trajectories inside the
//! workspace the muscle model was learned over, each kept only if the robot can follow it (on
//! the nominal description and on every plant variant), and the variants of the true plant,
//! written as ordinary robot and trajectory files with the `set.toml` that names them.

use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context as _;
use exit_status::OrBadInput as _;
use experiment::set::{PlantVariant, SetFile, SetHeader};
use indicatif::{ProgressBar, ProgressStyle};
use robot_description::Robot;
use trajectory::family::{Workspace, generate};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The robot file the variants are made from (its nominal description is every variant's).
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: PathBuf,
    /// Its learned muscle model; default deploy/models/<robot file name>.json.
    #[arg(long)]
    model: Option<PathBuf>,
    /// The family's seed: the same seed writes the same files.
    #[arg(long, default_value_t = 2026)]
    seed: u64,
    /// How many trajectories.
    #[arg(long, default_value_t = 20)]
    trajectories: u32,
    /// The set's name (and the trajectories' name stem).
    #[arg(long, default_value = "full-arm")]
    name: String,
    /// Draws per trajectory before giving up on finding one the robot can follow.
    #[arg(long, default_value_t = 200)]
    max_draws: u32,
    /// The folder to write the set into (set.toml, robots/, trajectories/).
    #[arg(long, default_value = "deploy/sets/full-arm")]
    out: PathBuf,
}

/// `target` written relative to the folder `base` (both taken from the current directory).
fn relative_to(target: &Path, base: &Path) -> anyhow::Result<PathBuf> {
    let t = std::fs::canonicalize(target)
        .with_context(|| format!("cannot resolve {}", target.display()))?;
    let b = std::fs::canonicalize(base)
        .with_context(|| format!("cannot resolve {}", base.display()))?;
    let (tc, bc): (Vec<Component>, Vec<Component>) =
        (t.components().collect(), b.components().collect());
    let common = tc.iter().zip(&bc).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..bc.len() {
        out.push("..");
    }
    for c in &tc[common..] {
        out.push(c);
    }
    Ok(out)
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

/// The set's file, one path per line (what `toml` would write puts them all on one).
fn set_text(set: &SetFile) -> String {
    let list = |v: &[String]| {
        v.iter().fold(String::new(), |mut out, p| {
            let _ = writeln!(out, "    {p:?},");
            out
        })
    };
    format!(
        "# A set for `anthrob experiment --set`: paths relative to this folder.\n\n# the true-plant variants\nrobots = [\n{}]\n\ntrajectories = [\n{}]\n\n[set]\nname = {:?}\ndescription = {:?}\nmodel = {:?}\n",
        list(&set.robots),
        list(&set.trajectories),
        set.set.name,
        set.set.description,
        set.set.model,
    )
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    if args.trajectories == 0 || args.trajectories > 1000 {
        exit_status::bail_input!(
            "--trajectories must be 1 to 1000, got {}",
            args.trajectories
        );
    }
    if args.name.is_empty()
        || !args
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-')
    {
        exit_status::bail_input!(
            "--name: expected letters, digits and '-', got `{}`",
            args.name
        );
    }
    let base_text = config_file::read(&args.robot)
        .map_err(|e| anyhow::anyhow!("--robot: {e}"))
        .bad_input()?;
    let nominal = Robot::from_toml_str(&base_text, &args.robot)
        .map_err(|e| anyhow::anyhow!("--robot: {e}"))
        .bad_input()?;
    if nominal.elbow.is_none() {
        exit_status::bail_input!(
            "--robot {}: the family's trajectories move an elbow; this robot has none",
            args.robot.display()
        );
    }
    let model_path = args
        .model
        .clone()
        .unwrap_or_else(|| crate::files::default_model(&args.robot));
    let model = muscle_model::MuscleModel::load(&model_path)
        .map_err(|e| anyhow::anyhow!("--model: {e}"))
        .bad_input()?;
    model
        .matches(&nominal)
        .map_err(|e| anyhow::anyhow!("--model {}: {e}", model_path.display()))
        .bad_input()?;

    let robots_dir = args.out.join("robots");
    let trajectories_dir = args.out.join("trajectories");
    for d in [&robots_dir, &trajectories_dir] {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let base_name = args.robot.display().to_string();
    // the variants, and the plants a trajectory must be followable on
    let mut plants = vec![("nominal".to_owned(), nominal.clone())];
    let mut robots = Vec::new();
    for v in PlantVariant::corners() {
        let text = v.apply(&base_text, &base_name)?;
        let file = format!("robots/{}.toml", v.name);
        let robot = Robot::from_toml_str(&text, &file)
            .with_context(|| format!("the variant {} does not load", v.name))?;
        write(&args.out.join(&file), &text)?;
        println!("{file}: {}", v.summary());
        plants.push((v.name.clone(), robot.true_plant()));
        robots.push(file);
    }

    let workspace = Workspace::default();
    let bar = ProgressBar::new(u64::from(args.trajectories));
    bar.set_style(
        ProgressStyle::with_template(
            "trajectories {pos}/{len} [{elapsed_precise}] {wide_bar} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let settings = feasibility::Settings::default();
    let mut trajectories = Vec::new();
    let mut lines = Vec::new();
    for index in 0..args.trajectories {
        let mut found = None;
        for draw in 0..args.max_draws {
            bar.set_message(format!("draw {draw}"));
            let g = generate(&workspace, &args.name, args.seed, index, draw)?;
            let t = g.trajectory()?;
            let mut smallest = f64::INFINITY;
            let mut all = true;
            for (_, plant) in &plants {
                let check = feasibility::check(plant, &t, &model, settings)?;
                if !check.feasible() {
                    all = false;
                    break;
                }
                for a in [&check.model, &check.geometry] {
                    if let Some(s) = a.smallest() {
                        smallest = smallest.min(s.margin.margin_nm);
                    }
                }
            }
            if all {
                found = Some((g, t, draw, smallest));
                break;
            }
        }
        let Some((g, t, draw, smallest)) = found else {
            bar.abandon();
            anyhow::bail!(
                "trajectory {index}: none of {} draws can be followed on every plant; try \
                 another --seed or more --max-draws",
                args.max_draws
            );
        };
        let file = format!("trajectories/{}.toml", g.name);
        write(&args.out.join(&file), &g.text)?;
        lines.push(format!(
            "{file}: {} poses, {:.1} s, draw {draw} ({draw} rejected), smallest margin {smallest:.2} N m",
            t.poses.len(),
            t.duration_s(),
        ));
        trajectories.push(file);
        bar.inc(1);
    }
    bar.finish_and_clear();
    for l in &lines {
        println!("{l}");
    }
    let set = SetFile {
        set: SetHeader {
            name: args.name.clone(),
            description: format!(
                "`anthrob generate --robot {} --seed {} --trajectories {}`: each trajectory \
                 followable on the nominal description and on every variant",
                args.robot.display(),
                args.seed,
                args.trajectories
            ),
            model: relative_to(&model_path, &args.out)?.display().to_string(),
        },
        robots,
        trajectories,
    };
    let set_path = args.out.join("set.toml");
    let text = set_text(&set);
    let back: SetFile = toml::from_str(&text).context("the set file written does not read back")?;
    anyhow::ensure!(back == set, "the set file written reads back differently");
    write(&set_path, &text)?;
    println!(
        "wrote {} ({} trajectories x {} plants); run it with `anthrob experiment --set {}`",
        set_path.display(),
        set.trajectories.len(),
        set.robots.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
