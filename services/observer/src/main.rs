//! `observer`: the high-gain observer on the cycle's sensors, the camera frames and the
//! reference acceleration; publishes the estimate of every cycle.

use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use controllers::{Gains, Observer, ObserverInput};
use nalgebra::{Quaternion, UnitQuaternion};
use robot_description::Robot;
use runtime::{Beacon, CycleQueue, Doorbell, Inbox, Runtime};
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
    let wake = Inbox::open(&rt, shared_types::WAKE_OBSERVER)?;
    let ring_controller = Doorbell::open(&rt, shared_types::WAKE_CONTROLLER)?;
    let every = u64::from(gains.schedule.high_level_every_cycles);
    let mut beacon = Beacon::new(&rt, "observer", Duration::from_millis(100))?;
    let sensors = rt.subscriber::<MuscleSensors>(spec("muscle_sensors").context("spec")?)?;
    let references = rt.subscriber::<Reference>(spec("reference").context("spec")?)?;
    let mocap = rt.subscriber::<MocapFrame>(spec("mocap").context("spec")?)?;
    let out = rt.publisher::<JointState>(spec("joint_state").context("spec")?)?;
    let mut observer = Observer::new(&gains.observer, robot.elbow.is_some());
    let mut waiting: CycleQueue<MuscleSensors> = CycleQueue::new();
    let mut refs: CycleQueue<Reference> = CycleQueue::new();
    let mut frames: CycleQueue<MocapFrame> = CycleQueue::new();
    while rt.keep_running() {
        wake.wait(Duration::from_millis(1));
        let woke = runtime::monotonic_ns();
        beacon.tick();
        // sensors before camera frames: the camera frame of a cycle is published before its
        // sensors, so every frame of the sensors taken here is in by the second poll (polled
        // the other way round, a process preempted between the two polls would take the
        // sensors without their frame, and the run would depend on the scheduler)
        while let Some(s) = sensors.receive()? {
            waiting.push(*s);
        }
        while let Some(f) = mocap.receive()? {
            frames.push(*f);
        }
        while let Some(r) = references.receive()? {
            refs.push(*r);
        }
        // each cycle needs its sensors and its reference (the camera frame, if any, is
        // published before the sensors of its cycle)
        while let Some(s) = waiting.front() {
            let Some(r) = refs.take(s.cycle) else {
                break;
            };
            waiting.pop();
            let frame = frames.take_up_to(s.cycle).map(|f| {
                let [w, x, y, z] = f.shoulder_wxyz;
                (
                    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z)),
                    f.capture_time_s,
                )
            });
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
            // the controller runs on every `every`-th estimate only
            if s.cycle % every == 0 {
                ring_controller.ring();
            }
            beacon.record_latency(runtime::monotonic_ns() - woke);
            beacon.set(s.cycle, s.cycle + 1);
        }
    }
    beacon.publish();
    Ok(())
}
