//! `controller`: the high level (200 Hz: every 5th cycle) on the observer's estimate and the
//! planner's reference; its muscle references are active from the next cycle.

use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use controllers::{ControllerKind, Estimate, Gains, HighLevel, MuscleReference as CoreReference};
use muscle_model::MuscleModel;
use nalgebra::{Quaternion, UnitQuaternion};
use robot_description::Robot;
use runtime::{Beacon, CycleQueue, Doorbell, Inbox, Runtime};
use shared_types::{JointState, MAX_MUSCLES, MuscleReference, MuscleReferences, Reference, spec};
use skeleton::{Configuration, VecQ};

#[derive(Debug, Parser)]
#[command(name = "controller", about = "The high-level controller")]
struct Args {
    #[arg(long, default_value = "anthrob")]
    prefix: String,
    #[arg(long, default_value = "deploy/robots/anthrob.toml")]
    robot: std::path::PathBuf,
    #[arg(long, default_value = "deploy/gains/paper.toml")]
    gains: std::path::PathBuf,
    #[arg(long, default_value = "deploy/models/anthrob.json")]
    model: std::path::PathBuf,
    /// cfc, dsc, ad-jf, ad-mf or ad-jfmf.
    #[arg(long, default_value = "ad-jfmf")]
    controller: String,
}

fn quaternion([w, x, y, z]: [f64; 4]) -> UnitQuaternion<f64> {
    UnitQuaternion::new_unchecked(Quaternion::new(w, x, y, z))
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let kind = ControllerKind::parse(&args.controller).map_err(anyhow::Error::msg)?;
    let robot = Robot::from_file(&args.robot)?;
    let gains = Gains::from_file(&args.gains)?;
    let model = MuscleModel::load(&args.model)?;
    let mut high = HighLevel::new(kind, &robot, model, &gains)?;
    let m = robot.muscle_count();
    let every = u64::from(gains.schedule.high_level_every_cycles);
    let high_dt = robot.driver.cycle_s * every as f64;
    let rt = Runtime::new("controller", &args.prefix)?;
    let wake = Inbox::open(&rt, shared_types::WAKE_CONTROLLER)?;
    let ring_muscles = Doorbell::open(&rt, shared_types::WAKE_MUSCLES)?;
    let mut beacon = Beacon::new(&rt, "controller", Duration::from_millis(100))?;
    let states = rt.subscriber::<JointState>(spec("joint_state").context("spec")?)?;
    let references = rt.subscriber::<Reference>(spec("reference").context("spec")?)?;
    let out = rt.publisher::<MuscleReferences>(spec("muscle_references").context("spec")?)?;
    let kind_index = ControllerKind::ALL
        .iter()
        .position(|k| *k == kind)
        .unwrap_or(0) as u8;
    let mut waiting: CycleQueue<JointState> = CycleQueue::new();
    let mut refs: CycleQueue<Reference> = CycleQueue::new();
    let mut core_out = [CoreReference::default(); MAX_MUSCLES];
    while rt.keep_running() {
        wake.wait(Duration::from_millis(1));
        let woke = runtime::monotonic_ns();
        beacon.tick();
        while let Some(s) = states.receive()? {
            if s.cycle % every == 0 {
                waiting.push(*s);
            }
        }
        while let Some(r) = references.receive()? {
            if r.cycle % every == 0 {
                refs.push(*r);
            }
        }
        while let Some(s) = waiting.front() {
            let Some(r) = refs.take(s.cycle) else {
                // the estimate's reference will never come (see `CycleQueue::passed`)
                if refs.passed(s.cycle) {
                    waiting.pop();
                    beacon.count_late();
                    continue;
                }
                break;
            };
            waiting.pop();
            let mut msg = MuscleReferences {
                cycle: s.cycle,
                muscle_count: m as u8,
                controller: kind_index,
                qp_outcome: 0,
                joint_error: [0.0; 4],
                joint_weight_norm: 0.0,
                muscle_weight_norm: 0.0,
                muscles: [MuscleReference::default(); MAX_MUSCLES],
            };
            if s.valid {
                let est = Estimate {
                    alpha: Configuration {
                        shoulder: quaternion(s.shoulder_wxyz),
                        elbow_rad: s.elbow_rad,
                    },
                    q_dot: VecQ::from(s.q_dot),
                    valid: true,
                    frame_age_s: s.frame_age_s,
                };
                let reference = trajectory::Reference {
                    alpha: Configuration {
                        shoulder: quaternion(r.shoulder_wxyz),
                        elbow_rad: r.elbow_rad,
                    },
                    q_dot: VecQ::from(r.q_dot),
                    q_ddot: VecQ::from(r.q_ddot),
                    phase: trajectory::Phase::Done,
                };
                let report = high.step(&est, &reference, high_dt, &mut core_out[..m]);
                msg.qp_outcome = match report.qp {
                    force_outcome::Outcome::Solved => 0,
                    force_outcome::Outcome::Unreachable { .. } => 1,
                    force_outcome::Outcome::Failed => 2,
                };
                msg.joint_error = report.joint_error.into();
                msg.joint_weight_norm = report.joint_weight_norm;
                msg.muscle_weight_norm = report.muscle_weight_norm;
                for (o, c) in msg.muscles.iter_mut().zip(&core_out[..m]) {
                    *o = MuscleReference {
                        force_n: c.force_n,
                        lr_m_s: c.lr_m_s,
                        length_rate_m_s: c.length_rate_m_s,
                        valid: c.valid,
                    };
                }
            }
            out.send_copy(msg)?;
            ring_muscles.ring();
            beacon.record_latency(runtime::monotonic_ns() - woke);
            beacon.set(s.cycle, s.cycle / every + 1);
        }
    }
    beacon.publish();
    Ok(())
}

mod force_outcome {
    pub use force_distribution::Outcome;
}
