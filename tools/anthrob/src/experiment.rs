//! `anthrob experiment`: the paper's comparison (its Fig. 4, 5 and 6) on the simulated robot.

use exit_status::OrBadInput as _;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use controllers::{ControllerKind, Gains};
use experiment::{RunResult, Setup, run_cycles};
use indicatif::{MultiProgress, ProgressBar, ProgressStyle};
use muscle_model::MuscleModel;
use plot::{Panel, Series};
use robot_description::Robot;
use trajectory::Trajectory;

use crate::jacobian::JacobianKind;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Robot description files; the default runs both of the paper's robots.
    #[arg(long = "robot", default_values = ["deploy/robots/anthrob-shoulder.toml", "deploy/robots/anthrob.toml"])]
    robots: Vec<PathBuf>,
    /// Learned muscle models, one per robot in the same order; default
    /// deploy/models/<robot file name>.json (made by `anthrob learn`).
    #[arg(long = "model")]
    models: Vec<PathBuf>,
    /// The trajectory.
    #[arg(long, default_value = "deploy/trajectories/paper.toml")]
    trajectory: PathBuf,
    /// The gains.
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: PathBuf,
    /// Comma-separated: cfc, dsc, ad-jf, ad-mf, ad-jfmf.
    #[arg(
        long,
        default_value = "cfc,dsc,ad-jf,ad-mf,ad-jfmf",
        value_delimiter = ',',
        value_parser = |s: &str| ControllerKind::from_name(s.trim()).map_err(|e| e.to_string())
    )]
    controllers: Vec<ControllerKind>,
    /// Trajectory cycles of the adaptive controllers (weights carried over).
    #[arg(long, default_value_t = 2)]
    cycles: u32,
    /// The folder for results.json and the plots.
    #[arg(long, default_value = "results/experiment")]
    out: PathBuf,
    /// Run a set instead (a folder with set.toml, made by `anthrob generate`): every
    /// controller on every trajectory and plant variant of it; prints the distribution over
    /// the set and the targets missed, writes set-results.json and set-distributions.png.
    #[arg(long, conflicts_with_all = ["robots", "models", "trajectory"])]
    set: Option<PathBuf>,
    /// The muscle Jacobian of the learned model: `exact` (the networks' derivative, as the
    /// system's controller takes it) or `difference` (the paper's difference quotient, step
    /// 1e-3).
    #[arg(long, default_value = "exact")]
    jacobian: JacobianKind,
    /// Learn the muscle lengths on during control (the gains file's `[online_learning]`, with
    /// its defaults when the file has none): the model starts as learned and follows the
    /// plant it controls, within a trust region.
    #[arg(long)]
    learn_online: bool,
    /// Worker threads for a set; default: one per CPU.
    #[arg(long, requires = "set")]
    threads: Option<usize>,
}

fn fmt_list(v: &[f64]) -> String {
    v.iter()
        .map(|x| {
            if x.is_finite() {
                format!("{x:.3}")
            } else {
                "  -  ".into()
            }
        })
        .collect::<Vec<_>>()
        .join(" ")
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    let kinds = args.controllers.clone();
    if kinds.is_empty() {
        exit_status::bail_input!("--controllers is empty");
    }
    if args.cycles == 0 || args.cycles > 20 {
        exit_status::bail_input!("--cycles must be 1 to 20, got {}", args.cycles);
    }
    let mut gains = Gains::from_file(&args.gains).bad_input()?;
    if args.learn_online {
        gains.online_learning.get_or_insert_with(Default::default);
    }
    args.jacobian.check(&gains)?;
    if let Some(set) = &args.set {
        return crate::set::run(&crate::set::Options {
            set,
            gains: &gains,
            kinds: &kinds,
            cycles: args.cycles,
            threads: args.threads,
            jacobian: args.jacobian,
            out: &args.out,
        });
    }
    if !args.models.is_empty() && args.models.len() != args.robots.len() {
        exit_status::bail_input!(
            "give one --model per --robot ({} robots, {} models)",
            args.robots.len(),
            args.models.len()
        );
    }
    let trajectory = Trajectory::from_file(&args.trajectory).bad_input()?;
    let mut setups = Vec::new();
    for (i, path) in args.robots.iter().enumerate() {
        let description = Robot::from_file(path).bad_input()?;
        let model_path = args
            .models
            .get(i)
            .cloned()
            .unwrap_or_else(|| crate::files::default_model(path));
        let model = MuscleModel::load(&model_path).with_context(|| {
            format!("robot {}: no usable muscle model; make one with `anthrob learn --robot {} --out {}`", path.display(), path.display(), model_path.display())
        }).bad_input()?;
        model
            .matches(&description)
            .map_err(|e| anyhow::anyhow!("{}: {e}", model_path.display()))
            .bad_input()?;
        if description.elbow.is_some() && !trajectory.has_elbow() {
            exit_status::bail_input!(
                "{}: the robot has an elbow but the trajectory {} gives no elbow angles",
                path.display(),
                args.trajectory.display()
            );
        }
        let setup = Setup {
            plant: description.true_plant(),
            description,
            gains,
            trajectory: trajectory.clone(),
        };
        setups.push((setup, model));
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;

    let runs_per_robot: u64 = kinds
        .iter()
        .map(|k| {
            if k.is_adaptive() {
                u64::from(args.cycles)
            } else {
                1
            }
        })
        .sum();
    let bars = MultiProgress::new();
    let style = ProgressStyle::with_template("{msg:32} [{elapsed_precise}] {wide_bar} {percent}%")
        .unwrap_or_else(|_| ProgressStyle::default_bar());
    let started = Instant::now();
    // one thread per robot: the runs are independent and each is deterministic on its own
    let per_robot: Vec<anyhow::Result<Vec<RunResult>>> = std::thread::scope(|scope| {
        let handles: Vec<_> = setups
            .iter()
            .map(|(setup, model)| {
                let pb = bars.add(ProgressBar::new(runs_per_robot * 100));
                pb.set_style(style.clone());
                let kinds = &kinds;
                scope.spawn(move || -> anyhow::Result<Vec<RunResult>> {
                    let mut out = Vec::new();
                    let mut done_runs = 0u64;
                    for &kind in kinds {
                        let name = format!("{} {}", setup.description.name, kind.name());
                        let results = run_cycles(
                            setup,
                            kind,
                            args.cycles,
                            || args.jacobian.of(model, &gains),
                            |cycle, f| {
                                pb.set_message(format!("{name} cycle {cycle}"));
                                pb.set_position(
                                    done_runs * 100
                                        + u64::from(cycle - 1) * 100
                                        + (f * 100.0) as u64,
                                );
                            },
                        )?;
                        done_runs += if kind.is_adaptive() {
                            u64::from(args.cycles)
                        } else {
                            1
                        };
                        pb.set_position(done_runs * 100);
                        out.extend(results);
                    }
                    pb.finish_and_clear();
                    Ok(out)
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(anyhow::anyhow!("an experiment thread panicked")))
            })
            .collect()
    });
    let mut all: Vec<RunResult> = Vec::new();
    for r in per_robot {
        all.extend(r?);
    }
    let wall = started.elapsed().as_secs_f64();
    let simulated: f64 = all.iter().map(|r| r.simulated_s).sum();

    print_table(&all);
    for r in &all {
        if let Some(l) = &r.online_learning {
            println!(
                "{} {} cycle {}: {}",
                r.robot,
                r.controller.name(),
                r.cycle,
                l.summary()
            );
        }
    }
    println!(
        "simulated {simulated:.0} s in {wall:.1} s of wall time: {:.0}x real time",
        simulated / wall.max(1e-9)
    );

    let json_path = args.out.join("results.json");
    write_results(&json_path, &trajectory.name, &all)?;

    // Fig. 4: the error components over time, one panel per controller (its last cycle)
    let mut by_robot: BTreeMap<&str, Vec<&RunResult>> = BTreeMap::new();
    for r in &all {
        by_robot.entry(&r.robot).or_default().push(r);
    }
    let mut written = vec![json_path.display().to_string()];
    for (robot, runs) in &by_robot {
        let mut panels = Vec::new();
        for &kind in &kinds {
            let Some(r) = runs.iter().rev().find(|r| r.controller == kind) else {
                continue;
            };
            panels.push(error_panel(
                r,
                &format!(
                    "{} (cycle {}){}",
                    kind.name(),
                    r.cycle,
                    if r.stable { "" } else { ": stopped" }
                ),
            ));
        }
        let path = args.out.join(format!("fig4-{robot}.png"));
        plot::write_png(
            &path,
            &format!("Delta q over the trajectory: {robot} (like the paper's Fig. 4)"),
            "time [s]",
            &panels,
            1200,
            240,
        )?;
        written.push(path.display().to_string());
        // Fig. 6: the adaptive controller on the full arm, quaternion error and elbow error
        if let Some(r) = runs.iter().rev().find(|r| {
            r.controller == ControllerKind::AdJfmf && !r.elbow_steady_state_error_rad.is_empty()
        }) {
            let t = &r.trace.time_s;
            let panels = vec![
                Panel::new(
                    "shoulder: quaternion error (eq. 13)",
                    "rad",
                    (0..3)
                        .map(|c| {
                            Series::new(
                                ["x", "y", "z"][c],
                                t.iter()
                                    .zip(&r.trace.error)
                                    .map(|(t, e)| (*t, e[c]))
                                    .collect(),
                            )
                        })
                        .collect(),
                ),
                Panel::new(
                    "elbow error",
                    "rad",
                    vec![Series::new(
                        "elbow",
                        t.iter()
                            .zip(&r.trace.error)
                            .map(|(t, e)| (*t, e[3]))
                            .collect(),
                    )],
                ),
            ];
            let path = args.out.join(format!("fig6-{robot}.png"));
            plot::write_png(
                &path,
                &format!(
                    "adaptive DSC (JF + MF, cycle {}) on the full arm: {robot} (like Fig. 6)",
                    r.cycle
                ),
                "time [s]",
                &panels,
                1200,
                300,
            )?;
            written.push(path.display().to_string());
        }
    }
    println!("wrote {}", written.join(", "));
    Ok(ExitCode::SUCCESS)
}

/// The table, like the paper's Fig. 5.
pub fn print_table(all: &[RunResult]) {
    println!(
        "{:<18} {:<8} {:>5} {:>10} {:>10}  {:<40} stable",
        "robot",
        "control",
        "cycle",
        "mean [rad]",
        "max [rad]",
        "steady state at each held pose [rad]"
    );
    let mut last_robot = String::new();
    for r in all {
        if r.robot != last_robot {
            println!(
                "{:<18} {:<8} {:>5} {:>10} {:>10}  {:<40}",
                "",
                "",
                "",
                "",
                "",
                r.hold_names.join(" | ")
            );
            last_robot.clone_from(&r.robot);
        }
        let mut ss = fmt_list(&r.steady_state_error_rad);
        if !r.elbow_steady_state_error_rad.is_empty() {
            let _ = write!(
                ss,
                "  (elbow {})",
                fmt_list(&r.elbow_steady_state_error_rad)
            );
        }
        println!(
            "{:<18} {:<8} {:>5} {:>10.4} {:>10.4}  {:<40} {}",
            r.robot,
            r.controller.name(),
            r.cycle,
            r.mean_error_rad,
            r.max_error_rad,
            ss,
            if r.stable {
                "yes".to_owned()
            } else {
                format!("NO: {}", r.reason.as_deref().unwrap_or(""))
            }
        );
    }
    // where the robot, not the controller, was at its limit
    for r in all.iter().filter(|r| r.qp.unreachable > 0) {
        println!(
            "{} {} cycle {}: {} of {} high-level steps asked for more torque than the muscles can make within their force bounds, the first at {} (the robot at its limit)",
            r.robot,
            r.controller.name(),
            r.cycle,
            r.qp.unreachable,
            r.qp.solves,
            r.qp.first_unreachable_s
                .map_or_else(|| "-".to_owned(), |t| format!("{t:.3} s"))
        );
    }
}

/// `results.json`: the list `runs`, one row per run.
pub fn write_results(json_path: &Path, trajectory: &str, all: &[RunResult]) -> anyhow::Result<()> {
    let json = experiment::results::ResultsFile::of(trajectory, all)
        .to_json()
        .context("results.json")?;
    // through a temporary file and a rename: a crash or a reader sees the old results or the
    // new ones, never half of them
    let write = || -> std::io::Result<()> {
        let dir = json_path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        let mut tmp = tempfile::NamedTempFile::new_in(dir)?;
        std::io::Write::write_all(&mut tmp, json.as_bytes())?;
        tmp.as_file().sync_data()?;
        tmp.persist(json_path).map(drop).map_err(|e| e.error)
    };
    write().with_context(|| format!("cannot write {}", json_path.display()))?;

    Ok(())
}

pub fn error_panel(r: &RunResult, title: &str) -> Panel {
    let t = &r.trace.time_s;
    let mut series: Vec<Series> = (0..3)
        .map(|c| {
            Series::new(
                ["x", "y", "z"][c],
                t.iter()
                    .zip(&r.trace.error)
                    .map(|(t, e)| (*t, e[c]))
                    .collect(),
            )
        })
        .collect();
    if !r.elbow_steady_state_error_rad.is_empty() {
        series.push(Series::new(
            "elbow",
            t.iter()
                .zip(&r.trace.error)
                .map(|(t, e)| (*t, e[3]))
                .collect(),
        ));
    }
    Panel::new(title, "rad", series)
}
