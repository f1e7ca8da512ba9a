//! `anthrob experiment --set DIR`: every controller on every trajectory and plant variant of a
//! set, on worker threads, and the distribution over the set.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context as _;
use controllers::{ControllerKind, Gains};
use exit_status::OrBadInput as _;
use experiment::set::{
    Case, Distribution, SetFile, SetResultsFile, SetRow, Spread, Target, Targets, controllers_of,
    distributions, last_cycle, misses, run_set, worst_hold,
};
use experiment::{Setup, results::ResultRow};
use indicatif::{ProgressBar, ProgressStyle};
use muscle_model::MuscleModel;
use plot::{Panel, Series};
use robot_description::Robot;
use trajectory::Trajectory;

pub struct Options<'a> {
    pub set: &'a Path,
    pub gains: &'a Gains,
    pub kinds: &'a [ControllerKind],
    pub cycles: u32,
    pub threads: Option<usize>,
    pub jacobian: crate::jacobian::JacobianKind,
    pub out: &'a Path,
}

/// A set's files, loaded: its name, its model and its cases.
struct Loaded {
    name: String,
    model: MuscleModel,
    cases: Vec<Case>,
}

fn load(o: &Options<'_>) -> anyhow::Result<Loaded> {
    let set_path = o.set.join("set.toml");
    let text = config_file::read(&set_path).map_err(|e| anyhow::anyhow!("--set: {e}"))?;
    let file: SetFile =
        config_file::parse(&text, &set_path).map_err(|e| anyhow::anyhow!("--set: {e}"))?;
    if file.robots.is_empty() || file.trajectories.is_empty() {
        anyhow::bail!(
            "--set: {}: expected at least one robot and one trajectory",
            set_path.display()
        );
    }
    let gains = *o.gains;
    let model_path = o.set.join(&file.set.model);
    let model = MuscleModel::load(&model_path)
        .with_context(|| format!("{}: set.model", set_path.display()))?;
    let mut robots = Vec::new();
    for r in &file.robots {
        let path = o.set.join(r);
        let robot = Robot::from_file(&path)?;
        model
            .matches(&robot)
            .map_err(|e| anyhow::anyhow!("{}: {e}", model_path.display()))?;
        robots.push((crate::files::stem(&path), robot));
    }
    let mut cases = Vec::new();
    for t in &file.trajectories {
        let path = o.set.join(t);
        let trajectory = Trajectory::from_file(&path)?;
        for (plant, robot) in &robots {
            if robot.elbow.is_some() && !trajectory.has_elbow() {
                anyhow::bail!(
                    "{}: the robot {plant} has an elbow but the trajectory gives no elbow angles",
                    path.display()
                );
            }
            cases.push(Case {
                trajectory: trajectory.name.clone(),
                plant: plant.clone(),
                setup: Setup {
                    plant: robot.true_plant(),
                    description: robot.clone(),
                    gains,
                    trajectory: trajectory.clone(),
                },
            });
        }
    }
    Ok(Loaded {
        name: file.set.name,
        model,
        cases,
    })
}

pub fn run(o: &Options<'_>) -> anyhow::Result<ExitCode> {
    let set = load(o).bad_input()?;
    let threads = o
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, usize::from));
    if threads == 0 || threads > 256 {
        exit_status::bail_input!("--threads must be 1 to 256, got {threads}");
    }
    std::fs::create_dir_all(o.out).with_context(|| format!("cannot create {}", o.out.display()))?;
    let runs_per_case: u32 = o
        .kinds
        .iter()
        .map(|k| if k.is_adaptive() { o.cycles } else { 1 })
        .sum();
    let total_s: f64 = set
        .cases
        .iter()
        .map(|c| c.setup.trajectory.duration_s() * f64::from(runs_per_case))
        .sum();
    println!(
        "set {}: {} cases ({} trajectories x plants), {} controllers, {total_s:.0} s simulated on {threads} threads",
        set.name,
        set.cases.len(),
        set.cases
            .iter()
            .map(|c| &c.trajectory)
            .collect::<std::collections::BTreeSet<_>>()
            .len(),
        o.kinds.len()
    );
    let bar = ProgressBar::new(total_s.ceil() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "simulated {pos}/{len} s [{elapsed_precise}] {wide_bar} eta {eta}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let started = Instant::now();
    let model = &set.model;
    let rows = run_set(
        &set.cases,
        o.kinds,
        o.cycles,
        threads,
        &|| o.jacobian.of(model, o.gains),
        &|s| bar.inc(s.round() as u64),
    )?;
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();
    let dists = distributions(&rows);
    let targets = Targets::default();
    let missed = misses(&rows, &targets);
    print_distributions(&dists);
    print_by_plant(&rows, &targets);
    print_misses(&missed, &targets, &rows);
    println!(
        "{} runs in {wall:.0} s of wall time on {threads} threads (up to {:.0}x real time)",
        rows.len(),
        total_s / wall.max(1e-9)
    );

    let json_path = o.out.join("set-results.json");
    let file = SetResultsFile {
        schema: SetResultsFile::SCHEMA,
        set: set.name.clone(),
        rows,
    };
    let json = file.to_json()?;
    std::fs::write(&json_path, json)
        .with_context(|| format!("cannot write {}", json_path.display()))?;
    let png = o.out.join("set-distributions.png");
    plot_distributions(&png, &set.name, &file.rows, &targets)?;
    println!("wrote {}, {}", json_path.display(), png.display());
    Ok(ExitCode::SUCCESS)
}

fn spread(s: Spread) -> String {
    let f = |x: f64| {
        if x.is_finite() {
            format!("{x:.4}")
        } else {
            "-".to_owned()
        }
    };
    format!("{:>6} {:>6}", f(s.median), f(s.worst))
}

fn print_distributions(dists: &[Distribution]) {
    println!(
        "{:<8} {:>5} {:>5} {:>5}  {:>13}  {:>13}  {:>13}  {:>13}  {:>13}",
        "control",
        "cycle",
        "runs",
        "left",
        "mean [rad]",
        "max [rad]",
        "steady [rad]",
        "elbow [rad]",
        "/ cycle 1"
    );
    println!(
        "{:<8} {:>5} {:>5} {:>5}  {:>13}  {:>13}  {:>13}  {:>13}  {:>13}",
        "",
        "",
        "",
        "bound",
        "median worst",
        "median worst",
        "median worst",
        "median worst",
        "median worst"
    );
    for d in dists {
        println!(
            "{:<8} {:>5} {:>5} {:>5}  {}  {}  {}  {}  {}",
            d.controller.name(),
            d.cycle,
            d.runs,
            d.left_bound,
            spread(d.mean_error_rad),
            spread(d.max_error_rad),
            spread(d.steady_state_error_rad),
            spread(d.elbow_steady_state_error_rad),
            spread(d.over_first_cycle)
        );
    }
    println!("(steady: each run's worst held pose; spreads over the runs within the safety bound)");
}

/// The target controller's last cycle per plant variant: where the misses come from.
fn print_by_plant(rows: &[SetRow], t: &Targets) {
    let Some(last) = last_cycle(rows, t.controller) else {
        return;
    };
    let mut by: BTreeMap<&str, Vec<&ResultRow>> = BTreeMap::new();
    for r in rows
        .iter()
        .filter(|r| r.row.controller == t.controller && r.row.cycle == last)
    {
        by.entry(&r.plant).or_default().push(&r.row);
    }
    println!(
        "{} cycle {last} by plant: {:>13}  {:>13}  {:>13}  {:>13}",
        t.controller.name(),
        "mean",
        "max",
        "steady",
        "elbow"
    );
    for (plant, rs) in by {
        println!(
            "  {plant:<28} {}  {}  {}  {}",
            spread(Spread::of(rs.iter().map(|r| r.mean_error_rad))),
            spread(Spread::of(rs.iter().map(|r| r.max_error_rad))),
            spread(Spread::of(
                rs.iter().map(|r| worst_hold(&r.steady_state_error_rad))
            )),
            spread(Spread::of(
                rs.iter()
                    .map(|r| worst_hold(&r.elbow_steady_state_error_rad))
            ))
        );
    }
}

fn print_misses(missed: &[experiment::set::Miss], t: &Targets, rows: &[SetRow]) {
    // the runs held to the error targets: the target controller's last cycle
    let last = last_cycle(rows, t.controller);
    let held = rows
        .iter()
        .filter(|r| r.row.controller == t.controller && Some(r.row.cycle) == last)
        .count();
    if missed.is_empty() {
        println!("targets: every run meets every target");
        return;
    }
    let mut by: BTreeMap<Target, Vec<&experiment::set::Miss>> = BTreeMap::new();
    for m in missed {
        by.entry(m.target).or_default().push(m);
    }
    println!("targets missed:");
    for (target, ms) in &by {
        let mut runs_missing: Vec<(&str, &str, ControllerKind, u32)> = ms
            .iter()
            .map(|m| {
                (
                    m.trajectory.as_str(),
                    m.plant.as_str(),
                    m.controller,
                    m.cycle,
                )
            })
            .collect();
        runs_missing.dedup();
        let worst = ms
            .iter()
            .copied()
            .max_by(|a, b| a.value.total_cmp(&b.value));
        let of = match target {
            Target::Mean | Target::Max | Target::SteadyState | Target::ElbowSteadyState => {
                format!(" of {held} {}", t.controller.name())
            }
            Target::LeftBound | Target::LaterCycleWorse => String::new(),
        };
        println!(
            "  {}: {} runs{of}{}",
            target.describe(t),
            runs_missing.len(),
            worst.map_or_else(String::new, |w| format!(
                "; worst {:.4} ({} on {}, {} cycle {})",
                w.value,
                w.trajectory,
                w.plant,
                w.controller.name(),
                w.cycle
            ))
        );
    }
}

/// The distribution of each figure over the set (an empirical CDF per controller, its last
/// cycle), with the targets marked.
fn plot_distributions(png: &Path, name: &str, rows: &[SetRow], t: &Targets) -> anyhow::Result<()> {
    let kinds = controllers_of(rows);
    let figure = |title: &str, value: &dyn Fn(&ResultRow) -> f64, bound: Option<f64>| {
        let series = kinds
            .iter()
            .map(|&k| {
                let last = last_cycle(rows, k).unwrap_or(1);
                let mut v: Vec<f64> = rows
                    .iter()
                    .filter(|r| r.row.controller == k && r.row.cycle == last && r.row.stable)
                    .map(|r| value(&r.row))
                    .filter(|x| x.is_finite())
                    .collect();
                v.sort_by(f64::total_cmp);
                let n = v.len().max(1) as f64;
                let points = v
                    .iter()
                    .enumerate()
                    .map(|(i, x)| (*x, (i + 1) as f64 / n))
                    .collect();
                Series::new(format!("{} (cycle {last})", k.name()), points)
            })
            .collect();
        let panel = Panel::new(title, "fraction of runs", series);
        match bound {
            Some(b) => panel.with_markers(vec![(b, "target".to_owned())]),
            None => panel,
        }
    };
    let panels = vec![
        figure(
            "mean |Delta q| of each run [rad]",
            &|r| r.mean_error_rad,
            Some(t.mean_error_rad),
        ),
        figure(
            "max |Delta q| of each run [rad]",
            &|r| r.max_error_rad,
            Some(t.max_error_rad),
        ),
        figure(
            "steady state at each run's worst held pose [rad]",
            &|r| worst_hold(&r.steady_state_error_rad),
            Some(t.steady_state_error_rad),
        ),
        figure(
            "elbow steady state at each run's worst held pose [rad]",
            &|r| worst_hold(&r.elbow_steady_state_error_rad),
            Some(t.elbow_steady_state_error_rad),
        ),
    ];
    plot::write_png(
        png,
        &format!(
            "{name}: each controller's errors over the set (empirical CDF, runs within the safety bound)"
        ),
        "error [rad]",
        &panels,
        1200,
        260,
    )?;
    Ok(())
}
