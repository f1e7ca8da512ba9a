//! `observer`: the high-gain observer on the cycle's sensors, the camera frames and the
//! reference acceleration; publishes the estimate of every cycle.

use std::collections::VecDeque;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use controllers::{Gains, Observer, ObserverInput};
use nalgebra::{Quaternion, UnitQuaternion};
use robot_description::Robot;
use runtime::{Runtime, Wake};
use shared_types::{JointState, MocapFrame, MuscleSensors, Reference, spec};
use skeleton::VecQ;

#[derive(Debug, Parser)]
#[command(name = "observer", about = "The high-gain observer")]
struct Args {
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: std::path::PathBuf,
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: std::path::PathBuf,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let dt = robot.driver.cycle_s;
    let rt = Runtime::new("observer", &args.prefix)?;
    let wake = Wake::new(&rt)?;
    let sensors = rt.subscriber::<MuscleSensors>(spec("muscle_sensors").context("spec")?)?;
    let references = rt.subscriber::<Reference>(spec("reference").context("spec")?)?;
    let mocap = rt.subscriber::<MocapFrame>(spec("mocap").context("spec")?)?;
    let out = rt.publisher::<JointState>(spec("joint_state").context("spec")?)?;
    let mut observer = Observer::new(&gains.observer, robot.elbow.is_some());
    let mut waiting: VecDeque<MuscleSensors> = VecDeque::with_capacity(8);
    let mut refs: VecDeque<Reference> = VecDeque::with_capacity(8);
    let mut frames: VecDeque<MocapFrame> = VecDeque::with_capacity(8);
    while rt.keep_running() {
        wake.wait(Duration::from_millis(1));
        while let Some(f) = mocap.receive()? {
            frames.push_back(*f);
        }
        while let Some(s) = sensors.receive()? {
            waiting.push_back(*s);
        }
        while let Some(r) = references.receive()? {
            refs.push_back(*r);
        }
        // each cycle needs its sensors and its reference (the camera frame, if any, is
        // published before the sensors of its cycle)
        while let Some(s) = waiting.front().copied() {
            while refs.front().is_some_and(|r| r.cycle < s.cycle) {
                refs.pop_front();
            }
            let Some(r) = refs.front().copied().filter(|r| r.cycle == s.cycle) else {
                break;
            };
            waiting.pop_front();
            let mut frame = None;
            while frames.front().is_some_and(|f| f.cycle <= s.cycle) {
                let f = frames.pop_front().expect("front");
                let [w, x, y, z] = f.shoulder_wxyz;
                frame = Some((
                    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z)),
                    f.capture_time_s,
                ));
            }
            let input = ObserverInput {
                mocap: frame,
                elbow_rad: s.has_elbow.then_some(s.elbow_rad),
                gamma0: VecQ::from(r.q_ddot),
            };
            let est = *observer.step(&input, s.cycle as f64 * dt, dt);
            let q = est.alpha.shoulder.quaternion();
            out.send_copy(JointState {
                cycle: s.cycle,
                valid: est.valid,
                shoulder_wxyz: [q.w, q.i, q.j, q.k],
                elbow_rad: est.alpha.elbow_rad,
                q_dot: est.q_dot.into(),
                frame_age_s: est.frame_age_s,
            })?;
            wake.notify();
        }
    }
    Ok(())
}
