use std::path::PathBuf;
use std::process::ExitCode;

use robot_description::Robot;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Files to check (robot descriptions).
    #[arg(required = true)]
    files: Vec<PathBuf>,
}

pub fn run(args: &Args) -> ExitCode {
    let mut bad = 0;
    for f in &args.files {
        match Robot::from_file(f) {
            Ok(r) => println!(
                "{}: ok: robot `{}`, {} muscles, {} degrees of freedom",
                f.display(),
                r.name,
                r.muscle_count(),
                r.dof()
            ),
            Err(e) => {
                eprintln!("{e}");
                bad += 1;
            }
        }
    }
    if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(crate::EXIT_BAD_INPUT)
    }
}
