//! `planner`: publishes the reference of every cycle, on the cycle's sensors.

use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use robot_description::Robot;
use runtime::{Beacon, Doorbell, Inbox, Runtime};
use shared_types::{MuscleSensors, Reference, spec};
use trajectory::{Phase, Trajectory};

#[derive(Debug, Parser)]
#[command(name = "planner", about = "The trajectory planner")]
struct Args {
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: std::path::PathBuf,
    #[arg(long, default_value = "deploy/trajectories/paper.toml")]
    trajectory: std::path::PathBuf,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.robot)?;
    let traj = Trajectory::from_file(&args.trajectory)?;
    let has_elbow = robot.elbow.is_some();
    let dt = robot.driver.cycle_s;
    let rt = Runtime::new("planner", &args.prefix)?;
    let wake = Inbox::open(&rt, shared_types::WAKE_PLANNER)?;
    let ring_observer = Doorbell::open(&rt, shared_types::WAKE_OBSERVER)?;
    let ring_controller = Doorbell::open(&rt, shared_types::WAKE_CONTROLLER)?;
    let mut beacon = Beacon::new(&rt, "planner", Duration::from_millis(100))?;
    let sensors = rt.subscriber::<MuscleSensors>(spec("muscle_sensors").context("spec")?)?;
    let out = rt.publisher::<Reference>(spec("reference").context("spec")?)?;
    while rt.keep_running() {
        wake.wait(Duration::from_millis(1));
        let woke = runtime::monotonic_ns();
        beacon.tick();
        while let Some(s) = sensors.receive()? {
            let k = s.cycle;
            let r = traj.sample(k as f64 * dt).restricted(has_elbow);
            let q = r.alpha.shoulder.quaternion();
            let (phase, pose) = match r.phase {
                Phase::Moving { to } => (0, to),
                Phase::Holding { pose } => (1, pose),
                Phase::Done => (2, traj.poses.len() - 1),
            };
            out.send_copy(Reference {
                cycle: k,
                shoulder_wxyz: [q.w, q.i, q.j, q.k],
                elbow_rad: r.alpha.elbow_rad,
                q_dot: r.q_dot.into(),
                q_ddot: r.q_ddot.into(),
                phase,
                pose: pose as u8,
            })?;
            ring_observer.ring();
            ring_controller.ring();
            beacon.record_latency(runtime::monotonic_ns() - woke);
            beacon.set(k, k + 1);
        }
    }
    beacon.publish();
    Ok(())
}
