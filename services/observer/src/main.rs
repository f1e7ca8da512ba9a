//! `observer`: the high-gain observer on the cycle's sensors, the camera frames and the
//! reference acceleration; publishes the estimate of every cycle.

use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use controllers::{Gains, Observer, ObserverInput};
use nalgebra::{Quaternion, UnitQuaternion};
use robot_description::Robot;
use runtime::{Beacon, CycleQueue, Doorbell, Inbox, Runtime};
use shared_types::{JointState, MocapFrame, MuscleSensors, Reference, alarm, spec};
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
    /// Without a valid camera frame for this long the observer raises an alarm (the
    /// supervisor then safe-stops the system): the estimate would drift.
    #[arg(long, default_value_t = 500)]
    mocap_timeout_ms: u64,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let robot = Robot::from_file(&args.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let dt = robot.driver.cycle_s;
    let mocap_timeout_s = args.mocap_timeout_ms as f64 / 1e3;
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
    let mut first_cycle: Option<u64> = None;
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
                // the sensors' reference will never come (see `CycleQueue::passed`)
                if refs.passed(s.cycle) {
                    waiting.pop();
                    beacon.count_late();
                    continue;
                }
                break;
            };
            waiting.pop();
            let frame = frames.take_up_to(s.cycle).and_then(|f| {
                let [w, x, y, z] = f.shoulder_wxyz;
                let q = Quaternion::new(w, x, y, z);
                // a frame that is no rotation (NaN, not of unit length) is rejected
                let plausible = f.capture_time_s.is_finite()
                    && q.coords.iter().all(|c| c.is_finite())
                    && (q.norm() - 1.0).abs() < 1e-3;
                if !plausible {
                    beacon.count_rejected();
                }
                plausible.then(|| (UnitQuaternion::new_unchecked(q), f.capture_time_s))
            });
            let input = ObserverInput {
                mocap: frame,
                elbow_rad: s.has_elbow.then_some(s.elbow_rad),
                gamma0: VecQ::from(r.q_ddot),
            };
            let est = *observer.step(&input, s.cycle as f64 * dt, dt);
            // without the cameras the estimate drifts: beyond the bound, a safe stop
            // (before the first frame, its age counts from the first cycle)
            let first = *first_cycle.get_or_insert(s.cycle);
            let age_s = if est.frame_age_s.is_finite() {
                est.frame_age_s
            } else {
                (s.cycle - first) as f64 * dt
            };
            beacon.set_alarm(if age_s > mocap_timeout_s {
                alarm::STALE_ESTIMATE
            } else {
                alarm::NONE
            });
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
