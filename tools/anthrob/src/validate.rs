use std::path::{Path, PathBuf};
use std::process::ExitCode;

use controllers::Gains;
use robot_description::Robot;
use trajectory::Trajectory;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Files to check: robot descriptions, trajectories, gains and deployment files (told
    /// apart by their first table: [robot], [trajectory], [dsc] or [system]) and learned
    /// muscle models (JSON).
    #[arg(required_unless_present = "map")]
    files: Vec<PathBuf>,
    /// Check every trajectory for this robot too: the joint torques it needs against what
    /// the muscles can make within their force bounds, every 5 ms (exit 2 where it cannot be
    /// followed).
    #[arg(long)]
    robot: Option<PathBuf>,
    /// The robot's learned muscle model (default deploy/models/<robot file name>.json).
    #[arg(long, requires = "robot")]
    model: Option<PathBuf>,
    /// Torque margin kept for what the nominal model leaves out (the joints' friction, the
    /// controllers' feedback), N m.
    #[arg(long, default_value_t = feasibility::Settings::default().allowance_nm)]
    allowance_nm: f64,
    /// Where the plots of the margin along each trajectory go.
    #[arg(long, default_value = "results/validate")]
    plot_dir: PathBuf,
    /// Also plot the robot's workspace map: the margin of holding still over shoulder
    /// orientations, at a few elbow angles (`<robot>-workspace.png` in the plot folder).
    #[arg(long, requires = "robot")]
    map: bool,
}

/// The robot and model a trajectory is checked for.
struct For {
    path: PathBuf,
    robot: Robot,
    model: muscle_model::MuscleModel,
}

fn check(path: &Path) -> Result<(String, Option<Trajectory>), String> {
    let text = config_file::read(path).map_err(|e| e.to_string())?;
    if text.trim_start().starts_with('{') {
        return muscle_model::MuscleModel::load(path)
            .map(|m| {
                let what = format!(
                    "muscle model, {} joint groups, {} muscles",
                    m.groups.len(),
                    m.groups.iter().map(|g| g.muscles.len()).sum::<usize>()
                );
                (what, None)
            })
            .map_err(|e| e.to_string());
    }
    let table: Option<String> = text
        .lines()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| {
            l.trim_matches(|c| c == '[' || c == ']')
                .split('.')
                .next()
                .unwrap_or("")
                .trim()
                .to_owned()
        });
    match table.as_deref() {
        Some("robot") => Robot::from_toml_str(&text, path)
            .map(|r| {
                let what = format!(
                    "robot `{}`, {} muscles, {} degrees of freedom",
                    r.name,
                    r.muscle_count(),
                    r.dof()
                );
                (what, None)
            })
            .map_err(|e| e.to_string()),
        Some("trajectory") => Trajectory::from_toml_str(&text, path)
            .map(|t| {
                let what = format!(
                    "trajectory `{}`, {} poses, {:.1} s",
                    t.name,
                    t.poses.len(),
                    t.duration_s()
                );
                (what, Some(t))
            })
            .map_err(|e| e.to_string()),
        Some("dsc" | "cfc" | "adaptation" | "observer" | "schedule" | "safety") => {
            Gains::from_toml_str(&text, path)
                .map(|_| ("gains".to_owned(), None))
                .map_err(|e| e.to_string())
        }
        Some("system") => {
            // the deployment and every file it names (a dry run: no run folder is made)
            let out = std::env::temp_dir().join("anthrob-validate");
            cores::supervisor::deployment::Deployment::from_text(
                &text,
                path,
                &cores::supervisor::deployment::Overrides::default(),
                &out,
            )
            .map(|d| {
                let what = format!(
                    "deployment of {} processes, {} {} on {}",
                    d.processes.len(),
                    d.controller.name(),
                    d.system.mode,
                    d.system.robot.display()
                );
                (what, None)
            })
            .map_err(|e| e.to_string())
        }
        _ => Err(format!(
            "{}: not a robot, trajectory, gains, deployment or model file (expected its first table to be [robot], [trajectory], [dsc] or [system], or a model's JSON)",
            path.display()
        )),
    }
}

/// The robot of `--robot` and its model, or why not.
fn robot_for(args: &Args) -> Result<Option<For>, String> {
    let Some(path) = &args.robot else {
        return Ok(None);
    };
    let robot = Robot::from_file(path).map_err(|e| e.to_string())?;
    let model_path = args
        .model
        .clone()
        .unwrap_or_else(|| crate::files::default_model(path));
    let model = muscle_model::MuscleModel::load(&model_path).map_err(|e| e.to_string())?;
    model
        .matches(&robot)
        .map_err(|e| format!("{}: {e}", model_path.display()))?;
    Ok(Some(For {
        path: path.clone(),
        robot,
        model,
    }))
}

/// Whether `trajectory` (from `file`) can be followed by the robot: said, and plotted.
fn feasible(args: &Args, on: &For, file: &Path, trajectory: &Trajectory) -> Result<bool, String> {
    let settings = feasibility::Settings {
        allowance_nm: args.allowance_nm,
        ..feasibility::Settings::default()
    };
    let started = std::time::Instant::now();
    let check = feasibility::check(&on.robot, trajectory, &on.model, settings)
        .map_err(|e| format!("{}: {e}", on.path.display()))?;
    let took = started.elapsed();
    let ok = check.feasible();
    let line = format!(
        "{}: for {}: {} ({} samples each, {:.0} ms)",
        file.display(),
        on.path.display(),
        check.summary(trajectory),
        check.model.samples.len(),
        took.as_secs_f64() * 1e3
    );
    if ok {
        println!("{line}");
    } else {
        eprintln!("{line}");
    }
    // the margin along the trajectory, and the allowance
    let series = |a: &feasibility::Analysis, label: &str| {
        plot::Series::new(
            label,
            a.samples
                .iter()
                .map(|s| (s.t_s, s.margin.margin_nm.max(-10.0)))
                .collect(),
        )
    };
    let end = trajectory.duration_s();
    let markers: Vec<(f64, String)> = check
        .model
        .samples
        .windows(2)
        .filter(|w| w[0].phase != w[1].phase)
        .map(|w| (w[1].t_s, feasibility::phase_text(w[1].phase, trajectory)))
        .collect();
    let panel = plot::Panel::new(
        "torque margin: how much more the muscles could make in the worst direction",
        "N m",
        vec![
            series(&check.model, "learned model"),
            series(&check.geometry, "muscle geometry"),
            plot::Series::new(
                format!("allowance ({} N m)", args.allowance_nm),
                vec![(0.0, args.allowance_nm), (end, args.allowance_nm)],
            ),
        ],
    )
    .with_markers(markers);
    std::fs::create_dir_all(&args.plot_dir)
        .map_err(|e| format!("{}: {e}", args.plot_dir.display()))?;
    let png = args.plot_dir.join(format!(
        "{}-{}-margin.png",
        crate::files::stem(file),
        crate::files::stem(&on.path)
    ));
    plot::write_png(
        &png,
        &format!(
            "can {} follow `{}`? ({})",
            on.robot.name,
            trajectory.name,
            if ok { "yes" } else { "no" }
        ),
        "time [s]",
        &[panel],
        1200,
        360,
    )
    .map_err(|e| format!("{}: {e}", png.display()))?;
    println!("wrote {}", png.display());
    Ok(ok)
}

/// The margin of holding still over the shoulder's orientations (abduction about x, then
/// anteversion about -y, then a twist about the humerus), a panel per elbow angle.
fn workspace_map(args: &Args, on: &For) -> Result<PathBuf, String> {
    use nalgebra::{UnitQuaternion, Vector3};
    let m = on.robot.muscle_count();
    let mut rows = vec![skeleton::VecQ::zeros(); m];
    let elbows: &[f64] = if on.robot.elbow.is_some() {
        &[0.2, 1.2, 2.2]
    } else {
        &[0.0]
    };
    let mut panels = Vec::new();
    for &elbow_rad in elbows {
        let mut series = Vec::new();
        for anteversion in [0.0, 0.5] {
            for twist in [-0.5, 0.0, 0.5] {
                let points = (0..=50)
                    .map(|k| {
                        let abduction = f64::from(k) * 0.02;
                        let shoulder =
                            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), abduction)
                                * UnitQuaternion::from_axis_angle(&-Vector3::y_axis(), anteversion)
                                * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), twist);
                        let alpha = skeleton::Configuration {
                            shoulder,
                            elbow_rad,
                        };
                        on.model.jacobian(&alpha, &mut rows);
                        let margin = feasibility::hold_margin(&on.robot, &alpha, &rows);
                        (abduction, margin.margin_nm.max(-2.0))
                    })
                    .collect();
                series.push(plot::Series::new(
                    format!("anteversion {anteversion} rad, twist {twist:+} rad"),
                    points,
                ));
            }
        }
        series.push(plot::Series::new(
            format!("allowance ({} N m)", args.allowance_nm),
            vec![(0.0, args.allowance_nm), (1.0, args.allowance_nm)],
        ));
        let title = if on.robot.elbow.is_some() {
            format!("elbow at {elbow_rad} rad")
        } else {
            "the shoulder".to_owned()
        };
        panels.push(plot::Panel::new(title, "N m", series));
    }
    std::fs::create_dir_all(&args.plot_dir)
        .map_err(|e| format!("{}: {e}", args.plot_dir.display()))?;
    let png = args
        .plot_dir
        .join(format!("{}-workspace.png", crate::files::stem(&on.path)));
    plot::write_png(
        &png,
        &format!(
            "where {} is strong: the torque margin of holding still (learned model), by abduction",
            on.robot.name
        ),
        "abduction [rad]",
        &panels,
        1200,
        300,
    )
    .map_err(|e| format!("{}: {e}", png.display()))?;
    Ok(png)
}

pub fn run(args: &Args) -> ExitCode {
    let on = match robot_for(args) {
        Ok(on) => on,
        Err(e) => {
            eprintln!("{e}");
            return exit_status::ExitStatus::BadInput.into();
        }
    };
    let mut bad = 0;
    if args.map
        && let Some(on) = &on
    {
        match workspace_map(args, on) {
            Ok(png) => println!("wrote {}", png.display()),
            Err(e) => {
                eprintln!("{e}");
                bad += 1;
            }
        }
    }
    for f in &args.files {
        match check(f) {
            Ok((what, trajectory)) => {
                println!("{}: ok: {what}", f.display());
                if let (Some(on), Some(t)) = (&on, &trajectory) {
                    match feasible(args, on, f, t) {
                        Ok(true) => {}
                        Ok(false) => bad += 1,
                        Err(e) => {
                            eprintln!("{e}");
                            bad += 1;
                        }
                    }
                }
            }
            Err(e) => {
                eprintln!("{e}");
                bad += 1;
            }
        }
    }
    if bad == 0 {
        ExitCode::SUCCESS
    } else {
        exit_status::ExitStatus::BadInput.into()
    }
}
