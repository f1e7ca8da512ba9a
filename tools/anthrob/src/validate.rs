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
    #[arg(required = true)]
    files: Vec<PathBuf>,
}

fn check(path: &Path) -> Result<String, String> {
    let text = config_file::read(path).map_err(|e| e.to_string())?;
    if text.trim_start().starts_with('{') {
        return muscle_model::MuscleModel::load(path)
            .map(|m| {
                format!(
                    "muscle model, {} joint groups, {} muscles",
                    m.groups.len(),
                    m.groups.iter().map(|g| g.muscles.len()).sum::<usize>()
                )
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
                format!(
                    "robot `{}`, {} muscles, {} degrees of freedom",
                    r.name,
                    r.muscle_count(),
                    r.dof()
                )
            })
            .map_err(|e| e.to_string()),
        Some("trajectory") => Trajectory::from_toml_str(&text, path)
            .map(|t| {
                format!(
                    "trajectory `{}`, {} poses, {:.1} s",
                    t.name,
                    t.poses.len(),
                    t.duration_s()
                )
            })
            .map_err(|e| e.to_string()),
        Some("dsc" | "cfc" | "adaptation" | "observer" | "schedule" | "safety") => {
            Gains::from_toml_str(&text, path)
                .map(|_| "gains".to_owned())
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
                format!(
                    "deployment of {} processes, {} {} on {}",
                    d.processes.len(),
                    d.controller.name(),
                    d.system.mode,
                    d.system.robot.display()
                )
            })
            .map_err(|e| e.to_string())
        }
        _ => Err(format!(
            "{}: not a robot, trajectory, gains, deployment or model file (expected its first table to be [robot], [trajectory], [dsc] or [system], or a model's JSON)",
            path.display()
        )),
    }
}

pub fn run(args: &Args) -> ExitCode {
    let mut bad = 0;
    for f in &args.files {
        match check(f) {
            Ok(what) => println!("{}: ok: {what}", f.display()),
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
