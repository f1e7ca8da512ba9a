//! `anthrob simulate`: the simulated robot under open-loop voltages.
//!
//! Scenario: every motor holds its muscle's pretension (the voltage at which the motor stalls
//! against that spring force); at `--step-at-s` the `--step` muscles get extra volts for
//! `--step-for-s`; at `--release-at-s` the commands stop, the drivers' watchdogs cut the
//! voltage, the springs back-drive the motors and the arm sinks under gravity.

use exit_status::OrBadInput as _;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use plant::Plant;
use plot::{Panel, Series};
use robot_description::Robot;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Robot description file.
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: PathBuf,
    /// Simulated time.
    #[arg(long, default_value_t = 6.0)]
    duration_s: f64,
    /// Extra volts on a muscle during the step, as NAME=VOLTS; repeat for several muscles.
    /// Default: abduct (middle_deltoid=1, teres_major=-0.5) and, with an elbow, flex it
    /// (biceps=0.5, triceps=-0.5).
    #[arg(long = "step", value_name = "NAME=VOLTS")]
    steps: Vec<String>,
    /// When the step begins (the pretension holds before it).
    #[arg(long, default_value_t = 1.0)]
    step_at_s: f64,
    /// How long the step lasts.
    #[arg(long, default_value_t = 2.0)]
    step_for_s: f64,
    /// When the commands stop (the drivers then cut the voltage).
    #[arg(long, default_value_t = 4.5)]
    release_at_s: f64,
    /// Simulate the nominal description instead of the true plant (ignore [true_plant]).
    #[arg(long)]
    ideal: bool,
    /// Output folder for simulate.png and simulate.csv.
    #[arg(long, default_value = "results/simulate")]
    out: PathBuf,
}

fn parse_steps(args: &Args, robot: &Robot) -> anyhow::Result<Vec<(usize, f64)>> {
    let defaults: Vec<String> = if robot.elbow.is_some() {
        vec![
            "middle_deltoid=1".into(),
            "teres_major=-0.5".into(),
            "biceps=0.5".into(),
            "triceps=-0.5".into(),
        ]
    } else {
        vec!["middle_deltoid=1".into(), "teres_major=-0.5".into()]
    };
    let specs = if args.steps.is_empty() {
        &defaults
    } else {
        &args.steps
    };
    specs
        .iter()
        .map(|s| {
            let (name, volts) = s
                .split_once('=')
                .with_context(|| format!("--step `{s}`: expected NAME=VOLTS"))?;
            let i = robot.muscle_index(name).with_context(|| {
                let names: Vec<&str> = robot.muscles.iter().map(|m| m.name.as_str()).collect();
                format!(
                    "--step `{s}`: no muscle `{name}`; the muscles are: {}",
                    names.join(", ")
                )
            })?;
            let v: f64 = volts
                .parse()
                .with_context(|| format!("--step `{s}`: `{volts}` is not a number"))?;
            if !v.is_finite() {
                exit_status::bail_input!("--step `{s}`: volts must be finite");
            }
            Ok((i, v))
        })
        .collect()
}

fn check_times(a: &Args) -> anyhow::Result<()> {
    for (name, v) in [
        ("--duration-s", a.duration_s),
        ("--step-at-s", a.step_at_s),
        ("--step-for-s", a.step_for_s),
        ("--release-at-s", a.release_at_s),
    ] {
        if !v.is_finite() || v < 0.0 {
            exit_status::bail_input!("{name} must be a finite number >= 0, got {v}");
        }
    }
    if a.duration_s > 3600.0 {
        exit_status::bail_input!(
            "--duration-s {} is more than an hour of simulated time",
            a.duration_s
        );
    }
    Ok(())
}

pub fn run(args: &Args) -> anyhow::Result<ExitCode> {
    check_times(args)?;
    let description = Robot::from_file(&args.robot).bad_input()?;
    let robot = if args.ideal {
        description.clone()
    } else {
        description.true_plant()
    };
    let steps = parse_steps(args, &description).bad_input()?;
    let mut plant = Plant::new(&robot).with_context(|| format!("{}", args.robot.display()))?;
    let m = plant.muscle_count();

    // holding voltages from the nominal description (what a user commanding it would know)
    let hold: Vec<f64> = description
        .muscles
        .iter()
        .map(|mu| {
            mu.spindle_radius_m * mu.pretension_n
                / actuator::MotorModel::new(&mu.motor).torque_per_volt
        })
        .collect();

    let cycle_s = robot.driver.cycle_s;
    let cycles = (args.duration_s / cycle_s).round() as u64;
    println!(
        "simulating `{}`{} for {:.1} s ({} cycles of {} ms); step at {:.1} s for {:.1} s: {}; release at {:.1} s",
        robot.name,
        if args.ideal {
            " (nominal, ideal plant)"
        } else {
            " (true plant)"
        },
        args.duration_s,
        cycles,
        cycle_s * 1e3,
        args.step_at_s,
        args.step_for_s,
        steps
            .iter()
            .map(|(i, v)| format!("{} {:+.2} V", robot.muscles[*i].name, v))
            .collect::<Vec<_>>()
            .join(", "),
        args.release_at_s,
    );
    println!(
        "{:>6}  {:>9} {:>11} {:>9} {:>8}  {:>9} {:>9}  {:>7}",
        "t [s]",
        "abd [deg]",
        "antev [deg]",
        "rot [deg]",
        "elbow",
        "max f [N]",
        "min f [N]",
        "|v| [V]"
    );

    let mut angles: [Vec<(f64, f64)>; 4] = Default::default();
    let mut forces: Vec<Vec<(f64, f64)>> = vec![Vec::new(); m];
    let mut volts: Vec<Vec<(f64, f64)>> = vec![Vec::new(); m];
    let mut csv = String::from("time_s,abduction_rad,anteversion_rad,rotation_rad,elbow_rad");
    for mu in &robot.muscles {
        let _ = write!(csv, ",{0}_force_n,{0}_voltage_v", mu.name);
    }
    csv.push('\n');

    let mut cmds = vec![None; m];
    let started = std::time::Instant::now();
    for k in 0..=cycles {
        let t = k as f64 * cycle_s;
        let s = plant.true_state();
        // rotation vector of the shoulder in the scapula frame: x abduction, -y anteversion, z rotation
        let rv = s.alpha.shoulder.scaled_axis();
        let (abd, antev, rot) = (rv.x, -rv.y, rv.z);
        for (series, v) in angles.iter_mut().zip([abd, antev, rot, s.alpha.elbow_rad]) {
            series.push((t, v.to_degrees()));
        }
        let _ = write!(
            csv,
            "{t:.3},{abd:.6},{antev:.6},{rot:.6},{:.6}",
            s.alpha.elbow_rad
        );
        for i in 0..m {
            forces[i].push((t, s.sensor_force_n[i]));
            volts[i].push((t, s.applied_voltage_v[i]));
            let _ = write!(
                csv,
                ",{:.4},{:.4}",
                s.sensor_force_n[i], s.applied_voltage_v[i]
            );
        }
        csv.push('\n');
        if k % 500 == 0 {
            let f = &s.sensor_force_n[..m];
            let vmax = s.applied_voltage_v[..m]
                .iter()
                .fold(0.0f64, |a, v| a.max(v.abs()));
            println!(
                "{t:6.2}  {:9.2} {:11.2} {:9.2} {:8.2}  {:9.2} {:9.2}  {vmax:7.3}",
                abd.to_degrees(),
                antev.to_degrees(),
                rot.to_degrees(),
                s.alpha.elbow_rad.to_degrees(),
                f.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                f.iter().copied().fold(f64::INFINITY, f64::min),
            );
        }
        if k == cycles {
            break;
        }
        let stepping = t >= args.step_at_s && t < args.step_at_s + args.step_for_s;
        for i in 0..m {
            cmds[i] = (t < args.release_at_s).then(|| {
                hold[i]
                    + if stepping {
                        steps.iter().filter(|s| s.0 == i).map(|s| s.1).sum()
                    } else {
                        0.0
                    }
            });
        }
        if let Err(e) = plant.step(&cmds) {
            bail!("{e}; the simulation stopped");
        }
    }
    let wall = started.elapsed().as_secs_f64();
    println!(
        "simulated {:.1} s in {:.3} s of wall time ({:.0}x real time)",
        args.duration_s,
        wall,
        args.duration_s / wall.max(1e-9)
    );

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let csv_path = args.out.join("simulate.csv");
    std::fs::write(&csv_path, csv)
        .with_context(|| format!("cannot write {}", csv_path.display()))?;
    let png = args.out.join("simulate.png");
    let named = |i: usize| robot.muscles[i].name.clone();
    let mut angle_series = vec![
        Series::new("abduction", angles[0].clone()),
        Series::new("anteversion", angles[1].clone()),
        Series::new("rotation", angles[2].clone()),
    ];
    if robot.elbow.is_some() {
        angle_series.push(Series::new("elbow flexion", angles[3].clone()));
    }
    let stepped: Vec<usize> = steps.iter().map(|s| s.0).collect();
    let panels = vec![
        Panel::new("Joint angles", "deg", angle_series),
        Panel::new(
            "Spring forces (driving-end sensors, true values)",
            "N",
            (0..m)
                .map(|i| Series::new(named(i), forces[i].clone()))
                .collect(),
        ),
        Panel::new(
            "Applied voltages (stepped muscles)",
            "V",
            stepped
                .iter()
                .map(|&i| Series::new(named(i), volts[i].clone()))
                .collect(),
        ),
    ];
    plot::write_png(
        &png,
        &format!("anthrob simulate: {} (hold, step, release)", robot.name),
        "time [s]",
        &panels,
        1200,
        300,
    )?;
    println!("wrote {} and {}", png.display(), csv_path.display());
    Ok(ExitCode::SUCCESS)
}
